"""COLMAP text models that are inconsistent are refused at the file and line (nec import-colmap).

The tests edit a line or two of a small valid model (3 views, 12 points, written by
:func:`write_colmap_text`): duplicate ids and names, image sizes, the POINT3D_ID
references of images.txt against the TRACKs of points3D.txt, truth translations that the
tracks reader refuses, and the --out check made before any work.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.data.colmap import (
    ColmapImage,
    ColmapModel,
    import_colmap,
    quaternion_to_rotation,
    tracks_from_model,
)
from nec_casadi.data.colmap_cameras import ColmapCamera
from nec_casadi.data.colmap_write import triangulated_points, write_colmap_text
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, load_tracks
from nec_casadi.errors import InputError

# line numbers of the files write_colmap_text makes (1-based): cameras.txt 4..6, images.txt
# image k (1-based) on 3 + 2k with its POINTS2D on the next line, points3D.txt point k on 2 + k
CAMERA_1, IMAGE_1, POINTS2D_1, IMAGE_2, POINTS2D_2, POINT_1 = 4, 5, 6, 7, 8, 3


def model(folder: Path) -> Path:
    """A small valid text model: 3 views, 12 points, every point seen in every view."""
    tr = simulate(SceneSpec(motions="XX-YY", points=12, noise_px=0.5, seed=7))
    write_colmap_text(folder, tr, tr.truth, triangulated_points(tr, tr.truth))
    return folder


def edit(folder: Path, name: str, lineno: int, change) -> None:
    """Replace line ``lineno`` (1-based) of ``folder/name`` by ``change(line)``."""
    lines = (folder / name).read_text().splitlines()
    lines[lineno - 1] = change(lines[lineno - 1])
    (folder / name).write_text("\n".join(lines) + "\n")


def fields(line: str, **new: str) -> str:
    """``line`` with fields replaced by position: fields(line, f0='2') sets the first."""
    tok = line.split()
    for key, value in new.items():
        tok[int(key[1:])] = value
    return " ".join(tok)


def refused(folder: Path, pattern: str) -> None:
    with pytest.raises(InputError, match=pattern):
        import_colmap(folder)


def test_the_unedited_model_imports_and_the_tracks_file_loads(tmp_path):
    folder = model(tmp_path / "m")
    assert import_colmap(folder).tracks.n == 12
    out = tmp_path / "t.json"
    assert main(["import-colmap", str(folder), "--out", str(out)]) == 0
    assert load_tracks(out).truth.views == 3


# 1-3: duplicate names and ids


# One edit of one line of the model, and the error it must give (the file and line named).
REFUSED = {
    "two images with one name, at the second": (
        "images.txt", IMAGE_1, lambda ln: fields(ln, f9="view_002.png"),
        r"images.txt:7: image NAME view_002.png repeats \(first on line 5\)"),
    "a repeated image id": (
        "images.txt", IMAGE_1, lambda ln: fields(ln, f0="2"),
        r"images.txt:7: IMAGE_ID 2 repeats \(first on line 5\)"),
    "a repeated camera id": (
        "cameras.txt", 6, lambda ln: fields(ln, f0="1"),
        r"cameras.txt:6: CAMERA_ID 1 repeats \(first on line 4\)"),
    "a repeated point id": (
        "points3D.txt", POINT_1 + 1, lambda ln: fields(ln, f0="1"),
        r"points3D.txt:4: POINT3D_ID 1 repeats \(first on line 3\)"),
    "a negative point id": (
        "points3D.txt", POINT_1, lambda ln: fields(ln, f0="-1"),
        r"points3D.txt:3: POINT3D_ID -1 is negative"),
    # 4: translations the tracks reader refuses
    "a huge translation, naming the images and lines": (
        "images.txt", IMAGE_1, lambda ln: fields(ln, f5="1e300"),
        r"images.txt:5: truth motion 1, image view_001.png to view_002.png \(line 7\): "
        r"translation\[0\] is -1e\+300, above 1e\+08"),
    # 6: POINT3D_ID references against the TRACKs
    "a 2D point of a missing 3D point": (
        "images.txt", POINTS2D_1, lambda ln: fields(ln, f2="999"),
        r"images.txt:6: 2D point 0 of image 1 refers to POINT3D_ID 999, which .*points3D.txt does not define"),
    "a track element on a 2D point of another point": (  # (image 1, 2D point 5): point 6's
        "points3D.txt", POINT_1, lambda ln: fields(ln, f9="5"),
        r"points3D.txt:3: the TRACK of point 1 names 2D point 5 of image 1, whose POINT3D_ID is 6 "
        r"\(.*images.txt:6\)"),
    "a track element on a 2D point without a 3D point": (
        "images.txt", POINTS2D_1, lambda ln: fields(ln, f2="-1"),
        r"points3D.txt:3: the TRACK of point 1 names 2D point 0 of image 1, whose POINT3D_ID is -1"),
    "a track element on a missing image": (
        "points3D.txt", POINT_1, lambda ln: ln + " 9 0",
        r"points3D.txt:3: the TRACK of point 1 names IMAGE_ID 9, which .*images.txt does not define"),
    "a track element on a missing 2D point, at its line": (
        "points3D.txt", POINT_1, lambda ln: fields(ln, f9="999"),
        r"points3D.txt:3: the TRACK of point 1 names 2D point 999 of image 1, which has 12"),
    "a track element listed twice": (  # (image 1, 2D point 0) again at the end
        "points3D.txt", POINT_1, lambda ln: ln + " " + " ".join(ln.split()[8:10]),
        r"points3D.txt:3: the TRACK of point 1 lists \(1, 0\) twice"),
    "a 2D point missing from its track": (  # drop (image 3, 0)
        "points3D.txt", POINT_1, lambda ln: " ".join(ln.split()[:-2]),
        r"images.txt:10: 2D point 0 of image 3 refers to POINT3D_ID 1, whose TRACK "
        r"\(.*points3D.txt:3\) does not list \(3, 0\)"),
}


@pytest.mark.parametrize("case", REFUSED)
def test_an_inconsistent_model_is_refused_at_its_line(tmp_path, case):
    name, line, change, message = REFUSED[case]
    folder = model(tmp_path)
    edit(folder, name, line, change)
    refused(folder, message)


def test_translations_each_in_range_whose_motion_is_not_are_refused(tmp_path):
    """|t| = 6e7 in both images (each below 1e8), but p = t_2 - R t_1 is about 1.2e8."""
    folder = model(tmp_path)
    edit(folder, "images.txt", IMAGE_1, lambda ln: fields(ln, f1="1", f2="0", f3="0", f4="0", f6="6e7"))
    edit(folder, "images.txt", IMAGE_2, lambda ln: fields(ln, f1="1", f2="0", f3="0", f4="0", f6="-6e7"))
    refused(folder, r"images.txt:5: truth motion 1, .*translation\[1\] is -1.2e\+08, above 1e\+08")


def test_an_overflowing_translation_is_one_line_without_a_warning(tmp_path):
    folder = model(tmp_path / "m")
    edit(folder, "images.txt", IMAGE_1, lambda ln: fields(ln, f1="0", f2="0", f3="1", f4="0", f5="1.5e308"))
    edit(folder, "images.txt", IMAGE_2, lambda ln: fields(ln, f5="1.5e308"))
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "import-colmap", str(folder), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.count("\n") == 1 and "images.txt:5: truth motion 1" in r.stderr and "NaN or infinite" in r.stderr


def test_large_quaternion_entries_give_the_rotation_of_their_direction():
    assert np.allclose(quaternion_to_rotation([1e300, 1e300, 0.0, 0.0]), quaternion_to_rotation([1.0, 1.0, 0.0, 0.0]))


# 5: image size


@pytest.mark.parametrize("size", [("-500", "-502"), ("640", "0")])
def test_width_and_height_must_be_positive(tmp_path, size):
    folder = model(tmp_path)
    edit(folder, "cameras.txt", CAMERA_1, lambda ln: fields(ln, f2=size[0], f3=size[1]))
    refused(folder, r"cameras.txt:4: WIDTH and HEIGHT must be positive")


def test_2d_points_without_a_3d_point_and_repeated_observations_are_valid(tmp_path):
    """A 2D point with POINT3D_ID -1 (COLMAP keeps unmatched keypoints), and a point seen twice in an image."""
    folder = model(tmp_path)
    before = import_colmap(folder).tracks
    edit(folder, "images.txt", POINTS2D_2, lambda ln: ln + " 10.0 20.0 -1 30.0 40.0 1")
    edit(folder, "points3D.txt", POINT_1, lambda ln: ln + " 2 13")
    res = import_colmap(folder)
    assert res.repeated == 1
    assert np.array_equal(res.tracks.points, before.points)


def test_an_image_name_keeps_its_own_spaces(tmp_path):
    """NAME is the rest of the line as written: a run of spaces inside it is kept, not collapsed."""
    folder = model(tmp_path)
    edit(folder, "images.txt", IMAGE_1, lambda ln: " ".join(ln.split()[:9]) + " my  view 1.png  ")
    res = import_colmap(folder)
    assert res.names[0] == "my  view 1.png"
    assert import_colmap(folder, ["my  view 1.png", "view_002.png"]).tracks.m == 2


def test_the_model_nec_solve_writes_still_imports(tmp_path, capsys):
    tr = simulate(SceneSpec(motions="XX-YY-ZY", points=20, noise_px=1.0, seed=8))
    pts = tr.points.copy()
    pts[::3, 1] = np.nan  # gaps: 2D point indices differ from track indices
    tr = Tracks(pts, tr.K, tr.truth)
    tr.save(tmp_path / "t.json")
    assert main(["solve", str(tmp_path / "t.json"), "--json", "--colmap", str(tmp_path / "model")]) == 0
    capsys.readouterr()
    back = import_colmap(tmp_path / "model").tracks
    assert np.nanmax(np.abs(back.points - tr.points)) < 1e-9


def test_two_images_with_one_name_in_a_model_without_lines_are_refused():
    """A model read otherwise (pycolmap's binary files) is checked for duplicate names too."""
    cam = ColmapCamera(1, "SIMPLE_PINHOLE", 100, 100, (100.0, 50.0, 50.0))
    xy = np.array([[10.0, 10.0], [20.0, 30.0]])
    images = {k: ColmapImage(k, "a.png", 1, np.eye(3), np.array([k, 0.0, 0.0]), xy, np.array([1, 2]))
              for k in (1, 2, 3)}
    tracks = {1: [(1, 0), (2, 0), (3, 0)], 2: [(1, 1), (2, 1), (3, 1)]}
    with pytest.raises(InputError, match="two registered images are named a.png"):
        tracks_from_model(ColmapModel({1: cam}, images, tracks, "bin_model"))


# the command: one line, exit 2, no file; --out checked first


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nec_casadi", "import-colmap", *args], capture_output=True, text=True)


def test_a_refused_model_leaves_the_existing_output_as_it_was(tmp_path):
    folder = model(tmp_path / "m")
    edit(folder, "images.txt", IMAGE_1, lambda ln: fields(ln, f9="view_002.png"))
    out = tmp_path / "t.json"
    out.write_text(json.dumps({"old": True}))
    r = run_cli(str(folder), "--out", str(out))
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and "images.txt:7: image NAME view_002.png repeats" in r.stderr
    assert json.loads(out.read_text()) == {"old": True}


@pytest.mark.parametrize("where", ["missing/t.json", "file.txt/t.json", "/proc/nec_t.json"])
def test_the_output_path_is_checked_before_the_model_is_read(tmp_path, where):
    (tmp_path / "file.txt").write_text("x")
    out = where if where.startswith("/") else str(tmp_path / where)
    r = run_cli(str(tmp_path / "no_model"), "--out", out)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert f"--out {out}" in r.stderr and "no_model" not in r.stderr
    assert not (tmp_path / "missing").exists()
