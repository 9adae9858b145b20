"""Section 7.1 pipeline on synthetic images and correspondences (no shared data needed)."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.geometry import hat, motion_errors
from nec_casadi.images.features import HarrisOptions, harris_corners
from nec_casadi.images.matching import correlation_matches, descriptors
from nec_casadi.images.robust_epipolar import epipolar_distances, lmeds_epipolar, pixel_F
from nec_casadi.pipeline import chi2_quantile, error_tables, solve, triangulate


def texture(seed: int, size=(480, 640)) -> np.ndarray:
    """A random blob texture with many corners."""
    rng = np.random.default_rng(seed)
    img = np.zeros(size, np.float32)
    for _ in range(400):
        x, y = rng.integers(0, size[1]), rng.integers(0, size[0])
        w, h = rng.integers(4, 25, size=2)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), float(rng.uniform(40, 255)), -1)
    return cv2.GaussianBlur(img, (0, 0), 1.0)


def warp(img: np.ndarray, angle=3.0, shift=(12.0, -7.0)) -> tuple[np.ndarray, np.ndarray]:
    c = (img.shape[1] / 2, img.shape[0] / 2)
    A = cv2.getRotationMatrix2D(c, angle, 1.0)
    A[:, 2] += shift
    return cv2.warpAffine(img, A, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR), A


def test_harris_and_correlation_matching_follow_a_known_warp():
    a = texture(0)
    b, A = warp(a)
    c1 = harris_corners(a, HarrisOptions())
    c2 = harris_corners(b, HarrisOptions())
    assert len(c1) > 100 and len(c2) > 100
    m = correlation_matches(descriptors(a, c1), c1, descriptors(b, c2), c2)
    assert len(m) > 50
    pred = c1[m.i1] @ A[:, :2].T + A[:, 2]
    err = np.linalg.norm(pred - c2[m.i2], axis=1)
    assert np.mean(err < 1.0) > 0.9, np.median(err)
    assert np.all(m.score > 0.8)
    # mutual: no corner used twice
    assert len(set(m.i1.tolist())) == len(m) and len(set(m.i2.tolist())) == len(m)


def test_lmeds_finds_the_epipolar_geometry_among_outliers():
    tr = simulate(SceneSpec(motions="XY", points=150, noise_px=0.5, seed=2))
    u1, u2 = tr.points[:, 0].copy(), tr.points[:, 1].copy()
    rng = np.random.default_rng(3)
    bad = rng.random(len(u1)) < 0.35
    u2[bad] = rng.uniform(0, 500, size=(bad.sum(), 2))
    fit = lmeds_epipolar(u1, u2, tr.K[0], tr.K[1], subsets=500, seed=1)
    R, p = tr.truth.pair(0, 1)
    F_true = pixel_F(hat(p) @ R, tr.K[0], tr.K[1])
    d2, _ = epipolar_distances(F_true, u1, u2)
    truly_in = d2 < 2.0
    assert np.mean(fit.inliers[~bad]) > 0.9
    assert np.mean(fit.inliers[bad & ~truly_in]) < 0.1
    assert np.mean(d2[fit.inliers]) < 1.0
    with pytest.raises(InputError, match="too few matches for LMedS between a.png and b.png"):
        lmeds_epipolar(u1[:5], u2[:5], tr.K[0], tr.K[1], name="a.png and b.png")


def test_triangulation_is_exact_on_noise_free_tracks():
    tr = simulate(SceneSpec(motions="XX-YY-ZY", points=30, noise_px=0.0, seed=4))
    mot = tr.truth
    X = triangulate(tr.calibrated(), mot)
    x0 = tr.calibrated()[:, 0]
    assert np.all(X[:, 2] > 0)
    np.testing.assert_allclose(X[:, :2] / X[:, 2:], x0[:, :2], atol=1e-9)
    R, p = mot.pair(0, 3)
    q = X @ R.T + p
    np.testing.assert_allclose(q[:, :2] / q[:, 2:], tr.calibrated()[:, 3, :2], atol=1e-9)


def test_chi_square_quantiles():
    # chi2 0.999 quantiles for 1, 3 and 10 degrees of freedom (statistical tables)
    np.testing.assert_allclose(chi2_quantile(np.array([1, 3, 10]), 3.090), [10.83, 16.27, 29.59], rtol=0.05)


def test_robust_solve_rejects_tracks_slid_along_the_epipolar_line():
    tr = simulate(SceneSpec(motions="XX-YY", points=60, noise_px=0.5, seed=6))
    pts = tr.points.copy()
    R, p = tr.truth.pair(1, 2)
    F = pixel_F(hat(p) @ R, tr.K[1], tr.K[2])
    slid = [0, 1, 2, 3, 4]
    for i in slid:  # move view 3 along its epipolar line of view 2 by 15 px
        line = F @ np.r_[pts[i, 1], 1.0]
        t = np.array([line[1], -line[0]]) / np.hypot(line[0], line[1])
        pts[i, 2] += 15.0 * t
    bad = Tracks(pts, tr.K, tr.truth)
    est, kept = solve(bad)
    assert not np.any(kept[slid])
    assert kept.sum() >= 50
    assert est.converged
    plain, _ = solve(bad, reject=False)
    assert max(est.errors["rotation_deg"]) < max(plain.errors["rotation_deg"])
    table = error_tables(est.errors)
    assert "| 1-2 |" in table and "Scale Error" in table


def _nec(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "nec_casadi", *args], capture_output=True, text=True, cwd=cwd)


def _bad_track(tmp_path, *names, extra=()):
    out = tmp_path / "t.json"
    r = _nec("track", *[str(tmp_path / n) for n in names], "--K", "500,500,320,240", "--out", str(out), *extra)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not out.exists()
    return r.stderr


def test_track_bad_input_names_the_image(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), texture(1).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "small.png"), texture(1, (240, 320)).astype(np.uint8))
    cv2.imwrite(str(tmp_path / "flat1.png"), np.full((480, 640), 128, np.uint8))
    cv2.imwrite(str(tmp_path / "flat2.png"), np.full((480, 640), 128, np.uint8))
    noise = cv2.GaussianBlur(np.random.default_rng(5).uniform(0, 255, (480, 640)).astype(np.float32), (0, 0), 1.5)
    cv2.imwrite(str(tmp_path / "other.png"), np.clip(2 * (noise - 128) + 128, 0, 255).astype(np.uint8))
    (tmp_path / "junk.png").write_text("not an image")
    assert "small.png" in _bad_track(tmp_path, "a.png", "small.png")
    assert "cannot read image" in _bad_track(tmp_path, "a.png", "junk.png")
    assert "missing.png" in _bad_track(tmp_path, "a.png", "missing.png")
    assert "no corners found in" in _bad_track(tmp_path, "flat1.png", "flat2.png")
    err = _bad_track(tmp_path, "a.png", "other.png")
    # unrelated images: the LMedS fit of their chance matches is flagged as unreliable (or too few remain)
    assert ("too few matches" in err or "unreliable epipolar geometry" in err) and "a.png" in err and "other.png" in err


def test_track_bad_lmeds_flags(tmp_path):
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(tmp_path / name), texture(1).astype(np.uint8))
    err = _bad_track(tmp_path, "a.png", "b.png", extra=("--lmeds-hypotheses", "quadratic"))
    assert "--lmeds-hypotheses" in err and "linear" in err
    for bad in ("0", "-1", "nan"):
        assert "--max-sigma must be > 0" in _bad_track(tmp_path, "a.png", "b.png", extra=("--max-sigma", bad))


def test_solve_bad_grammian_threshold(tmp_path):
    import json

    f = tmp_path / "s.json"
    f.write_text(json.dumps(simulate(SceneSpec(motions="XX-YY", points=20, seed=0)).to_json()))
    for bad in ("-1", "1", "nan"):
        r = _nec("solve", str(f), "--grammian-threshold", bad)
        assert r.returncode == 2, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "--grammian-threshold must be in [0, 1)" in r.stderr


def test_calibrate_bad_input(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"c{i}.png"), texture(i).astype(np.uint8))
    out = tmp_path / "calib.json"
    r = _nec("calibrate", *[str(tmp_path / f"c{i}.png") for i in range(3)], "--out", str(out))
    assert r.returncode == 2 and "no 9x6 chessboard corners found in" in r.stderr and "c0.png" in r.stderr
    assert not out.exists()
    r = _nec("calibrate", str(tmp_path / "c0.png"), "--board", "9by6", "--out", str(out))
    assert r.returncode == 2 and "--board" in r.stderr


def test_motion_errors_of_solve_use_truth():
    tr = simulate(SceneSpec(motions="XX-YY", points=30, noise_px=0.5, seed=8))
    est, kept = solve(tr)
    ref = motion_errors(est.motion.rotations, est.motion.translations, tr.truth.rotations, tr.truth.translations)
    assert est.errors == ref


def test_undistortion_inverts_the_opencv_distortion_model():
    from nec_casadi.images.tracking import undistort

    K = np.array([[536.0, 0, 342.3], [0, 536.0, 235.6], [0, 0, 1]])
    dist = np.array([-0.266, -0.0386, 0.0018, -0.0003, 0.238])
    rng = np.random.default_rng(11)
    X = np.c_[rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(1.5, 3.0, 50)]
    distorted, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, dist)
    ideal, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, None)
    back = undistort(distorted.reshape(-1, 2), K, dist)
    np.testing.assert_allclose(back, ideal.reshape(-1, 2), atol=0.05)
    assert np.max(np.abs(distorted.reshape(-1, 2) - ideal.reshape(-1, 2))) > 5  # the model matters here
    np.testing.assert_array_equal(undistort(ideal.reshape(-1, 2), K, None), ideal.reshape(-1, 2))


def test_partial_track_chains_are_maximal_runs():
    from nec_casadi.images.matching import Matches
    from nec_casadi.images.tracking import _chain

    def mt(a, b):
        return Matches(np.array(a), np.array(b), np.ones(len(a)))

    # corner 0 of image 0 runs 0->1->2->3; corner 1 of image 1 starts a run 1->2 (two views)
    chain = _chain([mt([0], [0]), mt([0, 1], [0, 2]), mt([0], [1])], [2, 3, 3, 2], 2)
    rows = {tuple(r) for r in chain.tolist()}
    assert rows == {(0, 0, 0, 1), (-1, 1, 2, -1)}
    assert _chain([mt([0], [0]), mt([0, 1], [0, 2]), mt([0], [1])], [2, 3, 3, 2], 4).shape == (1, 4)
