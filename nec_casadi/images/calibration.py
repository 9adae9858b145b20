"""Camera calibration from chessboard images by Zhang's method (Section 7.1.6).

OpenCV's ``findChessboardCorners`` (refined by ``cornerSubPix``) and
``calibrateCamera`` with the distortion model (k1, k2, p1, p2, k3).  The result
is the calibration JSON read by ``nec track`` / ``nec run``:
``{"K": 3x3, "dist": [...], "rms_px": ..., "image_size": [w, h], "images_used": ...}``.

References: paper Section 7.1.6 (Zhang's technique, its reference [21]); eq. 2.7 (K).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nec_casadi.data.tracks import check_K, numbers, parse_json, path_argument, read_text_file
from nec_casadi.errors import CalibrationError, InputError
from nec_casadi.images.features import read_image_gray


@dataclass(frozen=True)
class Calibration:
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    images_used: tuple[str, ...]
    status: str = "ok"  # "ok", or "weak" when the views do not constrain the intrinsics well
    warnings: tuple[str, ...] = ()
    std_intrinsics: tuple[float, ...] = ()  # fx, fy, cx, cy std (px) from OpenCV

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(), "dist": self.dist.tolist(), "rms_px": self.rms_px,
            "image_size": list(self.image_size), "images_used": list(self.images_used),
            "status": self.status, "warnings": list(self.warnings),
            "std_intrinsics_px": list(self.std_intrinsics),
        }


SAME_POSE_PX = 0.05  # two boards whose corners agree to this are one view
MIN_TILT_DEG = 5.0  # board normals must spread at least this much (Zhang: non-parallel planes)
MAX_REL_STD = 0.05  # a focal length with a larger relative std is "poorly constrained"


def distinct_views(img_pts: list[np.ndarray], names: list[str]) -> list[int]:
    """Indices of the board detections that differ from every earlier one; a CalibrationError
    when fewer than 3 remain (e.g. one image given three times)."""
    keep: list[int] = []
    same = []
    for i, c in enumerate(img_pts):
        dup = next((k for k in keep if np.max(np.abs(img_pts[k] - c)) < SAME_POSE_PX), None)
        if dup is None:
            keep.append(i)
        else:
            same.append(f"{names[i]} = {names[dup]}")
    if len(keep) < 3:
        raise CalibrationError(f"only {len(keep)} distinct board view(s) ({'; '.join(same)}): Zhang's method "
                               "needs at least 3 different board poses to determine K")
    return keep


def pose_warnings(rvecs, std: np.ndarray, K: np.ndarray) -> list[str]:
    """Warnings when the board poses do not constrain the intrinsics (near-parallel boards,
    large predicted standard deviations of the focal lengths)."""
    normals = np.array([cv2.Rodrigues(np.asarray(r, float))[0][:, 2] for r in rvecs])
    cosines = np.clip(np.abs(normals @ normals.T), -1.0, 1.0)
    spread = float(np.degrees(np.arccos(np.min(cosines))))
    out = []
    if spread < MIN_TILT_DEG:
        out.append(f"the board normals differ by at most {spread:.2f} deg: near-identical board poses do "
                   "not constrain the intrinsics (tilt the board between images)")
    rel = [std[0] / K[0, 0], std[1] / K[1, 1]] if std.size >= 2 else []
    if rel and (not np.all(np.isfinite(rel)) or max(rel) > MAX_REL_STD):
        out.append(f"focal length poorly constrained: predicted std fx {std[0]:.3g} px, fy {std[1]:.3g} px "
                   f"({100 * max(rel):.1f}% of f)")
    return out


SQUARE_RANGE = (1e-6, 1e6)  # the board's square size: float32 grids (OpenCV's) hold it to 7 digits


def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6) inner corners."""
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--board must look like 9x6 (inner corners), got {text!r}") from None
    if a < 3 or b < 3:  # OpenCV's findChessboardCorners: "should have bigger than 2"
        raise InputError(f"--board needs at least 3x3 inner corners, got {text!r}")
    return a, b


def find_board(path: Path, board: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """Sub-pixel chessboard corners of one image and its size (w, h)."""
    img = read_image_gray(path)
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
    if not SQUARE_RANGE[0] <= square <= SQUARE_RANGE[1]:
        raise InputError(f"--square must be a size in [{SQUARE_RANGE[0]:g}, {SQUARE_RANGE[1]:g}] (got {square:g})")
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
    keep = distinct_views(img_pts, used)
    obj, img_pts, used = [obj[i] for i in keep], [img_pts[i] for i in keep], [used[i] for i in keep]
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect else 0
    rms, K, dist, rvecs, _, std, _, _ = cv2.calibrateCameraExtended(obj, img_pts, size, np.eye(3), None,
                                                                    flags=flags)
    if not np.isfinite(rms) or not np.all(np.isfinite(K)):
        raise CalibrationError("calibration did not converge")
    std = np.asarray(std, float).ravel()[:4]
    warnings = tuple(pose_warnings(rvecs, std, K))
    try:
        K = check_K(K, "the calibrated K")
    except CalibrationError as exc:
        raise CalibrationError(f"{exc}: " + ("; ".join(warnings) or "the board views do not constrain the intrinsics (near-parallel boards: tilt the board between images)")) from None
    return Calibration(K, np.asarray(dist, float).ravel(), float(rms), size, tuple(used),
                       "weak" if warnings else "ok", warnings, tuple(float(v) for v in std))


def load_calibration(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, dist) from a calibration JSON (or a tracks JSON with "K"); K may be one per view."""
    path = path_argument(path, "the calibration file")
    obj = parse_json(read_text_file(path), str(path))
    if not isinstance(obj, dict) or obj.get("K") is None:
        raise InputError(f"{path}: expected an object with 'K'")
    depth, probe = 0, obj["K"]
    while isinstance(probe, list) and probe:
        probe, depth = probe[0], depth + 1
    K = numbers(obj["K"], (3, 3) if depth == 2 else (-1, 3, 3), f"{path}: K")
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
