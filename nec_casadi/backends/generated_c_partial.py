"""The C backend for tracks with missing observations (nec_partial.c of the generated code).

``CPartialNormalizedEpipolarCost`` has the interface of
:class:`nec_casadi.objective.visibility.PartialNormalizedEpipolarCost` (same arguments:
x with NaN where unseen, D, the visibility groups with their masks, loss);
:func:`solve_c_partial` runs the whole Riemannian Newton iteration in C, like
:func:`nec_casadi.backends.generated_c.solve_c`.  Each point uses (4.4) on its visible
sub-sequence; the C side rebuilds that pair list from the 0/1 visibility and reads
the point's first 2r-3 mask entries (the rows of ``PatternGroup.mask``).

References: paper eq. 4.2, 4.4, 4.18, 5.10-5.15; Section 5.
"""

from __future__ import annotations

import ctypes

import numpy as np

from nec_casadi.backends.generated_c import (
    LOSSES,
    CCost,
    _c,
    _cflags,
    _options,
    _points,
    _ptr,
    _result_type,
    load_library,
    newton_result,
)
from nec_casadi.data.motion import Motion
from nec_casadi.errors import SolverError
from nec_casadi.objective.visibility import PatternGroup
from nec_casadi.solvers.newton import NewtonOptions, NewtonResult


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
    return _points(x), _c(np.asarray(D, float).reshape(m, 9)), np.ascontiguousarray(vis), _c(mask)


class CPartialNormalizedEpipolarCost(CCost):
    """F_n = sum_i rho(t_i), t_i over the views point i is seen in, by the compiled C code.

    Same arguments and results as :class:`nec_casadi.objective.visibility.PartialNormalizedEpipolarCost`.
    References: paper eq. 4.4, 4.18, 5.10.
    """

    def __init__(self, x, D, groups: list[PatternGroup], loss: str = "trivial", loss_scale: float = 1.0):
        super().__init__(x, loss, loss_scale)
        self.pairs = tuple(sorted({p for g in groups for p in g.pairs}))
        self.X, self.D, self.visible, self.mask = c_inputs(x, D, groups)

    def _evaluate_c(self, R, P, val, g, H, t) -> int:
        return self.lib.nec_evaluate_partial(self.n, _ptr(self.X), _ptr(self.D), _ptr(self.visible), _ptr(self.mask),
                                             LOSSES[self.loss], self.loss_scale, R, P, val, g, H, t)


def solve_c_partial(x, D, groups: list[PatternGroup], initial: Motion, options: NewtonOptions | None = None,
                    loss: str = "trivial", loss_scale: float = 1.0) -> NewtonResult:
    """The whole Riemannian Newton iteration in C on the partial F_n.

    Same result as ``riemannian_newton(PartialNormalizedEpipolarCost(x, D, groups, loss, loss_scale),
    initial, options)``.  References: paper Section 5.
    """
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    lib = load_library(m, _cflags())
    opt = _options(options, loss, float(loss_scale))
    res = _result_type(m)()
    X, Dc, vis, W = c_inputs(x, D, groups)
    hist = np.zeros(3 * max(opt.max_iterations, 1))
    R0, p0 = _c(initial.rotations.reshape(-1)), _c(initial.stacked_translation)
    rc = lib.nec_newton_partial(n, _ptr(X), _ptr(Dc), _ptr(vis), _ptr(W), _ptr(R0), _ptr(p0), ctypes.byref(opt),
                                ctypes.byref(res), _ptr(hist))
    return newton_result(rc, res, m, hist)


def select_c_partial(x, D, visible, motion: Motion, threshold: float = 1e-9, reduce: bool = True):
    """nec_select_constraints_partial: masks (n, 2m-3) and the result's counts (for tests)."""
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    lib = load_library(m, _cflags())
    res = _result_type(m)()
    vis = np.ascontiguousarray(np.asarray(visible, bool).astype(np.int32))
    mask = np.zeros((n, 2 * m - 3))
    # the arrays are named so that they outlive the call (a bare temporary's pointer would dangle)
    X, Dc = _points(x), _c(np.asarray(D, float).reshape(m, 9))
    R, P = _c(motion.rotations.reshape(-1)), _c(motion.stacked_translation)
    rc = lib.nec_select_constraints_partial(n, _ptr(X), _ptr(Dc), _ptr(vis), _ptr(R), _ptr(P), float(threshold),
                                            int(reduce), _ptr(mask), ctypes.byref(res))
    if rc != 0:
        raise SolverError(f"C selection failed ({rc})")
    return mask, res


def essential_jets_c(m: int, j: int, k: int, motion: Motion, s=None):
    """nec_essential_jets: e (9), J (9 x 6(k-j)) and, with s, H of s^T e (for tests)."""
    lib = load_library(m, _cflags())
    N = 6 * (k - j)
    e, J, H = np.zeros(9), np.zeros(9 * N), np.zeros(N * N)
    sv = None if s is None else _c(s)
    R, P = _c(motion.rotations.reshape(-1)), _c(motion.stacked_translation)
    rc = lib.nec_essential_jets(j, k, _ptr(R), _ptr(P), _ptr(sv), _ptr(e), _ptr(J), _ptr(H))
    if rc != 0:
        raise SolverError(f"nec_essential_jets failed ({rc})")
    return e, J.reshape(N, 9).T, (None if s is None else H.reshape(N, N).T)
