"""SIFT tracks on the shared house and temple sequences, wide pairs, OpenCV YAML calibration.

Uses the shared real data; skipped with a clear message when it is absent.  The
thresholds are the measured values of docs/real_images.md ("Feature front ends")
with a margin; re-measure with ``python -m nec_casadi.studies.feature_front_ends``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from nec_casadi.data.datasets import truth_for_images, vgg_image_paths
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.geometry import hat
from nec_casadi.images.robust_epipolar import pixel_F
from nec_casadi.images.tracking import TrackOptions, track_images
from nec_casadi.pipeline import solve
from nec_casadi.studies.feature_front_ends import correct_fraction
from tests.conftest import DATA, HOUSE, NEEDS_DATA, TEMPLE

pytestmark = NEEDS_DATA
SIFT = TrackOptions(features="sift")


def _temple(*views):
    return [TEMPLE / f"templeR{v:04d}.png" for v in views]


def _estimate(paths, truth, opt=SIFT):
    mot, K = truth_for_images(truth, paths)
    res = track_images(paths, K, opt=opt)
    est, kept = solve(Tracks(res.tracks.points, res.tracks.K, mot))
    return res, est, kept, mot, K


def test_sift_tracks_the_house_sequence():
    res, est, kept, _, _ = _estimate(vgg_image_paths(HOUSE, (0, 1, 2)), HOUSE / "3D")
    assert res.summary["features"] == "sift" and res.summary["lmeds_hypotheses"] == "five_point"
    assert est.converged, est.status
    # measured: 187 tracks, 174 kept, rotation errors 0.14 0.14 deg, translation at most 0.60 deg
    assert kept.sum() >= 120
    assert max(est.errors["rotation_deg"]) < 0.4
    assert max(est.errors["translation_deg"]) < 2.0


def test_sift_tracks_the_temple_sequence():
    res, est, kept, _, _ = _estimate(_temple(1, 2, 3), TEMPLE / "templeR_par.txt")
    assert est.converged, est.status
    # measured: 195 tracks, 176 kept, rotation errors 0.08 0.26 deg, translation at most 1.37 deg
    assert kept.sum() >= 120
    assert max(est.errors["rotation_deg"]) < 0.5
    assert max(est.errors["translation_deg"]) < 3.0


def test_sift_tracks_the_wide_house_pair_that_correlation_cannot_match():
    paths = vgg_image_paths(HOUSE, (0, 3))  # 28.6 deg: 48% of the correlation matches are correct
    with pytest.raises(InputError, match="unreliable epipolar geometry between house.000.pgm and house.003"):
        _estimate(paths, HOUSE / "3D", TrackOptions(features="harris"))
    res, est, kept, mot, K = _estimate(paths, HOUSE / "3D")
    R, p = mot.pair(0, 1)
    mt = res.pair_matches[0]
    frac = correct_fraction(pixel_F(hat(p) @ R, K[0], K[1]), res.corners[0][mt.i1], res.corners[1][mt.i2])
    # measured: 207 final matches, 100% within 2 px of the GT epipolar lines; 0.40 deg rotation error
    assert len(mt) > 120 and frac > 0.9
    assert est.converged and est.errors["rotation_deg"][0] < 1.0


def test_the_61_degree_temple_pair_is_reported_not_fitted(tmp_path):
    """templeRing 4-7 (a side view and a view from above): 9% of the SIFT matches are correct."""
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "track", *map(str, _temple(4, 7)), "--truth",
                        str(TEMPLE / "templeR_par.txt"), "--features", "sift", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "templeR0004.png and templeR0007.png" in err
    assert not out.exists()


def test_nec_run_reads_the_opencv_yaml_calibration(tmp_path):
    from nec_casadi.images.calibration_files import load_camera

    yml = DATA / "opencv_chessboard_9x6" / "left_intrinsics.yml"
    K, dist = load_camera(yml)
    # the data README's reference values
    np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], [535.9157, 535.9157, 342.2832, 235.5708],
                               atol=1e-3)
    np.testing.assert_allclose(dist, [-0.26637, -0.03859, 0.00178, -0.00028, 0.23839], atol=1e-5)
    # the temple images with that (wrong) camera: only that the YAML is read and used
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "track", *map(str, _temple(1, 2)), "--calib", str(yml),
                        "--features", "sift", "--out", str(out), "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["undistorted"] is True
    tr = json.loads(out.read_text())
    np.testing.assert_allclose(np.asarray(tr["K"]).reshape(-1, 3, 3)[0], K)
