"""Ground-truth loaders for the shared real data: Oxford VGG Model House and
Middlebury ``_par.txt`` files, into :class:`nec_casadi.data.tracks.Tracks` with a
``truth`` motion in the project's convention (motion i maps camera frame i to
frame i+1: q_{i+1} = R_i q_i + p_i).

Conventions of the data (see the data README): world-to-camera
x ~ K (R X + t); relative motion R_{k,j} = R_k R_j^T, t_{k,j} = t_k - R_{k,j} t_j.
VGG quirks: P must be scaled so that visible points have positive depth (here
by -1), its RQ factor then has det(R) = -1 (a mirrored world frame, harmless for
relative motions), and K differs per view.

References: paper Section 2 (x = K^-1 x_im, eq. 2.7), Section 7 (ground truth).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, check_K_views, read_json_file
from nec_casadi.errors import InputError

REPO_ROOT = Path(__file__).resolve().parents[2]


def data_dir() -> Path:
    """The shared data folder: ``$NEC_DATA_DIR`` or ``<repo>/../shared/data``."""
    env = os.environ.get("NEC_DATA_DIR")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@dataclass(frozen=True)
class Camera:
    """One view's K (upper triangular, K[2,2] = 1), R and t with x ~ K (R X + t)."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray


def relative_motion(cameras: list[Camera]) -> Motion:
    """Consecutive motions R_i = R_{i+1} R_i^T, p_i = t_{i+1} - R_i t_i (not normalized)."""
    Rs, ps = [], []
    for a, b in zip(cameras[:-1], cameras[1:]):
        R = b.R @ a.R.T
        Rs.append(R)
        ps.append(b.t - R @ a.t)
    return Motion(np.array(Rs), np.array(ps))


def _rq(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """M = K R with K upper triangular (positive diagonal), R orthogonal."""
    Pm = np.flipud(np.eye(3))
    Q, U = np.linalg.qr((Pm @ M).T)
    K = Pm @ U.T @ Pm
    R = Pm @ Q.T
    D = np.diag(np.sign(np.diag(K)))
    return K @ D, D @ R


def camera_from_P(P: np.ndarray, X: np.ndarray | None = None) -> Camera:
    """Decompose a 3x4 P by the data README's recipe (sign by cheirality, RQ, diag(K) > 0).

    ``X`` (N, 3): points the view sees, to fix the sign of P (positive depth).
    """
    P = np.asarray(P, float)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        raise InputError("a projection matrix must be a finite 3x4 matrix")
    if X is not None and len(X):
        depth = np.c_[X, np.ones(len(X))] @ P[2]
        if np.median(depth) < 0:
            P = -P
    K, R = _rq(P[:, :3])
    t = np.linalg.solve(K, P[:, 3])
    return Camera(K / K[2, 2], R, t)


def _read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    try:
        vals = np.array(path.read_text().split(), float)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    except ValueError:
        raise InputError(f"{path}: non-numeric entries") from None
    if vals.size != shape[0] * shape[1]:
        raise InputError(f"{path}: expected {shape[0]}x{shape[1]} numbers, got {vals.size}")
    return vals.reshape(shape)


def _read_rows(path: Path, cols: int) -> np.ndarray:
    try:
        rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
        arr = np.array(rows, float)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    except ValueError:
        raise InputError(f"{path}: expected {cols} numbers per line") from None
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise InputError(f"{path}: expected {cols} numbers per line")
    return arr


def vgg_cameras(root: Path, views) -> list[Camera]:
    """Cameras of the VGG Model House views, sign fixed with the 3D points each view sees."""
    X = _read_rows(root / "3D" / "house.p3d", 3)
    nview = vgg_nview(root)
    cams = []
    for v in views:
        P = _read_matrix(root / "3D" / f"house.{v:03d}.P", (3, 4))
        cams.append(camera_from_P(P, X[nview[:, v] >= 0]))
    return cams


def vgg_nview(root: Path) -> np.ndarray:
    """house.nview-corners as an int array (points x 10), -1 where '*' (not seen)."""
    path = root / "2D" / "house.nview-corners"
    try:
        rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    try:
        return np.array([[-1 if c == "*" else int(c) for c in r] for r in rows], int)
    except ValueError:
        raise InputError(f"{path}: entries must be integers or '*'") from None


def vgg_model_house(root: str | Path | None = None, views=(0, 1, 2), min_views: int = 2) -> Tracks:
    """VGG Model House ground-truth corners and n-view tracks for the chosen views.

    Returns pixel tracks (null where a point is not seen), the per-view K from
    the P matrices and the ground-truth consecutive motions.  Tracks seen in
    fewer than ``min_views`` of the chosen views are dropped.
    """
    root = Path(root) if root is not None else data_dir() / "vgg_model_house"
    views = [int(v) for v in views]
    if len(views) < 2 or any(not 0 <= v <= 9 for v in views):
        raise InputError("VGG Model House views must be at least two of 0..9")
    nview = vgg_nview(root)
    corners = [_read_rows(root / "2D" / f"house.{v:03d}.corners", 2) for v in views]
    pts = np.full((nview.shape[0], len(views), 2), np.nan)
    for a, v in enumerate(views):
        idx = nview[:, v]
        seen = idx >= 0
        pts[seen, a] = corners[a][idx[seen]]
    keep = np.sum(np.isfinite(pts[:, :, 0]), axis=1) >= min_views
    cams = vgg_cameras(root, views)
    K = np.array([c.K for c in cams])
    return Tracks(pts[keep], K, relative_motion(cams))


def vgg_image_paths(root: str | Path | None, views) -> list[Path]:
    root = Path(root) if root is not None else data_dir() / "vgg_model_house"
    return [root / "images" / f"house.{int(v):03d}.pgm" for v in views]


def read_middlebury_par(path: str | Path) -> dict[str, Camera]:
    """A Middlebury ``*_par.txt``: name -> Camera (row-major K, R, then t)."""
    path = Path(path)
    try:
        lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    out = {}
    for i, parts in enumerate(lines[1:], start=2):
        if len(parts) != 22:
            raise InputError(f"{path}: line {i} must have a name and 21 numbers")
        try:
            v = np.array(parts[1:], float)
        except ValueError:
            raise InputError(f"{path}: line {i} has non-numeric entries") from None
        out[parts[0]] = Camera(v[:9].reshape(3, 3), v[9:18].reshape(3, 3), v[18:21])
    return out


def truth_for_images(truth: str | Path, images: list[str | Path]) -> tuple[Motion, np.ndarray]:
    """Ground truth (consecutive motions, per-view K) for a list of image files.

    ``truth``: a Middlebury ``_par.txt`` (views matched by image file name), a
    VGG ``3D`` folder (``house.00N.P`` matched by the image stem, sign fixed
    with ``house.p3d``), or a JSON file with ``rotations``/``translations``
    (optionally under ``truth``, and an optional ``K``).
    """
    truth = Path(truth)
    names = [Path(p).name for p in images]
    if truth.is_dir():
        root = truth.parent if truth.name == "3D" else truth
        views = []
        for n in names:
            stem = Path(n).stem  # house.003
            try:
                views.append(int(stem.split(".")[-1]))
            except ValueError:
                raise InputError(f"{n}: cannot tell its VGG view number (expected house.00N.*)") from None
        cams = vgg_cameras(root, views)
    elif truth.suffix == ".txt":
        table = read_middlebury_par(truth)
        missing = [n for n in names if n not in table]
        if missing:
            raise InputError(f"{truth}: no camera for image {missing[0]}")
        cams = [table[n] for n in names]
    else:
        return truth_json(truth, len(images))
    return relative_motion(cams), np.array([c.K / c.K[2, 2] for c in cams])


def truth_json(path: Path, m: int) -> tuple[Motion, np.ndarray | None]:
    """A JSON truth file for m images: ``{"rotations", "translations"}`` (optionally under ``truth``) and an
    optional ``K`` (one 3x3 or m); every problem (syntax, NaN literals, a non-object, a bad K) an InputError."""
    obj = read_json_file(path)
    if not isinstance(obj, dict):
        raise InputError(f"{path}: expected a JSON object with 'rotations' and 'translations' (or 'truth')")
    mot = Motion.from_json(obj.get("truth", obj), str(path))
    if mot.views != m:
        raise InputError(f"{path}: truth has {mot.views} views, {m} images given")
    if obj.get("K") is None:
        return mot, None
    try:
        check_K_views(obj["K"], m)
    except InputError as exc:  # a CalibrationError, kept as such
        raise type(exc)(f"{path}: {exc}") from None
    K = np.asarray(obj["K"], float)
    return mot, np.repeat(K[None], m, axis=0) if K.shape == (3, 3) else K
