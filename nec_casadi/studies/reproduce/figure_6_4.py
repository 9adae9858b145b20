"""Figure 6.4 (Simulation 3): histograms of the relative scale under rectilinear motion.

The multi-view normalized constraint estimates |p_2| / |p_1| (true value 2) in
100 trials at 3 px, T/R 1, for a rectilinear motion (XX-XX by default) and for a
generic one (XX-YY).  The paper's claim: both histograms look Gaussian and are
centred at the true scale (a statistically stable solution, Comment 5).

References: paper Section 6.4, Figure 6.4, Comment 5, eq. 4.18.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.scenes import SceneSpec, parse_motions
from nec_casadi.errors import InputError
from nec_casadi.studies.reproduce.common import (
    by_setting,
    finite_or_none,
    method_values,
    status_counts,
)
from nec_casadi.studies.reproduce.figure_6_3 import is_rectilinear
from nec_casadi.studies.reproduce.trials import TrialResult, TrialSpec

FIGURE = "6.4"
DEFAULT_TRIALS = 100
DEFAULT_NOISE = 3.0
TRUE_SCALE = 2.0
CASES = ("rectilinear", "generic")


def check_motions(rectilinear: str, generic: str) -> None:
    """Both must be two-motion strings; the first rectilinear, the second not."""
    for text in (rectilinear, generic):
        if len(parse_motions(text)) != 2:
            raise InputError(f"motion {text!r}: figure 6.4 needs two consecutive motions like XX-XX")
    if not is_rectilinear(rectilinear):
        raise InputError(f"--rectilinear {rectilinear}: not rectilinear (use XX-XX, YY-YY or ZZ-ZZ)")
    if is_rectilinear(generic):
        raise InputError(f"--generic {generic}: is rectilinear (use a generic motion like XX-YY)")


def output_stem(rectilinear: str = "XX-XX", generic: str = "XX-YY", **_) -> str:
    """File stem: ``fig6_4``, or e.g. ``fig6_4_zz-zz`` for non-default motions."""
    extra = [m.lower() for m, d in ((rectilinear, "XX-XX"), (generic, "XX-YY")) if m.upper() != d]
    return "_".join(["fig6_4", *extra])


def specs(trials: int = DEFAULT_TRIALS, seed: int = 0, rectilinear: str = "XX-XX",
          generic: str = "XX-YY", noise_px: float = DEFAULT_NOISE, true_scale: float = TRUE_SCALE,
          methods: tuple[str, ...] = ("multi_view",), points: int = 20,
          tr_ratio: float = 1.0) -> list[TrialSpec]:
    """Setting 0: the rectilinear case, setting 1: the generic one."""
    rectilinear, generic = rectilinear.upper(), generic.upper()
    check_motions(rectilinear, generic)
    out = []
    for k, motions in enumerate((rectilinear, generic)):
        scene = SceneSpec(motions=motions, points=points, noise_px=float(noise_px),
                          tr_ratio=tr_ratio, scales=(1.0, float(true_scale)))
        out += [TrialSpec(FIGURE, CASES[k], k, t, seed, scene, tuple(methods)) for t in range(trials)]
    return out


def summarize(results: list[TrialResult], method: str = "multi_view") -> dict:
    """The issue's JSON: per case the motions, every scale estimate, and their mean, median, std."""
    groups = by_setting(results)
    first = results[0].spec
    cases = {}
    for k in sorted(groups):
        g = groups[k]
        s = method_values(g, method, "scale")
        fin = s[np.isfinite(s)]
        cases[CASES[k]] = {
            "motions": g[0].spec.scene.motions,
            "scales": [finite_or_none(v) for v in s],
            "mean": float(np.mean(fin)) if fin.size else None,
            "median": float(np.median(fin)) if fin.size else None,
            "std": float(np.std(fin)) if fin.size else None,
            "status_counts": status_counts(g, method),
        }
    return {
        "figure": FIGURE,
        "true_scale": results[0].true_scale,
        "method": method,
        "noise_px": first.scene.noise_px,
        "tr_ratio": first.scene.tr_ratio,
        "points": first.scene.points,
        "trials": len(groups[min(groups)]),
        "seed": first.seed,
        "cases": cases,
    }
