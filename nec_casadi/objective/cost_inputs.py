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

import math

import numpy as np

from nec_casadi.data.motion import Motion, check_motion
from nec_casadi.errors import InputError

# max |p_ij| at an evaluation point: F_n is invariant to the scale of P, but its products of P overflowed
# (or underflowed) to NaN beyond about 1e150 (below 1e-150); zero has no direction
TRANSLATION_RANGE = (1e-100, 1e100)


def check_cost_inputs(x, D, mask, visible=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x (n, m, 3), D (m, 3, 3), mask (n, 2m-3)) as float arrays, or InputError naming the argument:
    x of shape (n, m, 3) with n >= 1 and m >= 2; D of m 3 x 3 blocks, finite; mask of shape (n, 2m-3),
    finite; visible None or of shape (n, m); x finite where a view sees a point (anything where it does not)."""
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
    bad = ~np.isfinite(x).all(axis=2)
    if visible is not None:
        bad &= np.asarray(visible, bool)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise InputError(f"x has NaN or infinite entries where a view sees the point (point {i + 1}, view {j + 1})")
    return x, D.reshape(m, 3, 3), mask


def check_point(point, m: int) -> Motion:
    """``point`` if it is a Motion of ``m`` views, else InputError (the cost's number of views)."""
    check_motion(point, m, "the motion the cost is evaluated at", "the cost")
    p = point.translations.ravel().tolist()  # plain floats: under a microsecond (numpy's calls: 2 us)
    if not (TRANSLATION_RANGE[0] <= max(map(abs, p)) <= TRANSLATION_RANGE[1] and math.isfinite(sum(p))):
        raise InputError(f"the cost is evaluated at a motion whose translation {_translation_problem(p)}")
    return point


def _translation_problem(p: list[float]) -> str:
    """What is wrong with the stacked translation ``p`` that :func:`check_point` refused."""
    if not math.isfinite(sum(p)):
        return "has NaN or infinite entries"
    big = max(map(abs, p))
    if big == 0.0:
        return "is zero (no direction)"
    return f"has max |p| = {big:g}, outside [{TRANSLATION_RANGE[0]:g}, {TRANSLATION_RANGE[1]:g}] (normalize it)"


def _floats(a, name: str) -> np.ndarray:
    try:
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of numbers") from None
