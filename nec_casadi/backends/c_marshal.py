"""The marshalling of the C Newton's inputs and result (nec_newton, nec_corrected_newton*): the hot path.

:class:`Workspace`: one float64 buffer per thread and shape holding x (n, m, 3), D (m, 3, 3),
mask (n, 2m-3), R0, p0 and the history, its addresses computed once; :func:`load_inputs` copies a
call's inputs into it (shapes checked: one-line InputError).  :func:`newton_result` reads a
``nec_result`` struct with one structured-dtype ``item()`` (:func:`result_dtype`: every field in its
mathematical shape, the arrays views of the struct) into a :class:`NewtonResult` (:func:`read_result`:
the same with the dtype given).  :class:`Plan` (:func:`plans`, :func:`keep_plan`): per thread and caller's
key (shape, options, ...) the workspace, the entry point and its fixed arguments (and the CPython
extension's Caller on them, nec_casadi.backends.c_extension), so that a call makes one dict look-up.  At
m = 2, n = 100 the Python around the C Newton is about 8 us warm on the ctypes path, 1.4 us through the
extension (benchmarks/bench_solve_c_wrapper.py).

References: codegen/templates/nec_solver.h (nec_result), paper Section 5 (the solver's result).
"""

from __future__ import annotations

import ctypes
import math
import threading
from functools import cache

import numpy as np

from nec_casadi.backends.c_abi import result_type
from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError
from nec_casadi.solvers.newton import NewtonResult
from nec_casadi.status import BY_CODE

ERRORS = {-1: "input_error", -2: "calibration_error", -3: "memory_error", -4: "unsupported"}  # C codes (NEC_ERR_*)


def error_name(rc: int) -> str:
    """The name of a C error code (NEC_ERR_*)."""
    return ERRORS.get(rc, f"code {rc}")


class Workspace:
    """The input buffer of nec_newton for n points, m views, hl history doubles, reused by one thread.

    One float64 array holds x (n, m, 3), D (m, 3, 3), mask (n, 2m-3), R0 (m-1, 3, 3), p0 (m-1, 3) and the
    history (hl): the inputs are copied into its views (no allocation, no pointer look-up per call; each
    look-up costs about 1 us) and the history is read into a tuple before the next call.
    """

    __slots__ = ("buf", "x", "X", "D", "mask", "R", "p", "history", "addresses")

    def __init__(self, n: int, m: int, hl: int):
        sizes = workspace_sizes(n, m, hl)
        self.buf = np.zeros(sum(sizes))
        ends = np.cumsum((0, *sizes)).tolist()
        part = [self.buf[a:b] for a, b in zip(ends[:-1], ends[1:])]
        self.X, self.x = part[0], part[0].reshape(n, m, 3)
        self.D, self.mask = part[1].reshape(m, 3, 3), part[2].reshape(n, 2 * m - 3)
        self.R, self.p, self.history = part[3].reshape(m - 1, 3, 3), part[4].reshape(m - 1, 3), part[5]
        at = self.buf.ctypes.data
        self.addresses = tuple(at + 8 * e for e in ends[:-1])  # x, D, mask, R0, p0, history


def workspace_sizes(n: int, m: int, hl: int) -> tuple[int, ...]:
    """The doubles of x, D, mask, R0, p0 and the history in a Workspace."""
    return 3 * m * n, 9 * m, n * (2 * m - 3), 9 * (m - 1), 3 * (m - 1), hl


_LOCAL = threading.local()  # each thread its own workspaces: ctypes releases the GIL during the call
WORKSPACES_PER_THREAD = 8
# larger workspaces (n above about 2800 points at m = 10) are made per call, not kept: the C solve takes
# milliseconds there, and a thread then retains at most WORKSPACES_PER_THREAD x 1 MB
KEPT_WORKSPACE_DOUBLES = 1 << 17


def kept(n: int, m: int, hl: int) -> bool:
    """Whether the Workspace of (n, m, hl) is small enough to be kept between calls."""
    return sum(workspace_sizes(n, m, hl)) <= KEPT_WORKSPACE_DOUBLES


def workspace(n: int, m: int, hl: int) -> Workspace:
    """This thread's Workspace for (n, m, hl), made on first use (at most WORKSPACES_PER_THREAD kept; a
    large one is made anew for every call, see KEPT_WORKSPACE_DOUBLES)."""
    if not kept(n, m, hl):
        return Workspace(n, m, hl)
    spaces = getattr(_LOCAL, "spaces", None)
    if spaces is None:
        spaces = _LOCAL.spaces = {}
    ws = spaces.get((n, m, hl))
    if ws is None:
        if len(spaces) >= WORKSPACES_PER_THREAD:
            spaces.clear()
            plans().clear()  # a plan holds its workspace: at most WORKSPACES_PER_THREAD kept, in either
        ws = spaces[(n, m, hl)] = Workspace(n, m, hl)
    return ws


def _shaped(a, shape: tuple, n: int, m: int, D, mask) -> np.ndarray:
    """``a`` as float64 of ``shape`` when it holds that many entries; one-line InputError otherwise."""
    a = np.asarray(a, float)
    if a.size != math.prod(shape):
        D, mask = np.asarray(D), np.asarray(mask)
        raise InputError(f"D must be ({m}, 3, 3) and mask ({n}, {2 * m - 3}); got {D.shape} and {mask.shape}")
    return a.reshape(shape)


def load_inputs(ws: Workspace, x: np.ndarray, D, mask, initial: Motion, n: int, m: int) -> None:
    """Copy the inputs of nec_newton (or nec_corrected_newton*, the same layout) into the workspace,
    cast to float64, shapes checked (one-line InputError).  x: (n, m, 3) float64."""
    ws.x[...] = x
    if type(D) is not np.ndarray or D.shape != ws.D.shape:
        D = _shaped(D, ws.D.shape, n, m, D, mask)
    ws.D[...] = D
    if type(mask) is not np.ndarray or mask.shape != ws.mask.shape:
        mask = _shaped(mask, ws.mask.shape, n, m, D, mask)
    ws.mask[...] = mask
    R, p = initial.rotations, initial.translations
    if R.shape != ws.R.shape or p.shape != ws.p.shape:
        raise InputError(f"the initial motion has {R.shape[0]} motions; x has {m} views (needs {m - 1})")
    ws.R[...] = R
    ws.p[...] = p


def address(a: np.ndarray) -> int:
    """The address of a writable C-contiguous array's data: through a ctypes view of its buffer (about
    0.3 us against 1.4 for ``a.ctypes.data``, which an empty or read-only array falls back to)."""
    try:
        return ctypes.addressof(ctypes.c_char.from_buffer(a))
    except (TypeError, ValueError, BufferError):
        return a.ctypes.data


RESULT_FIELDS = ("R", "p", "value", "gradient", "hessian", "iterations", "status", "history_length", "eigen_valid",
                 "eigenvalues", "eigenvectors")


@cache
def result_dtype(m: int) -> np.dtype:
    """A numpy structured dtype over nec_result of ``m`` views (the ctypes struct's offsets and size)
    with the fields of RESULT_FIELDS in their mathematical shapes: R (m-1, 3, 3), p (m-1, 3),
    hessian and eigenvectors (d, d).  ``np.frombuffer(res, result_dtype(m)).item()`` gives every field
    in one call, the arrays as views of the struct's memory."""
    t, d = result_type(m), 6 * m - 7
    shapes = {"R": (m - 1, 3, 3), "p": (m - 1, 3), "gradient": (d,), "hessian": (d, d), "eigenvalues": (d,),
              "eigenvectors": (d, d)}
    formats = [("<f8", shapes[f]) if f in shapes else ("<f8" if f == "value" else "<i4") for f in RESULT_FIELDS]
    return np.dtype({"names": list(RESULT_FIELDS), "formats": formats, "itemsize": ctypes.sizeof(t),
                     "offsets": [getattr(t, f).offset for f in RESULT_FIELDS]})


def newton_result(rc: int, res, m: int, history: np.ndarray) -> NewtonResult:
    """The NewtonResult of a nec_newton call (rc, its result struct, its history buffer).

    R, p, gradient, Hessian and the eigen pair are views of the struct's memory (the struct, made for
    this call, lives as long as they do); the history is copied into a tuple.
    """
    return read_result(rc, res, result_dtype(m), history)


def raise_error(rc: int, message: bytes) -> None:
    """Raise the InputError of a C error code (rc < 0) with the result struct's message."""
    raise InputError(message.decode() or f"C solver error ({error_name(rc)})")


def read_result(rc: int, res, dtype: np.dtype, history) -> NewtonResult:
    """:func:`newton_result` with the struct's dtype (result_dtype(m)) given and the history buffer an
    ndarray or a memoryview of float64 (Plan.history: slicing and tolist() without a numpy view)."""
    if rc < 0:
        raise_error(rc, res.message)
    R, p, value, g, H, iterations, status, k, eigen_valid, lam, Q = np.frombuffer(res, dtype).item()
    h = history[: 3 * k].tolist()
    # a finite value: the motion was evaluated, a non-finite entry would have made it NaN
    if math.isfinite(value) or (np.isfinite(R).all() and np.isfinite(p).all()):
        motion = Motion.trusted(R, p)
    else:
        motion = Motion(R, p)  # raises InputError naming the problem
    # eigen_valid: the Newton's last decomposition is that of this Hessian (no second eigh)
    return NewtonResult(motion, value, g, H, iterations, BY_CODE[status], tuple(zip(*[iter(h)] * 3)),
                        (lam, Q) if eigen_valid else None)


class Plan:
    """What one C Newton entry needs per thread, shape and options, looked up once per call (:func:`plans`).

    ``ws`` this thread's Workspace; ``entry`` the ctypes function; ``head`` its arguments before the
    result struct's address and the history's (x, D, visible=None, mask, R0, p0 and the options struct's
    addresses, fixed for the workspace's life); ``tail`` the history's address; ``res_type`` and
    ``dtype`` the result struct's ctypes type and numpy dtype; ``history`` a memoryview of the
    workspace's history; ``keep`` the objects the addresses point into (the options struct); ``ones``
    None or a vector of ones as long as x (``ws.X.dot(plan.ones)``: one BLAS call to check x finite);
    ``ext`` None or the CPython extension's Caller of this entry on this workspace (c_extension.caller).
    """

    __slots__ = ("ws", "entry", "head", "tail", "res_type", "dtype", "history", "keep", "ones", "ext")

    def __init__(self, ws: Workspace, entry, head: tuple, m: int, keep=None, ones: bool = False, ext=None):
        self.ws, self.entry, self.head, self.tail = ws, entry, head, ws.addresses[5]
        self.res_type, self.dtype = result_type(m), result_dtype(m)
        self.history, self.keep = memoryview(ws.history), keep
        self.ones = np.ones(ws.X.shape[0]) if ones else None
        self.ext = ext


PLANS_PER_THREAD = 16


def plans() -> dict:
    """This thread's plans (key -> Plan, the callers' keys), at most PLANS_PER_THREAD kept, cleared with
    the workspaces (so that the plans hold no workspace beyond :func:`workspace`'s)."""
    found = getattr(_LOCAL, "plans", None)
    if found is None:
        found = _LOCAL.plans = {}
    return found


def swap_plans(found: dict) -> dict:
    """Make ``found`` this thread's plans and return the previous ones (benchmarks and tests that interleave
    plans made with and without the CPython extension, env NEC_EXTENSION being read when a plan is made)."""
    previous = plans()
    _LOCAL.plans = found
    return previous


def keep_plan(key, plan: Plan) -> Plan:
    """``plan`` kept under ``key`` in this thread's plans when its workspace is a kept one (see
    KEPT_WORKSPACE_DOUBLES: a large one is made per call, and so is its plan)."""
    ws = plan.ws
    if kept(ws.x.shape[0], ws.x.shape[1], ws.history.shape[0]):
        found = plans()
        if len(found) >= PLANS_PER_THREAD:
            found.clear()
        found[key] = plan
    return plan
