"""Newton iterations of the default (corrected) estimator per trial, and whether the minimum moved.

Run: python benchmarks/bench_iterations.py [--trials 20] [--cases m3_n100_1px ...] [--json OUT]
     [--compare BEFORE.json]
Default cases: m = 3, 4, 6, 8, 10 (n = 100, 1 px) and m = 6 at 3 px, from the 8-point start
(nec_casadi.studies.bench.cases).  Per case: median and max iterations (every solve counted:
the first solve to within RESELECT_STD std, the one that finishes it when its stop is not
settled, and the solve on the re-selected masks), the iterations of each solve, the mean
rotation error; with ``--compare`` (the JSON of a run of another revision, e.g. main) the
trials whose final objective differs by more than 1e-9 relative.  docs/optimality.md, "Iterations".

References: paper Section 5; issue 13 item 3.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from nec_casadi.studies.bench.cases import case_trials, simulated_case
from nec_casadi.studies.bench.metrics import accuracy

DEFAULT = ["m3_n100_1px", "m4_n100_1px", "m6_n100_1px", "m8_n100_1px", "m10_n100_1px", "m6_n100_3px"]


def run_case(name: str, trials: int) -> list[dict]:
    """Per trial: total iterations, those of each solve, objective, mean rotation error (deg)."""
    import nec_casadi.solvers.corrected as corrected
    from nec_casadi.solvers.estimate import estimate_motion

    m, n, noise = name.split("_")
    solves: list[int] = []
    plain = corrected.riemannian_newton

    def counted(cost, start, options=None):  # the Python corrected solve, one call per solve
        res = plain(cost, start, options)
        solves.append(res.iterations)
        return res

    corrected.riemannian_newton = counted
    rows = []
    try:
        for t in case_trials(simulated_case(int(m[1:]), int(n[1:]), float(noise[:-2]), trials)):
            solves.clear()
            est = estimate_motion(t.tracks, initial=t.initial)
            rows.append({"iterations": est.iterations, "solves": list(solves), "objective": est.objective,
                         "rotation_deg": float(np.mean(accuracy(est.motion, t.tracks.truth)["rotation_deg"])),
                         "status": est.status})
    finally:
        corrected.riemannian_newton = plain
    return rows


def summary(name: str, rows: list[dict], before: list[dict] | None) -> str:
    it = [r["iterations"] for r in rows]
    line = (f"{name}: median {np.median(it):g} max {max(it)} iterations, mean rotation "
            f"{np.mean([r['rotation_deg'] for r in rows]):.5f} deg, solves {[r['solves'] for r in rows]}")
    if before is not None:
        moved = [i for i, (a, b) in enumerate(zip(before, rows))
                 if abs(a["objective"] - b["objective"]) > 1e-9 * abs(a["objective"])]
        bit = [r["iterations"] for r in before]
        line += (f"\n  before: median {np.median(bit):g} max {max(bit)}; objective moved by > 1e-9 in "
                 f"{len(moved)} of {len(rows)}: " + ", ".join(
                     f"trial {i} {before[i]['objective']:.10g} -> {rows[i]['objective']:.10g}" for i in moved))
    return line


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--cases", nargs="*", default=DEFAULT)
    p.add_argument("--json", help="write the per-trial rows to this JSON file")
    p.add_argument("--compare", help="the JSON of another run: report the trials whose objective moved")
    args = p.parse_args(argv)
    before = json.load(open(args.compare)) if args.compare else {}
    out = {}
    for name in args.cases:
        out[name] = run_case(name, args.trials)
        print(summary(name, out[name], before.get(name)), flush=True)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
