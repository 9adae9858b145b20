"""F_n (4.18): closed forms, invariances, metric, and the structured Hessian against
CasADi AD of the plain expression (a second, independent derivative path)."""

import casadi as ca
import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost, motion_arrays
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.objective import functions as ob
from nec_casadi.objective.constraints import constraint_pairs, select_constraints
from nec_casadi.solvers.estimate import essentials_of
from nec_casadi.solvers.manifold import MotionManifold
from tests.conftest import scene


def _e(motion):
    return np.concatenate([E.T.reshape(-1) for E in essentials_of(motion)])


def _flatD(D):
    return np.concatenate([Dj.T.reshape(-1) for Dj in D])


@pytest.mark.parametrize("seed", range(4))
def test_two_view_equals_closed_form_4_17(seed):
    tr = scene("XY", points=10, noise=2.0, seed=seed)
    x = tr.calibrated()
    D = noise_metric(tr.K, 2)
    mo = tr.truth.normalized()
    gen = ob.normalized_epipolar_4_18(2)
    closed = ob.normalized_epipolar_4_17()
    E = essentials_of(mo)[0]
    for i in range(tr.n):
        a = float(gen(x[i].reshape(-1), _flatD(D), _e(mo), np.ones(1)))
        b = float(closed(x[i, 0], x[i, 1], E, D[0], D[1]))
        assert a == pytest.approx(b, rel=1e-12)


@pytest.mark.parametrize("m,motions", [(2, "XY"), (3, "XX-YY"), (4, "XX-YY-XY")])
def test_scale_invariance_5_2(m, motions):
    tr = scene(motions, points=12, noise=1.0, seed=3)
    x = tr.calibrated().reshape(tr.n, -1).T
    D = _flatD(noise_metric(tr.K, m))
    f = ob.normalized_epipolar_4_18(m).map(tr.n)
    w = np.ones((2 * m - 3, tr.n))
    mo = tr.truth
    base = np.array(f(x, D, _e(mo), w))
    for lam in (0.1, -3.0, 7.5):
        from nec_casadi.data.motion import Motion

        scaled = Motion(mo.rotations, lam * mo.translations)
        assert np.allclose(np.array(f(x, D, _e(scaled), w)), base, rtol=1e-11)


@pytest.mark.parametrize("m,motions", [(2, "XY"), (3, "XX-YY")])
def test_pixel_metric_is_f2_times_paper_when_K_is_fI(m, motions):
    tr = scene(motions, points=15, noise=1.0, seed=1)
    mask = np.ones((tr.n, 2 * m - 3))
    x = tr.calibrated()
    pix = NormalizedEpipolarCost(x, noise_metric(tr.K, m, "pixel"), mask)
    cal = NormalizedEpipolarCost(x, noise_metric(tr.K, m, "calibrated"), mask)
    mo = tr.truth.normalized()
    f = tr.K[0, 0, 0]
    assert pix.value(mo) == pytest.approx(f**2 * cal.value(mo), rel=1e-12)


def test_pixel_metric_with_skew_and_aspect_differs_from_paper():
    K = np.array([[600.0, 3.0, 300], [0, 480, 250], [0, 0, 1]])
    D = noise_metric(np.repeat(K[None], 3, 0), 3, "pixel")
    assert np.allclose(D[0, :2, :2], np.linalg.inv(K[:2, :2]) @ np.linalg.inv(K[:2, :2]).T)
    assert D[0, 2, 2] == 0 and np.all(D[0, :, 2] == 0)


def _ad_reference(m):
    """Plain expression of one point's term along the geodesic, differentiated by CasADi AD."""
    Rs_, P_, V_, delta = ob.motion_symbols(m)
    Rs, ps = ob.geodesic_point(Rs_, P_, V_, delta, m)
    e = ca.vertcat(*[ca.vec(E) for E in ob._essentials(Rs, ps, m)])
    x, D, w = ca.SX.sym("x", 3 * m), ca.SX.sym("D", 9 * m), ca.SX.sym("w", 2 * m - 3)
    t = ob.normalized_epipolar_4_18(m)(x, D, e, w)
    return ca.Function("ref", [Rs_, P_, V_, x, D, w, delta], [t, ca.gradient(t, delta), ca.hessian(t, delta)[0]])


@pytest.mark.parametrize("m", [2, 3, 4])
@pytest.mark.parametrize("seed", range(3))
def test_structured_hessian_matches_ad_of_plain_expression(m, seed):
    rng = np.random.default_rng(seed)
    ref = _ad_reference(m)
    pt = MotionManifold(m).random_point(rng)
    R, P, V = motion_arrays(pt)
    x = np.concatenate([np.r_[rng.normal(size=2) * 0.4, 1.0] for _ in range(m)])
    K2 = np.array([[300.0, 2.0], [0.0, 280.0]])
    Dj = np.zeros((3, 3))
    Dj[:2, :2] = np.linalg.inv(K2) @ np.linalg.inv(K2).T
    D = np.tile(Dj.T.reshape(-1), m)
    w = np.ones(2 * m - 3)
    if m >= 3:
        w[1] = 0.0  # a reduced constraint set must differentiate the same way
    t, g, H = (np.array(v) for v in ref(R, P, V, x, D, w, np.zeros(6 * m - 7)))
    e, Je = ob.motion_jets_5_10(m)(R, P, V)
    F, dF, H1 = ob.normalized_epipolar_4_18_derivatives(m)(x, D, e, Je, w, 1.0)
    Hs = np.array(H1) + np.array(ob.curvature_5_15(m)(R, P, V, dF))
    assert float(F) == pytest.approx(float(t.ravel()[0]), rel=1e-12)
    assert np.allclose((np.array(Je).T @ np.array(dF)).ravel(), g.ravel(), rtol=1e-10, atol=1e-12 * np.abs(g).max())
    assert np.abs(Hs - H).max() <= 1e-10 * np.abs(H).max()


@pytest.mark.parametrize("offset", [0.0, 1e-12])
def test_singular_grammian_point_keeps_its_independent_constraints_not_nan(offset):
    # first translation along the optical axis: a point on the line through the first two
    # camera centres images to the epipoles, so E x = 0 and G is singular (Comment 1)
    tr = scene("ZY-XY", points=20, noise=0.0, seed=2)
    mo = tr.truth
    q = np.array([offset, 0.0, 200.0])  # on camera 1's optical axis = the baseline line (p_1 along z)
    pts = [q]
    for i in range(2):
        pts.append(mo.rotations[i] @ pts[-1] + mo.translations[i])
    uv = np.array([[250 * p[0] / p[2] + 250, 250 * p[1] / p[2] + 250] for p in pts])
    points = np.concatenate([tr.points, uv[None]], axis=0)
    tr2 = Tracks(points, tr.K, tr.truth)
    sel = select_constraints(tr2.calibrated(), essentials_of(mo.normalized()), noise_metric(tr.K, 3),
                             constraint_pairs(3))
    # the one rule (constraints.reduce_masks): its full G is singular (the three constraints
    # are dependent), and the point keeps the independent consecutive (1,2), (2,3) pair;
    # nothing else is touched
    assert sel.reduced == (tr2.n - 1,) and sel.unobservable == ()
    np.testing.assert_array_equal(sel.mask[-1], [1.0, 0.0, 1.0])
    assert np.all(sel.mask[:-1] == 1.0) and not sel.degenerate_configuration
    cost = NormalizedEpipolarCost(tr2.calibrated(), noise_metric(tr.K, 3), sel.mask)
    ev = cost.evaluate(mo.normalized())
    assert np.isfinite(ev.value) and np.all(np.isfinite(ev.hessian))
