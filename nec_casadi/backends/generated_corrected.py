"""The corrected estimator in the generated C (nec_corrected.c): its cost and its Newton solve.

:class:`CCorrectedCost` has the interface of
:class:`nec_casadi.solvers.corrected_cost.ConstrainedReducedCost` (the cost contract
``.manifold``, ``.terms``, ``.value``, ``.evaluate`` and ``.project``, ``.last``,
``.constrained_objective``): the reduced constrained objective
f(motion) = sum_i t_i = 4 min_{x~ on (4.4)} sum |x~ - x|^2_D, its exact gradient and
Hessian, evaluated by ``nec_corrected_evaluate``.  :func:`solve_c_corrected` runs the whole
trust-region Newton iteration on it in C (``nec_corrected_newton``), the same steps as
``riemannian_newton(ConstrainedReducedCost(x, D, mask), initial, options)``;
:func:`solve_c_corrected_projected` also returns the projection at its result, the C Newton's own
evaluation there (``nec_corrected_newton_terms``; :meth:`CCorrectedCost.keep` makes ``project``
return it, no evaluation after the solve).  Complete tracks
and the trivial loss only (one-line :class:`~nec_casadi.errors.InputError` otherwise).

References: paper eq. 4.3-4.4, 4.16-4.18; Section 5.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

from nec_casadi.backends.c_abi import CorrectedInfo
from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.c_extension import caller
from nec_casadi.backends.c_marshal import (
    Plan,
    address,
    keep_plan,
    load_inputs,
    plans,
    read_result,
    workspace,
)
from nec_casadi.backends.casadi_vm import Evaluation
from nec_casadi.backends.generated_c import c_options, visibility_array
from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError, SolverError
from nec_casadi.solvers.corrected_cost import CorrectedCost, default_newton_start, default_start
from nec_casadi.solvers.corrected_kkt import Projection
from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.solvers.newton import NewtonOptions, NewtonResult

PATHS = ("chart", "kkt")  # NEC_PATH_CHART, NEC_PATH_KKT of nec_solver.h; the first is the default
START_MEASURED = 2  # NEC_START_MEASURED of nec_solver.h
START_FN = 4  # NEC_START_FN of nec_solver.h: the Newton entries run F_n's Newton first
GAPS = "estimator 'corrected' needs complete tracks (every point in every view); use --estimator fn"
UNSUPPORTED = -4  # NEC_ERR_UNSUPPORTED of nec_solver.h


class GapsUnsupported(SolverError):
    """A point with gaps that the corrected estimator's C cannot evaluate (it must take the KKT path: a
    constraint dropped, or a failed chart check); the caller runs the Python (solvers.corrected)."""


def _path_code(path: str, m: int, start: str | None = None) -> int:
    """NEC_PATH_* of a path name, or-ed with NEC_START_MEASURED for the measured start (``start`` None:
    corrected_cost.default_start(m)); one-line InputError otherwise."""
    if path not in PATHS:
        raise InputError(f"unknown path {path!r} (use {', '.join(PATHS)})")
    return PATHS.index(path) | (START_MEASURED if default_start(m, start) == "measured" else 0)


def newton_path_code(path: str, m: int, start: str | None = None, newton_start: str | None = None) -> int:
    """The path code of the Newton entries: :func:`_path_code` or-ed with NEC_START_FN for the F_n stage
    (``newton_start`` None: corrected_cost.default_newton_start(m)).  References: paper eq. 4.18."""
    return _path_code(path, m, start) | (START_FN if default_newton_start(m, newton_start) == "fn" else 0)


def corrected_library(m: int):
    """The compiled solver for ``m`` views (its corrected entry points declared with the others: c_abi)."""
    return load_library(m, cflags())


def _complete_points(x, visible, finite: bool = True) -> np.ndarray:
    """x as float64 (n, m, 3) of complete tracks; another shape or gaps are an InputError.  ``finite``
    False: the caller checks the entries finite itself (_newton, on its workspace copy)."""
    x, vis = _points(x, visible)
    if vis is not None or (finite and not np.isfinite(x).all()):
        raise InputError(GAPS)
    return x


def _points(x, visible) -> tuple[np.ndarray, np.ndarray | None]:
    """x as float64 (n, m, 3) and the C visibility (n, m) int32, or None for complete tracks."""
    x = np.asarray(x, float)
    if x.ndim != 3 or x.shape[2] != 3:
        raise InputError(f"x must be (n, m, 3); got {x.shape}")
    return x, visibility_array(visible, x.shape[0], x.shape[1])


def _seen_points(x: np.ndarray, vis: np.ndarray) -> np.ndarray:
    """x (n, m, 3) with its unseen observations 0 (the C reads them as such) and the seen ones finite, else the
    InputError of the cost contract."""
    seen = vis.astype(bool)
    if not np.isfinite(x[seen]).all():
        raise InputError("x has NaN or infinite entries where a view sees the point")
    return np.where(seen[:, :, None], x, 0.0)


def _arrays(x, D, mask, visible):
    """x (n, 3m), D (m, 9), mask (n, 2m-3) as contiguous float64 and the visibility (int32 (n, m), or None for
    complete tracks; the unseen observations of x then 0).  ``visible`` None: the finite observations are the
    seen ones, as ConstrainedReducedCost's."""
    x, vis = _points(x, visible)
    if visible is None and not np.isfinite(x).all():
        vis = visibility_array(np.isfinite(x).all(axis=2), x.shape[0], x.shape[1])
    if vis is None:
        x = _complete_points(x, None)
    else:
        x = _seen_points(x, vis)
    n, m = x.shape[0], x.shape[1]
    D, mask = np.asarray(D, float), np.asarray(mask, float)
    if D.size != 9 * m or mask.size != n * (2 * m - 3):
        raise InputError(f"D must be ({m}, 3, 3) and mask ({n}, {2 * m - 3}); got {D.shape} and {mask.shape}")
    return (np.ascontiguousarray(x.reshape(n, 3 * m)), np.ascontiguousarray(D.reshape(m, 9)),
            np.ascontiguousarray(mask.reshape(n, 2 * m - 3)), vis)


def _check_gaps_path(path: str, m: int) -> None:
    """Tracks with gaps take the chart path of more than two views only (nec_i_corrected_input_check); else the
    one-line InputError."""
    if path != "chart" or m == 2:
        where = "at two views" if m == 2 else "on the KKT path"
        raise InputError(GAPS.replace("needs complete tracks", f"{where} needs complete tracks"))


def _raise(rc: int, what: str, message: str = "") -> None:
    """The error of a failed C corrected call: GapsUnsupported for NEC_ERR_UNSUPPORTED, InputError for
    NEC_ERR_INPUT, else SolverError."""
    if rc == UNSUPPORTED:
        raise GapsUnsupported(f"{what}: a point with gaps needs the KKT path, which the C does not have")
    if rc == -1:  # NEC_ERR_INPUT: what the Python checks before did not catch
        raise InputError(message or f"{what}: the C refused its input")
    raise SolverError(message or f"{what} failed (code {rc})")


class CCorrectedCost(CorrectedCost):
    """f(R, P) = 4 min_{x~ on (4.4)} sum |x~ - x|^2_D by the compiled C (the cost contract).

    Same arguments as :class:`nec_casadi.solvers.corrected_cost.ConstrainedReducedCost`.  With gaps
    (``visible`` not all True) only on the chart path, every point with gaps in the chart of its seen views;
    one that must take the KKT path raises :class:`GapsUnsupported`.  ``path``: "chart" (a fully constrained point in the
    chart of its 3D point, nec_chart.c; the others by the KKT path) or "kkt" (every point by the
    fixed-point passes and the KKT system), as ConstrainedReducedCost's.  ``last``: the
    :class:`Projection` of the latest :meth:`evaluate`; ``charted``: which points of the latest
    call used the chart.  ``start``: "triangulated" or "measured" (NEC_START_MEASURED), as
    ConstrainedReducedCost's.  References: paper eq. 4.3-4.4, 4.16.
    """

    def __init__(self, x, D, mask, visible=None, loss: str = "trivial", loss_scale: float = 1.0,
                 path: str = "chart", start: str | None = None):
        if loss != "trivial":
            raise InputError(f"estimator 'corrected' supports loss 'trivial' only, got {loss!r}")
        self.X, self.D, self.mask, self.visible = _arrays(x, D, mask, visible)
        self.n, self.m = self.mask.shape[0], self.D.shape[0]
        self.path = _path_code(path, self.m, start)
        if self.visible is not None:
            _check_gaps_path(path, self.m)
        self._vis = None if self.visible is None else self.visible.ctypes.data
        self.manifold = MotionManifold(self.m)
        self.lib = corrected_library(self.m)
        self._addr = (self.X.ctypes.data, self.D.ctypes.data, self.mask.ctypes.data)  # the arrays are kept
        self.last: Projection | None = None
        self.charted = np.zeros(self.n, bool)
        self._kept: tuple[bytes, Projection] | None = None  # (motion bytes, its projection): see keep()

    def _call(self, point: Motion, derivs: bool):
        d, n, m = 6 * self.m - 7, self.n, self.m
        # one buffer for the motion and every float output: R, P | value, g, H, t, points (one address)
        nin, nout = 12 * (m - 1), 1 + (d + d * d if derivs else 0) + n + 3 * m * n
        buf = np.empty(nin + nout)
        buf[: 9 * (m - 1)] = point.rotations.reshape(-1)
        buf[9 * (m - 1): nin] = point.stacked_translation
        at = ctypes.addressof(ctypes.c_char.from_buffer(buf))
        o_v = at + 8 * nin
        o_g = o_v + 8
        o_t = o_g + (8 * (d + d * d) if derivs else 0)
        o_x = o_t + 8 * n
        info, chart = CorrectedInfo(), np.zeros(n, np.intc)
        rc = self.lib.nec_corrected_evaluate_path(
            n, self._addr[0], self._addr[1], self._vis, self._addr[2], at, at + 8 * 9 * (m - 1), self.path, o_v,
            o_g if derivs else None, o_g + 8 * d if derivs else None, o_t, o_x, ctypes.byref(info),
            chart.ctypes.data)
        if rc != 0:
            _raise(rc, "C corrected evaluation")
        out = buf[nin:]
        g = out[1: 1 + d] if derivs else None
        H = out[1 + d: 1 + d + d * d].reshape(d, d) if derivs else None
        k = 1 + (d + d * d if derivs else 0)
        t, pts = out[k: k + n], out[k + n:].reshape(n, 3 * m)
        self.charted = chart.astype(bool)
        proj = Projection(np.ascontiguousarray(pts.T), t, int(info.iterations), info.stuck == 0, int(info.stuck))
        return out.item(0), g, H, proj

    def project(self, point: Motion) -> Projection:
        """The corrected points and terms at the motion (fixed points of the correction (4.16)).

        The projection given to :meth:`keep` when ``point`` equals its motion bit for bit (the C
        solve's own evaluation there: the same numbers), else evaluated.
        """
        if self._kept is not None and self._kept[0] == _motion_bytes(point):
            return self._kept[1]
        return self._call(point, False)[3]

    def keep(self, point: Motion, projection: Projection) -> None:
        """Remember ``projection`` as the projection at ``point`` (:func:`solve_c_corrected_projected`'s,
        evaluated by the C Newton at the motion it returned) for :meth:`project`."""
        self._kept = (_motion_bytes(point), projection)

    def terms(self, point: Motion) -> np.ndarray:
        return self.project(point).terms

    def value(self, point: Motion) -> float:
        return self._call(point, False)[0]

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, exact gradient (envelope) and exact Hessian (KKT sensitivity) of f."""
        F, g, H, proj = self._call(point, True)
        self.last = proj
        return Evaluation(F, g, H, proj.terms)

    def model_hessian(self, point: Motion) -> np.ndarray | None:
        """The Gauss-Newton model of the Hessian (nec_corrected_model_path; ConstrainedReducedCost.model_hessian)."""
        if self.path & ~START_MEASURED != PATHS.index("chart"):
            return None
        d = 6 * self.m - 7
        R = np.ascontiguousarray(point.rotations.reshape(-1), dtype=float)
        P = np.ascontiguousarray(point.stacked_translation, dtype=float)
        H = np.zeros((d, d))
        rc = self.lib.nec_corrected_model_path(self.n, self.X.ctypes.data, self.D.ctypes.data, self._vis,
                                               self.mask.ctypes.data, R.ctypes.data, P.ctypes.data, self.path,
                                               H.ctypes.data)
        if rc != 0:
            _raise(rc, "C corrected model")
        return H


def _motion_bytes(point: Motion) -> bytes:
    """The motion's rotations and translations as float64 bytes (bit-for-bit identity)."""
    return (np.ascontiguousarray(point.rotations, dtype=float).tobytes()
            + np.ascontiguousarray(point.translations, dtype=float).tobytes())


def _newton(x, D, mask, initial: Motion, options, visible, path: str, projected: bool, start: str | None = None,
            newton_start: str | None = None):
    """One C Newton call: nec_corrected_newton_terms (projected) or nec_corrected_newton_path.

    The inputs go through this thread's workspace of the F_n Newton (c_marshal: the same layout, no
    per-call allocation or pointer look-up), found with the entry point and its fixed arguments in this
    thread's Plan of (look-up, projected, n, m, options, path, start, newton_start): one dict look-up per call
    (the library look-up ``corrected_library`` is part of the key, so replacing it takes effect); the result
    struct is read as the F_n Newton's.  Tracks with gaps: the visibility in place of the plan's NULL, the
    unseen observations zeroed, the ctypes call (the compiled call takes complete tracks); a point with gaps
    off the chart: :class:`GapsUnsupported`.
    """
    vis = None
    if visible is not None or type(x) is not np.ndarray or x.dtype != np.float64 or x.ndim != 3 or x.shape[2] != 3:
        x, vis = _points(x, visible)  # else already what it returns (its checks hold)
        if vis is not None:
            _check_gaps_path(path, x.shape[1])
            x = _seen_points(x, vis)
    n, m = x.shape[0], x.shape[1]
    key = (corrected_library, projected, x.shape, options, path, start, newton_start)  # the look-up: replaceable
    plan = plans().get(key) or _corrected_plan(key, n, m, options, path, start, newton_start, projected)
    ext = plan.ext
    if ext is not None and vis is None:  # the CPython extension: one compiled call (c_extension)
        out = ext.run(x, D, mask, initial)
        if out is NotImplemented:  # another dtype, shape or layout, or a non-finite x: the Python checks
            load_inputs(plan.ws, x, D, mask, initial, n, m)
            _check_finite(plan)
            out = ext.loaded()
        return out if projected else (out, None)
    ws = plan.ws
    load_inputs(ws, x, D, mask, initial, n, m)
    head = plan.head
    if vis is None:
        _check_finite(plan)
    else:
        head = (*head[:3], vis.ctypes.data, *head[4:])
    res = plan.res_type()
    if not projected:
        rc = plan.entry(*head, ctypes.addressof(res), plan.tail)
        if rc == UNSUPPORTED:
            _raise(rc, "C corrected Newton")
        return read_result(rc, res, plan.dtype, plan.history), None
    t, pts, info = np.empty(n), np.empty((n, 3 * m)), CorrectedInfo()
    rc = plan.entry(*head, ctypes.addressof(res), plan.tail, address(t), address(pts), ctypes.byref(info))
    if rc == UNSUPPORTED:
        _raise(rc, "C corrected Newton")
    result = read_result(rc, res, plan.dtype, plan.history)
    return result, Projection(np.ascontiguousarray(pts.T), t, int(info.iterations), info.stuck == 0, int(info.stuck))


def _planned_call(projected: bool, x, D, mask, initial: Motion, options, path: str, start: str | None,
                  newton_start: str | None):
    """The compiled call of a plan made before (:func:`_newton`'s key, complete tracks), or NotImplemented
    (no such plan, no extension, or inputs its Caller does not take as they are: :func:`_newton` then)."""
    if type(x) is not np.ndarray:
        return NotImplemented
    plan = plans().get((corrected_library, projected, x.shape, options, path, start, newton_start))
    if plan is None or plan.ext is None:
        return NotImplemented
    return plan.ext.run(x, D, mask, initial)


def _check_finite(plan: Plan) -> None:
    """The loaded x finite, else the one-line InputError GAPS."""
    X = plan.ws.X  # finite: the sum of its entries is (one BLAS call; an overflow falls through to the full check)
    if not math.isfinite(X.dot(plan.ones)) and not np.isfinite(X).all():
        raise InputError(GAPS)


def _corrected_plan(key: tuple, n: int, m: int, options, path: str, start: str | None, newton_start: str | None,
                    projected: bool) -> Plan:
    """The Plan of :func:`_newton` (nec_corrected_newton_terms when ``projected``, else
    nec_corrected_newton_path) for this thread (kept under ``key`` when its workspace is); with the F_n stage
    the history has room for both stages' rows."""
    code = newton_path_code(path, m, start, newton_start)
    lib = corrected_library(m)
    opt = c_options(options, "trivial", 1.0)
    ws = workspace(n, m, (6 if code & START_FN else 3) * max(opt.max_iterations, 1))
    ax, aD, amask, aR, ap, _ = ws.addresses
    entry = lib.nec_corrected_newton_terms if projected else lib.nec_corrected_newton_path
    ext = caller("terms" if projected else "path", entry, ws, m, opt, code, check_finite=True)
    return keep_plan(key, Plan(ws, entry, (n, ax, aD, None, amask, aR, ap, ctypes.addressof(opt), code), m, opt,
                                ones=True, ext=ext))


def solve_c_corrected(x, D, mask, initial: Motion, options: NewtonOptions | None = None,
                      visible=None, path: str = "chart", start: str | None = None,
                      newton_start: str | None = None) -> NewtonResult:
    """The trust-region Newton on the corrected objective, the whole iteration in C.

    Same arguments and result as ``riemannian_newton(ConstrainedReducedCost(x, D, mask,
    path=path, start=start), initial, options)`` for ``newton_start="given"``; "fn" (the default at
    m = 2, corrected_cost.default_newton_start) runs F_n's Newton from ``initial`` first and the corrected
    Newton from its minimum, as ``refine_corrected(..., newton_start="fn")`` (iterations and history of
    both stages).  References: paper eq. 4.3-4.4, 4.18; Section 5.
    """
    if visible is None:
        out = _planned_call(False, x, D, mask, initial, options, path, start, newton_start)
        if out is not NotImplemented:
            return out
    return _newton(x, D, mask, initial, options, visible, path, False, start, newton_start)[0]


def solve_c_corrected_projected(x, D, mask, initial: Motion, options: NewtonOptions | None = None,
                                visible=None, path: str = "chart", start: str | None = None,
                                newton_start: str | None = None) -> tuple[NewtonResult, Projection]:
    """:func:`solve_c_corrected` and the projection at the motion it returns (nec_corrected_newton_terms).

    The projection (terms, corrected points, iterations, stuck) is the C Newton's own evaluation at
    its result: equal bit for bit to ``CCorrectedCost(x, D, mask, path=path).project(result.motion)``,
    without evaluating again.  References: paper eq. 4.3-4.4, 4.16; Section 5.
    """
    if visible is None:
        out = _planned_call(True, x, D, mask, initial, options, path, start, newton_start)
        if out is not NotImplemented:
            return out
    res, proj = _newton(x, D, mask, initial, options, visible, path, True, start, newton_start)
    return res, proj
