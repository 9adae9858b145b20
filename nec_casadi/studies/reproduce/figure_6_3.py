"""Figure 6.3 (Simulation 2): the axis-dependency profile of the multi-view algorithm.

All nine combinations of translation axis and rotation axis, the same for both
consecutive motions (XX-XX, XY-XY, ..., ZZ-ZZ), 100 trials each, 3 px noise,
T/R ratio 1, m = 3.  The rectilinear ones (XX-XX, YY-YY, ZZ-ZZ: translation along
the rotation axis, so the camera centres are collinear) are marked.

References: paper Section 6.3, Figure 6.3, eq. 4.18.
"""

from __future__ import annotations

from nec_casadi.data.scenes import SceneSpec
from nec_casadi.studies.reproduce.common import (
    by_setting,
    error_medians,
    error_stats,
    mean_std,
    method_values,
    status_counts,
)
from nec_casadi.studies.reproduce.trials import TrialResult, TrialSpec

FIGURE = "6.3"
DEFAULT_TRIALS = 100
DEFAULT_NOISE = 3.0
AXES = "XYZ"
COMBINATIONS = tuple(f"{t}{r}-{t}{r}" for t in AXES for r in AXES)


def is_rectilinear(motions: str) -> bool:
    """Every motion translates along its own rotation axis, and all share the axis."""
    parts = motions.upper().split("-")
    return all(p[0] == p[1] for p in parts) and len({p for p in parts}) == 1


def specs(trials: int = DEFAULT_TRIALS, seed: int = 0, noise_px: float = DEFAULT_NOISE,
          methods: tuple[str, ...] = ("multi_view",), points: int = 20,
          tr_ratio: float = 1.0) -> list[TrialSpec]:
    """One spec per (combination, trial); setting index = position in :data:`COMBINATIONS`."""
    out = []
    for k, motions in enumerate(COMBINATIONS):
        scene = SceneSpec(motions=motions, points=points, noise_px=float(noise_px), tr_ratio=tr_ratio)
        out += [TrialSpec(FIGURE, motions, k, t, seed, scene, tuple(methods)) for t in range(trials)]
    return out


def summarize(results: list[TrialResult], method: str = "multi_view") -> dict:
    """``{"figure": "6.3", ..., "combinations": {motions: {rectilinear, error stats, ...}}}``."""
    groups = by_setting(results)
    first = results[0].spec
    combos = {}
    for k in sorted(groups):
        g = groups[k]
        motions = g[0].spec.scene.motions
        entry = {"rectilinear": is_rectilinear(motions)}
        entry.update(error_stats(g, method))
        entry.update(error_medians(g, method))
        sm, ss = mean_std(method_values(g, method, "scale_error"))
        entry["scale_error_mean"] = sm
        entry["scale_error_std"] = ss
        entry["status_counts"] = status_counts(g, method)
        combos[motions] = entry
    return {
        "figure": FIGURE,
        "method": method,
        "noise_px": first.scene.noise_px,
        "tr_ratio": first.scene.tr_ratio,
        "points": first.scene.points,
        "trials": len(groups[min(groups)]),
        "seed": first.seed,
        "averaging": ("per trial: mean over the frame pairs 1-2 and 2-3 of the Section 6.1 "
                      "errors; then mean and std over the trials; failed trials left out"),
        "combinations": combos,
    }
