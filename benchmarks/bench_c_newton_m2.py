"""The F_n C solver at m = 2, n = 100 (1 px) against PoseLib, in ``nec bench``'s protocol, old and new interleaved.

    python benchmarks/bench_c_newton_m2.py [--old REV] [--rounds 10]

On the 10 trials of ``nec bench``'s m2_n100_1px, as ``nec bench`` times its methods ``nec_c_solver`` and
``poselib_trivial``: each timed call right after its untimed prepare (``ours.nec_c_solver_prepare``,
``peers.poselib_prepare``: the caches partly cold), 3 repeats per trial, methods interleaved per trial
(the order rotated: the machine's load drifts); medians over rounds x trials x 3, in microseconds.
- ``current``: ``generated_c.solve_c`` as it is (the library built from codegen/templates);
- ``old`` (with ``--old REV``): the C library of codegen/gen/m2 at git revision REV (``git archive``),
  compiled with the same flags, behind the same Python wrapper, and the same library behind the wrapper
  (nec_casadi/backends/c_marshal.py) of REV: the C and the Python parts of a change apart;
- ``C alone``: the C ``nec_newton`` call of each library (inputs in the workspace, after the prepare).
Every old result is checked against the current one (motion to 1e-12, the same iterations).

Measured (2 shared cores, load 0.4; one run, ``--old daebaa2 --rounds 10``, medians in us and / PoseLib):
current 33.0 (0.52), old 38.9 (0.61), old C behind the current Python 35.9 (0.57); the C call alone 14.3
(0.23) against 21.4 (0.34); PoseLib 63.5.  Warm (the C alone, repeated on the same inputs) the C Newton
went from 17.5 to 8.8 us: the cold caches after the prepare and the Python around the call (about
18 us of the bench's 38, per-line timing) are most of what is left.
References: paper Section 5 (the Newton), nec_casadi.studies.bench (the protocol).
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from nec_casadi.codegen.generate import LIBRARY_SOURCES

from nec_casadi.backends import c_build, c_marshal, generated_c
from nec_casadi.backends.c_abi import declare
from nec_casadi.studies.bench import ours, peers
from nec_casadi.studies.bench.cases import simulated_case
from nec_casadi.studies.bench.run import case_trials
from nec_casadi.studies.bench.threads import limit_threads

ROOT = Path(__file__).resolve().parents[1]


def old_library(rev: str, out: Path) -> ctypes.CDLL:
    """codegen/gen/m2 of ``rev`` compiled as c_build.build_library compiles the current one."""
    subprocess.run(f"git -C {ROOT} archive {rev} codegen/gen/m2 | tar -x -C {out}", shell=True, check=True)
    src, lib = out / "codegen" / "gen" / "m2", out / "libold.so"
    subprocess.run([c_build.compiler(), *c_build.cflags(), "-std=c99", "-fPIC", "-shared", "-o", str(lib),
                    *(str(src / f) for f in LIBRARY_SOURCES), "-lm"], check=True)
    return declare(ctypes.CDLL(str(lib)), 2)


def old_marshal(rev: str, out: Path):
    """nec_casadi/backends/c_marshal.py of ``rev`` as a module of its own."""
    path = out / "c_marshal_old.py"
    path.write_text(subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:nec_casadi/backends/c_marshal.py"],
                                   capture_output=True, text=True, check=True).stdout)
    spec = importlib.util.spec_from_file_location("c_marshal_old", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


OPTIONS = generated_c.c_options(None, "trivial", 1.0)  # cached: the struct solve_c passes


def plan(m: int) -> tuple:
    """The options' address, the result type and the history length, as solve_c has them."""
    return ctypes.addressof(OPTIONS), generated_c.result_type(m), 3 * OPTIONS.max_iterations


def wrapped(newton, marshal):
    """solve_c's Python around another nec_newton (and another c_marshal)."""

    def solve(x, D, mask, initial):
        x = np.asarray(x, float)
        n, m = x.shape[0], x.shape[1]
        address, res_type, hl = plan(m)
        ws = marshal.workspace(n, m, hl)
        marshal.load_inputs(ws, x, D, mask, initial, n, m)
        res = res_type()
        a = ws.addresses
        rc = newton(n, a[0], a[1], None, a[2], a[3], a[4], address, ctypes.addressof(res), a[5])
        return marshal.newton_result(rc, res, m, ws.history)

    return solve


def c_alone(newton):
    """The C call alone on the prepared inputs (loaded into the workspace untimed)."""

    def solve(x, D, mask, initial):
        n, m = x.shape[0], x.shape[1]
        address, res_type, hl = plan(m)
        ws = c_marshal.workspace(n, m, hl)
        c_marshal.load_inputs(ws, x, D, mask, initial, n, m)
        res = res_type()
        a = ws.addresses
        args = (n, a[0], a[1], None, a[2], a[3], a[4], address, ctypes.addressof(res), a[5])
        t0 = time.perf_counter()
        newton(*args)
        return time.perf_counter() - t0

    return solve


def check(name: str, got, ref) -> None:
    dm = max(np.abs(got.motion.rotations - ref.motion.rotations).max(),
             np.abs(got.motion.translations - ref.motion.translations).max())
    if dm > 1e-12 or got.iterations != ref.iterations:
        print(f"MISMATCH {name}: motion {dm:.2e}, iterations {got.iterations} vs {ref.iterations}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", help="a git revision to compare with (its codegen/gen/m2 and c_marshal.py)")
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args()
    limit_threads(1)  # as nec bench
    trials = case_trials(simulated_case(2, 100, 1.0, 10))
    current = c_build.load_library(2, c_build.cflags())
    solvers = {"current": generated_c.solve_c}
    alone = {"current C alone": c_alone(current.nec_newton)}
    tmp = tempfile.TemporaryDirectory()
    if args.old:
        old = old_library(args.old, Path(tmp.name)).nec_newton
        solvers["old"] = wrapped(old, old_marshal(args.old, Path(tmp.name)))
        solvers["old C, current Python"] = wrapped(old, c_marshal)
        alone["old C alone"] = c_alone(old)
    for t in trials:
        ref = solvers["current"](*ours.nec_c_solver_prepare(t))
        for name, solve in solvers.items():
            check(name, solve(*ours.nec_c_solver_prepare(t)), ref)
    peers.poselib_refine_prepared(peers.poselib_prepare(trials[0]))
    names = [*solvers, *alone, "poselib"]
    times: dict[str, list] = {k: [] for k in names}
    for r in range(args.rounds):
        for i, t in enumerate(trials):
            k = (r + i) % len(names)
            for name in names[k:] + names[:k]:
                for _ in range(3):
                    if name == "poselib":
                        q = peers.poselib_prepare(t)
                        t0 = time.perf_counter()
                        peers.poselib_refine_prepared(q)
                        times[name].append(time.perf_counter() - t0)
                    elif name in alone:
                        times[name].append(alone[name](*ours.nec_c_solver_prepare(t)))
                    else:
                        p = ours.nec_c_solver_prepare(t)
                        t0 = time.perf_counter()
                        solvers[name](*p)
                        times[name].append(time.perf_counter() - t0)
    pl = float(np.median(times["poselib"]))
    for name in names:
        med = float(np.median(times[name]))
        print(f"{name:>24}: {med * 1e6:6.1f} us   / PoseLib {med / pl:.3f}")


if __name__ == "__main__":
    main()
