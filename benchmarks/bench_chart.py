"""The chart evaluation of the corrected cost against the KKT path (issue 13: speed, smoothness).

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_chart.py [--cases m6_n100 m10_n100 m10_n1000] [--trials 5]
    python benchmarks/bench_chart.py --rectilinear [--trials 10]

Per case (nec_casadi.studies.bench.cases.simulated_case at 1 px, seeds 0..trials-1) and per
path of ConstrainedReducedCost ("kkt" = before, "chart" = after): the whole call
``estimate_motion(tracks)`` (Python backend, default start and estimator), its iterations
and status, the evaluations with a stuck point (the KKT path's fixed-point passes did not
settle) and the range of the number of chart points per evaluation.  Both paths run in one
process, one after the other (timings on a shared machine are noisy: compare the ratio;
OPENBLAS_NUM_THREADS=1 avoids BLAS threads spinning against other processes).

``--rectilinear``: on the rectilinear motions XX-XX, ZZ-ZZ, XX-XX-XX (50 points, 1 px, seeds
0..trials-1, where (4.4) is not sufficient and most Grammians are singular) the mean
rotation errors of F_n, corrected on both paths and bundle adjustment (Ipopt, started at
the chart path's estimate), and how many corrected solves did not converge.

References: paper eq. 4.3-4.4, Comment 2; docs/optimality.md "The chart evaluation".
"""

from __future__ import annotations

import argparse
import json
import time

import nec_casadi.solvers.corrected as corrected
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.studies.bench.cases import case_trials, simulated_case


class Recording(ConstrainedReducedCost):
    """The cost with a record of every evaluation's stuck and chart counts."""

    log: list = []

    def evaluate(self, point):
        ev = super().evaluate(point)
        Recording.log.append((self.last.stuck, self.last.chart))
        return ev


def run(m: int, n: int, path: str, trials: int) -> list[dict]:
    corrected.ConstrainedReducedCost = lambda *a, **k: Recording(*a, **{**k, "path": path})
    out = []
    for t in case_trials(simulated_case(m, n, 1.0, trials)):
        Recording.log = []
        t0 = time.perf_counter()
        est = estimate_motion(t.tracks)
        dt = time.perf_counter() - t0
        stuck = [s for s, _ in Recording.log]
        chart = [c for _, c in Recording.log]
        out.append({"seed": t.seed, "time_s": dt, "iterations": est.iterations, "status": str(est.status),
                    "objective": est.objective, "evaluations": len(stuck),
                    "stuck_evaluations": sum(s > 0 for s in stuck), "chart_points": [min(chart), max(chart)]})
    corrected.ConstrainedReducedCost = ConstrainedReducedCost
    return out


def summary(name: str, res: dict) -> str:
    k, c = res["kkt"], res["chart"]
    tk, tc = sum(r["time_s"] for r in k), sum(r["time_s"] for r in c)
    obj = max(abs(a["objective"] - b["objective"]) / b["objective"] for a, b in zip(k, c))

    def side(rows):
        return (f"iterations {[r['iterations'] for r in rows]}, "
                f"{sum(r['status'] == 'converged_decrement' for r in rows)}/{len(rows)} converged_decrement, "
                f"stuck evaluations {sum(r['stuck_evaluations'] for r in rows)}/{sum(r['evaluations'] for r in rows)}")

    lo = min(r["chart_points"][0] for r in c)
    hi = max(r["chart_points"][1] for r in c)
    return (f"{name}: kkt {tk:.2f} s ({side(k)})\n{' ' * len(name)}  chart {tc:.2f} s ({side(c)}, chart points "
            f"{lo}-{hi})\n{' ' * len(name)}  kkt / chart time {tk / tc:.2f}, objectives equal to {obj:.1e} relative")


def rectilinear(trials: int) -> None:
    import numpy as np

    from nec_casadi.comparisons.bundle import solve_bundle, triangulate
    from nec_casadi.comparisons.constrained import measurements
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.geometry import rotation_error_deg

    for motions in ("XX-XX", "ZZ-ZZ", "XX-XX-XX"):
        err = {"fn": [], "kkt": [], "chart": [], "bundle": []}
        failed = {"kkt": 0, "chart": 0}
        for seed in range(trials):
            tr = simulate(SceneSpec(motions=motions, points=50, noise_px=1.0, seed=seed))
            err["fn"].append(np.mean(estimate_motion(tr, estimator="fn").errors["rotation_deg"]))
            for path in ("kkt", "chart"):
                corrected.ConstrainedReducedCost = lambda *a, p=path, **k: ConstrainedReducedCost(*a, **{**k, "path": p})
                est = estimate_motion(tr, estimator="corrected")
                err[path].append(np.mean(est.errors["rotation_deg"]))
                failed[path] += not str(est.status).startswith("converged")
            corrected.ConstrainedReducedCost = ConstrainedReducedCost
            meas = measurements(tr)
            ba = solve_bundle(meas, est.motion, triangulate(meas, est.motion).points)
            err["bundle"].append(np.mean([rotation_error_deg(a, b) for a, b in zip(ba.motion.rotations,
                                                                                   tr.truth.rotations)]))
        print(f"{motions:9s} mean rotation error (deg): " + ", ".join(f"{k} {np.mean(v):.4f}" for k, v in err.items())
              + f"; not converged: kkt {failed['kkt']}, chart {failed['chart']} of {trials}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="*", default=["m6_n100", "m10_n100", "m10_n1000"])
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--json", help="write the per-trial rows to this file")
    p.add_argument("--rectilinear", action="store_true", help="accuracy on rectilinear motion instead")
    args = p.parse_args(argv)
    if args.rectilinear:
        rectilinear(args.trials)
        return 0
    allres = {}
    for name in args.cases:
        m, n = (int(v[1:]) for v in name.split("_"))
        res = {path: run(m, n, path, args.trials) for path in ("kkt", "chart")}
        allres[name] = res
        print(summary(name, res), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(allres, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
