"""COLMAP sparse models in: cameras, registered images and 3D points -> the project's tracks.

A model folder holds either the text files ``cameras.txt``, ``images.txt`` and
``points3D.txt`` (read here, no dependency) or their binary ``.bin`` versions (read
through pycolmap when it is installed).  :func:`tracks_from_model` turns the chosen
images, in the given order, into :class:`~nec_casadi.data.tracks.Tracks`: per-view K,
observations undistorted to the ideal pinhole of that K (pixels, COLMAP's image
coordinates), ``NaN`` where a view does not see a point (points seen in fewer than two
chosen views are dropped), and the model's poses as the truth in the project's
convention: with COLMAP's world-to-camera (R_i, t_i), motion i maps camera frame i to
frame i+1, R = R_{i+1} R_i^T and p = t_{i+1} - R t_i.

References: paper eq. 2.7 (K), 5.1 (the motion of m frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nec_casadi.data.colmap_cameras import MODELS, ColmapCamera
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, check_K
from nec_casadi.errors import InputError

TEXT_FILES = ("cameras.txt", "images.txt", "points3D.txt")
BINARY_FILES = ("cameras.bin", "images.bin", "points3D.bin")


@dataclass(frozen=True)
class ColmapImage:
    """A registered image: world-to-camera pose, camera and its 2D points (with 3D point ids)."""

    image_id: int
    name: str
    camera_id: int
    rotation: np.ndarray  # (3, 3) R: x_cam = R x_world + t
    translation: np.ndarray  # (3,)
    xy: np.ndarray  # (k, 2) observed pixels
    point3D_ids: np.ndarray  # (k,) int, -1 where the 2D point has no 3D point


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model: cameras and images by id, point tracks as (point id -> [(image id, 2D index)])."""

    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    tracks: dict[int, list[tuple[int, int]]]
    source: str


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), COLMAP's order, to a rotation matrix."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to the unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    cands = [1 + tr, 1 + R[0, 0] - R[1, 1] - R[2, 2], 1 - R[0, 0] + R[1, 1] - R[2, 2],
             1 - R[0, 0] - R[1, 1] + R[2, 2]]
    k = int(np.argmax(cands))
    s = 2.0 * np.sqrt(max(cands[k], 1e-300))
    if k == 0:
        q = [s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        q = [(R[2, 1] - R[1, 2]) / s, s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s]
    else:
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4]
    q = np.array(q) / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _data_lines(path: Path):
    """(line number, stripped text) of the non-comment lines; every line of images.txt counts."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None
    return [(i + 1, line.strip()) for i, line in enumerate(text.splitlines())]


def _numbers(path: Path, lineno: int, tokens: list[str], kinds: str) -> list:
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


def read_cameras_text(path: Path) -> dict[int, ColmapCamera]:
    """cameras.txt: CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]."""
    cams = {}
    for lineno, line in _data_lines(path):
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 4:
            raise InputError(f"{path}:{lineno}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]")
        model = tok[1]
        if model not in MODELS:
            raise InputError(f"{path}:{lineno}: unsupported camera model {model} (supported: "
                             f"{', '.join(MODELS)}; undistort the images with colmap image_undistorter)")
        cid, w, h = _numbers(path, lineno, [tok[0], tok[2], tok[3]], "iii")
        if len(tok) - 4 != MODELS[model]:
            raise InputError(f"{path}:{lineno}: {model} has {MODELS[model]} parameters, got {len(tok) - 4}")
        params = tuple(_numbers(path, lineno, tok[4:], "f" * MODELS[model]))
        cam = ColmapCamera(cid, model, w, h, params)
        try:
            check_K(cam.K, f"camera {cid}")
        except InputError as exc:
            raise InputError(f"{path}:{lineno}: {exc}") from None
        cams[cid] = cam
    return cams


def read_images_text(path: Path) -> dict[int, ColmapImage]:
    """images.txt: per image two lines, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then X Y POINT3D_ID ..."""
    lines = _data_lines(path)
    images, i = {}, 0
    while i < len(lines):
        lineno, line = lines[i]
        i += 1
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 10:
            raise InputError(f"{path}:{lineno}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        vals = _numbers(path, lineno, tok[:9], "ifffffffi")
        q = np.array(vals[1:5])
        if np.linalg.norm(q) < 1e-12:
            raise InputError(f"{path}:{lineno}: zero quaternion")
        if i >= len(lines):
            raise InputError(f"{path}:{lineno}: image {vals[0]} has no POINTS2D line after it")
        pl, pts = lines[i]
        i += 1
        ptok = pts.split()
        if len(ptok) % 3:
            raise InputError(f"{path}:{pl}: POINTS2D must be triples X Y POINT3D_ID (got {len(ptok)} fields)")
        k = len(ptok) // 3
        parsed = _numbers(path, pl, ptok, "ffi" * k) if k else []
        xy = np.array([parsed[3 * j: 3 * j + 2] for j in range(k)], float).reshape(k, 2)
        ids = np.array([parsed[3 * j + 2] for j in range(k)], int)
        images[vals[0]] = ColmapImage(vals[0], " ".join(tok[9:]), vals[8], quaternion_to_rotation(q),
                                      np.array(vals[5:8]), xy, ids)
    return images


def read_points_text(path: Path) -> dict[int, list[tuple[int, int]]]:
    """points3D.txt: POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)."""
    tracks = {}
    for lineno, line in _data_lines(path):
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise InputError(f"{path}:{lineno}: expected POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...")
        pid = _numbers(path, lineno, tok[:1], "i")[0]
        _numbers(path, lineno, tok[1:8], "fffffff")
        el = _numbers(path, lineno, tok[8:], "i" * (len(tok) - 8))
        tracks[pid] = [(el[2 * j], el[2 * j + 1]) for j in range(len(el) // 2)]
    return tracks


def read_model_text(folder: Path) -> ColmapModel:
    """The three text files of a COLMAP model folder."""
    cams = read_cameras_text(folder / "cameras.txt")
    images = read_images_text(folder / "images.txt")
    tracks = read_points_text(folder / "points3D.txt")
    for im in images.values():
        if im.camera_id not in cams:
            raise InputError(f"{folder / 'images.txt'}: image {im.name} uses camera {im.camera_id}, "
                             f"which {folder / 'cameras.txt'} does not define")
    return ColmapModel(cams, images, tracks, str(folder))


def read_model_binary(folder: Path) -> ColmapModel:
    """A binary model through pycolmap (only the supported camera models)."""
    from nec_casadi.optional import require

    pycolmap = require("pycolmap", "colmap", f"reading the binary COLMAP model in {folder}")
    try:
        rec = pycolmap.Reconstruction(str(folder))
    except Exception as exc:  # pycolmap raises its own exception types
        raise InputError(f"{folder}: pycolmap cannot read the binary model ({exc})") from None
    cams = {}
    for cid, c in rec.cameras.items():
        if c.model.name not in MODELS:
            raise InputError(f"{folder / 'cameras.bin'}: camera {cid}: unsupported camera model "
                             f"{c.model.name} (supported: {', '.join(MODELS)})")
        cams[cid] = ColmapCamera(cid, c.model.name, int(c.width), int(c.height), tuple(map(float, c.params)))
    images = {}
    for iid in rec.reg_image_ids():
        im = rec.images[iid]
        pose = im.cam_from_world()
        pts = im.points2D
        xy = np.array([p.xy for p in pts], float).reshape(len(pts), 2)
        ids = np.array([p.point3D_id if p.has_point3D() else -1 for p in pts], int)
        images[iid] = ColmapImage(iid, im.name, im.camera_id, np.array(pose.rotation.matrix()),
                                  np.array(pose.translation), xy, ids)
    tracks = {pid: [(e.image_id, e.point2D_idx) for e in p.track.elements] for pid, p in rec.points3D.items()}
    return ColmapModel(cams, images, tracks, str(folder))


def read_model(folder: str | Path) -> ColmapModel:
    """Text files when present, else the binary files (needs pycolmap)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder (expected a COLMAP model folder with {', '.join(TEXT_FILES)})")
    if all((folder / f).is_file() for f in TEXT_FILES):
        return read_model_text(folder)
    if all((folder / f).is_file() for f in BINARY_FILES):
        return read_model_binary(folder)
    raise InputError(f"{folder}: no COLMAP model (expected {', '.join(TEXT_FILES)} or {', '.join(BINARY_FILES)})")


def choose_images(model: ColmapModel, names: list[str] | None) -> list[ColmapImage]:
    """The images by name in the given order; default every registered image sorted by name."""
    by_name = {im.name: im for im in model.images.values()}
    if names is None:
        return [by_name[n] for n in sorted(by_name)]
    missing = [n for n in names if n not in by_name]
    if missing:
        raise InputError(f"{model.source}: no registered image named {', '.join(missing)}")
    if len(set(names)) != len(names):
        raise InputError("--images names an image twice")
    return [by_name[n] for n in names]


@dataclass(frozen=True)
class ColmapImport:
    """Tracks of the chosen images, their names, and what was left out."""

    tracks: Tracks
    names: tuple[str, ...]
    dropped_points: int  # seen in fewer than 2 chosen views
    not_undistorted: int  # observations outside the invertible region of the distortion
    repeated: int = 0  # second observations of a point in one image (COLMAP allows them): first kept


def tracks_from_model(model: ColmapModel, names: list[str] | None = None) -> ColmapImport:
    """Tracks (n, m, 2) of the chosen images, undistorted, with per-view K and the truth."""
    chosen = choose_images(model, names)
    if len(chosen) < 2:
        raise InputError(f"{model.source}: need at least 2 images, got {len(chosen)}")
    m = len(chosen)
    index = {im.image_id: j for j, im in enumerate(chosen)}
    pids = sorted(model.tracks)
    row = {pid: r for r, pid in enumerate(pids)}
    raw = np.full((len(pids), m, 2), np.nan)
    repeated = 0
    for pid in pids:
        for iid, idx in model.tracks[pid]:
            j = index.get(iid)
            if j is None:
                continue
            im = chosen[j]
            if not 0 <= idx < len(im.xy):
                raise InputError(f"{model.source}: point {pid} refers to 2D point {idx} of image "
                                 f"{im.name}, which has {len(im.xy)}")
            if np.isnan(raw[row[pid], j, 0]):
                raw[row[pid], j] = im.xy[idx]
            else:
                repeated += 1
    pts = np.full_like(raw, np.nan)
    bad = 0
    for j, im in enumerate(chosen):
        seen = np.isfinite(raw[:, j, 0])
        uv, ok = model.cameras[im.camera_id].undistort_pixels(raw[seen, j])
        uv[~ok] = np.nan
        bad += int(np.sum(~ok))
        pts[seen, j] = uv
    keep = np.sum(np.isfinite(pts[:, :, 0]), axis=1) >= 2
    if not np.any(keep):
        raise InputError(f"{model.source}: no 3D point is seen in 2 or more of the chosen images")
    K = np.array([model.cameras[im.camera_id].K for im in chosen])
    tracks = Tracks(pts[keep], K, truth_motion(chosen))
    return ColmapImport(tracks, tuple(im.name for im in chosen), int(np.sum(~keep)), bad, repeated)


def truth_motion(images: list[ColmapImage]) -> Motion:
    """Consecutive motions from world-to-camera poses: R = R_{i+1} R_i^T, p = t_{i+1} - R t_i."""
    Rs, ps = [], []
    for a, b in zip(images[:-1], images[1:]):
        R = b.rotation @ a.rotation.T
        Rs.append(R)
        ps.append(b.translation - R @ a.translation)
    return Motion(np.array(Rs), np.array(ps))


def import_colmap(folder: str | Path, names: list[str] | None = None) -> ColmapImport:
    """Read a COLMAP model folder and return the tracks of the chosen images."""
    return tracks_from_model(read_model(folder), names)
