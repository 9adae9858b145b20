"""The linear initialization in the generated C (nec_initialize.c), for complete tracks.

:func:`initialize_c` is the C mirror of
:func:`nec_casadi.solvers.initialization.linear_initialization` (``check_translation=True``):
the normalized 8-point estimate per consecutive pair, its decomposition by positive depths,
the baseline rule, the median-ratio scales and the unit stacked translation.  It returns None
wherever the Python raises or decides (fewer than 8 tracks, NaN, identical points, rank below
8, no baseline, a tie of the depth counts; also near each of those thresholds): the caller then
runs the Python path, which raises its own error, so the messages have one source.

References: paper Section 6.1 (the 8-point initialization, scales by triangulation).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.data.motion import Motion

# NEC_INIT_* of nec_solver.h (0 is NEC_INIT_OK)
FALLBACK_CODES = {1: "few_points", 2: "non_finite", 3: "identical", 4: "rank", 5: "baseline", 6: "ambiguous",
                  7: "memory"}


def initialize_code(x: np.ndarray) -> tuple[int, Motion | None]:
    """(the NEC_INIT_* code, the motion when the code is 0) of nec_initialize on x (n, m, 3).

    References: paper Section 6.1.
    """
    n, m = x.shape[0], x.shape[1]
    X = np.ascontiguousarray(x, dtype=float)
    out = np.empty(12 * (m - 1))  # R then P: one buffer
    fn = load_library(m, cflags()).nec_initialize
    at = out.ctypes.data
    code = fn(n, X.ctypes.data, at, at + 8 * 9 * (m - 1))
    if code != 0:
        return code, None
    return 0, Motion.trusted(out[: 9 * (m - 1)].reshape(m - 1, 3, 3), out[9 * (m - 1):].reshape(m - 1, 3))


def initialize_c(x: np.ndarray) -> Motion | None:
    """``linear_initialization(x)`` of complete tracks x (n, m, 3) by the C, or None (run the Python).

    References: paper Section 6.1.
    """
    if x.ndim != 3 or x.shape[2] != 3 or x.shape[1] < 2:
        return None
    return initialize_code(x)[1]
