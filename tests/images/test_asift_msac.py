"""ASIFT front end, the distinct-second-best ratio test, MSAC at low inlier fractions.

Synthetic images and scenes only (seeded); no shared data needed.  The
measurements on the shared sequences are in docs/real_images.md ("Feature
front ends"), re-measured by ``python -m nec_casadi.studies.feature_front_ends``.
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.errors import InputError
from nec_casadi.geometry import rotation_error_deg, so3_exp
from nec_casadi.images.descriptors import DescriptorMatcher, DescriptorOptions, ratio_matches
from nec_casadi.images.robust_epipolar import (
    MAX_SIGMA,
    lmeds_epipolar,
    msac_epipolar,
    required_subsets,
    rotation_disagreement_deg,
)
from nec_casadi.images.tracking import TrackOptions
from tests.images.test_real_images import texture, warp


def _scene(seed: int, n: int = 200, outliers: float = 0.6):
    """Two calibrated views of a generic scene, 0.3 px noise, ``outliers`` of the matches random."""
    rng = np.random.default_rng(seed)
    K = np.array([[600.0, 0, 320], [0, 600, 240], [0, 0, 1]])
    X = np.c_[rng.uniform(-1.5, 1.5, (n, 2)), rng.uniform(3.0, 6.0, n)]
    R, p = so3_exp(np.array([0.1, -0.5, 0.05])), np.array([1.0, 0.1, 0.2])
    u1, u2 = X @ K.T, (X @ R.T + p) @ K.T
    u1, u2 = u1[:, :2] / u1[:, 2:], u2[:, :2] / u2[:, 2:]
    u1 += rng.normal(0, 0.3, u1.shape)
    u2 += rng.normal(0, 0.3, u2.shape)
    bad = rng.random(n) < outliers
    u2[bad] = rng.uniform([0, 0], [640, 480], (bad.sum(), 2))
    return u1, u2, K, R, ~bad


def _rotation(fit, u1, u2, K):
    from nec_casadi.solvers.initialization import decompose_essential

    x1 = np.c_[u1, np.ones(len(u1))] @ np.linalg.inv(K).T
    x2 = np.c_[u2, np.ones(len(u2))] @ np.linalg.inv(K).T
    return decompose_essential(fit.E, x1[fit.inliers], x2[fit.inliers])[0]


@pytest.mark.parametrize("seed", [0, 1])
def test_msac_fits_where_lmeds_breaks_down(seed):
    u1, u2, K, R, good = _scene(seed)  # 40% right matches: beyond the LMedS breakdown point
    lmeds = lmeds_epipolar(u1, u2, K, K, subsets=300, seed=seed, hypotheses="five_point", refine=False)
    assert lmeds.sigma > MAX_SIGMA  # the least median is that of wrong matches
    fit = msac_epipolar(u1, u2, K, K, subsets=300, seed=seed)
    assert rotation_error_deg(_rotation(fit, u1, u2, K), R) < 0.3
    assert fit.sigma < 1.0 and fit.status == "ok"
    # the inliers are the right matches (a random match within 2 px of its line is rare)
    assert np.mean(fit.inliers[good]) > 0.95 and np.mean(fit.inliers[~good]) < 0.05
    other = msac_epipolar(u1, u2, K, K, subsets=300, seed=seed + 7919)
    assert rotation_disagreement_deg(fit, other, u1, u2, K, K) < 0.3


def test_required_subsets_is_the_ransac_count():
    assert required_subsets(0.35, 5, 0.999) == pytest.approx(np.log(1e-3) / np.log(1 - 0.35**5))
    assert required_subsets(0.0, 5, 0.999) == np.inf and required_subsets(1.0, 5, 0.999) == 1.0
    assert 1300 < required_subsets(0.35, 5, 0.999) < 1330  # the templeRing 5-6 fraction with asift


def test_distinct_second_best_ignores_near_copies_of_the_best():
    # row 0's best column 0 has a near copy (column 1, 1 px away): the plain ratio test rejects it
    D = np.array([[1.0, 1.1, 5.0]])
    p1 = np.array([[0.0, 0.0]])
    p2 = np.array([[10.0, 10.0], [11.0, 10.0], [50.0, 50.0]])
    assert len(ratio_matches(D, None, 0.8, cross_check=False)) == 0
    m = ratio_matches(D, None, 0.8, cross_check=False, positions=(p1, p2, 6.0))
    assert m.i2.tolist() == [0]
    np.testing.assert_allclose(m.score, [1 - 1 / 5])


def test_asift_matches_follow_a_known_warp():
    a = texture(0, size=(240, 320))  # a quarter of the image: ASIFT runs SIFT on ~40 simulated views
    b, A = warp(a, angle=25.0, shift=(10.0, -8.0))
    m = DescriptorMatcher("asift", DescriptorOptions(asift_max_features=3000))
    f1, f2 = m.detect(a), m.detect(b)
    mt = m.match(f1, f2)
    assert len(mt) > 300, len(mt)  # measured 1255
    err = np.linalg.norm(f1.points[mt.i1] @ A[:, :2].T + A[:, 2] - f2.points[mt.i2], axis=1)
    # positions mapped back from the simulated tilts are coarser than SIFT's: measured 74% within
    # 1 px, 95% within 3 px (SIFT: 96% within 1 px, tests/images/test_descriptors.py)
    assert np.mean(err < 3.0) > 0.9, np.median(err)
    assert len(set(mt.i1.tolist())) == len(mt) and len(set(mt.i2.tolist())) == len(mt)


def test_robust_fit_choice_is_checked():
    with pytest.raises(InputError, match="robust fit must be one of auto, lmeds, msac, got 'ransac'"):
        TrackOptions(robust="ransac")
    assert TrackOptions(features="asift").lmeds_hypotheses() == "five_point"
