"""Wide baselines matched directly (issue 7): LMedS hypotheses and the unreliable-pair check.

Uses the shared real data; skipped with a clear message when it is absent.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from nec_casadi.data.datasets import truth_for_images, vgg_image_paths
from nec_casadi.geometry import hat
from nec_casadi.images.robust_epipolar import epipolar_distances, pixel_F
from tests.conftest import HOUSE, NEEDS_DATA, TEMPLE

pytestmark = NEEDS_DATA


def _correct_fraction(res, mot, K, tol=2.0):
    """Fraction of the final matches of pair 0-1 within tol px of the ground-truth epipolar lines."""
    R, p = mot.pair(0, 1)
    F = pixel_F(hat(p) @ R, K[0], K[1])
    mt = res.pair_matches[0]
    d2, d1 = epipolar_distances(F, res.corners[0][mt.i1], res.corners[1][mt.i2])
    return float(np.mean(np.sqrt((d2**2 + d1**2) / 2) < tol)), len(mt)


def test_linear_lmeds_hypotheses_raise_the_correct_match_fraction_on_a_wide_pair():
    from nec_casadi.images.tracking import TrackOptions, track_images

    paths = vgg_image_paths(HOUSE, (0, 2))  # about 20 deg apart, 38% of the correlation matches wrong
    mot, K = truth_for_images(HOUSE / "3D", paths)
    old = track_images(paths, K, opt=TrackOptions(features="harris", hypotheses="essential", max_sigma=np.inf))
    new = track_images(paths, K, opt=TrackOptions(features="harris"))
    f_old, n_old = _correct_fraction(old, mot, K)
    f_new, n_new = _correct_fraction(new, mot, K)
    # measured: essential 0.92 of 99 matches, linear 1.00 of 185
    assert f_new > 0.98 and n_new > 150
    assert f_new > f_old and n_new > 1.5 * n_old
    assert new.summary["lmeds_sigma_px"][0] < 2.0


def test_house_views_0_2_4_6_matched_directly_give_the_motion():
    from nec_casadi.data.tracks import Tracks
    from nec_casadi.images.tracking import TrackOptions, track_images
    from nec_casadi.pipeline import solve

    paths = vgg_image_paths(HOUSE, (0, 2, 4, 6))
    mot, K = truth_for_images(HOUSE / "3D", paths)
    res = track_images(paths, K, opt=TrackOptions(features="harris"))
    est, kept = solve(Tracks(res.tracks.points, res.tracks.K, mot))
    assert est.converged, est.status
    # measured: 0.09 0.25 0.30 deg (before: 22 19 22 deg from 12 tracks)
    assert max(est.errors["rotation_deg"]) < 1.0
    assert max(est.errors["translation_deg"]) < 2.0


def test_nec_track_reports_a_pair_too_wide_for_correlation(tmp_path):
    imgs = [str(TEMPLE / f"templeR{v:04d}.png") for v in (4, 7)]  # 61 deg apart: 15% correct matches
    out = tmp_path / "t.json"
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "track", *imgs, "--truth",
                        str(TEMPLE / "templeR_par.txt"), "--out", str(out), "--features", "harris"],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "unreliable epipolar geometry" in err and "templeR0004.png" in err and "templeR0007.png" in err
    assert not out.exists()
