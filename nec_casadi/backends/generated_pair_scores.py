"""The pair-consistency scores in the generated C (nec_pair_scores.c), by ctypes.

:func:`pair_scores_c` is :func:`nec_casadi.diagnostics.two_view.pair_scores` and
:func:`refine_pairs_c` is :func:`nec_casadi.diagnostics.two_view.refine_pairs` for k pairs that
each have their own point count (no padding: ``counts`` (k,) and the pairs' points one after
another, a, b (sum counts, 3)).  The code does not depend on the number of views; it runs from
the library of the estimate's m (``m``, any loaded one serves).

References: paper eq. 4.17 (two views).
"""

from __future__ import annotations

import ctypes
from functools import cache

import numpy as np

from nec_casadi.backends.generated_c import cflags, load_library
from nec_casadi.errors import InputError, SolverError


@cache
def pair_library(m: int):
    """The compiled library for ``m`` views with nec_pair_scores / nec_pair_refine declared (once)."""
    lib = load_library(m, cflags())
    vp = ctypes.c_void_p
    lib.nec_pair_scores.argtypes = [ctypes.c_int] + [vp] * 11
    lib.nec_pair_refine.argtypes = [ctypes.c_int] + [vp] * 13
    lib.nec_pair_scores.restype = lib.nec_pair_refine.restype = ctypes.c_int
    return lib


def _inputs(counts, a, b, Da, Db, R, p):
    """The arguments as contiguous float64 / int32 arrays; one-line InputError on shape mismatches."""
    counts = np.ascontiguousarray(counts, np.intc)
    k, total = len(counts), int(counts.sum())
    arrays = [np.ascontiguousarray(v, float) for v in (a, b, Da, Db, R, p)]
    shapes = ((total, 3), (total, 3), (k, 3, 3), (k, 3, 3), (k, 3, 3), (k, 3))
    for name, v, shape in zip(("a", "b", "Da", "Db", "R", "p"), arrays, shapes):
        if v.size != int(np.prod(shape)):
            raise InputError(f"pair scores: {name} must be {shape} for counts summing to {total}; got {v.shape}")
    if k and counts.min() < 1:
        raise InputError("pair scores: every pair needs at least one point")
    return counts, arrays


def pair_scores_c(counts, a, b, Da, Db, R, p, m: int = 3):
    """(values, predicted decreases, R, p after the Gauss-Newton step) of k pairs: (k,), (k,),
    (k, 3, 3), (k, 3), as :func:`nec_casadi.diagnostics.two_view.pair_scores`.
    References: paper eq. 4.17."""
    counts, (a, b, Da, Db, R, p) = _inputs(counts, a, b, Da, Db, R, p)
    k = len(counts)
    out = np.empty(k * 14)  # value | predicted | Rn | pn, one buffer
    at = out.ctypes.data
    rc = pair_library(m).nec_pair_scores(k, counts.ctypes.data, a.ctypes.data, b.ctypes.data, Da.ctypes.data,
                                         Db.ctypes.data, R.ctypes.data, p.ctypes.data, at, at + 8 * k,
                                         at + 16 * k, at + 16 * k + 72 * k)
    if rc != 0:
        raise SolverError(f"C pair scores failed (code {rc})")
    return out[:k], out[k:2 * k], out[2 * k:11 * k].reshape(k, 3, 3), out[11 * k:].reshape(k, 3)


def refine_pairs_c(counts, a, b, Da, Db, R, p, stop_below, m: int = 3):
    """(start values, values at the minima, R, p, converged) of k runs, as
    :func:`nec_casadi.diagnostics.two_view.refine_pairs` (each run its own point count).
    References: paper eq. 4.17."""
    counts, (a, b, Da, Db, R, p) = _inputs(counts, a, b, Da, Db, R, p)
    k = len(counts)
    stop = np.ascontiguousarray(np.broadcast_to(np.asarray(stop_below, float), (k,)))
    out = np.empty(k * 14)  # start | best | Rn | pn
    conv = np.zeros(k, np.intc)
    at = out.ctypes.data
    rc = pair_library(m).nec_pair_refine(k, counts.ctypes.data, a.ctypes.data, b.ctypes.data, Da.ctypes.data,
                                         Db.ctypes.data, R.ctypes.data, p.ctypes.data, stop.ctypes.data, at,
                                         at + 8 * k, at + 16 * k, at + 16 * k + 72 * k, conv.ctypes.data)
    if rc != 0:
        raise SolverError(f"C pair refinement failed (code {rc})")
    return (out[:k], out[k:2 * k], out[2 * k:11 * k].reshape(k, 3, 3), out[11 * k:].reshape(k, 3),
            conv.astype(bool))
