"""Time each method of ``nec compare`` on (m, n) = (3, 20), (4, 50), (6, 200).

Run: python benchmarks/bench_methods.py [--repeats 3] [--json FILE]
     python benchmarks/bench_methods.py --agreement 10 [--motions XX-YY]
     python benchmarks/bench_methods.py --grammian
Table 6.1 scenes (1 px, T/R 1; 8 deg rotations for m = 6 so every point stays in
view), all methods from the same 8-point initialization.  Times are the median
over repeats of the solver call, *including* building the CasADi/Ipopt problem
(that is what a user of ``nec compare`` waits for); the Riemannian Newton time
includes the Grammian constraint selection.  Also prints each method's time as
a ratio to the Riemannian Newton solve.

``--agreement N``: N seeded Table 6.1 scenes (20 points, 1 px): median angle
between the normalized and constrained motions, the constrained/bundle relative
objective gap and rotation gap, and the ratio F_n / constrained optimum.
``--grammian``: median lambda_min / lambda_max of the points' Grammians and the
angle between consecutive baselines for generic, nearly and exactly rectilinear
scenes (seed 1), and the VGG house views 0-2 when the shared data is present.
"""

from __future__ import annotations

import argparse
import json
import platform

import numpy as np

from nec_casadi.comparisons.compare import METHODS, compare_methods
from nec_casadi.data.scenes import SceneSpec, simulate

CASES = [(3, 20, "XX-YY", 20.0), (4, 50, "XY-YZ-ZX", 20.0), (6, 200, "XY-YZ-ZX-XY-YZ", 8.0)]


def time_case(m: int, n: int, motions: str, rot: float, repeats: int) -> dict:
    tr = simulate(SceneSpec(motions=motions, points=n, noise_px=1.0, seed=0, rotation_deg=rot))
    assert tr.m == m
    compare_methods(tr)  # warm-up (cached CasADi Functions of the F_n kernels)
    runs = [compare_methods(tr) for _ in range(repeats)]
    out = {"m": m, "n": n, "motions": motions, "methods": {}}
    for name in METHODS:
        rs = [c.methods[name] for c in runs]
        out["methods"][name] = {
            "time_s": float(np.median([r.time_s for r in rs])), "iterations": rs[0].iterations,
            "status": rs[0].status, "rotation_deg_max": float(max(rs[0].errors["rotation_deg"])),
        }
    return out


def agreement_study(trials: int, motions: str) -> None:
    nc, cb_obj, cb_rot, ratio = [], [], [], []
    for s in range(trials):
        c = compare_methods(simulate(SceneSpec(motions=motions, points=20, noise_px=1.0, seed=s)),
                            methods=("normalized", "constrained", "bundle"))
        ag = {tuple(a["methods"]): a["rotation_deg"] for a in c.agreement}
        M = c.methods
        nc.append(ag[("normalized", "constrained")])
        cb_rot.append(ag[("constrained", "bundle")])
        cb_obj.append(abs(M["constrained"].objective - M["bundle"].objective) / M["bundle"].objective)
        ratio.append(M["normalized"].objective / M["constrained"].objective)
    print(f"{motions}, {trials} seeds, 20 points, 1 px")
    print(f"normalized vs constrained rotation (deg): median {np.median(nc):.2e}, max {np.max(nc):.2e}")
    print(f"constrained vs bundle: objective gap max {np.max(cb_obj):.1e} (relative), "
          f"rotation max {np.max(cb_rot):.1e} deg")
    print(f"F_n / constrained optimum: {np.min(ratio):.4f} .. {np.max(ratio):.4f}")


def grammian_study() -> None:
    from nec_casadi.comparisons.constrained import measurements
    from nec_casadi.data.datasets import data_dir, vgg_model_house
    from nec_casadi.diagnostics.observability import grammian_report
    from nec_casadi.solvers.estimate import estimate_motion

    cases = [(f"{mo} {nz:g} px", SceneSpec(motions=mo, noise_px=nz, seed=1)) for mo, nz in
             [("XX-YY", 1), ("ZX-YY", 1), ("XY-YZ-ZX", 1), ("XY-XY", 1), ("XX-XY", 1), ("XX-XX", 1),
              ("XX-XX", 3), ("XX-XX-XX", 1), ("ZZ-ZZ", 1), ("XX-XX", 0)]]
    rows = [(name, simulate(spec)) for name, spec in cases]
    if (data_dir() / "vgg_model_house").exists():
        rows.append(("VGG house 0-2", vgg_model_house(views=(0, 1, 2), min_views=3)))
    print(f"{'scene':16} {'median inv. cond.':>18}  baseline angles (deg)  status")
    for name, tr in rows:
        est = estimate_motion(tr)
        meas = measurements(tr)
        g = grammian_report(meas.x, meas.D, est.motion, meas.visible)
        ang = " ".join(f"{a:.2f}" for a in g.baseline_angles_deg)
        print(f"{name:16} {g.median_inverse_condition:18.2e}  {ang:21}  {g.status}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json")
    ap.add_argument("--agreement", type=int, default=0, help="run the agreement study on N seeds instead")
    ap.add_argument("--motions", default="XX-YY")
    ap.add_argument("--grammian", action="store_true", help="run the Grammian study instead")
    args = ap.parse_args()
    if args.grammian:
        grammian_study()
        return
    if args.agreement:
        agreement_study(args.agreement, args.motions)
        return
    rows = [time_case(*c, args.repeats) for c in CASES]
    print(f"{'m':>2} {'n':>4}  " + "".join(f"{k:>26}" for k in METHODS))
    for r in rows:
        base = r["methods"]["normalized"]["time_s"]
        cells = []
        for k in METHODS:
            v = r["methods"][k]
            cells.append(f"{1e3 * v['time_s']:9.1f} ms {v['iterations']:3d} it x{v['time_s'] / base:5.1f}")
        print(f"{r['m']:2d} {r['n']:4d}  " + "".join(f"{c:>26}" for c in cells))
    for r in rows:
        st = {k: v["status"] for k, v in r["methods"].items()}
        print(f"m={r['m']} n={r['n']} statuses: {st}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": platform.platform(), "cases": rows}, f, indent=1)


if __name__ == "__main__":
    main()
