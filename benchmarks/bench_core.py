"""Time per Newton iteration and per solve of the Python (CasADi VM) backend.

Run: python benchmarks/bench_core.py [--quick] [--json FILE]
Cases (m, n) = (2, 100), (3, 20), (4, 50), (6, 200), (10, 1000) of Table 6.1 scenes
(1 px); also the cost per iteration against n for m = 4, to show it is linear in n.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small problems: as the CLI does

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from nec_casadi.data.scenes import SceneSpec, simulate  # noqa: E402
from nec_casadi.solvers.estimate import estimate_motion  # noqa: E402

MOTIONS = ["XX-YY", "XY-YZ", "ZX-XY", "YZ-ZX", "XY-YX"]


def motions_for(m: int) -> str:
    return "-".join((MOTIONS[i % len(MOTIONS)].split("-")[0]) for i in range(m - 1))


def time_case(m: int, n: int, repeats: int, backend: str = "python") -> dict:
    tr = simulate(SceneSpec(motions=motions_for(m), points=n, noise_px=1.0, seed=0, rotation_deg=8.0 if m > 4 else 20.0))
    est = estimate_motion(tr, backend=backend)  # warm-up: builds the CasADi Functions / C library
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        est = estimate_motion(tr, initial=est.initial, backend=backend)
        times.append(time.perf_counter() - t0)
    t = float(np.median(times))
    return {"backend": backend, "m": m, "n": n, "time_s_per_solve": t, "iterations": est.iterations,
            "time_s_per_iteration": t / max(est.iterations + 1, 1), "status": est.status,
            "rotation_deg_mean": float(np.mean(est.errors["rotation_deg"]))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    args = ap.parse_args()
    cases = [(2, 100), (3, 20), (4, 50), (6, 200)] + ([] if args.quick else [(10, 1000)])
    rows = [time_case(m, n, 1 if m * n >= 5000 else (3 if args.quick else 5), b)
            for m, n in cases for b in ("python", "c")]
    lin = [time_case(4, n, 1 if n >= 10000 else 3, b) for n in (100, 1000, 10000) for b in ("python", "c")]
    lin = lin if not args.quick else []
    print(f"{'backend':>7} {'m':>3} {'n':>6} {'iters':>5} {'ms/solve':>10} {'ms/iter':>9}  status")
    for r in rows + lin:
        print(f"{r['backend']:>7} {r['m']:3d} {r['n']:6d} {r['iterations']:5d} {1e3 * r['time_s_per_solve']:10.2f} "
              f"{1e3 * r['time_s_per_iteration']:9.2f}  {r['status']}")
    if lin:
        for b in ("python", "c"):
            per_pt = [r["time_s_per_iteration"] / r["n"] for r in lin if r["backend"] == b]
            print(f"m=4 {b}: time per iteration per point (us):", ", ".join(f"{1e6 * v:.2f}" for v in per_pt))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": platform.platform(), "cases": rows, "linear_in_n_m4": lin}, f, indent=1)


if __name__ == "__main__":
    main()
