"""The Grammian rule grounded in the noise (issue 13 item 2): selection and diagnostics.

A constraint whose gradient (a column of E.X, eq. 4.14) is within NOISE_K standard deviations
of its own noise (the noise of x and the uncertainty of the estimated epipoles) is not
informative.  References: paper eq. 4.14, Comment 1; derivations/noise_grammian.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.comparisons.compare import compare_methods
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.geometry import essential
from nec_casadi.objective.constraints import (
    constraint_pairs,
    grammians,
    reciprocal_condition,
    select,
)
from nec_casadi.objective.epipolar_noise import (
    NOISE_K,
    essential_derivatives,
    gradient_noise,
    motion_gradient_noise,
    noise_level,
    residual_levels,
)
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import MotionManifold
from tests.conftest import scene
from tests.diagnostics.test_observability import _project


def _baseline_case(seed: int) -> Tracks:
    """ZX-YY, 0.3 px, plus point 7: noise-free, on the line through camera centres 1 and 2."""
    tr = scene("ZX-YY", points=20, noise=0.3, seed=seed)
    T = tr.truth
    R, p = T.rotations[0], T.translations[0]
    uv = _project(T, 150.0 * R.T @ p / np.linalg.norm(p))
    return Tracks(np.concatenate([tr.points[:7], uv[None], tr.points[7:]], axis=0), tr.K, T)


@pytest.mark.parametrize("seed", [3, 4, 5, 6, 7])
def test_the_point_on_a_baseline_is_flagged_by_diagnostics_and_selection(seed):
    tr = _baseline_case(seed)
    c = compare_methods(tr, methods=("normalized",))
    g = c.grammian
    assert g.unobservable == (7,) and g.status == "unobservable_points"
    others = np.delete(g.snr, 7)
    assert g.snr[7] < NOISE_K**2 < np.min(others) and np.min(others) > 100 * g.snr[7]
    assert g.sigma == pytest.approx(0.3, rel=0.25)  # px: the pixel metric
    est = estimate_motion(tr)
    assert 7 in est.selection.reduced + est.selection.unobservable + est.selection.noise_kept  # flagged


def test_the_absolute_rule_misses_it():
    """Seed 3, the issue's case: reciprocal condition 5.7e-6 at the estimate, above 1e-6."""
    tr = _baseline_case(3)
    est = estimate_motion(tr)
    g = compare_methods(tr, methods=("normalized",)).grammian
    assert 1e-6 < 1.0 / g.condition[7] < 1e-4
    assert 7 in g.unobservable
    rest = select(tr.calibrated(), noise_metric(tr.K, tr.m), est.motion, 1e-6, noise_k=0.0)
    assert 7 not in rest.reduced + rest.unobservable


def test_gradient_noise_is_the_expected_squared_gradient_error():
    """u_l = 2 tr(D_j E^T D_k E): Monte Carlo over x noise of covariance sigma^2 D."""
    rng = np.random.default_rng(0)
    tr = scene("XY-YZ", points=1, noise=0.0, seed=2)
    x, D, mo = tr.calibrated(), noise_metric(tr.K, tr.m), tr.truth.normalized()
    pairs = constraint_pairs(tr.m)
    E = [essential(*mo.pair(j, k)) for j, k in pairs]
    sigma = 0.5
    A0 = _columns(x, E, pairs)
    L = np.stack([np.linalg.cholesky(D[j][:2, :2]) for j in range(tr.m)])
    acc = np.zeros(len(pairs))
    trials = 4000
    for _ in range(trials):
        dx = np.zeros_like(x)
        for j in range(tr.m):
            dx[0, j, :2] = sigma * L[j] @ rng.standard_normal(2)
        dA = _columns(x + dx, E, pairs) - A0
        acc += np.einsum("jal,jab,jbl->l", dA, D, dA)
    assert acc / trials == pytest.approx(sigma**2 * gradient_noise(E, D, pairs), rel=0.06)


def test_motion_gradient_noise_is_the_expected_squared_gradient_error():
    """The epipoles' part: Monte Carlo over motion errors of a given covariance on the manifold."""
    rng = np.random.default_rng(1)
    tr = scene("XY-YZ", points=2, noise=0.0, seed=4)
    x, D, mo = tr.calibrated(), noise_metric(tr.K, tr.m), tr.truth.normalized()
    pairs = constraint_pairs(tr.m)
    mf = MotionManifold(tr.m)
    B = rng.standard_normal((mf.dim, mf.dim)) * 1e-3
    cov = B @ B.T
    want = motion_gradient_noise(x, essential_derivatives(mo, pairs), D, pairs, cov)
    Lc = np.linalg.cholesky(cov)
    A0 = [_columns(x[i:i + 1], [essential(*mo.pair(j, k)) for j, k in pairs], pairs) for i in range(2)]
    acc = np.zeros((2, len(pairs)))
    trials = 3000
    for _ in range(trials):
        m2 = mf.exp(mo, Lc @ rng.standard_normal(mf.dim))
        E2 = [essential(*m2.pair(j, k)) for j, k in pairs]
        for i in range(2):
            dA = _columns(x[i:i + 1], E2, pairs) - A0[i]
            acc[i] += np.einsum("jal,jab,jbl->l", dA, D, dA)
    assert acc / trials == pytest.approx(want, rel=0.08)


def test_noise_level_estimates_sigma():
    for noise in (0.5, 2.0):
        tr = scene("XY-YZ", points=100, noise=noise, seed=11)
        x, D, mo = tr.calibrated(), noise_metric(tr.K, tr.m), tr.truth.normalized()
        pairs = constraint_pairs(tr.m)
        E = [essential(*mo.pair(j, k)) for j, k in pairs]
        b, G = grammians(x, E, D, pairs)
        s2 = noise_level(residual_levels(b, G, reciprocal_condition(G)))
        assert np.sqrt(s2) == pytest.approx(noise, rel=0.15)


def test_masks_are_fixed_in_each_solve_and_the_final_one_is_a_minimum():
    """F_n stays smooth: the rule is applied at the start and once at the estimate, never in Newton;
    the final estimate is a stationary point of F_n with the final masks."""
    tr = _baseline_case(5)
    est = estimate_motion(tr, estimator="fn")
    assert sum("re-applied at the estimate" in n for n in est.notes) <= 1
    cost = NormalizedEpipolarCost(tr.calibrated(), noise_metric(tr.K, tr.m), est.selection.mask)
    g = cost.evaluate(est.motion).gradient
    assert np.linalg.norm(g) < 1e-6 * max(1.0, est.objective)


def test_generic_motion_flags_nothing():
    for seed in range(4):
        tr = scene("XX-YY", points=20, noise=1.0, seed=seed)
        est = estimate_motion(tr)
        assert est.selection.reduced == () and est.selection.unobservable == ()
        assert not any("re-applied" in n for n in est.notes)


def _columns(x, E, pairs):
    """A = E.X (m, 3, L) of the single point x[0]."""
    A = np.zeros((x.shape[1], 3, len(pairs)))
    for l, (j, k) in enumerate(pairs):
        A[j, :, l] += x[0, k] @ E[l].T
        A[k, :, l] += x[0, j] @ E[l]
    return A
