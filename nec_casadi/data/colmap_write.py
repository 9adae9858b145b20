"""COLMAP sparse models out: a motion, its tracks and 3D points as a COLMAP text model.

The world frame is the frame of camera 1 (first camera at the origin) and the scale
that of the motion given (the estimate's unit stacked translation).  Camera k gets
COLMAP's world-to-camera pose (R_k1, p_k1) of :meth:`Motion.camera_poses`, one
``PINHOLE`` camera per view from its K (identity K for calibrated tracks), the
observations as given (already undistorted) and, for each finite 3D point, its track.
The three files are written to temporary names first and then renamed, so a failure
leaves no partial model.  ``pycolmap.Reconstruction(folder)`` loads the result.

References: paper eq. 5.1 (the motion of m frames), Section 7.2 (structure).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nec_casadi.data.colmap import BINARY_FILES, rotation_to_quaternion
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, check_image_names, read_json_file
from nec_casadi.errors import InputError
from nec_casadi.geometry import triangulate_euclidean


def default_names(m: int) -> list[str]:
    """Image names when the tracks carry none: view_001.png, view_002.png, ..."""
    return [f"view_{k + 1:03d}.png" for k in range(m)]


def triangulated_points(tracks: Tracks, motion: Motion) -> np.ndarray:
    """Linear least-squares points (n, 3) in frame 1 (NaN where the DLT fails).  References: Section 7.2."""
    return triangulate_euclidean(tracks.calibrated(), *motion.camera_poses())


def _fmt(v: float) -> str:
    return repr(float(v))


def _camera_lines(tracks: Tracks) -> list[str]:
    K = tracks.K if tracks.K is not None else np.repeat(np.eye(3)[None], tracks.m, axis=0)
    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]", f"# Number of cameras: {tracks.m}"]
    for k in range(tracks.m):
        u = tracks.points[:, k]
        u = u[np.all(np.isfinite(u), axis=1)]
        far = np.max(u, axis=0) if len(u) else np.zeros(2)
        width = int(max(1, np.ceil(2 * K[k][0, 2]), np.ceil(far[0] + 1)))
        height = int(max(1, np.ceil(2 * K[k][1, 2]), np.ceil(far[1] + 1)))
        params = [K[k][0, 0], K[k][1, 1], K[k][0, 2], K[k][1, 2]]
        lines.append(f"{k + 1} PINHOLE {width} {height} " + " ".join(map(_fmt, params)))
    return lines


def _image_lines(tracks: Tracks, motion: Motion, names: list[str], ids: np.ndarray) -> list[str]:
    Rs, ps = motion.camera_poses()
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {tracks.m}"]
    for k in range(tracks.m):
        q = rotation_to_quaternion(Rs[k])
        lines.append(f"{k + 1} " + " ".join(map(_fmt, [*q, *ps[k]])) + f" {k + 1} {names[k]}")
        seen = np.nonzero(np.all(np.isfinite(tracks.points[:, k]), axis=1))[0]
        lines.append(" ".join(f"{_fmt(tracks.points[i, k, 0])} {_fmt(tracks.points[i, k, 1])} {ids[i]}"
                              for i in seen))
    return lines


def _point_lines(tracks: Tracks, motion: Motion, X: np.ndarray, ids: np.ndarray) -> list[str]:
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    Rs, ps = motion.camera_poses()
    K = tracks.K if tracks.K is not None else np.repeat(np.eye(3)[None], tracks.m, axis=0)
    seen = np.all(np.isfinite(tracks.points), axis=2)
    index = np.cumsum(seen, axis=0) - 1  # 2D point index of track i in image k
    for i in np.nonzero(ids > 0)[0]:
        track, err = [], []
        for k in np.nonzero(seen[i])[0]:
            track.append(f"{k + 1} {index[i, k]}")
            h = K[k] @ (Rs[k] @ X[i] + ps[k])
            err.append(np.linalg.norm(h[:2] / h[2] - tracks.points[i, k]))
        lines.append(f"{ids[i]} " + " ".join(map(_fmt, X[i])) + f" 255 255 255 {_fmt(np.mean(err))} "
                     + " ".join(track))
    return lines


def check_model_folder(folder: str | Path) -> None:
    """Fail before any work when ``folder`` cannot take a text model (call it first, with the other
    output paths): not a folder, not writable, under /proc, or holding a binary model."""
    from nec_casadi.report.output import check_output_dir

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"--colmap {folder} exists and is not a folder")
    check_output_dir(folder, "--colmap")
    shadow = [f for f in BINARY_FILES if (folder / f).exists()]
    if shadow:
        raise InputError(f"--colmap {folder} holds a binary model ({', '.join(shadow)}) that COLMAP "
                         "would read instead of the text one: choose an empty folder")
    parent = folder.parent if not folder.exists() else folder
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--colmap {folder}: {parent} is not a folder")


def model_names(names: list[str] | None, m: int) -> list[str]:
    """The image names of a model (default_names without any): m distinct names without spaces."""
    names = list(names) if names is not None else default_names(m)
    if len(names) != m or any(not isinstance(n, str) or not n or any(c.isspace() for c in n) for n in names):
        raise InputError(f"the COLMAP model needs {m} image names without spaces")
    if len(set(names)) != m:
        raise InputError(f"the COLMAP model needs {m} distinct image names")
    return names


def write_colmap_text(folder: str | Path, tracks: Tracks, motion: Motion, points: np.ndarray,
                      names: list[str] | None = None) -> Path:
    """Write cameras.txt, images.txt and points3D.txt of ``motion`` and ``points`` (n, 3, frame 1)."""
    folder = Path(folder)
    if motion.views != tracks.m or points.shape != (tracks.n, 3):
        raise InputError("the COLMAP model needs a motion and a point for each view and track")
    names = model_names(names, tracks.m)
    check_model_folder(folder)
    ok = np.all(np.isfinite(points), axis=1) & (np.sum(np.all(np.isfinite(tracks.points), axis=2), axis=1) >= 2)
    ids = np.where(ok, np.cumsum(ok), -1)
    texts = {"cameras.txt": _camera_lines(tracks), "images.txt": _image_lines(tracks, motion, names, ids),
             "points3D.txt": _point_lines(tracks, motion, points, ids)}
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create {folder}: {exc.strerror}") from None
    tmps = []
    try:
        for name, lines in texts.items():
            tmp = folder / (name + ".tmp")
            tmps.append((tmp, folder / name))
            tmp.write_text("\n".join(lines) + "\n")
        for tmp, final in tmps:
            tmp.replace(final)
    except BaseException as exc:
        for tmp, _ in tmps:
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise InputError(f"cannot write the COLMAP model in {folder}: {exc.strerror or exc}") from None
        raise
    return folder


def write_estimate_model(folder: str | Path, tracks: Tracks, motion: Motion,
                         names: list[str] | None = None) -> Path:
    """The estimated motion (unit stacked translation) and its triangulated points as a COLMAP model."""
    motion = motion.normalized()
    return write_colmap_text(folder, tracks, motion, triangulated_points(tracks, motion), names)


def image_names_of(path: str | Path, m: int) -> list[str] | None:
    """The ``images`` list of a tracks file (written by ``nec import-colmap``), or None; a file that cannot be
    read or is not JSON is an InputError naming it (was: None, the model silently given default names)."""
    obj = read_json_file(path)
    names = obj.get("images") if isinstance(obj, dict) else None
    return check_image_names(names, m, str(path))
