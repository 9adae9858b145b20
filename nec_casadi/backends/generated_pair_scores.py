"""The pair-consistency scores in the generated C (nec_pair_scores.c), by ctypes.

:func:`pair_scores_c` is :func:`nec_casadi.diagnostics.two_view.pair_scores` and
:func:`refine_pairs_c` is :func:`nec_casadi.diagnostics.two_view.refine_pairs` for k pairs that
each have their own point count (no padding: ``counts`` (k,) and the pairs' points one after
another, a, b (sum counts, 3)).  :func:`view_pair_scores_c` and :func:`view_pair_refine_c` are the
lean forms :func:`nec_casadi.diagnostics.consistency.pair_consistency` calls: the pairs
(views[i], views[i] + 1) of the tracks x (n, m, 3) themselves, their points given by row indices
(no gathered copies), and the shift of each result from its start.  The code does not depend on
the number of views; it runs from the library of the estimate's m (``m``; any loaded one serves).

References: paper eq. 4.17 (two views).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.errors import InputError, SolverError


def pair_library(m: int):
    """The compiled library for ``m`` views (nec_pair_scores / nec_pair_refine declared with the rest: c_abi)."""
    return load_library(m, cflags())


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
        raise (InputError("pair scores: a pair without points") if rc == -1 else
               SolverError(f"C pair scores failed (code {rc})"))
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
        raise (InputError("pair refinement: a pair without points") if rc == -1 else
               SolverError(f"C pair refinement failed (code {rc})"))
    return (out[:k], out[k:2 * k], out[2 * k:11 * k].reshape(k, 3, 3), out[11 * k:].reshape(k, 3),
            conv.astype(bool))


def _view_call(refine: bool, x: np.ndarray, D: np.ndarray, views, counts, idx, R, p, stop_below=None):
    """One call of nec_pair_scores_views / nec_pair_refine_views: the output buffer (16k or 17k).
    Few numpy calls: this runs on every estimate (the inputs packed into one float and one int buffer)."""
    n, m = x.shape[0], x.shape[1]
    if not (x.flags.c_contiguous and x.dtype == np.float64):
        x = np.ascontiguousarray(x, float)
    k = len(views)
    ints = np.concatenate([views, counts, idx]).astype(np.intc, copy=False)
    if len(ints) != 2 * k + int(ints[k: 2 * k].sum()) or np.size(D) != 9 * m or np.size(R) != 9 * k or \
            np.size(p) != 3 * k:
        raise InputError(f"pair scores: {k} pairs need counts summing to the indices, D ({m}, 3, 3), R ({k}, 3, 3) "
                         f"and p ({k}, 3)")
    width, head = (17, 13 * k + 9 * m) if refine else (16, 12 * k + 9 * m)
    buf = np.empty(head + width * k)  # R | p | (stop) | D | out
    buf[: 9 * k].reshape(k, 3, 3)[:] = R
    buf[9 * k: 12 * k].reshape(k, 3)[:] = p
    if refine:
        buf[12 * k: 13 * k] = stop_below
    buf[head - 9 * m: head].reshape(m, 3, 3)[:] = D
    at, ia = buf.ctypes.data, ints.ctypes.data
    lib = pair_library(max(m, 3))
    if refine:
        rc = lib.nec_pair_refine_views(n, m, x.ctypes.data, at + 8 * (head - 9 * m), k, ia, ia + 4 * k, ia + 8 * k,
                                       at, at + 72 * k, at + 96 * k, at + 8 * head)
    else:
        rc = lib.nec_pair_scores_views(n, m, x.ctypes.data, at + 8 * (head - 9 * m), k, ia, ia + 4 * k, ia + 8 * k,
                                       at, at + 72 * k, at + 8 * head)
    if rc == -1:  # NEC_ERR_INPUT
        raise InputError("pair scores: a pair without points, or a view or point index out of range")
    if rc != 0:
        raise SolverError(f"C pair {'refinement' if refine else 'scores'} failed (code {rc})")
    return buf[head:]


def view_pair_scores_c(x, D, views, counts, idx, R, p):
    """:func:`pair_scores_c` of the pairs (views[i], views[i] + 1) of x (n, m, 3) with the metric D
    (m, 3, 3), pair i's points the rows idx[o_i: o_i + counts[i]]: (values, predicted decreases, R, p
    after the step, shifts (k, 2): rotation and translation-line angles from (R, p), degrees).
    References: paper eq. 4.17."""
    k = len(views)
    out = _view_call(False, x, D, views, counts, idx, R, p)
    return (out[:k], out[k:2 * k], out[2 * k:11 * k].reshape(k, 3, 3), out[11 * k:14 * k].reshape(k, 3),
            out[14 * k:].reshape(k, 2))


def view_pair_refine_c(x, D, views, counts, idx, R, p, stop_below):
    """:func:`refine_pairs_c` of the pairs (views[i], views[i] + 1) of x, as :func:`view_pair_scores_c`:
    (start values, values at the minima, R, p, shifts from the starts (k, 2), converged).
    References: paper eq. 4.17."""
    k = len(views)
    out = _view_call(True, x, D, views, counts, idx, R, p, stop_below)
    return (out[:k], out[k:2 * k], out[2 * k:11 * k].reshape(k, 3, 3), out[11 * k:14 * k].reshape(k, 3),
            out[14 * k:16 * k].reshape(k, 2), out[16 * k:] > 0.5)
