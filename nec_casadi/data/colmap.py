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

A text model is checked as COLMAP guarantees a valid one (an error names the file and
line): camera, image and point ids and image names unique, WIDTH and HEIGHT positive,
every POINTS2D entry with POINT3D_ID != -1 a point of points3D.txt whose TRACK lists
(IMAGE_ID, POINT2D_IDX), and every TRACK element an existing 2D point of an existing
image whose POINT3D_ID is that point.  The truth is checked as the tracks reader checks
it (rotations, translations at most MAX_ABS), so the import never writes a tracks file
that ``nec solve`` refuses.

References: paper eq. 2.7 (K), 5.1 (the motion of m frames).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nec_casadi.data.colmap_cameras import (
    MODELS,
    ColmapCamera,
    data_lines,
    parse_fields,
    read_cameras_text,
    record_once,
)
from nec_casadi.data.motion import Motion, check_rotations
from nec_casadi.data.tracks import Tracks, numbers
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
    line: int = 0  # line of images.txt holding the pose (POINTS2D on the next); 0 for a binary model


@dataclass(frozen=True)
class ColmapModel:
    """A sparse model: cameras and images by id, point tracks as (point id -> [(image id, 2D index)])."""

    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    tracks: dict[int, list[tuple[int, int]]]
    source: str
    point_lines: dict[int, int] = field(default_factory=dict)  # point id -> line of points3D.txt


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z), COLMAP's order, normalized, to a rotation matrix."""
    q = np.asarray(q, float)
    q = q / np.max(np.abs(q))  # first to order 1: the norm of entries near 1e300 would overflow
    w, x, y, z = q / np.linalg.norm(q)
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


def read_images_text(path: Path) -> dict[int, ColmapImage]:
    """images.txt: per image two lines, IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then X Y POINT3D_ID ..."""
    lines = data_lines(path)
    images, i, ids_seen, names = {}, 0, {}, {}
    while i < len(lines):
        lineno, line = lines[i]
        i += 1
        if not line or line.startswith("#"):
            continue
        tok = line.split(None, 9)  # NAME: the rest of the line as written (its own spaces kept)
        if len(tok) < 10:
            raise InputError(f"{path}:{lineno}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        vals = parse_fields(path, lineno, tok[:9], "ifffffffi")
        name = tok[9].strip()
        record_once(ids_seen, vals[0], path, lineno, f"IMAGE_ID {vals[0]}")
        record_once(names, name, path, lineno, f"image NAME {name}")
        q = np.array(vals[1:5])
        if np.max(np.abs(q)) < 1e-12:
            raise InputError(f"{path}:{lineno}: zero quaternion")
        if i >= len(lines):
            raise InputError(f"{path}:{lineno}: image {vals[0]} has no POINTS2D line after it")
        pl, pts = lines[i]
        i += 1
        ptok = pts.split()
        if len(ptok) % 3:
            raise InputError(f"{path}:{pl}: POINTS2D must be triples X Y POINT3D_ID (got {len(ptok)} fields)")
        k = len(ptok) // 3
        parsed = parse_fields(path, pl, ptok, "ffi" * k) if k else []
        xy = np.array([parsed[3 * j: 3 * j + 2] for j in range(k)], float).reshape(k, 2)
        ids = np.array([parsed[3 * j + 2] for j in range(k)], int)
        images[vals[0]] = ColmapImage(vals[0], name, vals[8], quaternion_to_rotation(q),
                                      np.array(vals[5:8]), xy, ids, lineno)
    return images


def read_points_text(path: Path) -> dict[int, list[tuple[int, int]]]:
    """points3D.txt: POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)."""
    return _read_points(path)[0]


def _read_points(path: Path) -> tuple[dict[int, list[tuple[int, int]]], dict[int, int]]:
    """The tracks of points3D.txt and the line of each point (POINT3D_ID unique, not negative)."""
    tracks, lines = {}, {}
    for lineno, line in data_lines(path):
        if not line or line.startswith("#"):
            continue
        tok = line.split()
        if len(tok) < 8 or (len(tok) - 8) % 2:
            raise InputError(f"{path}:{lineno}: expected POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)...")
        pid = parse_fields(path, lineno, tok[:1], "i")[0]
        if pid < 0:
            raise InputError(f"{path}:{lineno}: POINT3D_ID {pid} is negative (images.txt uses -1 for no point)")
        record_once(lines, pid, path, lineno, f"POINT3D_ID {pid}")
        parse_fields(path, lineno, tok[1:8], "fffffff")
        el = parse_fields(path, lineno, tok[8:], "i" * (len(tok) - 8))
        tracks[pid] = [(el[2 * j], el[2 * j + 1]) for j in range(len(el) // 2)]
    return tracks, lines


def read_model_text(folder: Path) -> ColmapModel:
    """The three text files of a COLMAP model folder, checked for the consistency of a valid model."""
    cams = read_cameras_text(folder / "cameras.txt")
    images = read_images_text(folder / "images.txt")
    tracks, point_lines = _read_points(folder / "points3D.txt")
    for im in images.values():
        if im.camera_id not in cams:
            raise InputError(f"{folder / 'images.txt'}:{im.line}: image {im.name} uses camera {im.camera_id}, "
                             f"which {folder / 'cameras.txt'} does not define")
    model = ColmapModel(cams, images, tracks, str(folder), point_lines)
    check_references(model, folder)
    return model


def check_references(model: ColmapModel, folder: Path) -> None:
    """The POINT3D_IDs of images.txt and the TRACKs of points3D.txt agree, as in a model COLMAP writes.

    In this order (each reported at the line that holds the reference): a POINTS2D entry refers to a
    point that points3D.txt lacks; a TRACK element names a missing image, a missing 2D point, or a 2D
    point whose POINT3D_ID is another (or -1), or repeats an element of its TRACK; a POINTS2D entry
    missing from its point's TRACK.
    """
    images_txt, points_txt = folder / "images.txt", folder / "points3D.txt"
    for im in model.images.values():
        for idx, pid in _referenced(im):
            if pid not in model.tracks:
                raise InputError(f"{images_txt}:{im.line + 1}: 2D point {idx} of image {im.image_id} refers "
                                 f"to POINT3D_ID {pid}, which {points_txt} does not define")
    for pid, track in model.tracks.items():
        at, seen = f"{points_txt}:{model.point_lines[pid]}", set()
        for iid, idx in track:
            _check_element(model, pid, iid, idx, at, images_txt)
            if (iid, idx) in seen:
                raise InputError(f"{at}: the TRACK of point {pid} lists ({iid}, {idx}) twice")
            seen.add((iid, idx))
    listed = {(pid, iid, idx) for pid, track in model.tracks.items() for iid, idx in track}
    for im in model.images.values():
        for idx, pid in _referenced(im):
            if (pid, im.image_id, idx) not in listed:
                raise InputError(f"{images_txt}:{im.line + 1}: 2D point {idx} of image {im.image_id} refers "
                                 f"to POINT3D_ID {pid}, whose TRACK ({points_txt}:{model.point_lines[pid]}) "
                                 f"does not list ({im.image_id}, {idx})")


def _referenced(im: ColmapImage) -> list[tuple[int, int]]:
    """(2D point index, POINT3D_ID) of the 2D points of ``im`` that have a 3D point."""
    idx = np.nonzero(im.point3D_ids != -1)[0]
    return list(zip(idx.tolist(), im.point3D_ids[idx].tolist()))


def _check_element(model: ColmapModel, pid: int, iid: int, idx: int, at: str, images_txt: Path) -> None:
    """One TRACK element (IMAGE_ID, POINT2D_IDX) of point ``pid``: an existing 2D point that refers back."""
    im = model.images.get(iid)
    if im is None:
        raise InputError(f"{at}: the TRACK of point {pid} names IMAGE_ID {iid}, which {images_txt} does not define")
    if not 0 <= idx < len(im.xy):
        raise InputError(f"{at}: the TRACK of point {pid} names 2D point {idx} of image {iid}, which has "
                         f"{len(im.xy)} ({images_txt}:{im.line + 1})")
    own = int(im.point3D_ids[idx])
    if own != pid:
        said = "-1 (no 3D point)" if own == -1 else str(own)
        raise InputError(f"{at}: the TRACK of point {pid} names 2D point {idx} of image {iid}, whose "
                         f"POINT3D_ID is {said} ({images_txt}:{im.line + 1})")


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
    if len(by_name) < len(model.images):  # a text model is refused at the line; this is for the others
        seen = [im.name for im in model.images.values()]
        dup = next(n for n in seen if seen.count(n) > 1)
        raise InputError(f"{model.source}: two registered images are named {dup}")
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
    truth = truth_motion(chosen, model.source)
    try:
        tracks = Tracks(pts[keep], K, truth)
    except InputError as exc:
        raise type(exc)(f"{model.source}: {exc}") from None
    return ColmapImport(tracks, tuple(im.name for im in chosen), int(np.sum(~keep)), bad, repeated)


def truth_motion(images: list[ColmapImage], source: str = "") -> Motion:
    """Consecutive motions from world-to-camera poses: R = R_{i+1} R_i^T, p = t_{i+1} - R t_i.

    Each is checked as the tracks reader checks a truth (a rotation, each translation entry finite and at
    most MAX_ABS): an InputError names the images (and their lines of images.txt in ``source``).
    """
    Rs, ps = [], []
    for k, (a, b) in enumerate(zip(images[:-1], images[1:])):
        R = b.rotation @ a.rotation.T
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is the inf that numbers() refuses
            p = b.translation - R @ a.translation
        where = f"{_pose_file(source, a)}truth motion {k + 1}, image {a.name} to {b.name}"
        if b.line:
            where += f" (line {b.line})"
        numbers(p.tolist(), (3,), f"{where}: translation")
        check_rotations(R, where)
        Rs.append(R)
        ps.append(p)
    return Motion(np.array(Rs), np.array(ps))


def _pose_file(source: str, im: ColmapImage) -> str:
    """'<source>/images.txt:<line>: ' for an image of a text model, '<source>/images.bin: ' otherwise."""
    if not source:
        return ""
    if im.line:
        return f"{Path(source) / 'images.txt'}:{im.line}: "
    return f"{Path(source) / 'images.bin'}: "


def import_colmap(folder: str | Path, names: list[str] | None = None) -> ColmapImport:
    """Read a COLMAP model folder and return the tracks of the chosen images."""
    return tracks_from_model(read_model(folder), names)
