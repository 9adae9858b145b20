"""Benchmark of the C backend (issue 5): C vs Python backend, linearity in n, codegen + compile time.

    python benchmarks/bench_codegen.py [--json bench_codegen.json] [--quick]

1. Per (m, n) in (2, 100), (3, 20), (4, 50), (6, 200), (10, 1000) on a simulated
   scene (Table 6.1 style, 1 px noise, 8-point initialization): time of one F_n
   evaluation with gradient and Hessian (one Newton iteration's cost) and of a
   whole solve, for the Python backend (CasADi virtual machine, numpy Newton) and
   the C backend (solve_c: the whole Newton iteration in C); ratio Python / C.
2. Time per iteration of the C backend for m = 4, n = 100 ... 10000, and the
   log-log slope (1.0 = linear in n).
3. ``nec codegen --views M`` plus ``make`` (gcc -O2) for M = 2 ... 10.

Times are CPU seconds of this process (time.process_time, children's for
make), best of a few repeats, so the ratios are not distorted by other load on
the machine; wall times are recorded in the JSON too.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from codegen.generate import _sample_spec, generate  # noqa: E402
from codegen.kernels import essential_curvature, essential_jets  # noqa: E402
from nec_casadi.c_backend import CNormalizedEpipolarCost, load_library, solve_c  # noqa: E402
from nec_casadi.constraints import constraint_pairs, select_constraints  # noqa: E402
from nec_casadi.cost import NormalizedEpipolarCost  # noqa: E402
from nec_casadi.estimate import essentials_of  # noqa: E402
from nec_casadi.initialization import linear_initialization  # noqa: E402
from nec_casadi.newton import riemannian_newton  # noqa: E402
from nec_casadi.scenes import simulate  # noqa: E402
from nec_casadi.tracks import noise_metric  # noqa: E402

CASES = [(2, 100), (3, 20), (4, 50), (6, 200), (10, 1000)]


def timed(fn, repeats: int, *args):
    """Best CPU and wall time of ``repeats`` calls fn(*args), and the last result."""
    best_cpu, best_wall, out = np.inf, np.inf, None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        out = fn(*args)
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    return best_cpu, best_wall, out


def problem(m: int, n: int, seed: int = 0):
    spec = _sample_spec(m, n)
    tr = simulate(type(spec)(**{**spec.__dict__, "seed": seed}))
    x, D = tr.calibrated(), noise_metric(tr.K, m, "pixel")
    init = linear_initialization(x).normalized()
    sel = select_constraints(x, essentials_of(init), D, constraint_pairs(m))
    return x, D, sel.mask, init


def backend_comparison(quick: bool) -> list[dict]:
    rows = []
    for m, n in CASES:
        x, D, mask, init = problem(m, n)
        load_library(m)  # compile outside the timing
        py, cc = NormalizedEpipolarCost(x, D, mask), CNormalizedEpipolarCost(x, D, mask)
        reps = 2 if m == 10 else 5
        py_it = timed(py.evaluate, reps, init)
        c_it = timed(cc.evaluate, 3 * reps, init)
        c_solve = timed(solve_c, reps, x, D, mask, init)
        row = {"m": m, "n": n, "python_iteration_s": py_it[0], "c_iteration_s": c_it[0],
               "iteration_ratio": py_it[0] / c_it[0], "c_solve_s": c_solve[0],
               "c_iterations": c_solve[2].iterations, "c_status": c_solve[2].status,
               "python_iteration_wall_s": py_it[1], "c_iteration_wall_s": c_it[1],
               "c_solve_wall_s": c_solve[1]}
        if not (quick and m == 10):
            py_solve = timed(riemannian_newton, 1, py, init)
            res = py_solve[2]
            row.update({"python_solve_s": py_solve[0], "python_iterations": res.iterations,
                        "solve_ratio": py_solve[0] / c_solve[0], "python_status": res.status,
                        "python_solve_wall_s": py_solve[1],
                        "motion_difference": float(max(
                            np.abs(res.motion.rotations - c_solve[2].motion.rotations).max(),
                            np.abs(res.motion.translations - c_solve[2].motion.translations).max()))})
        rows.append(row)
    return rows


def n_scaling(quick: bool) -> dict:
    ns = [100, 300, 1000, 3000] if quick else [100, 300, 1000, 3000, 10000]
    rows = []
    for n in ns:
        x, D, mask, init = problem(4, n, seed=1)
        cc = CNormalizedEpipolarCost(x, D, mask)
        cpu, wall, _ = timed(cc.evaluate, 5, init)
        rows.append({"n": n, "c_iteration_s": cpu, "per_point_us": cpu / n * 1e6, "wall_s": wall})
    t = np.array([r["c_iteration_s"] for r in rows])
    slope = float(np.polyfit(np.log(ns), np.log(t), 1)[0])
    return {"m": 4, "rows": rows, "loglog_slope": slope}


def codegen_times(quick: bool) -> list[dict]:
    rows = []
    for m in range(2, 11) if not quick else (2, 4, 10):
        for f in (essential_jets, essential_curvature):
            f.cache_clear()  # time the construction of the CasADi kernels too
        with tempfile.TemporaryDirectory() as tmp:
            c0, w0 = time.process_time(), time.perf_counter()
            generate(m, tmp)
            gen_cpu, gen_wall = time.process_time() - c0, time.perf_counter() - w0
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            w0 = time.perf_counter()
            subprocess.run(["make", "-C", tmp], check=True, capture_output=True)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            make_cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
            size = sum(p.stat().st_size for p in Path(tmp).glob("*.[ch]"))
            rows.append({"m": m, "codegen_s": gen_cpu, "codegen_wall_s": gen_wall, "make_cpu_s": make_cpu,
                         "make_wall_s": time.perf_counter() - w0, "c_source_bytes": size})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default="bench_codegen.json", help="where to write the results")
    ap.add_argument("--quick", action="store_true", help="fewer sizes, no Python solve at m = 10")
    args = ap.parse_args()
    os.environ.setdefault("NEC_CACHE_DIR", str(Path(tempfile.gettempdir()) / "nec-bench-cache"))
    out = {"backends": backend_comparison(args.quick), "n_scaling": n_scaling(args.quick),
           "codegen": codegen_times(args.quick)}
    print("C backend vs Python backend (CPU seconds, best of repeats)")
    print(f"{'m':>3} {'n':>5} {'py it':>9} {'C it':>9} {'ratio':>7} {'py solve':>9} {'C solve':>9} "
          f"{'ratio':>7} {'its py/C':>9} {'|dmotion|':>9}")
    for r in out["backends"]:
        ps = r.get("python_solve_s", float("nan"))
        print(f"{r['m']:>3} {r['n']:>5} {r['python_iteration_s']:9.2e} {r['c_iteration_s']:9.2e} "
              f"{r['iteration_ratio']:7.1f} {ps:9.2e} {r['c_solve_s']:9.2e} {r.get('solve_ratio', float('nan')):7.1f} "
              f"{str(r.get('python_iterations', '-')) + '/' + str(r['c_iterations']):>9} "
              f"{r.get('motion_difference', float('nan')):9.1e}")
    s = out["n_scaling"]
    print(f"\nC time per iteration, m = 4 (log-log slope {s['loglog_slope']:.3f}; 1 = linear)")
    for r in s["rows"]:
        print(f"  n = {r['n']:>6}: {r['c_iteration_s']:.2e} s  ({r['per_point_us']:.2f} us per point)")
    print("\nnec codegen + make (gcc -O2)")
    for r in out["codegen"]:
        print(f"  M = {r['m']:>2}: codegen {r['codegen_s']:.2f} s, make {r['make_cpu_s']:.2f} s CPU "
              f"({r['make_wall_s']:.2f} s wall), {r['c_source_bytes'] / 1e3:.0f} kB of C")
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
