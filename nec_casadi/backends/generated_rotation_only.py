"""The pure-rotation test in the generated C (nec_rotation_only.c): S_R of consecutive pairs.

:func:`rotation_only_residuals_c` is
:func:`nec_casadi.diagnostics.rotation_only.rotation_only_residuals` computed by the C kernel
``nec_rotation_only`` (the same Procrustes start, whitened transfer residuals, forward-difference
Gauss-Newton and stop rules; S_R equal to rounding), and it also takes pairs of different point
counts (tracks with gaps) as sequences.  :func:`rotation_only_packed` is the lean entry of
``judge_degeneracy(..., backend="c")``: the pairs' points already one after the other.  The kernel
does not depend on M: it runs in the library of the estimate's ``m`` (loaded once, see
:func:`nec_casadi.backends.c_build.load_library`).

References: paper eq. 4.9 (D), Section 6.1 (T/R ratio, pure rotation).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.errors import InputError, SolverError


def rotation_only_library(m: int = 2):
    """The compiled library for ``m`` views (``nec_rotation_only`` declared with the rest: c_abi)."""
    return load_library(m, cflags())


def rotation_only_packed(counts: np.ndarray, a: np.ndarray, b: np.ndarray, D1: np.ndarray, D2: np.ndarray,
                         steps: int = 5, stop_above: np.ndarray | None = None, m: int = 2) -> np.ndarray:
    """S_R (k,) of k pairs whose points follow one another: counts (k,) int32, a and b (sum counts, 3)
    C-contiguous float64 (view j and view j+1 of each pair), D1 and D2 (k, 2, 2) C-contiguous
    float64, ``stop_above`` (k,) float64 or None.  No conversions: the caller passes the layout.
    References: paper Section 6.1, eq. 4.9.
    """
    k = counts.shape[0]
    S = np.empty(k)
    rc = rotation_only_library(m).nec_rotation_only(
        k, counts.ctypes.data, a.ctypes.data, b.ctypes.data, D1.ctypes.data, D2.ctypes.data, int(steps),
        None if stop_above is None else stop_above.ctypes.data, S.ctypes.data)
    if rc != 0:
        raise SolverError(f"C pure-rotation test failed (code {rc})")
    return S


def _points(v, name: str) -> list[np.ndarray]:
    """The pairs' (n_j, 3) point arrays of a (k, n, 3) array or a sequence of (n_j, 3) arrays."""
    parts = list(v) if isinstance(v, Sequence) or np.ndim(v) == 3 else None
    if parts is None or any(np.ndim(p) != 2 or np.shape(p)[1] != 3 for p in parts):
        raise InputError(f"{name} must be (k, n, 3) or a sequence of (n_j, 3) arrays")
    return [np.asarray(p, float) for p in parts]


def rotation_only_residuals_c(a, b, D1: np.ndarray, D2: np.ndarray, steps: int = 5,
                              stop_above: np.ndarray | None = None, m: int = 2) -> np.ndarray:
    """:func:`nec_casadi.diagnostics.rotation_only.rotation_only_residuals` in C: a, b (k, n, 3) or
    sequences of k arrays (n_j, 3) (pairs of any point counts), D1, D2 (k, 2, 2), ``stop_above``
    (k,) or None; S_R (k,).  ``m``: whose library to use (any; that of the estimate is loaded).
    References: paper Section 6.1 (T/R ratio), eq. 4.9.
    """
    pa, pb = _points(a, "a"), _points(b, "b")
    k = len(pa)
    if len(pb) != k or any(p.shape != q.shape for p, q in zip(pa, pb)):
        raise InputError("a and b must hold the same number of pairs and points")
    D1 = np.ascontiguousarray(D1, float)
    D2 = np.ascontiguousarray(D2, float)
    if D1.shape != (k, 2, 2) or D2.shape != (k, 2, 2):
        raise InputError(f"D1 and D2 must be ({k}, 2, 2); got {D1.shape} and {D2.shape}")
    if steps < 0:
        raise InputError(f"steps must be non-negative, got {steps}")
    counts = np.array([p.shape[0] for p in pa], np.int32)
    cat_a = np.ascontiguousarray(np.concatenate(pa) if k else np.empty((0, 3)))
    cat_b = np.ascontiguousarray(np.concatenate(pb) if k else np.empty((0, 3)))
    stop = None if stop_above is None else np.ascontiguousarray(np.broadcast_to(stop_above, (k,)), float)
    return rotation_only_packed(counts, cat_a, cat_b, D1, D2, steps, stop, m)
