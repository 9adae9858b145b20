"""The C backend for tracks with missing observations (nec_partial.c of the generated code).

``CPartialNormalizedEpipolarCost`` has the interface of
:class:`nec_casadi.visibility.PartialNormalizedEpipolarCost` (same arguments:
x with NaN where unseen, D, the visibility groups with their masks, loss);
:func:`solve_c_partial` runs the whole Riemannian Newton iteration in C, like
:func:`nec_casadi.c_backend.solve_c`.  Each point uses (4.4) on its visible
sub-sequence; the C side rebuilds that pair list from the 0/1 visibility and reads
the point's first 2r-3 mask entries (the rows of ``PatternGroup.mask``).

References: paper eq. 4.2, 4.4, 4.18, 5.10-5.15; Section 5.
"""

from __future__ import annotations

import ctypes

import numpy as np

from .c_backend import (
    LOSSES,
    STATUS,
    _c,
    _cflags,
    _motion_of,
    _options,
    _ptr,
    _result_type,
    load_library,
)
from .cost import Evaluation
from .errors import InputError, SolverError
from .manifold import MotionManifold
from .motion import Motion
from .newton import NewtonOptions, NewtonResult
from .visibility import PatternGroup

_vp = ctypes.c_void_p


def partial_library(m: int):
    """The compiled solver for ``m`` views with the partial functions' argument types declared."""
    from .c_backend import _Options

    lib = load_library(m, _cflags())
    if not getattr(lib, "_nec_partial_declared", False):
        Res = ctypes.POINTER(_result_type(m))
        Opt = ctypes.POINTER(_Options)
        c_int, c_double = ctypes.c_int, ctypes.c_double
        lib.nec_evaluate_partial.argtypes = [c_int, _vp, _vp, _vp, _vp, c_int, c_double, _vp, _vp, _vp, _vp,
                                             _vp, _vp]
        lib.nec_newton_partial.argtypes = [c_int, _vp, _vp, _vp, _vp, _vp, _vp, Opt, Res, _vp]
        lib.nec_select_constraints_partial.argtypes = [c_int, _vp, _vp, _vp, _vp, _vp, c_double, c_int, _vp, Res]
        lib.nec_solve_partial.argtypes = [c_int, _vp, _vp, _vp, _vp, _vp, Opt, Res]
        lib.nec_essential_jets.argtypes = [c_int, c_int, _vp, _vp, _vp, _vp, _vp, _vp]
        for f in (lib.nec_evaluate_partial, lib.nec_newton_partial, lib.nec_select_constraints_partial,
                  lib.nec_solve_partial, lib.nec_essential_jets):
            f.restype = c_int
        lib._nec_partial_declared = True
    return lib


def c_inputs(x, D, groups: list[PatternGroup]):
    """(X (n, 3m), D (m, 9), visible (n, m) int32, mask (n, 2m-3)) for the C functions.

    Points in no group (seen fewer than twice) get an empty visibility row.
    """
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    vis = np.zeros((n, m), dtype=np.int32)
    mask = np.zeros((n, 2 * m - 3))
    for g in groups:
        vis[np.ix_(g.index, list(g.views))] = 1
        mask[g.index, : g.mask.shape[1]] = g.mask
    X = _c(np.where(np.isfinite(x), x, 0.0).reshape(n, 3 * m))
    return X, _c(np.asarray(D, float).reshape(m, 9)), np.ascontiguousarray(vis), _c(mask)


class CPartialNormalizedEpipolarCost:
    """F_n = sum_i rho(t_i), t_i over the views point i is seen in, by the compiled C code.

    Same arguments and results as :class:`nec_casadi.visibility.PartialNormalizedEpipolarCost`.
    References: paper eq. 4.4, 4.18, 5.10.
    """

    def __init__(self, x, D, groups: list[PatternGroup], loss: str = "trivial", loss_scale: float = 1.0):
        x = np.asarray(x, float)
        self.n, self.m = x.shape[0], x.shape[1]
        self.manifold = MotionManifold(self.m)
        if loss not in LOSSES:
            raise InputError(f"unknown loss {loss!r} (use {', '.join(LOSSES)})")
        self.loss, self.loss_scale = loss, float(loss_scale)
        self.pairs = tuple(sorted({p for g in groups for p in g.pairs}))
        self.X, self.D, self.visible, self.mask = c_inputs(x, D, groups)
        self.lib = partial_library(self.m)

    def _call(self, point: Motion, derivs: bool):
        d = 6 * self.m - 7
        R = _c(point.rotations.reshape(-1))
        P = _c(point.stacked_translation)
        val = np.zeros(1)
        g = np.zeros(d) if derivs else None
        H = np.zeros((d, d)) if derivs else None
        t = np.zeros(self.n)
        rc = self.lib.nec_evaluate_partial(self.n, _ptr(self.X), _ptr(self.D), _ptr(self.visible), _ptr(self.mask),
                                           LOSSES[self.loss], self.loss_scale, _ptr(R), _ptr(P), _ptr(val),
                                           _ptr(g), _ptr(H), _ptr(t))
        if rc != 0:
            raise SolverError(f"C evaluation failed ({STATUS.get(rc, rc)})")
        return float(val[0]), g, H, t

    def terms(self, point: Motion) -> np.ndarray:
        return self._call(point, False)[3]

    def value(self, point: Motion) -> float:
        return self._call(point, False)[0]

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, Riemannian gradient and exact Hessian in basis coordinates (5.10)."""
        return Evaluation(*self._call(point, True))

    def gradient(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).gradient

    def hessian(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).hessian


def solve_c_partial(x, D, groups: list[PatternGroup], initial: Motion, options: NewtonOptions | None = None,
                    loss: str = "trivial", loss_scale: float = 1.0) -> NewtonResult:
    """The whole Riemannian Newton iteration in C on the partial F_n.

    Same result as ``riemannian_newton(PartialNormalizedEpipolarCost(x, D, groups, loss, loss_scale),
    initial, options)``.  References: paper Section 5.
    """
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    d = 6 * m - 7
    lib = partial_library(m)
    opt = _options(options, loss, loss_scale)
    res = _result_type(m)()
    X, Dc, vis, W = c_inputs(x, D, groups)
    hist = np.zeros(3 * max(opt.max_iterations, 1))
    rc = lib.nec_newton_partial(n, _ptr(X), _ptr(Dc), _ptr(vis), _ptr(W), _ptr(_c(initial.rotations.reshape(-1))),
                                _ptr(_c(initial.stacked_translation)), ctypes.byref(opt), ctypes.byref(res),
                                _ptr(hist))
    if rc < 0:
        raise InputError(res.message.decode() or f"C solver error {rc}")
    history = tuple(map(tuple, hist[: 3 * res.history_length].reshape(-1, 3).tolist()))
    H = np.ctypeslib.as_array(res.hessian).reshape(d, d).copy()
    return NewtonResult(_motion_of(res, m), float(res.value), np.ctypeslib.as_array(res.gradient).copy(), H,
                        int(res.iterations), STATUS[int(res.status)], history)


def select_c_partial(x, D, visible, motion: Motion, threshold: float = 1e-9, reduce: bool = True):
    """nec_select_constraints_partial: masks (n, 2m-3) and the result's counts (for tests)."""
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    lib = partial_library(m)
    res = _result_type(m)()
    vis = np.ascontiguousarray(np.asarray(visible, bool).astype(np.int32))
    X = _c(np.where(np.isfinite(x), x, 0.0).reshape(n, 3 * m))
    mask = np.zeros((n, 2 * m - 3))
    rc = lib.nec_select_constraints_partial(n, _ptr(X), _ptr(_c(np.asarray(D, float).reshape(m, 9))), _ptr(vis),
                                            _ptr(_c(motion.rotations.reshape(-1))),
                                            _ptr(_c(motion.stacked_translation)), float(threshold), int(reduce),
                                            _ptr(mask), ctypes.byref(res))
    if rc != 0:
        raise SolverError(f"C selection failed ({rc})")
    return mask, res


def essential_jets_c(m: int, j: int, k: int, motion: Motion, s=None):
    """nec_essential_jets: e (9), J (9 x 6(k-j)) and, with s, H of s^T e (for tests)."""
    lib = partial_library(m)
    N = 6 * (k - j)
    e, J, H = np.zeros(9), np.zeros(9 * N), np.zeros(N * N)
    sv = None if s is None else _c(s)
    rc = lib.nec_essential_jets(j, k, _ptr(_c(motion.rotations.reshape(-1))), _ptr(_c(motion.stacked_translation)),
                                _ptr(sv), _ptr(e), _ptr(J), _ptr(H))
    if rc != 0:
        raise SolverError(f"nec_essential_jets failed ({rc})")
    return e, J.reshape(N, 9).T, (None if s is None else H.reshape(N, N).T)
