"""Local minima of F_n seen in the benchmark: F_n from the shared 8-point start
against F_n restarted from pycolmap's bundle adjustment solution.

    python -m nec_casadi.studies.bench.minima m6_n100_1px 1      # case name, trial seed
    python -m nec_casadi.studies.bench.minima house_m3 0

References: paper eq. 4.18 (F_n), Section 6.1 (initialization); docs/benchmarks.md findings 3, 7.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from nec_casadi.errors import InputError
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.studies.bench.cases import case_trials, cases_by_name
from nec_casadi.studies.bench.metrics import accuracy, rotation_difference_deg


@dataclass(frozen=True)
class MinimaReport:
    """F_n and errors at the minimum reached from each start."""

    case: str
    seed: int
    objective_from_start: float
    objective_from_bundle: float
    rotation_apart_deg: float
    rotation_deg_from_start: list
    rotation_deg_from_bundle: list
    status: str


def compare_minima(case_name: str, seed: int, backend: str = "python",
                   metric: str = "auto") -> MinimaReport:
    from nec_casadi.studies.bench.peers import pycolmap_bundle

    cases = cases_by_name(max(seed + 1, 10))
    if case_name not in cases:
        raise InputError(f"unknown case {case_name!r}")
    trials = [t for t in case_trials(cases[case_name]) if t.seed == seed]
    if not trials:
        raise InputError(f"case {case_name} has no trial with seed {seed}")
    t = trials[0]
    a = estimate_motion(t.tracks, initial=t.initial, backend=backend, metric=metric, estimator="fn")
    ba, _ = pycolmap_bundle(t)
    b = estimate_motion(t.tracks, initial=ba, backend=backend, metric=metric, estimator="fn")
    return MinimaReport(case_name, seed, a.objective, b.objective,
                        rotation_difference_deg(a.motion, b.motion),
                        accuracy(a.motion, t.tracks.truth)["rotation_deg"],
                        accuracy(b.motion, t.tracks.truth)["rotation_deg"],
                        f"{a.status} / {b.status}")


if __name__ == "__main__":  # pragma: no cover
    r = compare_minima(sys.argv[1], int(sys.argv[2]), *(sys.argv[3:4] or ["python"]))
    print(r)
