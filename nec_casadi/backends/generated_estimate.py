"""The whole two-view estimate in one C call (nec_estimate.c), for ``estimate_motion(backend="c")``.

:func:`estimate_two_view_c` is the C mirror of the clean path of
:func:`nec_casadi.solvers.estimate.estimate_motion` at m = 2 (complete tracks, the trivial loss, no
robust pass; estimator "corrected" or "fn"; any start, metric, options, Grammian threshold and
reduce): initialization, selection, the solves and the re-selection, the cheirality, flat-direction,
pure-rotation and outlier tests of finalize_estimate, each by the C entry the Python path's backend
"c" calls with the same inputs.  It returns the :class:`~nec_casadi.solvers.estimate_result.MotionEstimate`
built from the C numbers with the constructors the Python uses, or None wherever the Python would
raise, note, flip or decide near a threshold (a NEC_EST_* code, :data:`DEFER_CODES`): the caller
then runs the Python from scratch, so every message has one source.  The errors against the truth
are computed here, in Python (geometry.motion_errors).  tests/solvers/test_estimate_c.py
compares the two paths field by field.

References: paper Section 6.1, eq. 4.3-4.4, 4.14, 4.16-4.18, Comment 1, Section 5.
"""

from __future__ import annotations

import ctypes
import math
from functools import cache

import numpy as np

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.c_marshal import address
from nec_casadi.backends.generated_c import c_options
from nec_casadi.backends.generated_corrected import newton_path_code
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.geometry import motion_errors
from nec_casadi.objective.constraints import ConstraintSelection
from nec_casadi.solvers.estimate_result import MotionEstimate, repeated_tracks_note
from nec_casadi.solvers.newton import DEFAULT_OPTIONS, NewtonOptions
from nec_casadi.status import BY_CODE

ENABLED = True  # the hook of solvers.estimate.estimate_motion takes this path (tests switch it off)
ESTIMATOR_CODES = {"corrected": 0, "fn": 1}  # NEC_EST_CORRECTED, NEC_EST_FN of nec_solver.h
DEFER_CODES = {1: "unsupported", 2: "initialization", 3: "selection", 4: "solve", 5: "reselection",
               6: "projection", 7: "cheirality", 8: "flat", 9: "rotation_only", 10: "outliers", 11: "memory"}
FIXED = 64  # NEC_EST_MASK(n): the doubles before the per-point arrays (mask, rcond, snr, terms)
METRICS = ("auto", "pixel", "calibrated")
DEFAULT_NULL_RTOL = DEFAULT_OPTIONS.degenerate_rtol
last_code = 0  # the code of the latest call (0: the C result; tests count the paths taken)


@cache
def _entry(m: int):
    """nec_estimate_two_view of the library for ``m`` views, its signature declared."""
    fn = load_library(m, cflags()).nec_estimate_two_view
    vp = ctypes.c_void_p
    fn.restype = ctypes.c_int
    fn.argtypes = [ctypes.c_int, vp, vp, vp, vp, vp, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_int, vp]
    return fn


@cache
def corrected_path() -> int:
    """The path code of estimate_motion's corrected solve at m = 2: refine_corrected's default path ("chart")
    with corrected_cost.default_start(2) (NEC_START_MEASURED or-ed in for "measured") and its default Newton
    start (NEC_START_FN or-ed in for "fn": newton_path_code)."""
    return newton_path_code("chart", 2)


def supported(tracks: Tracks, initial: Motion | None, metric: str, options, threshold, reduce,
              estimator: str) -> bool:
    """Whether the call is in the C path's scope (the rest of the checks are the C's: defer codes)."""
    return (ENABLED and tracks.m == 2 and estimator in ESTIMATOR_CODES and metric in METRICS
            and (metric != "pixel" or tracks.K is not None)  # else the Python's error, in its order
            and (initial is None or (isinstance(initial, Motion) and initial.views == 2))
            and (options is None or isinstance(options, NewtonOptions))
            and isinstance(reduce, (bool, np.bool_)) and isinstance(threshold, (int, float))
            and not isinstance(threshold, bool))


_BLOCKS: dict = {}  # (metric, K's bytes) -> (D of noise_metric, its address): the same blocks, computed once
BLOCKS_KEPT = 64


def metric_blocks(K: np.ndarray | None, metric: str) -> tuple[np.ndarray, int]:
    """``noise_metric(K, 2, metric)`` (C-contiguous) and its address, kept per (metric, K's values).

    References: paper eq. 4.9.
    """
    key = (metric, None if K is None else K.tobytes())
    hit = _BLOCKS.get(key)
    if hit is None:
        if len(_BLOCKS) >= BLOCKS_KEPT:
            _BLOCKS.clear()
        D = np.ascontiguousarray(noise_metric(K, 2, metric), dtype=float)
        hit = _BLOCKS[key] = (D, D.ctypes.data)
    return hit


def estimate_code(tracks: Tracks, initial: Motion | None, metric: str, options: NewtonOptions | None,
                  threshold: float, reduce: bool, estimator: str) -> tuple[int, np.ndarray, np.ndarray]:
    """(the NEC_EST_* code, the output buffer, x) of one nec_estimate_two_view call (0: the clean case).

    References: paper Section 6.1, eq. 4.3-4.4, 4.18.
    """
    x = tracks.calibrated()  # (n, 2, 3), a fresh C-contiguous copy; NaN where unseen (the C defers)
    n = x.shape[0]
    D = metric_blocks(tracks.K, metric)[1]
    opt = c_options(options, "trivial", 1.0)
    out = np.empty(FIXED + 4 * n)
    R0 = p0 = None
    if initial is not None:
        start = np.concatenate((initial.rotations.reshape(-1), initial.translations.reshape(-1)))
        R0 = address(start)
        p0 = R0 + 72
    code = _entry(2)(n, address(x), D, R0, p0, ctypes.addressof(opt), ESTIMATOR_CODES[estimator], corrected_path(),
                     float(threshold), int(reduce), address(out))
    return code, out, x


def used_metric(tracks: Tracks, metric: str) -> str:
    """The metric ``metric`` stands for: "pixel" or "calibrated" (auto: pixel when K is given)."""
    return "pixel" if (metric == "auto" and tracks.K is not None) or metric == "pixel" else "calibrated"


def estimate_two_view_c(tracks: Tracks, initial: Motion | None, metric: str, options: NewtonOptions | None,
                        threshold: float, reduce: bool, estimator: str):
    """The MotionEstimate of ``estimate_motion(tracks, initial, metric, options=options, backend="c",
    grammian_threshold=threshold, reduce=reduce, estimator=estimator)`` by one C call, or None (the
    Python path runs: out of scope, or a defer code).

    References: paper Section 6.1, eq. 4.3-4.4, 4.14, 4.18, Section 5.
    """
    global last_code
    if not supported(tracks, initial, metric, options, threshold, reduce, estimator):
        last_code = -1
        return None
    code, out, x = estimate_code(tracks, initial, metric, options, threshold, reduce, estimator)
    last_code = code
    if code != 0:
        return None
    n = tracks.n
    v = out[:FIXED].tolist()  # the scalars as Python floats, in one call
    per = out[FIXED:].reshape(4, n)  # mask, rcond, snr, terms
    status = BY_CODE[int(v[61])]
    if status.converged and repeated_tracks_note(tracks, x, v[24], per[0], used_metric(tracks, metric), "trivial",
                                                 initial is None)[0]:
        last_code = -2  # tracks that repeat one another within the noise: the Python path notes it
        return None
    sigma2, noise_k = v[62], v[63]
    sel = ConstraintSelection(per[0].reshape(n, 1), per[1], threshold, (), (), False, (), per[2],
                              math.sqrt(sigma2) if math.isfinite(sigma2) else float("nan"), noise_k)
    motion = Motion.trusted(out[12:21].reshape(1, 3, 3), out[21:24].reshape(1, 3))
    errors = None
    if tracks.truth is not None:
        errors = motion_errors(motion.rotations, motion.translations, tracks.truth.rotations,
                               tracks.truth.translations)
    return MotionEstimate(
        motion=motion, initial=Motion.trusted(out[0:9].reshape(1, 3, 3), out[9:12].reshape(1, 3)),
        objective=v[24], iterations=int(v[60]), status=str(status), converged=status.converged,
        gradient_norm=math.sqrt(out[25:30].dot(out[25:30])), hessian=out[30:55].reshape(5, 5),
        hessian_eigenvalues=out[55:60], selection=sel, degenerate=False, degenerate_directions=(),
        metric=used_metric(tracks, metric), loss="trivial", terms=per[3], errors=errors, notes=(),
        null_rtol=DEFAULT_NULL_RTOL if options is None else options.degenerate_rtol, estimator=estimator,
    )
