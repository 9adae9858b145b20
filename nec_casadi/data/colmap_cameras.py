"""COLMAP camera models: intrinsics K and the inversion of their lens distortion.

The perspective models COLMAP writes for ordinary lenses, with COLMAP's parameter order:

- ``SIMPLE_PINHOLE``: f, cx, cy
- ``PINHOLE``: fx, fy, cx, cy
- ``SIMPLE_RADIAL``: f, cx, cy, k
- ``RADIAL``: f, cx, cy, k1, k2
- ``OPENCV``: fx, fy, cx, cy, k1, k2, p1, p2

Distortion acts on normalized coordinates (x, y) = K^-1 [u, v, 1] of the ideal pinhole,
as in COLMAP's ``colmap/sensor/models.h``: with r2 = x^2 + y^2 and
radial = k1 r2 + k2 r2^2, the distorted point is
(x + x radial + 2 p1 x y + p2 (r2 + 2 x^2), y + y radial + 2 p2 x y + p1 (r2 + 2 y^2)).
SIMPLE_RADIAL and RADIAL are the cases p1 = p2 = 0 (and k2 = 0).  The inverse has no
closed form; it is found by Newton's method on the 2x2 Jacobian, from the distorted
point (as COLMAP's ``IterativeUndistortion``).

References: paper eq. 2.7 (K); Section 2 (x = K^-1 x_im, calibrated coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MODELS: dict[str, int] = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5, "OPENCV": 8}
UNDISTORT_TOL = 1e-12  # normalized units: about 1e-9 px at f = 1000 px
UNDISTORT_MAX_ITERATIONS = 50


@dataclass(frozen=True)
class ColmapCamera:
    """One COLMAP camera: its model name, image size and parameters in COLMAP's order."""

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @property
    def K(self) -> np.ndarray:
        """The pinhole part [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (eq. 2.7, zero skew)."""
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        else:  # PINHOLE, OPENCV
            fx, fy, cx, cy = p[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """(k1, k2, p1, p2) of the common distortion form (zeros for the pinhole models)."""
        p = self.params
        if self.model == "SIMPLE_RADIAL":
            return np.array([p[3], 0.0, 0.0, 0.0])
        if self.model == "RADIAL":
            return np.array([p[3], p[4], 0.0, 0.0])
        if self.model == "OPENCV":
            return np.array(p[4:8], float)
        return np.zeros(4)

    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Ideal normalized coordinates (..., 2) -> distorted normalized coordinates."""
        return distort_normalized(xy, self.distortion)

    def undistort_pixels(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Observed pixels (n, 2) -> ideal pinhole pixels (n, 2) under K, and a converged mask."""
        K = self.K
        xd = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]], axis=1)
        if not np.any(self.distortion):
            return np.asarray(uv, float).copy(), np.ones(len(uv), bool)
        x, ok = undistort_normalized(xd, self.distortion)
        return np.stack([K[0, 0] * x[:, 0] + K[0, 2], K[1, 1] * x[:, 1] + K[1, 2]], axis=1), ok


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The COLMAP/OpenCV distortion map on normalized coordinates (..., 2)."""
    k1, k2, p1, p2 = dist
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = k1 * r2 + k2 * r2 * r2
    dx = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    dy = y * radial + 2.0 * p2 * x * y + p1 * (r2 + 2.0 * y * y)
    return np.stack([x + dx, y + dy], axis=-1)


def distortion_jacobian(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Jacobian (n, 2, 2) of :func:`distort_normalized` at the points xy (n, 2)."""
    k1, k2, p1, p2 = dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = k1 * r2 + k2 * r2 * r2
    drad = 2.0 * k1 + 4.0 * k2 * r2  # d radial / d r2, times 2 d r2 = 2 (x dx + y dy)
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0] = 1.0 + radial + x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    J[:, 0, 1] = x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    J[:, 1, 0] = x * y * drad + 2.0 * p2 * y + 2.0 * p1 * x
    J[:, 1, 1] = 1.0 + radial + y * y * drad + 2.0 * p2 * x + 6.0 * p1 * y
    return J


def undistort_normalized(xd: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve distort(x) = xd for x by Newton's method; returns (x, converged mask).

    A point outside the region where the distortion map is invertible (the Jacobian
    singular, or no convergence in UNDISTORT_MAX_ITERATIONS steps) is reported as not
    converged rather than given a wrong position.
    """
    x = np.array(xd, float)
    done = np.zeros(len(x), bool)
    for _ in range(UNDISTORT_MAX_ITERATIONS):
        r = distort_normalized(x, dist) - xd
        done = np.all(np.abs(r) <= UNDISTORT_TOL * (1.0 + np.abs(xd)), axis=1)
        if np.all(done):
            break
        J = distortion_jacobian(x, dist)
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        safe = np.abs(det) > 1e-12
        det = np.where(safe, det, 1.0)
        step = np.stack([(J[:, 1, 1] * r[:, 0] - J[:, 0, 1] * r[:, 1]) / det,
                         (J[:, 0, 0] * r[:, 1] - J[:, 1, 0] * r[:, 0]) / det], axis=1)
        x = np.where((safe & ~done)[:, None], x - step, x)
    ok = done & np.all(np.isfinite(x), axis=1)
    # the inverse must be the branch of the map around the origin: det J > 0 along it
    J = distortion_jacobian(np.where(np.isfinite(x), x, 0.0), dist)
    ok &= (J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]) > 0
    return x, ok
