"""Accuracy against bundle adjustment at every m: 8-point, F_n, corrected, constrained, bundle.

Run: python benchmarks/bench_optimality.py [--trials 20] [--json FILE] [--cases m3_n100_1px ...]
Default cases: m = 3, 4, 6, 8, 10 (n = 100, 1 px) and m = 6 at 3 px (Table 6.1 generic
motions of nec_casadi.studies.bench.cases, every point in front of and inside every view).
Every method starts from the same 8-point initialization of the trial.  Per method: the
mean over trials of the mean rotation error over the m-1 motions (deg), its ratio to
bundle adjustment (Ipopt, and pycolmap when installed), the worst per-trial excess over
it (deg), the median
iterations and the median time of the call (s; Ipopt includes building the NLP).
Methods: ``8point`` (the start), ``fn`` (estimate_motion, the paper's F_n 4.18),
``corrected`` (estimate_motion(estimator="corrected")), ``constrained`` (4.3)-(4.4) by Ipopt,
``bundle`` (Ipopt) and ``pycolmap`` (bundle adjustment, when pycolmap is installed).

References: paper Table 6.1, eq. 4.3-4.4, 4.18; docs/optimality.md.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from nec_casadi.studies.bench.cases import BenchCase, case_trials, simulated_case
from nec_casadi.studies.bench.metrics import accuracy

DEFAULT = [(3, 1.0), (4, 1.0), (6, 1.0), (8, 1.0), (10, 1.0), (6, 3.0)]


def _ours(trial, estimator: str):
    from nec_casadi.solvers.estimate import estimate_motion

    est = estimate_motion(trial.tracks, initial=trial.initial, estimator=estimator)
    return est.motion, est.iterations, est.status


def _ipopt(trial, kind: str):
    from nec_casadi.studies.bench.ours import ipopt_run

    return ipopt_run(trial, kind)


def _pycolmap(trial):
    from nec_casadi.studies.bench.peers import pycolmap_bundle

    motion, status = pycolmap_bundle(trial)
    return motion, -1, status


def methods() -> dict:
    out = {
        "8point": lambda t: (t.initial, 0, "start"),
        "fn": lambda t: _ours(t, "fn"),
        "corrected": lambda t: _ours(t, "corrected"),
        "constrained": lambda t: _ipopt(t, "constrained"),
        "bundle": lambda t: _ipopt(t, "bundle"),
    }
    from nec_casadi.studies.bench.peers import pycolmap_available

    if pycolmap_available() is None:
        out["pycolmap"] = _pycolmap
    return out


def run_case(case: BenchCase, meths: dict) -> dict:
    rows = {name: {"rot": [], "iters": [], "time": [], "status": []} for name in meths}
    for trial in case_trials(case):
        for name, fn in meths.items():
            t0 = time.perf_counter()
            motion, iters, status = fn(trial)
            dt = time.perf_counter() - t0
            err = accuracy(motion, trial.tracks.truth)["rotation_deg"]
            r = rows[name]
            r["rot"].append(float(np.mean(err)))
            r["iters"].append(iters)
            r["time"].append(dt)
            r["status"].append(status)
    # pycolmap's bundle adjustment as the second reference: Ipopt's bundle adjustment can fail
    # (m = 8, seed 19: Error_In_Step_Computation, 11.4 deg)
    ref = np.array(rows["pycolmap"]["rot"] if "pycolmap" in rows else rows["bundle"]["rot"])
    ba = np.array(rows["bundle"]["rot"]) if "bundle" in rows else ref
    out = {"case": case.name, "trials": case.trials, "methods": {}}
    for name, r in rows.items():
        rot = np.array(r["rot"])
        out["methods"][name] = {
            "mean_rotation_deg": float(rot.mean()),
            "ratio_to_bundle": float(rot.mean() / ba.mean()),
            "worst_excess_deg": float(np.max(rot - ba)),
            "ratio_to_pycolmap": float(rot.mean() / ref.mean()),
            "worst_excess_pycolmap_deg": float(np.max(rot - ref)),
            "median_iterations": float(np.median(r["iters"])),
            "median_time_s": float(np.median(r["time"])),
            "per_trial_deg": [round(v, 6) for v in rot.tolist()],
            "statuses": sorted(set(r["status"])),
        }
    return out


def format_case(res: dict) -> str:
    lines = [f"{res['case']} ({res['trials']} trials)",
             f"  {'method':12s} {'rot. err (deg)':>14s} {'/ bundle':>9s} {'worst excess':>13s} "
             f"{'/ pycolmap':>11s} {'worst excess':>13s} {'iters':>6s} {'time (s)':>9s}"]
    for name, r in res["methods"].items():
        lines.append(f"  {name:12s} {r['mean_rotation_deg']:14.4f} {r['ratio_to_bundle']:9.4f} "
                     f"{r['worst_excess_deg']:13.4f} {r['ratio_to_pycolmap']:11.4f} "
                     f"{r['worst_excess_pycolmap_deg']:13.4f} {r['median_iterations']:6.0f} {r['median_time_s']:9.4f}")
    return "\n".join(lines)


RECTILINEAR = ("XX-XX", "ZZ-ZZ", "XX-XX-XX")  # Simulation 3's motions: (4.4) is not sufficient there


def rectilinear(trials: int, points: int = 50, noise: float = 1.0) -> list[dict]:
    """F_n against the corrected estimator on rectilinear motion (seeds 0..trials-1, default starts)."""
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.solvers.estimate import estimate_motion

    out = []
    for motions in RECTILINEAR:
        err = {"fn": [], "corrected": []}
        for seed in range(trials):
            tr = simulate(SceneSpec(motions=motions, points=points, noise_px=noise, seed=seed))
            for name in err:
                err[name].append(float(np.mean(estimate_motion(tr, estimator=name).errors["rotation_deg"])))
        fn, co = np.array(err["fn"]), np.array(err["corrected"])
        out.append({"motions": motions, "trials": trials, "fn_mean_rotation_deg": float(fn.mean()),
                    "corrected_mean_rotation_deg": float(co.mean()), "corrected_better": int(np.sum(co < fn))})
        print(f"{motions:9s} F_n {fn.mean():.4f} deg  corrected {co.mean():.4f} deg  "
              f"corrected better in {int(np.sum(co < fn))} of {trials}", flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--cases", nargs="*", help="case names m{M}_n{N}_{NOISE}px (default: the six above)")
    p.add_argument("--json", help="write the results to this JSON file")
    p.add_argument("--methods", help="comma-separated subset of the methods (a bundle adjustment, bundle or "
                   "pycolmap, must be among them)")
    p.add_argument("--rectilinear", action="store_true", help="only F_n against corrected on Simulation 3's "
                   "rectilinear motions (50 points, 1 px, seeds 0..trials-1)")
    args = p.parse_args(argv)
    if args.rectilinear:
        res = rectilinear(args.trials)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(res, f, indent=1)
        return 0
    if args.cases:
        specs = []
        for name in args.cases:
            m, n, noise = name.split("_")
            specs.append((int(m[1:]), int(n[1:]), float(noise[:-2])))
    else:
        specs = [(m, 100, s) for m, s in DEFAULT]
    meths = methods()
    if args.methods:
        keep = set(args.methods.split(","))
        meths = {k: v for k, v in meths.items() if k in keep}
    results = []
    for m, n, noise in specs:
        res = run_case(simulated_case(m, n, noise, args.trials), meths)
        print(format_case(res), flush=True)
        results.append(res)
        if args.json:  # after every case: a long run keeps what it measured
            with open(args.json, "w") as f:
                json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
