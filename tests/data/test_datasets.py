"""Shared real data (../shared/data or $NEC_DATA_DIR): loaders, calibration, estimates, nec run.

Skipped with a clear message when the data folder is absent.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from nec_casadi.data.datasets import (
    read_middlebury_par,
    relative_motion,
    truth_for_images,
    vgg_cameras,
    vgg_image_paths,
    vgg_model_house,
)
from nec_casadi.geometry import hat
from nec_casadi.images.robust_epipolar import epipolar_distances, pixel_F
from tests.conftest import CHESS, HOUSE, NEEDS_DATA, TEMPLE

pytestmark = NEEDS_DATA


def test_vgg_loader_reproduces_the_readme_worked_example():
    tr = vgg_model_house(views=(0, 1))
    assert tr.n == 298
    np.testing.assert_allclose(tr.K[0], [[666.2647, -1.9125, 399.0122], [0, 672.7446, 265.9638], [0, 0, 1]],
                               atol=1e-3)
    R, p = tr.truth.rotations[0], tr.truth.translations[0]
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[0], [0.9822, -0.0660, 0.1756], atol=1e-4)
    np.testing.assert_allclose(p, [-0.9600, -0.0353, -0.0378], atol=1e-4)
    cams = vgg_cameras(HOUSE, [0])
    assert np.linalg.det(cams[0].R) == pytest.approx(-1.0)  # the mirrored world frame (quirk a)
    # GT correspondences lie near their GT epipolar lines (README: mean 0.27 px)
    d2, _ = epipolar_distances(pixel_F(hat(p) @ R, tr.K[0], tr.K[1]), tr.points[:, 0], tr.points[:, 1])
    assert np.mean(d2) < 0.5


def test_vgg_tracks_keep_nulls_for_unseen_views():
    tr = vgg_model_house(views=range(10))
    assert tr.n == 672 and int(tr.visible.sum()) == 2846
    assert int(np.all(tr.visible, axis=1).sum()) == 7
    assert tr.to_json()["tracks"][0].count(None) == int((~tr.visible[0]).sum())


def test_middlebury_loader_reproduces_the_readme_worked_example():
    cams = read_middlebury_par(TEMPLE / "templeR_par.txt")
    assert len(cams) == 47
    mot = relative_motion([cams["templeR0001.png"], cams["templeR0002.png"]])
    np.testing.assert_allclose(mot.rotations[0][1], [0.01909, 0.99108, 0.13191], atol=1e-4)
    np.testing.assert_allclose(mot.translations[0], [0.00043, -0.07505, 0.00414], atol=1e-5)
    m2, K = truth_for_images(TEMPLE / "templeR_par.txt", ["x/templeR0001.png", "templeR0002.png"])
    np.testing.assert_allclose(m2.rotations, mot.rotations)
    assert K.shape == (2, 3, 3) and K[0, 0, 0] == pytest.approx(1520.4)


def test_calibration_agrees_with_opencv_reference_within_one_percent():
    from nec_casadi.images.calibration import calibrate, read_opencv_intrinsics

    cal = calibrate(sorted(CHESS.glob("left*.jpg")))
    Kr, dr = read_opencv_intrinsics(CHESS / "left_intrinsics.yml")
    assert len(cal.images_used) == 13 and cal.image_size == (640, 480)
    for i, j in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert cal.K[i, j] == pytest.approx(Kr[i, j], rel=0.01)
    assert cal.dist[0] == pytest.approx(dr[0], abs=0.02)
    assert cal.rms_px < 1.0


def test_missing_observation_solver_on_the_ten_house_views():
    from nec_casadi.pipeline import solve

    tr = vgg_model_house(views=range(10))
    est, kept = solve(tr)
    assert est.converged, est.status
    assert max(est.errors["rotation_deg"]) < 1.0
    assert max(est.errors["translation_deg"]) < 3.0


def test_track_house_images_against_ground_truth_epipolar_geometry():
    from nec_casadi.images.tracking import track_images

    paths = vgg_image_paths(HOUSE, (0, 1, 2))
    mot, K = truth_for_images(HOUSE / "3D", paths)
    res = track_images(paths, K)
    pts = res.tracks.points
    assert res.tracks.n >= 50
    for j, k in [(0, 1), (1, 2), (0, 2)]:
        R, p = mot.pair(j, k)
        d2, _ = epipolar_distances(pixel_F(hat(p) @ R, K[j], K[k]), pts[:, j], pts[:, k])
        assert np.median(d2) < 1.0 and np.mean(d2 < 3.0) > 0.9
    assert 0 < res.summary["mean_epipolar_distance_px"] < 1.0


def test_nec_run_on_four_temple_images(tmp_path):
    imgs = [str(TEMPLE / f"templeR{v:04d}.png") for v in range(1, 5)]
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "run", *imgs, "--truth",
                        str(TEMPLE / "templeR_par.txt"), "--out", str(out), "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    for name in ["motion.json", "tracks.json", "tables.md", "points.ply", "correspondences.png",
                 "reconstruction.png"]:
        assert (out / name).stat().st_size > 0, name
    assert obj["converged"], obj["status"]
    assert obj["status"] == "converged_decrement" and not obj["degenerate_directions"], obj["notes"]
    assert max(obj["errors"]["rotation_deg"]) < 2.0
    assert max(obj["errors"]["scale_error"]) < 0.08  # measured 3.8%, 3.9% (9% with the flat scale)
    assert "| 1-2 |" in (out / "tables.md").read_text()
    ply = (out / "points.ply").read_text().splitlines()
    assert ply[0] == "ply" and int(ply[2].split()[-1]) == len(ply) - 10


def test_nec_track_writes_a_tracks_file_that_nec_solve_reads(tmp_path):
    from nec_casadi.data.tracks import load_tracks

    imgs = [str(p) for p in vgg_image_paths(HOUSE, (0, 1, 2))]
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "track", *imgs, "--truth", str(HOUSE / "3D"),
                        "--out", str(out), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    for key in ["corners", "initial_matches", "lmeds_inliers", "matches", "tracks",
                "mean_epipolar_distance_px"]:
        assert key in summary
    tr = load_tracks(out)
    assert tr.n == summary["tracks"] and tr.K.shape == (3, 3, 3) and tr.truth is not None
    assert abs(tr.K[1, 0, 0] - tr.K[0, 0, 0]) > 1  # per-view K from the P matrices


def test_nec_calibrate_json_matches_the_written_file(tmp_path):
    out = tmp_path / "calib.json"
    imgs = [str(p) for p in sorted(CHESS.glob("left*.jpg"))[:6]]
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "calibrate", *imgs, "--out", str(out), "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    assert obj == json.loads(out.read_text())
    assert set(obj) == {"K", "dist", "rms_px", "image_size", "images_used", "status", "warnings",
                        "std_intrinsics_px"}
    assert obj["status"] == "ok" and obj["warnings"] == []
    assert obj["image_size"] == [640, 480] and len(obj["dist"]) == 5 and len(obj["images_used"]) == 6
