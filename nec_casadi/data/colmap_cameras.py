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

:func:`read_cameras_text` reads ``cameras.txt`` (CAMERA_ID unique, WIDTH and HEIGHT
positive, K of the form 2.7) with the line helpers that the other text files of a model
share (:func:`data_lines`, :func:`parse_fields`, :func:`record_once`: every error names
the file and line).

References: paper eq. 2.7 (K); Section 2 (x = K^-1 x_im, calibrated coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nec_casadi.data.tracks import check_K
from nec_casadi.errors import InputError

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


def data_lines(path: Path):
    """(line number, stripped text) of every line, comments and blank ones included (the callers skip them;
    in images.txt an empty line is an image's empty POINTS2D)."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    return [(i + 1, line.strip()) for i, line in enumerate(text.splitlines())]


def parse_fields(path: Path, lineno: int, tokens: list[str], kinds: str) -> list:
    """Parse tokens by ``kinds`` ('i' int, 'f' float); InputError naming file and line."""
    if len(tokens) < len(kinds):
        raise InputError(f"{path}:{lineno}: expected at least {len(kinds)} fields, got {len(tokens)}")
    out = []
    for tok, kind in zip(tokens, kinds):
        try:
            val = int(tok) if kind == "i" else float(tok)
        except ValueError:
            what = "an integer" if kind == "i" else "a number"
            raise InputError(f"{path}:{lineno}: {tok!r} is not {what}") from None
        if kind == "f" and not np.isfinite(val):
            raise InputError(f"{path}:{lineno}: NaN or infinite value {tok!r}")
        out.append(val)
    return out


def record_once(seen: dict, key, path: Path, lineno: int, what: str) -> None:
    """Record ``key`` as defined on ``lineno``; a second definition is an InputError naming both lines."""
    if key in seen:
        raise InputError(f"{path}:{lineno}: {what} repeats (first on line {seen[key]})")
    seen[key] = lineno


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    """cameras.txt: CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]."""
    cams, seen = {}, {}
    for lineno, line in data_lines(path):
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 4:
            raise InputError(f"{path}:{lineno}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        model = tok[1]
        if model not in MODELS:
            raise InputError(f"{path}:{lineno}: unsupported camera model {model} (supported: "
                             f"{', '.join(MODELS)}; undistort the images with colmap image_undistorter)")
        cid, w, h = parse_fields(path, lineno, [tok[0], tok[2], tok[3]], "iii")
        record_once(seen, cid, path, lineno, f"CAMERA_ID {cid}")
        if w <= 0 or h <= 0:
            raise InputError(f"{path}:{lineno}: WIDTH and HEIGHT must be positive (got {w} x {h})")
        if len(tok) - 4 != MODELS[model]:
            raise InputError(f"{path}:{lineno}: {model} has {MODELS[model]} parameters, got {len(tok) - 4}")
        params = tuple(parse_fields(path, lineno, tok[4:], "f" * MODELS[model]))
        cam = ColmapCamera(cid, model, w, h, params)
        try:
            check_K(cam.K, f"camera {cid}")
        except InputError as exc:
            raise InputError(f"{path}:{lineno}: {exc}") from None
        cams[cid] = cam
    return cams
