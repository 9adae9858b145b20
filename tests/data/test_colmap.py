"""COLMAP models in and out: camera models, undistortion, round trips, malformed files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.data.colmap import (
    import_colmap,
    quaternion_to_rotation,
    rotation_to_quaternion,
)
from nec_casadi.data.colmap_cameras import ColmapCamera, distort_normalized, distortion_jacobian
from nec_casadi.data.colmap_write import triangulated_points, write_colmap_text
from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, load_tracks
from nec_casadi.errors import InputError
from nec_casadi.geometry import so3_exp

CAMERAS = [
    ColmapCamera(1, "SIMPLE_PINHOLE", 640, 480, (500.0, 320.0, 240.0)),
    ColmapCamera(2, "PINHOLE", 640, 480, (510.0, 490.0, 321.0, 239.0)),
    ColmapCamera(3, "SIMPLE_RADIAL", 640, 480, (500.0, 320.0, 240.0, -0.12)),
    ColmapCamera(4, "RADIAL", 640, 480, (500.0, 320.0, 240.0, -0.2, 0.05)),
    ColmapCamera(5, "OPENCV", 640, 480, (505.0, 495.0, 322.0, 241.0, -0.25, 0.08, 1e-3, -2e-3)),
]


def scene_with_gaps(seed: int = 3) -> Tracks:
    tr = simulate(SceneSpec(motions="XX-YY-ZY", points=30, noise_px=1.0, seed=seed))
    pts = tr.points.copy()
    pts[::4, 0] = np.nan
    pts[1::5, 3] = np.nan
    return Tracks(pts, tr.K, tr.truth)


def test_quaternion_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = so3_exp(rng.normal(size=3) * 2)
        q = rotation_to_quaternion(R)
        assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        assert np.allclose(quaternion_to_rotation(q), R, atol=1e-13)
    assert np.allclose(quaternion_to_rotation([0.0, 1.0, 0.0, 0.0]), np.diag([1.0, -1.0, -1.0]))


@pytest.mark.parametrize("cam", CAMERAS, ids=lambda c: c.model)
def test_undistortion_inverts_the_distortion(cam):
    rng = np.random.default_rng(1)
    ideal = rng.uniform([20, 20], [620, 460], size=(200, 2))
    K = cam.K
    x = (ideal - K[:2, 2]) / np.diag(K)[:2]
    xd = cam.distort(x)
    observed = xd * np.diag(K)[:2] + K[:2, 2]
    back, ok = cam.undistort_pixels(observed)
    assert np.all(ok)
    assert np.max(np.abs(back - ideal)) < 1e-8


def test_distortion_jacobian_by_finite_differences():
    dist = CAMERAS[-1].distortion
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.6, 0.6, size=(10, 2))
    h = 1e-6
    J = distortion_jacobian(x, dist)
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        fd = (distort_normalized(x + e, dist) - distort_normalized(x - e, dist)) / (2 * h)
        assert np.allclose(J[:, :, a], fd, atol=1e-8)


def test_opencv_model_matches_cv2_undistort_points():
    cv2 = pytest.importorskip("cv2")
    cam = CAMERAS[-1]
    rng = np.random.default_rng(3)
    observed = rng.uniform([40, 40], [600, 440], size=(50, 2))
    ours, ok = cam.undistort_pixels(observed)
    theirs = cv2.undistortPoints(observed.reshape(-1, 1, 2), cam.K, cam.distortion,
                                 P=cam.K, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
    assert np.all(ok)
    assert np.max(np.abs(ours - theirs.reshape(-1, 2))) < 1e-6


@pytest.mark.parametrize("cam", CAMERAS[2:], ids=lambda c: c.model)
def test_distortion_matches_pycolmap(cam):
    pycolmap = pytest.importorskip("pycolmap")
    pc = pycolmap.Camera.create_from_model_name(cam.camera_id, cam.model, 500.0, cam.width, cam.height)
    pc.params = list(cam.params)
    rng = np.random.default_rng(4)
    X = np.c_[rng.uniform(-0.5, 0.5, (30, 2)), np.ones(30)]
    theirs = pc.img_from_cam(X)
    ours = cam.distort(X[:, :2]) * np.diag(cam.K)[:2] + cam.K[:2, 2]
    assert np.max(np.abs(ours - theirs)) < 1e-9


def test_round_trip_simulate_write_import(tmp_path):
    tr = scene_with_gaps()
    write_colmap_text(tmp_path, tr, tr.truth, triangulated_points(tr, tr.truth))
    res = import_colmap(tmp_path)
    assert res.names == ("view_001.png", "view_002.png", "view_003.png", "view_004.png")
    assert res.dropped_points == 0 and res.not_undistorted == 0
    back = res.tracks
    assert np.array_equal(np.isnan(back.points), np.isnan(tr.points))
    assert np.nanmax(np.abs(back.points - tr.points)) < 1e-9
    assert np.allclose(back.K, tr.K)
    assert np.allclose(back.truth.rotations, tr.truth.rotations, atol=1e-12)
    assert np.allclose(back.truth.translations, tr.truth.translations, atol=1e-12)


def test_chosen_images_in_the_given_order(tmp_path):
    tr = scene_with_gaps()
    write_colmap_text(tmp_path, tr, tr.truth, triangulated_points(tr, tr.truth))
    res = import_colmap(tmp_path, ["view_004.png", "view_002.png", "view_001.png"])
    R42, p42 = tr.truth.pair(1, 3)  # frame 2 -> frame 4
    R21, p21 = tr.truth.pair(0, 1)
    # the views are 4, 2, 1: motion 1 maps frame 4 to frame 2, motion 2 frame 2 to frame 1
    assert np.allclose(res.tracks.truth.rotations[0], R42.T)
    assert np.allclose(res.tracks.truth.translations[0], -R42.T @ p42)
    assert np.allclose(res.tracks.truth.rotations[1], R21.T)
    assert np.allclose(res.tracks.truth.translations[1], -R21.T @ p21)
    seen = np.isfinite(tr.points[:, [3, 1, 0], 0])
    assert res.tracks.n == int(np.sum(seen.sum(axis=1) >= 2))
    with pytest.raises(InputError, match="no registered image named nope.png"):
        import_colmap(tmp_path, ["view_001.png", "nope.png"])


def test_distorted_model_is_undistorted(tmp_path):
    """OPENCV camera: the model holds distorted pixels; the import gives the ideal ones."""
    tr = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=0.0, seed=5))
    cam = ColmapCamera(1, "OPENCV", 512, 512, (tr.K[0, 0, 0], tr.K[0, 1, 1], tr.K[0, 0, 2], tr.K[0, 1, 2],
                                               -0.1, 0.02, 5e-4, -5e-4))
    x = (tr.points - cam.K[:2, 2]) / np.diag(cam.K)[:2]
    distorted = Tracks(cam.distort(x) * np.diag(cam.K)[:2] + cam.K[:2, 2], tr.K, tr.truth)
    write_colmap_text(tmp_path, distorted, tr.truth, triangulated_points(tr, tr.truth))
    lines = (tmp_path / "cameras.txt").read_text().splitlines()
    lines = [ln for ln in lines if ln.startswith("#")] + [
        f"{k + 1} OPENCV 512 512 " + " ".join(repr(float(v)) for v in cam.params) for k in range(tr.m)]
    (tmp_path / "cameras.txt").write_text("\n".join(lines) + "\n")
    back = import_colmap(tmp_path).tracks
    assert np.max(np.abs(back.points - tr.points)) < 1e-7


def test_malformed_models_name_file_and_line(tmp_path):
    tr = scene_with_gaps()
    write_colmap_text(tmp_path, tr, tr.truth, triangulated_points(tr, tr.truth))
    cams = (tmp_path / "cameras.txt").read_text().splitlines()
    bad = cams[:3] + [cams[3].replace("PINHOLE", "FULL_OPENCV")] + cams[4:]
    (tmp_path / "cameras.txt").write_text("\n".join(bad) + "\n")
    with pytest.raises(InputError, match=r"cameras.txt:4: unsupported camera model FULL_OPENCV"):
        import_colmap(tmp_path)
    (tmp_path / "cameras.txt").write_text("\n".join(cams[:3] + [cams[3] + " 7"] + cams[4:]) + "\n")
    with pytest.raises(InputError, match=r"cameras.txt:4: PINHOLE has 4 parameters, got 5"):
        import_colmap(tmp_path)
    (tmp_path / "cameras.txt").write_text("\n".join(cams) + "\n")
    ims = (tmp_path / "images.txt").read_text().splitlines()
    (tmp_path / "images.txt").write_text("\n".join(ims[:6] + [ims[6].replace(" 2 view_002", " x view_002")] + ims[7:]))
    with pytest.raises(InputError, match=r"images.txt:7: 'x' is not an integer"):
        import_colmap(tmp_path)
    (tmp_path / "images.txt").write_text("\n".join(ims[:5] + [ims[5] + " 3.0"] + ims[6:]))
    with pytest.raises(InputError, match=r"images.txt:6: POINTS2D must be triples"):
        import_colmap(tmp_path)
    (tmp_path / "images.txt").write_text("\n".join(ims))
    pts = (tmp_path / "points3D.txt").read_text().splitlines()
    (tmp_path / "points3D.txt").write_text("\n".join(pts[:2] + [pts[2].replace(" 255 ", " nan ", 1)] + pts[3:]))
    with pytest.raises(InputError, match=r"points3D.txt:3: NaN or infinite"):
        import_colmap(tmp_path)
    (tmp_path / "points3D.txt").unlink()
    with pytest.raises(InputError, match="no COLMAP model"):
        import_colmap(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        import_colmap(tmp_path / "missing")


def test_binary_model_through_pycolmap(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    tr = scene_with_gaps()
    write_colmap_text(tmp_path / "text", tr, tr.truth, triangulated_points(tr, tr.truth))
    (tmp_path / "bin").mkdir()
    pycolmap.Reconstruction(str(tmp_path / "text")).write_binary(str(tmp_path / "bin"))
    a, b = import_colmap(tmp_path / "text"), import_colmap(tmp_path / "bin")
    assert a.names == b.names
    assert np.array_equal(np.isnan(a.tracks.points), np.isnan(b.tracks.points))
    assert np.nanmax(np.abs(a.tracks.points - b.tracks.points)) < 1e-9
    assert np.allclose(a.tracks.truth.translations, b.tracks.truth.translations, atol=1e-12)


def test_import_colmap_command_then_solve_against_the_truth(tmp_path, capsys):
    tr = scene_with_gaps()
    write_colmap_text(tmp_path / "model", tr, tr.truth, triangulated_points(tr, tr.truth))
    out = tmp_path / "tracks.json"
    assert main(["import-colmap", str(tmp_path / "model"), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["tracks"] == tr.n and summary["images"][0] == "view_001.png"
    assert json.loads(out.read_text())["images"] == summary["images"]
    assert load_tracks(out).truth is not None
    assert main(["solve", str(out), "--json"]) == 0
    est = json.loads(capsys.readouterr().out)
    assert max(est["errors"]["rotation_deg"]) < 2.0 and est["uncertainty"]["meaningful"]


def test_import_colmap_bad_input_exits_2_without_output(tmp_path):
    (tmp_path / "model").mkdir()
    (tmp_path / "model" / "cameras.txt").write_text("1 FISHEYE 10 10 1 2 3 4\n")
    (tmp_path / "model" / "images.txt").write_text("")
    (tmp_path / "model" / "points3D.txt").write_text("")
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "import-colmap", str(tmp_path / "model"),
                        "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and not out.exists()
    assert r.stderr.count("\n") == 1 and "cameras.txt:1: unsupported camera model FISHEYE" in r.stderr


def test_solve_colmap_output_loads_in_pycolmap_with_the_estimated_poses(tmp_path, capsys):
    pycolmap = pytest.importorskip("pycolmap")
    tr = scene_with_gaps()
    tr.save(tmp_path / "t.json")
    model = tmp_path / "model"
    assert main(["solve", str(tmp_path / "t.json"), "--json", "--colmap", str(model)]) == 0
    est = json.loads(capsys.readouterr().out)
    motion = Motion(np.array(est["rotations"]), np.array(est["translations"]))
    assert np.linalg.norm(motion.translations) == pytest.approx(1.0)
    rec = pycolmap.Reconstruction(str(model))
    assert rec.num_reg_images() == tr.m and rec.num_points3D() == tr.n
    Rs, ps = motion.camera_poses()
    for k in range(tr.m):
        im = rec.find_image_with_name(f"view_{k + 1:03d}.png")
        pose = im.cam_from_world()
        assert np.allclose(pose.rotation.matrix(), Rs[k], atol=1e-12)
        assert np.allclose(pose.translation, ps[k], atol=1e-12)
    assert rec.compute_mean_reprojection_error() < 3.0  # 1 px noise
    # and the model imports back to the same tracks (observations as given)
    back = import_colmap(model).tracks
    assert np.nanmax(np.abs(back.points - tr.points)) < 1e-9
    assert np.allclose(back.truth.rotations, motion.rotations, atol=1e-12)


def test_colmap_output_folder_checked_before_the_solve(tmp_path):
    tr = scene_with_gaps()
    tr.save(tmp_path / "t.json")
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "cameras.bin").write_bytes(b"")
    assert main(["solve", str(tmp_path / "t.json"), "--colmap", str(tmp_path / "m")]) == 2
    (tmp_path / "f").write_text("x")
    assert main(["solve", str(tmp_path / "t.json"), "--colmap", str(tmp_path / "f")]) == 2


@pytest.mark.data
def test_run_colmap_on_templering_loads_in_pycolmap(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    from nec_casadi.data.datasets import data_dir

    root = data_dir() / "middlebury_templeRing"
    if not root.exists():
        pytest.skip(f"real data not found at {root} (set NEC_DATA_DIR)")
    images = [str(root / f"templeR000{k}.png") for k in (1, 2, 3)]
    model = tmp_path / "model"
    assert main(["run", *images, "--truth", str(root / "templeR_par.txt"), "--out", str(tmp_path / "o"),
                 "--no-figures", "--colmap", str(model)]) == 0
    rec = pycolmap.Reconstruction(str(model))
    assert sorted(im.name for im in rec.images.values()) == [Path(f).name for f in images]
    assert rec.num_points3D() > 50 and rec.compute_mean_reprojection_error() < 1.0
    motion = json.loads((tmp_path / "o" / "motion.json").read_text())
    back = import_colmap(model).tracks.truth
    assert np.allclose(back.rotations, motion["rotations"], atol=1e-12)
    assert motion["uncertainty"]["meaningful"]


def test_repeated_observation_in_one_image_keeps_the_first(tmp_path):
    tr = scene_with_gaps()
    write_colmap_text(tmp_path, tr, tr.truth, triangulated_points(tr, tr.truth))
    ims = (tmp_path / "images.txt").read_text().splitlines()
    k = len(ims[7].split()) // 3  # index of a new 2D point of image 2, a second observation of point 1
    ims[7] += " 100.5 200.5 1"
    (tmp_path / "images.txt").write_text("\n".join(ims) + "\n")
    lines = (tmp_path / "points3D.txt").read_text().splitlines()
    lines[2] += f" 2 {k}"  # point 1's track lists it, as in a model COLMAP writes
    (tmp_path / "points3D.txt").write_text("\n".join(lines) + "\n")
    res = import_colmap(tmp_path)
    assert res.repeated == 1
    assert np.nanmax(np.abs(res.tracks.points - tr.points)) < 1e-9
