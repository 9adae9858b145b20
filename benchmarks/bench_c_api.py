"""Speed of the one C API (visible may be NULL) against a library built before it, in one run.

    python benchmarks/bench_c_api.py OLD_DIR

OLD_DIR holds libnec_m2.so and libnec_m4.so built from an earlier commit with the old
signatures (nec_newton(n, x, D, mask, ...), nec_evaluate(n, x, D, mask, ...)), e.g.

    git worktree add /tmp/old 5663d2b
    (cd /tmp/old && NEC_CACHE_DIR=/tmp/oldcache python -c "from nec_casadi.backends.c_build import \\
        build_library as b, _cflags as f; import shutil; [shutil.copy(b(m, f()), '/tmp/oldlib') for m in (2, 4)]")

Times (CPU, best of interleaved rounds, every call order: bench_codegen.interleaved, bench_codegen.problem
data):
nec_newton at m = 2, n = 100 and nec_evaluate with the Hessian at m = 4, n = 1000 (per
point), old against new with visible = NULL and with an all-ones visible; the ratios, and
whether the results are bit-identical.
"""

from __future__ import annotations

import ctypes
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bench_codegen as bc  # noqa: E402

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.generated_c import c_options, result_type  # noqa: E402

VP, CI, CD = ctypes.c_void_p, ctypes.c_int, ctypes.c_double


def rotated(fns: dict, rounds: int) -> dict:
    """bench_codegen.interleaved over every rotation of the call order, best per function.

    The first function of a round is measurably faster on this machine (up to 10%), so
    each function takes every position once.
    """
    names = list(fns)
    best = {}
    for r in range(len(names)):
        order = names[r:] + names[:r]
        for k, v in bc.interleaved({k: fns[k] for k in order}, rounds // len(names) + 1).items():
            best[k] = v if k not in best or v[0] < best[k][0] else best[k]
    return best


def old_library(old_dir: Path, m: int) -> ctypes.CDLL:
    old = ctypes.CDLL(str(old_dir / f"libnec_m{m}.so"))
    old.nec_newton.argtypes = [CI, VP, VP, VP, VP, VP, VP, VP, VP]
    old.nec_evaluate.argtypes = [CI, VP, VP, VP, CI, CD, VP, VP, VP, VP, VP, VP]
    return old


def arrays(x, D, mask, motion):
    n, m = x.shape[0], x.shape[1]
    c = np.ascontiguousarray
    return (c(x.reshape(n, 3 * m)), c(D.reshape(m, 9)), c(mask), c(motion.rotations.reshape(-1)),
            c(motion.stacked_translation))


def newton_speed(old_dir: Path, rounds: int = 3000) -> dict:
    """nec_newton, m = 2, n = 100: old, new (NULL), new (all-ones visible)."""
    m, n = 2, 100
    x, D, mask, init = bc.problem(m, n)
    old, new = old_library(old_dir, m), load_library(m, cflags())
    X, Dc, W, R0, p0 = arrays(x, D, mask, init)
    ones = np.ones((n, m), np.int32)
    o = c_options(None, "trivial", 1.0)
    res = {k: result_type(m)() for k in ("old", "new", "vis")}
    hist = np.zeros(300)
    ptr = [a.ctypes.data for a in (X, Dc, W, R0, p0)]
    fns = {
        "old": lambda: old.nec_newton(n, ptr[0], ptr[1], ptr[2], ptr[3], ptr[4], ctypes.addressof(o),
                                      ctypes.addressof(res["old"]), hist.ctypes.data),
        "new_NULL": lambda: new.nec_newton(n, ptr[0], ptr[1], None, ptr[2], ptr[3], ptr[4], ctypes.byref(o),
                                           ctypes.byref(res["new"]), hist.ctypes.data),
        "new_all_visible": lambda: new.nec_newton(n, ptr[0], ptr[1], ones.ctypes.data, ptr[2], ptr[3], ptr[4],
                                                  ctypes.byref(o), ctypes.byref(res["vis"]), hist.ctypes.data),
    }
    t = rotated(fns, rounds)
    same = bytes(res["old"])[: 8 * 13] == bytes(res["new"])[: 8 * 13] == bytes(res["vis"])[: 8 * 13]
    return {"us": {k: v[0] * 1e6 for k, v in t.items()}, "ratio_new_over_old": t["new_NULL"][0] / t["old"][0],
            "ratio_all_visible_over_old": t["new_all_visible"][0] / t["old"][0], "bit_identical": same}


def evaluate_speed(old_dir: Path, rounds: int = 300) -> dict:
    """nec_evaluate with gradient and Hessian, m = 4, n = 1000, per point."""
    m, n = 4, 1000
    x, D, mask, init = bc.problem(m, n, seed=1)
    old, new = old_library(old_dir, m), load_library(m, cflags())
    X, Dc, W, R, P = arrays(x, D, mask, init)
    d = 6 * m - 7
    outs = {k: (np.zeros(1), np.zeros(d), np.zeros(d * d)) for k in ("old", "new", "vis")}
    ones = np.ones((n, m), np.int32)

    def call(lib, key, vis=None, old_abi=False):
        v, g, H = outs[key]
        head = (n, X.ctypes.data, Dc.ctypes.data) + (() if old_abi else (vis,))
        rest = (W.ctypes.data, 0, 1.0, R.ctypes.data, P.ctypes.data, v.ctypes.data, g.ctypes.data, H.ctypes.data,
                None)
        return lambda: lib.nec_evaluate(*head, *rest)

    t = rotated({"old": call(old, "old", old_abi=True), "new_NULL": call(new, "new"),
                        "new_all_visible": call(new, "vis", ones.ctypes.data)}, rounds)
    same = all(np.array_equal(outs["old"][i], outs[k][i]) for k in ("new", "vis") for i in range(3))
    return {"ns_per_point": {k: v[0] / n * 1e9 for k, v in t.items()},
            "ratio_new_over_old": t["new_NULL"][0] / t["old"][0],
            "ratio_all_visible_over_old": t["new_all_visible"][0] / t["old"][0], "bit_identical": same}


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__)
        return 2
    old_dir = Path(sys.argv[1])
    print("nec_newton m=2 n=100:", newton_speed(old_dir))
    print("nec_evaluate + Hessian m=4 n=1000:", evaluate_speed(old_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
