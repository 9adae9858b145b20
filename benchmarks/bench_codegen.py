"""Benchmark of the C backend (issue 5): C vs Python backend, linearity in n, codegen + compile time.

    python benchmarks/bench_codegen.py [--json bench_codegen.json] [--quick]

1. Per (m, n) in (2, 100), (3, 20), (4, 50), (6, 200), (10, 1000) on a simulated
   scene (Table 6.1 style, 1 px noise, 8-point initialization): time of one F_n
   evaluation with gradient and Hessian (one Newton iteration's cost) and of a
   whole solve, for the Python backend (CasADi virtual machine, numpy Newton) and
   the C backend (solve_c: the whole Newton iteration in C); ratio Python / C.
2. Time per iteration of the C backend for m = 4, n = 100 ... 10000, and the
   log-log slope (1.0 = linear in n).
3. ``nec codegen --views M`` plus ``make`` (the generated Makefile: gcc -O3) for M = 2 ... 10.
4. The whole C solve against Ipopt on the constrained problem (4.3)-(4.4) for
   (m, n) = (3, 20), (4, 50), and against PoseLib's refine_relative_pose (TRIVIAL
   loss) for (2, 100), same data and initialization; PoseLib at full precision
   (tolerances 1e-14: the same minimum) and at its own defaults, the calls
   interleaved so that both see the same machine load.

Times are CPU seconds of this process (time.process_time, children's for
make), best of a few repeats, so the ratios are not distorted by other load on
the machine; wall times are recorded in the JSON too.  The C code is compiled
with -O3 -march=native (nec_casadi.backends.generated_c.DEFAULT_CFLAGS), or with the flags
in the environment variable NEC_CFLAGS.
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

from nec_casadi.codegen.generate import generate, sample_spec  # noqa: E402
from nec_casadi.codegen.kernels import essential_curvature, essential_jets  # noqa: E402

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost  # noqa: E402
from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, solve_c  # noqa: E402
from nec_casadi.data.scenes import simulate  # noqa: E402
from nec_casadi.data.tracks import noise_metric  # noqa: E402
from nec_casadi.objective.constraints import constraint_pairs, select_constraints  # noqa: E402
from nec_casadi.solvers.estimate import essentials_of  # noqa: E402
from nec_casadi.solvers.initialization import linear_initialization  # noqa: E402
from nec_casadi.solvers.newton import riemannian_newton  # noqa: E402

CASES = [(2, 100), (3, 20), (4, 50), (6, 200), (10, 1000)]


def timed(fn, repeats: int, *args):
    """Best CPU and wall time of ``repeats`` calls fn(*args), and the last result."""
    return interleaved({"fn": lambda: fn(*args)}, repeats)["fn"]


def problem(m: int, n: int, seed: int = 0):
    spec = sample_spec(m, n)
    tr = simulate(type(spec)(**{**spec.__dict__, "seed": seed}))
    x, D = tr.calibrated(), noise_metric(tr.K, m, "pixel")
    init = linear_initialization(x).normalized()
    sel = select_constraints(x, essentials_of(init), D, constraint_pairs(m))
    return x, D, sel.mask, init


def backend_comparison(quick: bool) -> list[dict]:
    rows = []
    for m, n in CASES:
        x, D, mask, init = problem(m, n)
        load_library(m, cflags())  # compile outside the timing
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


def peer_comparison() -> dict:
    """The whole C solve (solve_c) against Ipopt on (4.3)-(4.4) and PoseLib's refinement.

    Same data and initialization.  Ipopt: nec_casadi.comparisons.constrained.solve_constrained (another
    engineer's module; start points: projections of the points triangulated at the initial
    motion), timed as a whole call.  PoseLib: refine_relative_pose with the TRIVIAL loss
    (Sampson error = F_n for m = 2, same minimizer since K = f I here).
    """
    out = {"ipopt": [], "poselib": []}
    try:
        from nec_casadi.comparisons.bundle import triangulate
        from nec_casadi.comparisons.constrained import measurements, solve_constrained
    except ImportError as exc:
        out["ipopt_skipped"] = str(exc)
    else:
        for m, n in ((3, 20), (4, 50)):
            spec = sample_spec(m, n)
            tr = simulate(spec)
            x, D, mask, init = problem(m, n)
            meas = measurements(tr)
            start = triangulate(meas, init).projections
            ip = timed(solve_constrained, 2, meas, init, start, mask)
            cs = timed(solve_c, 20, x, D, mask, init)
            out["ipopt"].append({
                "m": m, "n": n, "ipopt_s": ip[0], "ipopt_status": ip[2].status, "c_solve_s": cs[0],
                "ratio": ip[0] / cs[0], "ipopt_wall_s": ip[1], "c_solve_wall_s": cs[1],
                "rotation_difference_deg": float(max(
                    np.degrees(np.arccos(np.clip((np.trace(a @ b.T) - 1) / 2, -1, 1)))
                    for a, b in zip(ip[2].motion.rotations, cs[2].motion.rotations)))})
    try:
        import poselib
    except ImportError as exc:
        out["poselib_skipped"] = str(exc)
        return out
    tr = simulate(sample_spec(2, 100))
    x, D, mask, init = problem(2, 100)
    K = tr.K[0]
    cam = {"model": "PINHOLE", "width": 500, "height": 500, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    pose = poselib.CameraPose()
    pose.R, pose.t = init.rotations[0], init.translations[0] / np.linalg.norm(init.translations[0])
    a, b = np.ascontiguousarray(tr.points[:, 0]), np.ascontiguousarray(tr.points[:, 1])
    settings = {  # full precision (the "same minimum" of issue 5) and PoseLib's own defaults
        "full_precision": {"loss_type": "TRIVIAL", "max_iterations": 100, "gradient_tol": 1e-14, "step_tol": 1e-14},
        "poselib_defaults": {"loss_type": "TRIVIAL"},
    }
    pl_fns = {k: (lambda o=o: poselib.refine_relative_pose(a, b, pose, cam, cam, o)) for k, o in settings.items()}
    times = interleaved({**pl_fns, "c": lambda: solve_c(x, D, mask, init)}, 300)
    cs = times["c"]
    Rc, tc = cs[2].motion.rotations[0], cs[2].motion.translations[0]
    for name in settings:
        pl = times[name]
        Rp, tp = pl[2][0].R, pl[2][0].t / np.linalg.norm(pl[2][0].t)
        out["poselib"].append({
            "m": 2, "n": 100, "setting": name, "poselib_s": pl[0],
            "poselib_iterations": int(pl[2][1].get("iterations", -1)),
            "c_solve_s": cs[0], "c_iterations": cs[2].iterations, "ratio_c_over_poselib": cs[0] / pl[0],
            "rotation_difference_deg": float(np.degrees(np.arccos(np.clip((np.trace(Rp @ Rc.T) - 1) / 2, -1, 1)))),
            "translation_difference": float(np.linalg.norm(tp - tc))})
    return out


def interleaved(fns: dict, repeats: int) -> dict:
    """Best CPU time of each function over ``repeats`` rounds that call them in turn.

    Alternating the calls exposes every method to the same machine load, so the
    ratios stay meaningful on a shared machine.  Returns name -> (cpu, wall, last result).
    """
    best = {k: [np.inf, np.inf, None] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            c0, w0 = time.process_time(), time.perf_counter()
            r = fn()
            c1, w1 = time.process_time(), time.perf_counter()
            b = best[k]
            b[0], b[1], b[2] = min(b[0], c1 - c0), min(b[1], w1 - w0), r
    return {k: tuple(v) for k, v in best.items()}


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
    out = {"cflags": " ".join(cflags()), "backends": backend_comparison(args.quick), "peers": peer_comparison(),
           "n_scaling": n_scaling(args.quick), "codegen": codegen_times(args.quick)}
    print(f"C backend vs Python backend (CPU seconds, best of repeats; C compiled with {out['cflags']})")
    print(f"{'m':>3} {'n':>5} {'py it':>9} {'C it':>9} {'ratio':>7} {'py solve':>9} {'C solve':>9} "
          f"{'ratio':>7} {'its py/C':>9} {'|dmotion|':>9}")
    for r in out["backends"]:
        ps = r.get("python_solve_s", float("nan"))
        print(f"{r['m']:>3} {r['n']:>5} {r['python_iteration_s']:9.2e} {r['c_iteration_s']:9.2e} "
              f"{r['iteration_ratio']:7.1f} {ps:9.2e} {r['c_solve_s']:9.2e} {r.get('solve_ratio', float('nan')):7.1f} "
              f"{str(r.get('python_iterations', '-')) + '/' + str(r['c_iterations']):>9} "
              f"{r.get('motion_difference', float('nan')):9.1e}")
    peers = out["peers"]
    print("\nWhole C solve against Ipopt (4.3)-(4.4) and PoseLib (same data and start)")
    for r in peers.get("ipopt", []):
        print(f"  m = {r['m']}, n = {r['n']}: Ipopt {r['ipopt_s']:.2e} s ({r['ipopt_status']}), "
              f"C {r['c_solve_s']:.2e} s, Ipopt / C = {r['ratio']:.0f}, "
              f"rotations differ by {r['rotation_difference_deg']:.1e} deg")
    for r in peers.get("poselib", []):
        print(f"  m = 2, n = 100, {r['setting']}: PoseLib {r['poselib_s']:.2e} s ({r['poselib_iterations']} its), "
              f"C {r['c_solve_s']:.2e} s ({r['c_iterations']} its), C / PoseLib = {r['ratio_c_over_poselib']:.2f}, "
              f"minima differ by {r['rotation_difference_deg']:.1e} deg, |dt| {r['translation_difference']:.1e}")
    for k in ("ipopt_skipped", "poselib_skipped"):
        if k in peers:
            print(f"  {k}: {peers[k]}")
    s = out["n_scaling"]
    print(f"\nC time per iteration, m = 4 (log-log slope {s['loglog_slope']:.3f}; 1 = linear)")
    for r in s["rows"]:
        print(f"  n = {r['n']:>6}: {r['c_iteration_s']:.2e} s  ({r['per_point_us']:.2f} us per point)")
    print("\nnec codegen + make (generated Makefile, gcc -O3)")
    for r in out["codegen"]:
        print(f"  M = {r['m']:>2}: codegen {r['codegen_s']:.2f} s, make {r['make_cpu_s']:.2f} s CPU "
              f"({r['make_wall_s']:.2f} s wall), {r['c_source_bytes'] / 1e3:.0f} kB of C")
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
