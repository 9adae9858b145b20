"""The C backend: the generated C solver (codegen/) compiled on first use and loaded by ctypes.

One API for complete tracks and tracks with missing observations (the cost contract):
``CNormalizedEpipolarCost(x, D, mask, visible=None, loss=, loss_scale=)`` has the
interface of :class:`nec_casadi.backends.casadi_vm.NormalizedEpipolarCost` (``.manifold``,
``.evaluate(point)`` -> :class:`~nec_casadi.backends.casadi_vm.Evaluation`, ``.value``,
``.terms``) so :func:`nec_casadi.solvers.newton.riemannian_newton` runs on it
unchanged; :func:`solve_c` runs the whole Riemannian Newton iteration in C and
:func:`select_c` the per-point constraint selection.  ``visible`` (n, m) bool or None:
None (or all True) is the fast complete-track path of the C code; otherwise a point
seen in views v_0 < ... < v_{r-1} uses (4.4) on that sub-sequence and the first 2r-3
entries of its mask row (nec_casadi.objective.visibility.visible_pairs order).

The library is compiled and loaded by :mod:`nec_casadi.backends.c_build`.

The hot path :func:`solve_c` finds this thread's :class:`~nec_casadi.backends.c_marshal.Plan` of (x's
shape, options, loss) (workspace, entry point, the fixed arguments: one dict look-up, before any conversion
when it was made by an earlier call) and makes one compiled call:
the CPython extension's ``Caller.run`` (nec_casadi.backends.c_extension: the inputs checked and read in
place, the C Newton with the GIL released, the NewtonResult built in C; about 1.4 us around
the C Newton at m = 2, n = 100 warm, benchmarks/bench_solve_c_wrapper.py).  Without the extension
(NEC_EXTENSION=0, no Python.h, a failed build) the ctypes path: the inputs copied into the workspace and
the result struct read in one call (nec_casadi.backends.c_marshal, which the corrected solve shares;
about 8 us warm).

References: paper eq. 4.18, 5.10-5.15; Section 5 (Riemannian Newton).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from functools import cache, lru_cache

import numpy as np

from nec_casadi.backends.c_abi import Options, result_type
from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.c_extension import caller
from nec_casadi.backends.c_marshal import (
    Plan,
    address,
    error_name,
    keep_plan,
    load_inputs,
    plans,
    read_result,
    workspace,
)
from nec_casadi.backends.casadi_vm import EvaluatedCost, Evaluation
from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError, SolverError
from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.objective.cost_inputs import check_cost_inputs, check_point
from nec_casadi.objective.losses import LOSS_CODES, check_scale
from nec_casadi.objective.visibility import visible_pairs
from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.solvers.newton import DEFAULT_OPTIONS, NewtonOptions, NewtonResult


def _ptr(a: np.ndarray | None) -> int | None:
    """The address of a C-contiguous array's data (None for None): through a ctypes view of its buffer
    (about 0.5 us) where it is writable and not empty, else numpy's ``a.ctypes.data`` (about 1.5 us)."""
    return None if a is None else address(a)


def _c(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def _points(x: np.ndarray) -> np.ndarray:
    """x (n, m, 3) as the C layout (n, 3m), unseen (NaN) entries zeroed; no copy when possible."""
    n, m = x.shape[0], x.shape[1]
    X = _c(x).reshape(n, 3 * m)
    return X if np.isfinite(X).all() else np.where(np.isfinite(X), X, 0.0)


def visibility_array(visible, n: int, m: int) -> np.ndarray | None:
    """visible (n, m) bool as the C int array, or None when absent or every entry is True.

    None is the complete-track path of the C code (the fast one).
    """
    if visible is None:
        return None
    vis = np.asarray(visible)
    if vis.shape != (n, m):
        raise InputError(f"visible must be ({n}, {m}); got {vis.shape}")
    vis = vis.astype(bool)
    return None if vis.all() else np.ascontiguousarray(vis, dtype=np.int32)


def _check_loss(loss: str, loss_scale: float) -> None:
    if loss not in LOSS_CODES:
        raise InputError(f"unknown loss {loss!r} (use {', '.join(LOSS_CODES)})")
    if not isinstance(loss_scale, (int, float)):
        raise InputError(f"the loss scale must be a finite number > 0 (got {loss_scale!r})")
    check_scale(loss_scale, "the loss scale")  # finite, > 0 and in SCALE_RANGE, as the Python cost's


def _reduce_code(reduce: bool) -> int:
    """NEC_REDUCE_EACH (1) for True, NEC_REDUCE_NONE (0) for False."""
    if not isinstance(reduce, (bool, np.bool_)):
        raise InputError(f"reduce must be True or False (got {reduce!r})")
    return int(reduce)


@lru_cache(maxsize=64)
def c_options(options: NewtonOptions | None, loss: str, loss_scale: float, threshold: float = 1e-9,
             reduce: bool = True):
    """The C options struct nec_options (cached: NewtonOptions is frozen; treat the struct as read-only)."""
    o = options or DEFAULT_OPTIONS
    _check_loss(loss, loss_scale)
    return Options(o.max_iterations, o.decrement_rtol, o.decrement_atol, o.step_tol, o.initial_radius,
                    o.max_radius, o.eta, o.degenerate_rtol, threshold, LOSS_CODES[loss], float(loss_scale),
                    o.stall_window, o.stall_rtol, o.stall_radius, _reduce_code(reduce), int(bool(o.model)))


class CNormalizedEpipolarCost(EvaluatedCost):
    """F_n(R, P) = sum_i rho(t_i) evaluated by the compiled C kernels (the cost contract).

    Same arguments and results as :class:`nec_casadi.backends.casadi_vm.NormalizedEpipolarCost`:
    x (n, m, 3) calibrated points (any value where unseen), D (m, 3, 3) metric blocks,
    mask (n, 2m-3) constraint weights (a point seen in r views: its first 2r-3 entries),
    visible (n, m) bool or None (every view sees every point), loss and its scale.
    References: paper eq. 4.4, 4.18, 5.10-5.12.
    """

    def __init__(self, x, D, mask, visible=None, loss: str = "trivial", loss_scale: float = 1.0):
        x, D, mask = check_cost_inputs(x, D, mask, visible)
        self.n, self.m = x.shape[0], x.shape[1]
        _check_loss(loss, loss_scale)
        self.manifold = MotionManifold(self.m)
        self.loss, self.loss_scale = loss, float(loss_scale)
        self.lib = load_library(self.m, cflags())
        self.X = _points(x)
        self.D = _c(np.asarray(D, float).reshape(self.m, 9))
        self.mask = _c(np.asarray(mask, float).reshape(self.n, 2 * self.m - 3))
        self.visible = visibility_array(visible, self.n, self.m)

    @property
    def pairs(self) -> tuple[tuple[int, int], ...]:
        """The distinct view pairs (j, k) that some point uses, sorted."""
        if self.visible is None:
            return tuple(sorted(constraint_pairs(self.m)))
        rows = {tuple(np.nonzero(r)[0].tolist()) for r in self.visible}
        return tuple(sorted({p for v in rows if len(v) >= 2 for p in visible_pairs(v)}))

    def _call(self, point: Motion, derivs: bool):
        check_point(point, self.m)  # the C reads as many views as the cost has
        d = 6 * self.m - 7
        R = _c(point.rotations.reshape(-1))
        P = _c(point.stacked_translation)
        val = np.zeros(1)
        g = np.zeros(d) if derivs else None
        H = np.zeros((d, d)) if derivs else None
        t = np.zeros(self.n)
        rc = self.lib.nec_evaluate(self.n, _ptr(self.X), _ptr(self.D), _ptr(self.visible), _ptr(self.mask),
                                   LOSS_CODES[self.loss], self.loss_scale, _ptr(R), _ptr(P), _ptr(val), _ptr(g),
                                   _ptr(H), _ptr(t))
        if rc != 0:
            raise SolverError(f"C evaluation failed ({error_name(rc)})")
        return float(val[0]), g, H, t

    def terms(self, point: Motion) -> np.ndarray:
        """Per-point terms t_i (unweighted by the loss).  References: paper eq. 4.18."""
        return self._call(point, False)[3]

    def value(self, point: Motion) -> float:
        """F_n = sum_i rho(t_i).  References: paper eq. 4.18."""
        return self._call(point, False)[0]

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, Riemannian gradient and exact Hessian in basis coordinates (5.10-5.12)."""
        return Evaluation(*self._call(point, True))


@cache
def _solver(m: int):
    """(library, result struct type) of the hot paths solve_c and select_noise_c: cflags() is read once
    per process and number of views (load_library itself is keyed by the flags)."""
    return load_library(m, cflags()), result_type(m)


def solve_c(x, D, mask, initial: Motion, options: NewtonOptions | None = None, loss: str = "trivial",
            loss_scale: float = 1.0, visible=None, estimator: str = "fn") -> NewtonResult:
    """The whole Riemannian Newton iteration (nec_casadi.solvers.newton) in C.

    Same arguments as ``riemannian_newton(NormalizedEpipolarCost(x, D, mask, visible, loss, loss_scale),
    initial, options)`` and the same result type.  The Python side finds this thread's Plan of (x's shape,
    options, loss) (c_marshal.plans: its workspace kept per shape, the options struct per options) and makes
    its compiled call (c_extension: the arrays read in place), else copies the arrays into the workspace and
    wraps the result (the ctypes path), a few microseconds per call.  ``estimator="corrected"``:
    the corrected estimator (:func:`nec_casadi.backends.generated_corrected.solve_c_corrected`).
    References: paper Section 5.
    """
    if estimator != "fn":
        from nec_casadi.backends.generated_corrected import solve_c_corrected

        if estimator != "corrected":
            raise InputError(f"unknown estimator {estimator!r} (use fn or corrected)")
        _check_loss(loss, loss_scale)
        if loss != "trivial":
            raise InputError(f"estimator 'corrected' supports loss 'trivial' only, got {loss!r}")
        return solve_c_corrected(x, D, mask, initial, options, visible=visible)
    if visible is None and type(x) is np.ndarray:  # a plan made before (the key below): its compiled call
        try:
            plan = plans().get((x.shape, options, loss, loss_scale))
        except TypeError:  # an unhashable loss scale (or options): below
            plan = None
        if plan is not None and plan.ext is not None:
            out = plan.ext.run(x, D, mask, initial, None)
            if out is not NotImplemented:
                return out
    x = np.asarray(x, float)
    shape = x.shape
    if len(shape) != 3 or shape[2] != 3 or shape[1] < 2:
        raise InputError(f"x must be (n, m, 3) with m >= 2 views; got {shape}")
    n, m = shape[0], shape[1]
    try:  # this thread's plan of (x's shape, options, loss): workspace, entry point, fixed arguments
        plan = plans().get((shape, options, loss, loss_scale)) or _fn_plan(n, m, options, loss, loss_scale)
    except TypeError:  # an unhashable loss scale (or options): the loss check names it
        _check_loss(loss, loss_scale)
        raise
    ext = plan.ext
    if ext is not None:  # the CPython extension: one compiled call (c_extension)
        vis = None if visible is None else visibility_array(visible, n, m)
        out = ext.run(x, D, mask, initial, vis)
        if out is NotImplemented:  # another dtype, shape or layout: the Python conversion (its InputError)
            load_inputs(plan.ws, x, D, mask, initial, n, m)
            out = ext.loaded(vis)
        return out
    ws = plan.ws
    load_inputs(ws, x, D, mask, initial, n, m)
    res = plan.res_type()
    if visible is None or (vis := visibility_array(visible, n, m)) is None:
        args = (*plan.head, ctypes.addressof(res), plan.tail)
    else:  # unseen observations: not read, zeroed
        _zero_non_finite(ws.X)
        h = plan.head
        args = (*h[:3], _ptr(vis), *h[4:], ctypes.addressof(res), plan.tail)
    rc = plan.entry(*args)
    if rc >= 0 and not math.isfinite(res.value) and _zero_non_finite(ws.X):
        rc = plan.entry(*args)  # a non-finite x: zeroed as an unseen observation (checked only then)
    return read_result(rc, res, plan.dtype, plan.history)


def _fn_plan(n: int, m: int, options: NewtonOptions | None, loss: str, loss_scale: float) -> Plan:
    """The Plan of solve_c for (n, m, options, loss) in this thread (kept when its workspace is)."""
    opt = c_options(options, loss, loss_scale)  # checks the loss (InputError); the plan keeps it alive
    ws = workspace(n, m, 3 * max(opt.max_iterations, 1))  # this thread's, kept per shape (a large one made per call)
    a_x, a_d, a_w, a_r, a_p, _ = ws.addresses
    entry = _solver(m)[0].nec_newton
    plan = Plan(ws, entry, (n, a_x, a_d, None, a_w, a_r, a_p, ctypes.addressof(opt)), m, opt,
                ext=caller("newton", entry, ws, m, opt))
    return keep_plan(((n, m, 3), options, loss, loss_scale), plan)


def _zero_non_finite(X: np.ndarray) -> bool:
    """Zero the non-finite entries of X in place; True when there were any."""
    if math.isfinite(X.dot(X)) or np.isfinite(X).all():  # the dot: one call (an overflow falls through)
        return False
    X[~np.isfinite(X)] = 0.0
    return True


@dataclass(frozen=True)
class CSelection:
    """The C constraint selection (nec_select_constraints): masks and which points are affected."""

    mask: np.ndarray  # (n, 2m-3) of 0.0 / 1.0, layout of the cost contract
    unobservable: tuple[int, ...]  # points seen twice or more, left out (singular Grammian)
    reduced: tuple[int, ...]  # points using a reduced constraint set
    unseen: tuple[int, ...]  # points seen in fewer than two views (contribute nothing)
    degenerate_configuration: bool  # at least half the points singular: rectilinear-like motion
    status: str = "selected"


def select_c(x, D, motion: Motion, threshold: float = 1e-9, reduce: bool = True,
             visible=None) -> CSelection:
    """Per-point constraint masks at ``motion`` by the C selection (nec_select.c), the one rule.

    A point whose diagonally scaled Grammian (4.14) has reciprocal condition below
    ``threshold`` (or a vanished column) is singular; with ``reduce`` it keeps a greedy
    independent subset of its constraints, consecutive pairs first, else it is left out.
    References: paper eq. 4.14, Comment 1.
    """
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    code = _reduce_code(reduce)
    lib = load_library(m, cflags())
    res = result_type(m)()
    vis = visibility_array(visible, n, m)
    mask = np.zeros((n, 2 * m - 3))
    # the arrays are named so that they outlive the call (a bare temporary's pointer would dangle)
    X, Dc = _points(x), _c(np.asarray(D, float).reshape(m, 9))
    R, P = _c(motion.rotations.reshape(-1)), _c(motion.stacked_translation)
    rc = lib.nec_select_constraints(n, _ptr(X), _ptr(Dc), _ptr(vis), _ptr(R), _ptr(P), float(threshold), code,
                                    _ptr(mask), ctypes.byref(res))
    if rc != 0:
        raise SolverError(f"C selection failed ({error_name(rc)})")
    r = np.full(n, m) if vis is None else vis.sum(axis=1)
    kept = mask.sum(axis=1)
    seen = r >= 2
    unobs = np.nonzero(seen & (kept == 0))[0]
    reduced = np.nonzero(seen & (kept > 0) & (kept < 2 * r - 3))[0]
    return CSelection(mask, tuple(map(int, unobs)), tuple(map(int, reduced)), tuple(map(int, np.nonzero(~seen)[0])),
                      bool(res.degenerate_configuration))


def select_noise_c(x, D, motion: Motion, threshold: float, reduce: bool, visible, group, ngroups: int,
                   noise_k: float, sigma2: float, covariance=None) -> tuple:
    """The noise-grounded selection rule in C (nec_select_noise), the mirror of
    :func:`nec_casadi.objective.constraints.select` (which calls it with ``backend="c"``).

    ``group``: None or (n,) visibility-pattern ids; ``sigma2``: NaN to estimate it; ``covariance``:
    None or the motion's (d, d) covariance in the tangent basis (the epipoles' uncertainty, whose
    quadratic forms the C computes: nec_noise_forms).  Returns (mask, rcond, snr, sigma2, noise_k
    used).  References: paper eq. 4.14, Comment 1.
    """
    x = np.asarray(x, float)
    n, m = x.shape[0], x.shape[1]
    lib = _solver(m)[0]
    vis = visibility_array(visible, n, m)
    X, Dc = _points(x), _c(np.asarray(D, float).reshape(m, 9))
    R, P = _c(motion.rotations.reshape(-1)), _c(motion.stacked_translation)
    grp = None if group is None else np.ascontiguousarray(group, dtype=np.int32)
    d = 6 * m - 7
    F = None if covariance is None else _c(np.asarray(covariance, float).reshape(d, d))
    mask, rcond, snr, info = np.zeros((n, 2 * m - 3)), np.zeros(n), np.zeros(n), np.zeros(2)
    rc = lib.nec_select_noise(n, _ptr(X), _ptr(Dc), _ptr(vis), _ptr(grp), max(int(ngroups), 1), _ptr(R), _ptr(P),
                              float(threshold), _reduce_code(reduce), float(noise_k), float(sigma2), _ptr(F),
                              _ptr(mask), _ptr(rcond), _ptr(snr), _ptr(info))
    if rc != 0:
        raise SolverError(f"C selection failed ({error_name(rc)})")
    return mask, rcond, snr, float(info[0]), float(info[1])


def essential_jets_c(m: int, j: int, k: int, motion: Motion, s=None):
    """nec_essential_jets: e (9), J (9 x 6(k-j)) and, with s, H of s^T e (for tests).

    References: paper eq. 4.2, 5.14 (composed for spans k - j >= 3).
    """
    lib = load_library(m, cflags())
    N = 6 * (k - j)
    e, J, H = np.zeros(9), np.zeros(9 * N), np.zeros(N * N)
    sv = None if s is None else _c(s)
    R, P = _c(motion.rotations.reshape(-1)), _c(motion.stacked_translation)
    rc = lib.nec_essential_jets(j, k, _ptr(R), _ptr(P), _ptr(sv), _ptr(e), _ptr(J), _ptr(H))
    if rc != 0:
        raise SolverError(f"nec_essential_jets failed ({error_name(rc)})")
    return e, J.reshape(N, 9).T, (None if s is None else H.reshape(N, N).T)
