"""The m = 2 corrected solver under ``nec bench``'s protocol: what the untimed work between the calls costs it.

    python benchmarks/bench_cold_m2.py [--rounds 2] [--lib OTHER.so ...] [--sweep MB] [--json out.json]

On the 20 trials of ``simulated_case(2, 100, 1.0, 20)`` (the bench's m2_n100_1px), each method timed as
``nec bench`` times it (``studies/bench/run.py``; OpenBLAS and OpenCV on one thread, as there, which this
script did not do before the twelfth session: no difference was measurable against OPENBLAS_NUM_THREADS=1 in six
alternated runs): per trial 5 calls, each right after its untimed prepare and
followed by its untimed finish, the median of the 5; the methods' order turned by one per trial; the median
over rounds x trials.  The methods:

- ``solve``: ``solve_c_corrected`` (the public call, as ``nec_c_corrected_solver`` times it), its inputs prepared
  with the selection in C (as ``estimate_motion(backend="c")`` selects; the bench's prepare since the twelfth
  session);
- ``solve_python_prepare``: the same call, its inputs prepared with the Python ``select_constraints`` (the same
  masks; the prepare of the earlier sessions, about 225 us of numpy and LAPACK before the timed call);
- ``ext_run``: the compiled call of its plan (``Plan.ext.run``), no Python frame of ours around it: what the
  wrapper costs is ``solve`` - ``ext_run``;
- ``solve_light``: ``solve`` on inputs prepared once per trial, each call after PoseLib's prepare and finish
  instead of ours (its untimed work is about 20 us of Python): whether the heavier untimed work of our prepare
  and finish makes our timed call colder than PoseLib's;
- ``poselib`` and ``poselib_heavy`` (after our prepare and finish instead of its own): the peer;
- ``null_ours`` and ``null_poselib``: an empty timed region after our prepare and after PoseLib's: what the
  timing itself costs (0.2-0.6 us, eighteenth session);
- ``--lib``: ``solve`` with another build of the m = 2 library (e.g. other compiler flags:
  ``NEC_CACHE_DIR=/tmp/c python -c "from nec_casadi.backends.c_build import build_library;
  print(build_library(2, ('-O3', '-march=native', '-fno-semantic-interposition')))"``), interleaved with the
  others (their motions must be the same bits: checked).

Warm (``warm_*``): the same call 20 times in a row, the best of 5 such rounds per trial.  Measured in the
eleventh and twelfth sessions: docs/benchmarks.md, "The call around the two-view solve, what the untimed work
costs (eleventh session)" and "The solvers' prepare selects in C, the medians by selection (twelfth session)".
References: paper eq. 4.3-4.4, 4.18 (the corrected estimator, its F_n stage).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import time
from pathlib import Path

import numpy as np
from bench_corrected_m2 import solve_with  # this folder (the script's own, first on sys.path)

from nec_casadi.backends import generated_corrected as gcor
from nec_casadi.backends.c_abi import declare
from nec_casadi.backends.c_marshal import plans
from nec_casadi.studies.bench import ours, peers
from nec_casadi.studies.bench.cases import case_trials, simulated_case
from nec_casadi.studies.bench.threads import limit_threads, restore_threads

REPEATS = 5  # nec bench --repeats 5


def methods(trials, libs: dict) -> dict:
    """name -> (prepare(trial), timed solve(prepared), finish(trial, result))."""
    OP, OF, PP, PF = ours.nec_c_corrected_solver_prepare, ours.nec_c_solver_finish, peers.poselib_prepare, \
        peers.poselib_finish
    solve = ours.nec_c_corrected_solver_solve
    solve(OP(trials[0]))
    plan = next(p for p in reversed(list(plans().values())) if getattr(p, "ext", None) is not None)
    once = {id(t): OP(t) for t in trials}
    res = {id(t): solve(once[id(t)]) for t in trials}
    refined = {id(t): peers.poselib_refine_prepared(PP(t)) for t in trials}

    def ours_light(t):  # PoseLib's untimed work, then our inputs prepared before
        PP(t)
        PF(t, refined[id(t)])
        return once[id(t)]

    def poselib_heavy(t):  # our untimed work, then PoseLib's inputs
        OF(t, res[id(t)])
        OP(t)
        return PP(t)

    def prepare_python(t):  # the selection by the Python select_constraints (the same masks)
        return ours.nec_c_corrected_solver_prepare(t, "python")

    out = {"solve": (OP, solve, OF), "ext_run": (OP, lambda p: plan.ext.run(*p), OF),
           "solve_python_prepare": (prepare_python, solve, OF),
           "solve_light": (ours_light, solve, lambda t, r: None),
           "poselib": (PP, peers.poselib_refine_prepared, PF),
           "poselib_heavy": (poselib_heavy, peers.poselib_refine_prepared, lambda t, r: None),
           "null_ours": (OP, lambda p: None, lambda t, r: None),  # an empty timed region, our prepare before
           "null_poselib": (PP, lambda p: None, lambda t, r: None)}  # ... PoseLib's prepare before
    for name, lib in libs.items():
        out[f"solve[{name}]"] = (OP, lambda p, lib=lib: solve_with(lib, p), OF)
    return out


def bench_protocol(meth: dict, trials, rounds: int, sweep_mb: float = 0.0) -> dict:
    """Median over rounds x trials of each method's median of REPEATS calls (s); ``sweep_mb``: that many MB of memory
    written between each prepare and its timed call (a colder machine: 8 MB is beyond this machine's L2)."""
    sweep = np.zeros(int(sweep_mb * 2**20) // 8)
    names = list(meth)
    med = {k: [] for k in names}
    for _ in range(rounds):
        for i, t in enumerate(trials):
            for k in names[i % len(names):] + names[:i % len(names)]:
                prep, solve, fin = meth[k]
                times = []
                for _ in range(REPEATS):
                    p = prep(t)
                    if sweep.size:
                        sweep += 1.0
                    t0 = time.perf_counter()
                    r = solve(p)
                    times.append(time.perf_counter() - t0)
                    fin(t, r)
                med[k].append(float(np.median(times)))
    return {k: float(np.median(v)) for k, v in med.items()}


def warm(meth: dict, trials) -> dict:
    """Per method: the mean over trials of the best of 5 rounds of 20 calls in a row (s per call)."""
    out = {}
    for k, (prep, solve, _) in meth.items():
        best = []
        for t in trials:
            p = prep(t)
            rounds = []
            for _ in range(5):
                t0 = time.perf_counter()
                for _ in range(20):
                    solve(p)
                rounds.append((time.perf_counter() - t0) / 20)
            best.append(min(rounds))
        out[k] = float(np.mean(best))
    return out


def same_bits(libs: dict, trials) -> bool:
    """The other libraries' motions equal this build's bit for bit on every trial."""
    for lib in libs.values():
        for t in trials:
            p = ours.nec_c_corrected_solver_prepare(t)
            a, b = gcor.solve_c_corrected(*p), solve_with(lib, p)
            if a.motion.rotations.tobytes() != b.motion.rotations.tobytes() or a.iterations != b.iterations:
                return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--lib", type=Path, action="append", default=[], help="another build of the m = 2 library")
    ap.add_argument("--sweep", type=float, default=0.0, metavar="MB",
                    help="write MB of memory before every timed call (colder caches)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    libs = {}
    for p in args.lib:  # named by its folder (two in one folder: by the file too)
        name = p.parent.name or str(p)
        libs[name if name not in libs else f"{name}/{p.name}"] = declare(ctypes.CDLL(str(p)), 2)
    trials = case_trials(simulated_case(2, 100, 1.0, 20))
    threads = limit_threads(1)  # as nec bench runs (studies/bench/run.py): OpenBLAS and OpenCV on one thread
    meth = methods(trials, libs)
    row = {"same_bits": same_bits(libs, trials)} if libs else {}
    cold = bench_protocol(meth, trials, args.rounds, args.sweep)
    row.update({f"{k}_us": round(v * 1e6, 2) for k, v in cold.items()})
    row.update({f"{k}_over_poselib": round(v / cold["poselib"], 3) for k, v in cold.items() if k != "poselib"})
    row.update({f"warm_{k}_us": round(v * 1e6, 2) for k, v in warm(meth, trials[:10]).items()})
    restore_threads(threads)
    print(json.dumps(row))
    if args.json:
        args.json.write_text(json.dumps(row, indent=1) + "\n")


if __name__ == "__main__":
    main()
