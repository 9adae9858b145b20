"""The inputs of the one F_n cost contract, checked once for both backends.

:class:`nec_casadi.backends.casadi_vm.NormalizedEpipolarCost` and
:class:`nec_casadi.backends.generated_c.CNormalizedEpipolarCost` take the same data (x, D, mask, visible)
and are evaluated at a :class:`~nec_casadi.data.motion.Motion` of the same number of views.  A wrong shape
reached casadi's ``Function::call`` (a RuntimeError), numpy's reshape (a ValueError) or, in C, memory past
the end of the arrays (a motion of other views than the cost's: a NaN or a plain wrong number); each is an
:class:`~nec_casadi.errors.InputError` naming the argument instead.

References: paper eq. 4.4 (the constraint set, 2m - 3 per point), 4.18.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError


def check_cost_inputs(x, D, mask, visible=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x (n, m, 3), D (m, 3, 3), mask (n, 2m-3)) as float arrays, or InputError naming the argument:
    x of shape (n, m, 3) with n >= 1 and m >= 2; D of m 3 x 3 blocks, finite; mask of shape (n, 2m-3),
    finite; visible None or of shape (n, m).  (x may hold anything where a view does not see a point.)"""
    x = _floats(x, "x")
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[0] < 1 or x.shape[1] < 2:
        raise InputError(f"x must be (n, m, 3) calibrated points with n >= 1 and m >= 2 views; got shape {x.shape}")
    n, m = x.shape[:2]
    D = _floats(D, "D")
    if D.size != 9 * m or not np.all(np.isfinite(D)):
        raise InputError(f"D must be {m} finite 3 x 3 metric blocks (one per view); got shape {D.shape}")
    mask = _floats(mask, "mask")
    if mask.shape != (n, 2 * m - 3) or not np.all(np.isfinite(mask)):
        raise InputError(f"mask must be finite of shape ({n}, {2 * m - 3}) (2m - 3 constraints per point, (4.4)); "
                         f"got shape {mask.shape}")
    if visible is not None and np.shape(visible) != (n, m):
        raise InputError(f"visible must be None or of shape ({n}, {m}); got shape {np.shape(visible)}")
    return x, D.reshape(m, 3, 3), mask


def check_point(point, m: int) -> Motion:
    """``point`` if it is a Motion of ``m`` views, else InputError (the cost's number of views)."""
    if not isinstance(point, Motion):
        raise InputError(f"the cost is evaluated at a Motion, got {type(point).__name__}")
    if point.views != m:
        raise InputError(f"the cost has {m} views; the motion has {point.views}")
    return point


def _floats(a, name: str) -> np.ndarray:
    try:
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of numbers") from None
