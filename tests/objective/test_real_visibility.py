"""Missing observations: F_n over each point's visible views (nec_casadi.objective.visibility)."""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.geometry import essential, essential_skip
from nec_casadi.objective.visibility import (
    PartialNormalizedEpipolarCost,
    group_by_visibility,
    pair_jets_4_2,
    select_partial,
    visible_pairs,
)
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import taylor_slopes
from nec_casadi.solvers.partial import estimate_motion_partial, partial_initialization


def _scene(motions="XX-YY-ZX", n=40, seed=3, noise=1.0):
    return simulate(SceneSpec(motions=motions, points=n, noise_px=noise, seed=seed))


def _hide(tr: Tracks, frac: float, seed: int) -> Tracks:
    rng = np.random.default_rng(seed)
    pts = tr.points.copy()
    pts[rng.random(pts.shape[:2]) < frac] = np.nan
    return Tracks(pts, tr.K, tr.truth)


def test_visible_pairs_follow_rule_4_4_on_the_visible_subsequence():
    assert visible_pairs((0, 2, 3, 6)) == ((0, 2), (0, 3), (2, 3), (2, 6), (3, 6))
    assert visible_pairs((1, 4)) == ((1, 4),)


def test_composed_essentials_match_4_2_and_5_14():
    rng = np.random.default_rng(0)
    from nec_casadi.solvers.manifold import MotionManifold, sphere_basis

    mot = MotionManifold(4).random_point(rng)
    pairs = ((0, 1), (0, 2), (0, 3), (1, 3))
    R = np.hstack(list(mot.rotations))
    P = mot.stacked_translation
    e = np.array(pair_jets_4_2(4, pairs)(R, P, sphere_basis(P))[0]).ravel()
    for l, (j, k) in enumerate(pairs):
        E = e[9 * l: 9 * l + 9].reshape(3, 3, order="F")
        np.testing.assert_allclose(E, essential(*mot.pair(j, k)), atol=1e-12)
    E02 = essential_skip(essential(*mot.pair(0, 1)), mot.rotations[0], essential(*mot.pair(1, 2)),
                         mot.rotations[1])
    np.testing.assert_allclose(e[9:18].reshape(3, 3, order="F"), E02, atol=1e-12)


@pytest.mark.parametrize("loss", ["trivial", "cauchy", "huber"])
def test_complete_tracks_give_the_standard_fn_value_gradient_hessian(loss):
    tr = _scene()
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    groups, dropped = group_by_visibility(tr.visible)
    assert len(groups) == 1 and dropped.size == 0
    rng = np.random.default_rng(1)
    point = tr.truth.normalized()
    point = PartialNormalizedEpipolarCost(x, D, groups).manifold.exp(point, 0.05 * rng.normal(size=17))
    a = PartialNormalizedEpipolarCost(x, D, groups, loss, 50.0).evaluate(point)
    b = NormalizedEpipolarCost(x, D, np.ones((tr.n, 2 * tr.m - 3)), loss, 50.0).evaluate(point)
    assert a.value == pytest.approx(b.value, rel=1e-10)
    np.testing.assert_allclose(a.gradient, b.gradient, rtol=1e-8, atol=1e-8 * np.abs(b.gradient).max())
    np.testing.assert_allclose(a.hessian, b.hessian, rtol=1e-7, atol=1e-8 * np.abs(b.hessian).max())


def test_taylor_slopes_with_missing_observations():
    loss = "trivial"
    tr = _hide(_scene(n=30), 0.3, seed=2)
    groups, _ = group_by_visibility(tr.visible)
    assert len(groups) > 3
    cost = PartialNormalizedEpipolarCost(tr.calibrated(), noise_metric(tr.K, tr.m), groups, loss, 5.0)
    rng = np.random.default_rng(4)
    M = cost.manifold
    ts = np.logspace(-3, -1, 9)  # F_n is O(1e3) here: smaller t are rounding-limited
    for _ in range(2):
        p = M.exp(tr.truth.normalized(), 0.1 * M.random_tangent_vector(tr.truth, rng))
        d = M.random_tangent_vector(p, rng)
        ev = cost.evaluate(p)
        s1 = taylor_slopes(M, cost.value, p, d, ev.gradient, ts=ts)
        s2 = taylor_slopes(M, cost.value, p, d, ev.gradient, ev.hessian, ts=ts)
        s2_wrong = taylor_slopes(M, cost.value, p, d, ev.gradient, 0 * ev.hessian, ts=ts)
        assert 1.9 < s1 < 2.2, s1  # a wrong gradient gives slope 1
        assert 2.85 < s2 < 3.2, s2
        assert s2_wrong < 2.3, s2_wrong  # the check can tell a wrong Hessian


def test_partial_estimate_equals_standard_estimate_on_complete_tracks():
    tr = _scene(motions="XX-YY", n=30, seed=5)
    a = estimate_motion(tr)
    b = estimate_motion_partial(tr)
    assert b.converged and a.converged
    assert b.objective == pytest.approx(a.objective, rel=1e-8)
    np.testing.assert_allclose(b.motion.rotations, a.motion.rotations, atol=1e-6)


def test_partial_estimate_recovers_motion_with_gaps():
    tr = _scene(motions="XX-YY-ZX-YY", n=60, seed=7, noise=0.5)
    gappy = _hide(tr, 0.3, seed=8)
    assert not np.all(gappy.visible)
    est = estimate_motion_partial(gappy)
    assert est.converged
    # the gaps keep the estimate close to the complete-data estimate and the truth
    full = estimate_motion(tr)
    assert max(est.errors["rotation_deg"]) < 3 * max(full.errors["rotation_deg"]) + 0.5
    assert est.selection.mask.shape[0] == gappy.n


def test_points_seen_once_are_dropped_and_pairs_need_eight_tracks():
    tr = _scene(motions="XX-YY", n=20, seed=9)
    pts = tr.points.copy()
    pts[0, 1:] = np.nan
    groups, dropped = group_by_visibility(np.all(np.isfinite(pts), axis=2))
    assert list(dropped) == [0]
    pts[:15, 1] = np.nan  # views 1-2 now share only 5 tracks
    with pytest.raises(Exception, match="views 1 and 2 share"):
        partial_initialization(Tracks(pts, tr.K).calibrated(), np.all(np.isfinite(pts), axis=2))


def test_reduced_constraints_keep_an_independent_set_under_rectilinear_motion():
    tr = simulate(SceneSpec(motions="XX-XX", points=20, noise_px=0.0, seed=1))
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    groups, _ = group_by_visibility(tr.visible)
    sel, unobs, reduced, degenerate = select_partial(x, D, groups, tr.truth.normalized(), 1e-9)
    assert degenerate and len(reduced) > 0
    assert all(0 < m.sum() < 3 for m in sel[0].mask[list(reduced)])
