"""The m = 2 corrected C solve (the default path) against PoseLib alone, interleaved, warm and cold.

    python benchmarks/bench_corrected_m2.py [--old OLD.so] [--old-start given|fn] [--rounds 30] [--json out.json]

On the ten trials of ``simulated_case(2, 100, 1.0, 10)`` (the bench's m2_n100_1px, their shared
start), with the inputs of ``ours.nec_c_corrected_solver_prepare``: ``solve_c_corrected`` as the
bench times it (the Python call), the C Newton alone (``nec_corrected_newton_path`` through ctypes on
the loaded workspace: the call less the wrapper), and PoseLib's ``refine_relative_pose`` alone
(``peers.poselib_refine_prepared``, TRIVIAL loss, the same start).  ``--old``: a second compiled
library (e.g. built from another commit: ``PYTHONPATH=<its worktree> python -c "from
nec_casadi.backends.c_build import build_library; print(build_library(2))"``) timed in the same
rounds, its motions and iteration counts compared with this tree's (``--old-start``: its Newton start,
"given" for a library before NEC_START_FN).  Warm (``*_us``): each round calls every method 20 times
per trial; the best round per trial is kept (the ratios hold on a shared machine), the mean over the
trials reported.  Cold (``cold_*_us``), the protocol of ``nec bench``: before every single timed call
the trial's inputs are prepared untimed (``nec_c_corrected_solver_prepare``, ``poselib_prepare``), the
methods interleaved; the median over rounds x trials.  References: paper eq. 4.3-4.4, 4.18; Section 5.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import time
from pathlib import Path

import numpy as np

from nec_casadi.backends import generated_corrected as gcor
from nec_casadi.backends.c_abi import declare
from nec_casadi.backends.c_build import build_library
from nec_casadi.backends.c_marshal import Workspace, load_inputs
from nec_casadi.backends.generated_c import c_options, result_type
from nec_casadi.studies.bench import ours, peers
from nec_casadi.studies.bench.cases import case_trials, simulated_case

CALLS = 20  # calls per method, trial and round
CODE = gcor.newton_path_code("chart", 2)  # the default path code of the Newton entries at m = 2


LOOKUPS: dict = {}  # one library look-up function per library: the wrapper keeps its plans per look-up


def solve_with(lib, prep, newton_start=None):
    """solve_c_corrected(*prep) on the library ``lib`` (the module's library look-up replaced)."""
    orig = gcor.corrected_library
    gcor.corrected_library = LOOKUPS.setdefault(id(lib), lambda m: lib)
    try:
        return gcor.solve_c_corrected(*prep, newton_start=newton_start)
    finally:
        gcor.corrected_library = orig


def raw_call(lib, prep, code=None):
    """A closure calling nec_corrected_newton_path on the prepared workspace (no wrapper)."""
    x, D, mask, start = prep
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    ws = Workspace(n, m, 600)  # its own (the thread's are shared by the calls of one shape); both stages' rows
    load_inputs(ws, x, D, mask, start, n, m)
    opt, res = c_options(None, "trivial", 1.0), result_type(m)()
    ax, aD, amask, aR, ap, ah = ws.addresses
    args = (n, ax, aD, None, amask, aR, ap, ctypes.byref(opt), CODE if code is None else code, ctypes.byref(res), ah)
    return lambda ws=ws: lib.nec_corrected_newton_path(*args)  # ws kept alive by the closure


def best_times(fns: dict, rounds: int) -> dict:
    """Per method: the mean over the trials of the best round's time per call (s)."""
    best = {k: [np.inf] * len(v) for k, v in fns.items()}
    for _ in range(rounds):
        for i in range(len(next(iter(fns.values())))):
            for k, v in fns.items():
                t0 = time.perf_counter()
                for _ in range(CALLS):
                    v[i]()
                best[k][i] = min(best[k][i], (time.perf_counter() - t0) / CALLS)
    return {k: float(np.mean(v)) for k, v in best.items()}


def cold_times(makers: dict, trials, rounds: int) -> dict:
    """Per method: the median time (s) of single calls, each right after its inputs were prepared untimed
    (``makers[k](i, trial)`` prepares and returns the call), the methods interleaved."""
    times = {k: [] for k in makers}
    for _ in range(rounds):
        for i, t in enumerate(trials):
            for k, make in makers.items():
                call = make(i, t)
                t0 = time.perf_counter()
                call()
                times[k].append(time.perf_counter() - t0)
    return {k: float(np.median(v)) for k, v in times.items()}


def cold_makers(libs: dict, raws: dict, old_start: str) -> dict:
    """The cold methods: PoseLib, and per library the Python call and the C call (each after a prepare)."""
    makers = {"poselib": lambda i, t: (lambda q=peers.poselib_prepare(t): peers.poselib_refine_prepared(q))}
    for name, lib in libs.items():
        ns = old_start if name == "old" else None
        makers[f"{name}_solve"] = lambda i, t, lib=lib, ns=ns: (
            lambda p=ours.nec_c_corrected_solver_prepare(t): solve_with(lib, p, ns))
        makers[f"{name}_c"] = lambda i, t, name=name: (ours.nec_c_corrected_solver_prepare(t), raws[name][i])[1]
    return makers


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--old", type=Path, help="another compiled m = 2 library to time beside this tree's")
    ap.add_argument("--old-start", default="given", choices=("given", "fn"),
                    help="the old library's Newton start (given: a library before NEC_START_FN knows no other)")
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    old_start = args.old_start
    libs = {"new": declare(ctypes.CDLL(str(build_library(2))), 2)}
    if args.old:
        libs["old"] = declare(ctypes.CDLL(str(args.old)), 2)
    trials = case_trials(simulated_case(2, 100, 1.0, 10))
    preps = [ours.nec_c_corrected_solver_prepare(t) for t in trials]
    pls = [peers.poselib_prepare(t) for t in trials]
    row = {"iterations": [solve_with(libs["new"], p).iterations for p in preps]}
    if "old" in libs:
        a = [solve_with(libs["old"], p, old_start) for p in preps]
        b = [solve_with(libs["new"], p) for p in preps]
        row["same_iterations"] = all(x.iterations == y.iterations for x, y in zip(a, b))
        row["motion_diff_max"] = max(float(max(np.abs(x.motion.rotations - y.motion.rotations).max(),
                                               np.abs(x.motion.translations - y.motion.translations).max()))
                                     for x, y in zip(a, b))
    fns = {"poselib": [lambda q=q: peers.poselib_refine_prepared(q) for q in pls]}
    for name, lib in libs.items():
        ns = old_start if name == "old" else None
        code = gcor.newton_path_code("chart", 2, newton_start=ns)
        fns[f"{name}_solve"] = [lambda p=p, lib=lib, ns=ns: solve_with(lib, p, ns) for p in preps]
        fns[f"{name}_c"] = [raw_call(lib, p, code) for p in preps]
    t = best_times(fns, args.rounds)
    row.update({f"{k}_us": round(v * 1e6, 2) for k, v in t.items()})
    raws = {name: fns[f"{name}_c"] for name in libs}
    c = cold_times(cold_makers(libs, raws, old_start), trials, max(1, args.rounds // 3))
    row.update({f"cold_{k}_us": round(v * 1e6, 2) for k, v in c.items()})
    for name in libs:
        row[f"cold_{name}_solve_over_poselib"] = round(c[f"{name}_solve"] / c["poselib"], 3)
    for name in libs:
        row[f"{name}_solve_over_poselib"] = round(t[f"{name}_solve"] / t["poselib"], 3)
        row[f"{name}_c_over_poselib"] = round(t[f"{name}_c"] / t["poselib"], 3)
    if "old" in libs:
        row["new_c_over_old_c"] = round(t["new_c"] / t["old_c"], 3)
    print(json.dumps(row))
    if args.json:
        args.json.write_text(json.dumps(row, indent=1) + "\n")


if __name__ == "__main__":
    main()
