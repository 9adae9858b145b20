"""Missing observations: F_n over each point's visible views (nec_casadi.objective.visibility)."""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.geometry import essential, essential_skip
from nec_casadi.objective.constraints import select
from nec_casadi.objective.visibility import group_by_visibility, pair_jets_4_2, visible_pairs
from nec_casadi.solvers.estimate import estimate_motion, initial_motion
from nec_casadi.solvers.manifold import taylor_slopes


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


def test_gap_terms_are_the_complete_and_two_view_terms():
    """Complete tracks take the m-view fast path; a track seen in two views gives (4.17)."""
    tr = _scene(n=30)
    pts = tr.points.copy()
    pts[:10, 1:3] = np.nan  # seen in views 0 and 3 only
    gappy = Tracks(pts, tr.K, tr.truth)
    x, D, vis = gappy.calibrated(), noise_metric(tr.K, tr.m), gappy.visible
    mot = tr.truth.normalized()
    mask = select(x, D, mot, visible=vis).mask
    t = NormalizedEpipolarCost(x, D, mask, vis).terms(mot)
    t_full = NormalizedEpipolarCost(x[10:], D, mask[10:]).terms(mot)
    np.testing.assert_allclose(t[10:], t_full, rtol=1e-12)
    E = essential(*mot.pair(0, 3))
    for i in range(10):
        a, b = x[i, 0], x[i, 3]
        u, v = E @ b, E.T @ a
        ref = (2 * a @ E @ b) ** 2 / (u @ D[0] @ u + v @ D[3] @ v)
        assert t[i] == pytest.approx(ref, rel=1e-10)


def test_taylor_slopes_with_missing_observations():
    loss = "trivial"
    tr = _hide(_scene(n=30), 0.3, seed=2)
    groups, _ = group_by_visibility(tr.visible)
    assert len(groups) > 3
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    mask = select(x, D, tr.truth.normalized(), visible=tr.visible).mask
    cost = NormalizedEpipolarCost(x, D, mask, tr.visible, loss=loss, loss_scale=5.0)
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


def test_partial_estimate_recovers_motion_with_gaps():
    tr = _scene(motions="XX-YY-ZX-YY", n=60, seed=7, noise=0.5)
    gappy = _hide(tr, 0.3, seed=8)
    assert not np.all(gappy.visible)
    est = estimate_motion(gappy)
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
        initial_motion(Tracks(pts, tr.K).calibrated(), np.all(np.isfinite(pts), axis=2))


def test_reduced_constraints_keep_an_independent_set_under_rectilinear_motion():
    tr = simulate(SceneSpec(motions="XX-XX", points=20, noise_px=0.0, seed=1))
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    sel = select(x, D, tr.truth.normalized(), 1e-9, visible=tr.visible)
    assert sel.degenerate_configuration and len(sel.reduced) > 0
    assert all(0 < m.sum() < 3 for m in sel.mask[list(sel.reduced)])
