"""Figure 6.2 (Simulation 1): rotation and translation errors against the noise level.

XX-YY motions, T/R ratio 1, 20 points, 3 views, 500 trials per noise level; the
8-point linear algorithm, the two-view normalized constraint on each consecutive
pair alone, the multi-view normalized constraint (m = 3) and, when
``nec_casadi.comparisons.constrained`` is installed, the constrained optimum (Ipopt).

Errors per trial are averaged over the two frame pairs (1-2 and 2-3); the
summary gives their mean and std over the trials of each noise level.

References: paper Section 6.2, Figure 6.2, Table 6.1; eq. 4.17, 4.18, 4.3-4.4.
"""

from __future__ import annotations

from nec_casadi.data.scenes import SceneSpec
from nec_casadi.studies.reproduce.common import (
    by_setting,
    error_medians,
    error_stats,
    status_counts,
)
from nec_casadi.studies.reproduce.trials import (
    METHODS,
    TrialResult,
    TrialSpec,
    constrained_available,
)

FIGURE = "6.2"
DEFAULT_TRIALS = 500
DEFAULT_NOISE = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
MOTIONS = "XX-YY"


def default_methods(constrained: bool | None = None) -> tuple[str, ...]:
    """The paper's three curves, plus the constrained optimum when available (or forced)."""
    use = constrained_available() if constrained is None else constrained
    return METHODS if use else METHODS[:3]


def specs(trials: int = DEFAULT_TRIALS, seed: int = 0, noise_px=DEFAULT_NOISE,
          methods: tuple[str, ...] | None = None, points: int = 20,
          tr_ratio: float = 1.0) -> list[TrialSpec]:
    """One spec per (noise level, trial); setting index = position in ``noise_px``."""
    methods = methods or default_methods()
    out = []
    for k, noise in enumerate(noise_px):
        scene = SceneSpec(motions=MOTIONS, points=points, noise_px=float(noise), tr_ratio=tr_ratio)
        out += [TrialSpec(FIGURE, f"{float(noise):g} px", k, t, seed, scene, tuple(methods))
                for t in range(trials)]
    return out


def summarize(results: list[TrialResult]) -> dict:
    """The issue's JSON: per method, lists over noise levels of error means and stds (deg)."""
    groups = by_setting(results)
    order = sorted(groups)
    first = groups[order[0]][0].spec
    methods = first.methods
    out = {
        "figure": FIGURE,
        "noise_px": [groups[k][0].spec.scene.noise_px for k in order],
        "methods": {},
    }
    for m in methods:
        stats = [error_stats(groups[k], m) for k in order]
        out["methods"][m] = {key: [s[key] for s in stats] for key in
                             ("rotation_deg_mean", "translation_deg_mean",
                              "rotation_deg_std", "translation_deg_std")}
    out["trials"] = len(groups[order[0]])
    out["seed"] = first.seed
    out["motions"] = first.scene.motions
    out["tr_ratio"] = first.scene.tr_ratio
    out["points"] = first.scene.points
    out["averaging"] = ("per trial: mean over the frame pairs 1-2 and 2-3 of the Section 6.1 "
                        "errors; then mean and std over the trials; failed trials left out")
    meds = {m: [error_medians(groups[k], m) for k in order] for m in methods}
    out["medians"] = {m: {key: [d[key] for d in meds[m]] for key in
                          ("rotation_deg_median", "translation_deg_median")} for m in methods}
    out["status_counts"] = {m: [status_counts(groups[k], m) for k in order] for m in methods}
    return out
