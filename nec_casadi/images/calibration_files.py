"""The camera of ``--calib FILE``: the project's calibration JSON or OpenCV's YAML / XML.

A file named ``*.yml``, ``*.yaml`` or ``*.xml`` is read as OpenCV writes it
(``cv2.FileStorage``: ``camera_matrix`` and, optionally,
``distortion_coefficients``, as in ``calibrate_camera`` / ``stereo_calib``
output, e.g. the shared ``left_intrinsics.yml``); any other name as the JSON of
``nec calibrate`` (:func:`nec_casadi.images.calibration.load_calibration`).
Every problem is an :class:`~nec_casadi.errors.InputError` naming the file.

References: paper Section 7.1.6 (calibration), eq. 2.7 (K).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nec_casadi.data.tracks import check_K
from nec_casadi.errors import InputError
from nec_casadi.images.calibration import load_calibration, read_opencv_intrinsics
from nec_casadi.images.features import opencv_quiet

OPENCV_SUFFIXES = (".yml", ".yaml", ".xml")
DIST_SIZES = (4, 5, 8, 12, 14)  # the lengths of OpenCV's distortion models


def load_camera(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, dist or None) of a calibration file, JSON or OpenCV YAML / XML by its suffix."""
    path = Path(path)
    if path.suffix.lower() not in OPENCV_SUFFIXES:
        return load_calibration(path)
    if not path.is_file():
        raise InputError(f"cannot read calibration {path}: no such file")
    try:
        with opencv_quiet():  # no OpenCV lines on stderr
            K, dist = read_opencv_intrinsics(path)
    except (cv2.error, SystemError):
        raise InputError(f"{path}: not a readable OpenCV {path.suffix[1:].upper()} file") from None
    if K.shape != (3, 3):
        raise InputError(f"{path}: camera_matrix must be 3x3, got {'x'.join(map(str, K.shape))}")
    K = check_K(K, f"camera_matrix of {path}")
    if dist.size == 1 and np.isnan(dist[0]):  # no distortion_coefficients node
        return K, None
    if dist.size not in DIST_SIZES or not np.all(np.isfinite(dist)):
        raise InputError(f"{path}: distortion_coefficients must have 4, 5, 8, 12 or 14 finite values")
    return K, dist
