"""Harris corners with Gaussian smoothing (Section 7.1.1), vectorized.

C(x) = det(M) - k trace(M)^2 with M the Gaussian-smoothed structure tensor
[[Ix^2, IxIy], [IxIy, Iy^2]] and k = 0.04; corners are local maxima of C above
a fraction of its maximum, at least ``min_distance`` px apart, refined to
sub-pixel accuracy by a quadratic fit of C around each maximum.

References: paper eq. 7.1, Section 7.1.1.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nec_casadi.errors import InputError


@dataclass(frozen=True)
class HarrisOptions:
    k: float = 0.04
    sigma: float = 1.5  # Gaussian smoothing of the structure tensor (px)
    derivative_sigma: float = 0.7  # pre-smoothing before the derivatives (px)
    relative_threshold: float = 0.001  # C > threshold * max C
    min_distance: int = 3  # non-maximum suppression radius (px)
    max_corners: int = 1500
    border: int = 8  # no corners closer to the border (the correlation half-window + 1)


@contextmanager
def opencv_quiet():
    """OpenCV's log silenced inside (a truncated image or a bad YAML file makes it print lines of its own on
    stderr, beside our one-line error); the level before restored after."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(level)


def read_image_gray(path: Path) -> np.ndarray:
    """The 8-bit grey image of ``path``; InputError naming the file if it is not a readable image."""
    with opencv_quiet():
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    if img is None:
        raise InputError(f"cannot read image {path}")
    return img


def read_gray(path: str | Path) -> np.ndarray:
    """An image as float32 grey levels in [0, 255]; InputError naming the file if unreadable."""
    return read_image_gray(Path(path)).astype(np.float32)


def harris_response(img: np.ndarray, opt: HarrisOptions = HarrisOptions()) -> np.ndarray:
    """C(x) of (7.1) at every pixel."""
    g = cv2.GaussianBlur(img, (0, 0), opt.derivative_sigma) if opt.derivative_sigma > 0 else img
    Ix = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    Iy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    Sxx = cv2.GaussianBlur(Ix * Ix, (0, 0), opt.sigma)
    Syy = cv2.GaussianBlur(Iy * Iy, (0, 0), opt.sigma)
    Sxy = cv2.GaussianBlur(Ix * Iy, (0, 0), opt.sigma)
    return Sxx * Syy - Sxy * Sxy - opt.k * (Sxx + Syy) ** 2


def harris_corners(img: np.ndarray, opt: HarrisOptions = HarrisOptions(), name: str = "image") -> np.ndarray:
    """Corner positions (N, 2) as (u, v) = (column, row), strongest first."""
    C = harris_response(img, opt)
    size = 2 * opt.min_distance + 1
    dil = cv2.dilate(C, np.ones((size, size), np.uint8))
    cmax = float(C.max())
    if not cmax > 0:
        raise InputError(f"no corners found in {name} (flat image)")
    peak = (C == dil) & (C > opt.relative_threshold * cmax)
    b = opt.border
    peak[:b] = peak[-b:] = False
    peak[:, :b] = peak[:, -b:] = False
    rows, cols = np.nonzero(peak)
    if rows.size == 0:
        raise InputError(f"no corners found in {name}")
    order = np.argsort(-C[rows, cols])[: opt.max_corners]
    rows, cols = rows[order], cols[order]
    du = _quadratic_offset(C[rows, cols - 1], C[rows, cols], C[rows, cols + 1])
    dv = _quadratic_offset(C[rows - 1, cols], C[rows, cols], C[rows + 1, cols])
    return np.stack([cols + du, rows + dv], axis=1).astype(float)


def _quadratic_offset(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Vertex of the parabola through (-1, a), (0, b), (1, c), clipped to [-0.5, 0.5]."""
    den = a - 2 * b + c
    off = np.where(np.abs(den) > 1e-12, 0.5 * (a - c) / np.where(den == 0, 1, den), 0.0)
    return np.clip(off, -0.5, 0.5)
