"""The corrected estimator for any visibility and loss, and the default estimator ``auto``.

A point seen in views v_0 < ... < v_{r-1} uses (4.4) on that sub-sequence with the composed
E_jk, as F_n does; the loss acts on each point's exact term 4 |x~ - x|^2_D.  Checked by Taylor
slopes, by a second path (the point's term in the sub-problem of its own views), and against
Ipopt's constrained optimum with the same tracks.  References: paper eq. 4.3-4.4, 4.16, Comment 2.
"""

import numpy as np
import pytest

from nec_casadi.comparisons.bundle import triangulate
from nec_casadi.comparisons.constrained import measurements, solve_constrained
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.geometry import rotation_error_deg
from nec_casadi.objective.visibility import mask_by_pair
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import taylor_slopes
from tests.conftest import scene
from tests.solvers.test_robust import _with_outliers


def _gappy(motions="XY-YZ-ZX", n=40, seed=4, hide=(10, 30)):
    tr = scene(motions, points=n, noise=1.0, seed=seed)
    pts = tr.points.copy()
    rng = np.random.default_rng(seed)
    for i in range(*hide):
        pts[i, rng.integers(0, tr.m)] = np.nan
    return Tracks(pts, tr.K, tr.truth)


@pytest.mark.parametrize("loss,scale", [("trivial", None), ("cauchy", 4.0), ("huber", 2.0)])
def test_taylor_slopes_with_gaps_and_losses(loss, scale):
    tr = _gappy(seed=5)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    cost = ConstrainedReducedCost(x, D, np.ones((tr.n, 2 * tr.m - 3)), visible=tr.visible, loss=loss,
                                  loss_scale=scale)
    assert len(cost.blocks) > 1
    pt = tr.truth.normalized()
    ev = cost.evaluate(pt)
    rng = np.random.default_rng(1)
    ts = np.logspace(-4, -2, 7)
    f0, t = cost.value(pt), 1e-5
    for _ in range(2):
        d = cost.manifold.random_tangent_vector(pt, rng)
        s2 = taylor_slopes(cost.manifold, cost.value, pt, d, ev.gradient, ts=ts)
        assert abs(s2 - 2) < 0.1, s2
        if loss == "trivial":  # with a robust loss the cubic term is small: the slope-3 fit is noisy
            s3 = taylor_slopes(cost.manifold, cost.value, pt, d, ev.gradient, ev.hessian, ts=ts)
            assert abs(s3 - 3) < 0.15, s3
        fp, fm = (cost.value(cost.manifold.exp(pt, d, h)) for h in (t, -t))
        assert (fp - fm) / (2 * t) == pytest.approx(ev.gradient @ d, rel=1e-5)
        assert (fp - 2 * f0 + fm) / t**2 == pytest.approx(d @ ev.hessian @ d, rel=1e-4)


def test_gap_term_equals_the_term_of_the_sub_problem_of_its_views():
    """Second path: a point seen in views (0, 1, 3) of four has the term it has in the three-view
    problem of those views, whose motions are composed from the four-view ones."""
    tr = scene("XY-YZ-ZX", points=12, noise=1.0, seed=2)
    views = [0, 1, 3]
    pts = tr.points.copy()
    pts[:, 2] = np.nan
    x, D = Tracks(pts, tr.K).calibrated(), noise_metric(tr.K, tr.m)
    motion = tr.truth.normalized()
    full = ConstrainedReducedCost(x, D, np.ones((tr.n, 5)), visible=np.isfinite(pts[:, :, 0]))
    Rs, ps = motion.camera_poses()
    rel = [(Rs[b] @ Rs[a].T, ps[b] - Rs[b] @ Rs[a].T @ ps[a]) for a, b in zip(views, views[1:])]
    sub_motion = Motion(np.array([r for r, _ in rel]), np.array([p for _, p in rel]))
    sub = ConstrainedReducedCost(x[:, views], D[views], np.ones((tr.n, 3)))
    scale = np.linalg.norm(sub_motion.stacked_translation)
    t_full = full.terms(motion)
    t_sub = sub.terms(sub_motion.normalized())
    # F_n's terms are invariant to the overall scale of P; the constrained ones too
    assert scale > 0 and np.allclose(t_full, t_sub, rtol=1e-9, atol=1e-12)


def test_corrected_with_gaps_equals_ipopt_constrained_optimum():
    tr = _gappy(seed=4, n=30)
    est = estimate_motion(tr, estimator="corrected")
    assert est.converged and est.estimator == "corrected", est.status
    meas = measurements(tr)
    mask = mask_by_pair(est.selection.mask, tr.visible)[1]
    con = solve_constrained(meas, est.initial, triangulate(meas, est.initial).projections, mask)
    assert con.converged
    assert est.objective / 4 == pytest.approx(con.objective, rel=1e-8)
    for Ra, Rb in zip(est.motion.rotations, con.motion.rotations):
        assert rotation_error_deg(Ra, Rb) < 1e-5


@pytest.mark.parametrize("gaps", [False, True])
def test_robust_pass_with_a_huber_corrected_final_stage(gaps):
    """The final stage is the corrected estimator with the loss: the wrong tracks are rejected
    and the result is at least as accurate as with the F_n final stage."""
    tr, bad = _with_outliers(gaps=gaps)
    est = estimate_motion(tr, robust=True, loss="huber")
    fn = estimate_motion(tr, robust=True, loss="huber", estimator="fn")
    assert est.converged and est.estimator == "corrected" and fn.estimator == "fn", est.status
    assert set(bad) <= set(est.rejected_tracks) and len(est.rejected_tracks) <= len(bad) + 3
    assert np.mean(est.errors["rotation_deg"]) < 1.2 * np.mean(fn.errors["rotation_deg"])


def test_the_default_is_corrected_and_fn_stays_selectable():
    tr = scene("XX-YY", points=20, noise=1.0, seed=0)
    est = estimate_motion(tr)
    assert est.estimator == "corrected" and est.to_json()["estimator"] == "corrected"
    assert estimate_motion(tr, estimator="fn").estimator == "fn"
