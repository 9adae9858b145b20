"""Camera calibration from chessboard images by Zhang's method (Section 7.1.6).

OpenCV's ``findChessboardCorners`` (refined by ``cornerSubPix``) and
``calibrateCamera`` with the distortion model (k1, k2, p1, p2, k3).  The result
is the calibration JSON read by ``nec track`` / ``nec run``:
``{"K": 3x3, "dist": [...], "rms_px": ..., "image_size": [w, h], "images_used": ...}``.

References: paper Section 7.1.6 (Zhang's technique, its reference [21]); eq. 2.7 (K).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nec_casadi.data.tracks import check_K
from nec_casadi.errors import CalibrationError, InputError


@dataclass(frozen=True)
class Calibration:
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    images_used: tuple[str, ...]
    status: str = "ok"

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(), "dist": self.dist.tolist(), "rms_px": self.rms_px,
            "image_size": list(self.image_size), "images_used": list(self.images_used),
        }


def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6) inner corners."""
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--board must look like 9x6 (inner corners), got {text!r}") from None
    if a < 2 or b < 2:
        raise InputError(f"--board needs at least 2x2 inner corners, got {text!r}")
    return a, b


def find_board(path: Path, board: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """Sub-pixel chessboard corners of one image and its size (w, h)."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    if img is None:
        raise InputError(f"cannot read image {path}")
    ok, corners = cv2.findChessboardCorners(img, board)
    if not ok:
        raise InputError(f"no {board[0]}x{board[1]} chessboard corners found in {path}")
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    corners = cv2.cornerSubPix(img, corners, (11, 11), (-1, -1), crit)
    return corners.reshape(-1, 2), (img.shape[1], img.shape[0])


def calibrate(paths, board=(9, 6), square: float = 0.025, fix_aspect: bool = False,
              skip_failures: bool = False) -> Calibration:
    """Zhang calibration with distortion from chessboard images.

    Images of different sizes or without a board raise :class:`InputError`
    naming the image (with ``skip_failures`` an image without a board is skipped).
    """
    paths = [Path(p) for p in paths]
    if len(paths) < 3:
        raise InputError(f"calibration needs at least 3 chessboard images (got {len(paths)})")
    if not square > 0:
        raise InputError("--square must be positive")
    grid = np.zeros((board[0] * board[1], 3), np.float32)
    grid[:, :2] = np.mgrid[0: board[0], 0: board[1]].T.reshape(-1, 2) * square
    obj, img_pts, used, size = [], [], [], None
    for p in paths:
        try:
            c, s = find_board(p, board)
        except InputError:
            if skip_failures and p.is_file():
                continue
            raise
        if size is None:
            size = s
        elif s != size:
            raise InputError(f"image {p} is {s[0]}x{s[1]}, but the first image is {size[0]}x{size[1]}")
        obj.append(grid)
        img_pts.append(c.astype(np.float32))
        used.append(p.name)
    if len(used) < 3:
        raise InputError(f"chessboard found in only {len(used)} image(s); need at least 3")
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img_pts, size, np.eye(3), None, flags=flags)
    if not np.isfinite(rms):
        raise CalibrationError("calibration did not converge")
    return Calibration(check_K(K), np.asarray(dist, float).ravel(), float(rms), size, tuple(used))


def load_calibration(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, dist) from a calibration JSON (or a tracks JSON with "K"); K may be one per view."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"cannot read calibration {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(obj, dict) or obj.get("K") is None:
        raise InputError(f"{path}: expected an object with 'K'")
    try:
        K = np.asarray(obj["K"], float)
    except (TypeError, ValueError):
        raise InputError(f"{path}: 'K' must be a 3x3 matrix") from None
    if K.shape == (3, 3):
        K = check_K(K, f"K of {path}")
    elif K.ndim == 3 and K.shape[1:] == (3, 3):
        K = np.array([check_K(k, f"K {j} of {path}") for j, k in enumerate(K)])
    else:
        raise InputError(f"{path}: 'K' must be 3x3 or a list of 3x3 matrices")
    dist = obj.get("dist")
    if dist is not None:
        try:
            dist = np.asarray(dist, float).ravel()
        except (TypeError, ValueError):
            raise InputError(f"{path}: 'dist' must be a list of numbers") from None
        if dist.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(dist)):
            raise InputError(f"{path}: 'dist' must have 4, 5, 8, 12 or 14 finite coefficients")
    return K, dist


def parse_K(text: str) -> np.ndarray:
    """'fx,fy,cx,cy' -> K."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--K must be fx,fy,cx,cy, got {text!r}") from None
    return check_K(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), "--K")


def read_opencv_intrinsics(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """camera_matrix and distortion_coefficients of an OpenCV YAML file."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise InputError(f"cannot read {path}")
    K = fs.getNode("camera_matrix").mat()
    d = fs.getNode("distortion_coefficients").mat()
    fs.release()
    if K is None:
        raise InputError(f"{path}: no camera_matrix")
    return np.asarray(K, float), np.asarray(d, float).ravel()
