"""Feature front ends (harris / sift / orb), 5-point LMedS hypotheses and OpenCV calibration files.

Synthetic images and scenes only (seeded); no shared data needed.
"""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from nec_casadi.errors import InputError
from nec_casadi.geometry import hat, rotation_error_deg, so3_exp
from nec_casadi.images.descriptors import (
    CorrelationMatcher,
    DescriptorMatcher,
    make_matcher,
    ratio_matches,
    unique_positions,
)
from nec_casadi.images.matching import correlation_matches, descriptors
from nec_casadi.images.robust_epipolar import lmeds_epipolar
from tests.images.test_real_images import texture, warp


@pytest.mark.parametrize("features, tol", [("sift", 1.0), ("orb", 3.0)])  # ORB: pyramid-level positions
def test_descriptor_matches_follow_a_known_warp(features, tol):
    a = texture(0)
    b, A = warp(a, angle=25.0, shift=(20.0, -15.0))  # beyond what 15x15 correlation survives
    m = make_matcher(features)
    f1, f2 = m.detect(a), m.detect(b)
    assert len(f1) > 200 and len(f2) > 200
    mt = m.match(f1, f2)
    assert len(mt) > 100, len(mt)
    pred = f1.points[mt.i1] @ A[:, :2].T + A[:, 2]
    err = np.linalg.norm(pred - f2.points[mt.i2], axis=1)
    assert np.mean(err < tol) > 0.9, np.median(err)  # measured 0.96 (sift, 1 px), 0.96 (orb, 3 px)
    assert len(set(mt.i1.tolist())) == len(mt) and len(set(mt.i2.tolist())) == len(mt)  # mutual
    assert np.all((mt.score > 0) & (mt.score <= 1))
    # re-matching: within a 3 px band around the predicted positions (as the epipolar band
    # of Section 7.1.4), the matches respect the band and are at least as many
    band = np.linalg.norm(f1.points @ A[:, :2].T + A[:, 2] - f2.points[:, None], axis=2).T < 3.0
    guided = m.match(f1, f2, band)
    assert np.all(band[guided.i1, guided.i2]) and len(guided) >= len(mt)


def test_ratio_test_and_mutual_check_on_a_distance_matrix():
    D = np.array([[1.0, 5.0, 9.0],   # row 0: clear best column 0
                  [4.0, 4.2, 9.0],   # row 1: ambiguous (4.0 / 4.2 > 0.8)
                  [9.0, 2.0, 2.1]])  # row 2: ambiguous between 1 and 2
    m = ratio_matches(D, None, 0.8)
    assert m.i1.tolist() == [0] and m.i2.tolist() == [0]
    np.testing.assert_allclose(m.score, [1 - 1 / 5])  # 1 - best / second best
    # removing the competitor of row 2 makes it unique, but column 1 prefers row 2 only then
    adm = np.ones_like(D, bool)
    adm[2, 2] = False
    m = ratio_matches(D, adm, 0.8)
    assert sorted(zip(m.i1.tolist(), m.i2.tolist())) == [(0, 0), (2, 1)]
    # without the cross check, a row whose best column prefers another row is kept
    D2 = np.array([[1.0, 9.0], [0.5, 9.0]])
    assert ratio_matches(D2, None, 0.8, cross_check=False).i1.tolist() == [0, 1]
    assert ratio_matches(D2, None, 0.8).i1.tolist() == [1]
    assert len(ratio_matches(np.zeros((0, 3)), None, 0.8)) == 0


def test_unique_positions_keeps_the_strongest_keypoint_per_position():
    pts = np.array([[10.0, 10.0], [10.1, 9.9], [30.0, 5.0], [10.0, 10.0]])
    keep = unique_positions(pts, np.array([0.1, 0.5, 0.2, 0.3]))
    assert keep.tolist() == [1, 2]


def test_the_harris_matcher_is_the_papers_correlation_rule():
    a = texture(3)
    b, _ = warp(a)
    m = make_matcher("harris")
    assert isinstance(m, CorrelationMatcher) and isinstance(make_matcher("sift"), DescriptorMatcher)
    f1, f2 = m.detect(a), m.detect(b)
    direct = correlation_matches(descriptors(a, f1.points), f1.points, descriptors(b, f2.points), f2.points)
    got = m.match(f1, f2)
    np.testing.assert_array_equal(got.i1, direct.i1)
    np.testing.assert_array_equal(got.i2, direct.i2)
    with pytest.raises(InputError, match="--features must be one of harris, sift, orb"):
        make_matcher("surf")
    with pytest.raises(InputError, match="no SIFT keypoints found in flat.png"):
        make_matcher("sift").detect(np.full((100, 100), 128, np.float32), "flat.png")


def _planar_scene(seed: int, n: int = 200, on_plane: float = 0.75, outliers: float = 0.15):
    """Two views of a scene whose points are mostly on one plane, with wrong matches."""
    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    X = np.c_[rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(3.0, 6.0, n)]
    plane = rng.random(n) < on_plane
    X[plane, 2] = 4.5 + 0.3 * X[plane, 0]
    R, p = so3_exp(np.array([0.05, -0.25, 0.03])), np.array([1.0, 0.1, 0.15])
    u1 = X @ K.T
    u2 = (X @ R.T + p) @ K.T
    u1, u2 = u1[:, :2] / u1[:, 2:], u2[:, :2] / u2[:, 2:]
    u1 += rng.normal(0, 0.5, u1.shape)
    u2 += rng.normal(0, 0.5, u2.shape)
    bad = rng.random(n) < outliers
    u2[bad] = rng.uniform([0, 0], [640, 480], (bad.sum(), 2))
    return u1, u2, K, R, p


def test_five_point_lmeds_recovers_a_plane_dominated_geometry():
    from nec_casadi.solvers.initialization import decompose_essential

    def rotation_error(seed, hypotheses):
        u1, u2, K, R, p = _planar_scene(seed)
        fit = lmeds_epipolar(u1, u2, K, K, subsets=300, seed=seed, hypotheses=hypotheses)
        x1 = np.c_[u1, np.ones(len(u1))] @ np.linalg.inv(K).T
        x2 = np.c_[u2, np.ones(len(u2))] @ np.linalg.inv(K).T
        R_est, _ = decompose_essential(fit.E, x1[fit.inliers], x2[fit.inliers])
        E_true = hat(p) @ R / np.linalg.norm(p)
        return rotation_error_deg(R_est, R), fit, min(np.linalg.norm(fit.E - E_true), np.linalg.norm(fit.E + E_true))

    linear = []
    for seed in range(6):
        err, fit, e_dist = rotation_error(seed, "five_point")
        assert err < 0.5 and e_dist < 0.05, (seed, err, e_dist)
        assert fit.sigma < 2.0  # measured 1.1-1.4 (0.5 px noise per coordinate)
        linear.append(rotation_error(seed, "linear")[0])
    # 8-point hypotheses of coplanar subsets win some of these: measured 13-15 deg on 3 of 6 seeds
    assert sum(e > 5.0 for e in linear) >= 2, linear


def _write_opencv_yaml(path, K, dist=None):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("camera_matrix", K)
    if dist is not None:
        fs.write("distortion_coefficients", dist.reshape(-1, 1))
    fs.release()


def test_opencv_yaml_and_xml_calibration_files(tmp_path):
    from nec_casadi.images.calibration_files import load_camera

    K = np.array([[536.0, 0, 342.3], [0, 535.0, 235.6], [0, 0, 1]])
    dist = np.array([-0.266, -0.0386, 0.0018, -0.0003, 0.238])
    for name in ("cam.yml", "cam.yaml", "cam.xml"):
        _write_opencv_yaml(tmp_path / name, K, dist)
        K2, d2 = load_camera(tmp_path / name)
        np.testing.assert_allclose(K2, K)
        np.testing.assert_allclose(d2, dist)
    _write_opencv_yaml(tmp_path / "nodist.yml", K)
    assert load_camera(tmp_path / "nodist.yml")[1] is None
    (tmp_path / "bad.yml").write_text("camera_matrix: [1, 2\n  bar: }}")
    _write_opencv_yaml(tmp_path / "k2.yml", np.eye(2))
    _write_opencv_yaml(tmp_path / "baddist.yml", K, np.array([0.1, 0.2, 0.3]))
    cases = {"bad.yml": "not a readable OpenCV YML file", "k2.yml": "camera_matrix must be 3x3",
             "baddist.yml": "distortion_coefficients must have", "missing.yml": "no such file"}
    for name, msg in cases.items():
        with pytest.raises(InputError, match=msg):
            load_camera(tmp_path / name)


def test_nec_track_reads_an_opencv_calibration_and_reports_bad_ones(tmp_path):
    a = texture(1)
    b, _ = warp(a, angle=2.0)
    for name, img in (("a.png", a), ("b.png", b)):
        cv2.imwrite(str(tmp_path / name), img.astype(np.uint8))
    _write_opencv_yaml(tmp_path / "cam.yml", np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]))
    (tmp_path / "bad.yml").write_text("%YAML:1.0\n---\nfoo: 1\n")
    out = tmp_path / "t.json"

    def track(calib, *extra):
        return subprocess.run([sys.executable, "-m", "nec_casadi", "track", str(tmp_path / "a.png"),
                               str(tmp_path / "b.png"), "--calib", str(tmp_path / calib), "--out", str(out),
                               "--json", *extra], capture_output=True, text=True)

    r = track("bad.yml")
    assert r.returncode == 2 and r.stderr.strip().endswith("bad.yml: no camera_matrix"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
    r = track("cam.yml", "--features", "sift", "--ratio", "0")
    assert r.returncode == 2 and "--ratio must be in (0, 1]" in r.stderr and not out.exists()
    r = track("cam.yml", "--features", "harris")
    # a warped plane: LMedS may fit it or call it unreliable, but the YAML camera is what is used
    assert r.returncode in (0, 2) and "Traceback" not in r.stderr, r.stderr
    if r.returncode == 0:
        from nec_casadi.data.tracks import load_tracks

        np.testing.assert_allclose(load_tracks(out).K[0], [[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    else:
        assert "a.png and b.png" in r.stderr
