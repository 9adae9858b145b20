"""The CPython extension of the C Newton calls: one compiled call in place of the ctypes path.

``generated_c.solve_c`` and ``generated_corrected._newton`` make one :func:`caller` per Plan
(c_marshal.Plan: per thread, shape and options): a ``nec_c_extension.Caller`` holding the entry
point's address in the already loaded solver library (``ctypes.cast(fn, c_void_p).value``), the
workspace's addresses, the options struct's and the offsets of nec_result's fields (the ctypes mirror
c_abi.result_type).  ``Caller.run(x, D, mask, initial[, visible])`` checks the arrays (read in place),
calls with the GIL released and builds the NewtonResult (and Projection) in C; it returns
NotImplemented for inputs that need the Python conversion (another dtype, shape or layout), which
then loads the workspace (raising the one-line InputError as before) and calls ``Caller.loaded``.

The extension (backends/c_extension.c) is compiled at first use by c_build.build_extension against
this Python's and numpy's headers and cached.  It is not used, silently (the reason logged at debug
level, :func:`extension_status`), when env ``NEC_EXTENSION=0`` (read when a Plan is made), when
Python.h is missing or when the build fails: the ctypes path is then the one used, as it is the
reference the extension is tested against bit for bit (tests/backends/test_c_extension.py).

References: codegen/templates/nec_solver.h (the entry points), docs/codegen.md ("The CPython
extension"), paper Section 5.
"""

from __future__ import annotations

import ctypes
import dataclasses
import importlib.util
import logging
import os
from dataclasses import dataclass
from functools import cache

from nec_casadi.backends.c_abi import result_type
from nec_casadi.backends.c_build import EXTENSION_NAME, build_extension, cflags
from nec_casadi.backends.c_marshal import Workspace, raise_error
from nec_casadi.data.motion import Motion
from nec_casadi.errors import SolverError
from nec_casadi.solvers.newton import NewtonResult
from nec_casadi.status import BY_CODE

LOG = logging.getLogger(__name__)
KINDS = {"newton": 0, "path": 1, "terms": 2}  # nec_newton, nec_corrected_newton_path, nec_corrected_newton_terms
LAYOUT_FIELDS = ("R", "p", "value", "gradient", "hessian", "iterations", "status", "history_length", "message",
                 "eigen_valid", "eigenvalues", "eigenvectors")  # the Caller's order (c_extension.c, O_*)
MOTION_FIELDS = ("rotations", "translations")
RESULT_FIELDS = ("motion", "value", "gradient", "hessian", "iterations", "status", "history", "eigen")
PROJECTION_FIELDS = ("points", "terms", "iterations", "converged", "stuck", "chart")


@dataclass(frozen=True)
class ExtensionStatus:
    """Which path the C Newton calls take and why: ``path`` "extension" or "ctypes"."""

    path: str
    reason: str
    status: str = "checked"

    @property
    def used(self) -> bool:
        return self.path == "extension"


def _fields_match(cls, names: tuple[str, ...], post_init_ok: bool = False) -> bool:
    """The dataclass ``cls`` has exactly these fields in this order and no __post_init__ (which the
    extension's object.__new__ + attribute setting skips; Motion's is skipped as Motion.trusted does)."""
    return tuple(f.name for f in dataclasses.fields(cls)) == names and (
        post_init_ok or not hasattr(cls, "__post_init__"))


def _configure(module) -> None:
    """Give the module the result classes, their field order, the statuses and the error callable."""
    from nec_casadi.solvers.corrected_kkt import Projection

    for cls, names in ((Motion, MOTION_FIELDS), (NewtonResult, RESULT_FIELDS), (Projection, PROJECTION_FIELDS)):
        if not _fields_match(cls, names, cls is Motion):
            raise SolverError(f"{cls.__name__}'s fields changed: update c_extension.py and c_extension.c")
    if sorted(BY_CODE) != list(range(len(BY_CODE))):
        raise SolverError("the C status codes are not 0..k: update c_extension.c")
    chart = {f.name: f.default for f in dataclasses.fields(Projection)}["chart"]
    module.configure(Motion, MOTION_FIELDS, NewtonResult, RESULT_FIELDS, Projection, PROJECTION_FIELDS, chart,
                     tuple(BY_CODE[i] for i in range(len(BY_CODE))), raise_error)


def load_extension() -> tuple[object | None, str]:
    """(the configured module, its path) or (None, why not): built (cached on disk) and imported."""
    try:
        path = build_extension(cflags())
        spec = importlib.util.spec_from_file_location(EXTENSION_NAME, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        _configure(module)
    except (SolverError, OSError, ImportError) as exc:
        reason = f"the CPython extension is not available ({exc}); the ctypes path is used"
        LOG.debug(reason)
        return None, reason
    return module, f"the CPython extension {path}"


@cache
def _load() -> tuple[object | None, str]:
    """:func:`load_extension` once per process."""
    return load_extension()


def _disabled() -> bool:
    """env NEC_EXTENSION=0: the ctypes path for the Plans made from now on."""
    return os.environ.get("NEC_EXTENSION", "1").strip() == "0"


def extension_status() -> ExtensionStatus:
    """Which path a Plan made now takes (env NEC_EXTENSION=0: ctypes) and why; builds the extension on
    first use."""
    if _disabled():
        return ExtensionStatus("ctypes", "NEC_EXTENSION=0")
    module, reason = _load()
    return ExtensionStatus("extension" if module is not None else "ctypes", reason)


def extension():
    """The configured extension module, or None (NEC_EXTENSION=0, or it could not be built)."""
    if _disabled():
        LOG.debug("NEC_EXTENSION=0: the ctypes path is used")
        return None
    return _load()[0]


@cache
def layout(m: int) -> tuple[int, ...]:
    """The offsets of LAYOUT_FIELDS in nec_result of ``m`` views, then its size (c_abi.result_type)."""
    t = result_type(m)
    return (*(getattr(t, f).offset for f in LAYOUT_FIELDS), ctypes.sizeof(t))


def caller(kind: str, entry, ws: Workspace, m: int, opt, code: int = 0, check_finite: bool = False):
    """A Caller of the ctypes function ``entry`` (``kind``: KINDS) on ``ws`` with the options struct
    ``opt`` (and path ``code``), or None when the extension is not used.  ``check_finite``: run() leaves
    a non-finite x to the Python path (the corrected entries' one-line InputError)."""
    module = extension()
    if module is None:
        return None
    address = ctypes.cast(entry, ctypes.c_void_p).value
    end = ws.addresses[5] + 8 * ws.history.shape[0]
    n = ws.x.shape[0]
    return module.Caller(KINDS[kind], address, n, m, code, int(check_finite), ctypes.addressof(opt),
                         (*ws.addresses, end), layout(m), (ws.buf, opt, entry))
