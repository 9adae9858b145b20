"""The shared pieces of both C Newtons beyond two views (nec_eigh, nec_i_finish_with), old and new interleaved.

    python benchmarks/bench_c_newton_shared.py --old-dir DIR [--views 3,6,8,10] [--rounds 5]

DIR holds ``old_m{m}.so``: the library of another revision, e.g. built from a worktree at that revision with
``PYTHONPATH=<worktree> NEC_CACHE_DIR=/tmp/old python -c "from nec_casadi.backends.c_build import
build_library; print(build_library(6))"`` (the same flags as this tree's).  On the ten trials of
``simulated_case(m, 100, 1.0, 10)``, with the inputs of ``ours.nec_c_solver_prepare`` (F_n: ``nec_newton``)
and ``ours.nec_c_corrected_solver_prepare`` (corrected: ``nec_corrected_newton_path``, the default path),
the C call alone (inputs in the workspace untimed), old and new alternating call by call; each round calls
each library 10 times per trial, the best round per trial kept, the mean over the trials reported in us.
Every old result is checked against the new one (motion to 1e-12, the same iteration count).

Measured (2 shared cores, old = main at d131a8b, new = the transposed nec_eigh and the structured T^T H T of
nec_assemble.c, ``--rounds 3``, one run): C alone new/old F_n m3 1.00, m6 0.92, m8 0.91, m10 0.88; corrected
m3 0.99, m6 0.86, m8 0.85, m10 0.77; every motion bit for bit equal (|diff| 0) and every iteration count the
same.  nec_eigh alone (random SPD, best of 30 x 50 calls): 44 -> 31 us at d = 29, 200 -> 120 us at d = 53,
the eigenpairs bit for bit equal.
References: paper Section 5 (the Newton).
"""

from __future__ import annotations

import argparse
import ctypes
import time
from pathlib import Path

import numpy as np

from nec_casadi.backends.c_abi import declare
from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.c_marshal import load_inputs, workspace
from nec_casadi.backends.generated_c import c_options, result_type
from nec_casadi.backends.generated_corrected import PATHS, START_MEASURED
from nec_casadi.solvers.corrected_cost import default_start
from nec_casadi.studies.bench import ours
from nec_casadi.studies.bench.cases import case_trials, simulated_case
from nec_casadi.studies.bench.threads import limit_threads

CALLS = 10


def call(lib, prep, corrected: bool):
    """A closure running one C Newton on the prepared inputs; it returns the result struct."""
    x, D, mask, start = prep
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    ws = workspace(n, m, 300)
    load_inputs(ws, x, D, mask, start, n, m)
    opt, res = c_options(None, "trivial", 1.0), result_type(m)()
    ax, aD, amask, aR, ap, ah = ws.addresses
    code = PATHS.index("chart") | (START_MEASURED if default_start(m, None) == "measured" else 0)

    def run():
        # the workspace is shared per shape: load this trial's inputs again (untimed by the caller's split)
        if corrected:
            lib.nec_corrected_newton_path(n, ax, aD, None, amask, aR, ap, ctypes.byref(opt), code,
                                          ctypes.byref(res), ah)
        else:
            lib.nec_newton(n, ax, aD, None, amask, aR, ap, ctypes.addressof(opt), ctypes.addressof(res), ah)
        return res

    return (lambda: load_inputs(ws, x, D, mask, start, n, m)), run


def summary(res, m: int) -> tuple[np.ndarray, int]:
    R = np.array([[res.R[i][k] for k in range(9)] for i in range(m - 1)])
    p = np.array([[res.p[i][k] for k in range(3)] for i in range(m - 1)])
    return np.concatenate([R.ravel(), p.ravel()]), int(res.iterations)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-dir", type=Path, required=True)
    ap.add_argument("--views", default="3,6,8,10")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()
    limit_threads(1)
    for m in (int(v) for v in args.views.split(",")):
        libs = {"new": load_library(m, cflags()), "old": declare(ctypes.CDLL(str(args.old_dir / f"old_m{m}.so")), m)}
        trials = case_trials(simulated_case(m, 100, 1.0, 10))
        for corrected in (False, True):
            prepare = ours.nec_c_corrected_solver_prepare if corrected else ours.nec_c_solver_prepare
            preps = [prepare(t) for t in trials]
            worst, mism = 0.0, 0
            for p in preps:
                out = {}
                for k, lib in libs.items():
                    load, run = call(lib, p, corrected)
                    load()
                    out[k] = summary(run(), m)
                worst = max(worst, float(np.abs(out["new"][0] - out["old"][0]).max()))
                mism += out["new"][1] != out["old"][1]
            best = {k: [np.inf] * len(preps) for k in libs}
            for _ in range(args.rounds):
                for i, p in enumerate(preps):
                    fns = {k: call(lib, p, corrected) for k, lib in libs.items()}
                    for k, (load, run) in fns.items():
                        tot = 0.0
                        for _ in range(CALLS):
                            load()
                            t0 = time.perf_counter()
                            run()
                            tot += time.perf_counter() - t0
                        best[k][i] = min(best[k][i], tot / CALLS)
            t = {k: float(np.mean(v)) * 1e6 for k, v in best.items()}
            name = "corrected" if corrected else "F_n"
            print(f"m{m:<2} {name:>9}: new {t['new']:8.1f} us  old {t['old']:8.1f} us  new/old {t['new'] / t['old']:.3f}"
                  f"  |motion diff| {worst:.1e}  iteration mismatches {mism}")


if __name__ == "__main__":
    main()
