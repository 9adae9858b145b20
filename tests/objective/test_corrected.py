"""The re-linearized (corrected) F_n: equals (4.18) at xbar = x, the structured exact
Hessian at fixed xbar against CasADi AD in the essential entries (a second derivative
path), the correction's fixed point is the exact constrained optimum of each point.

References: paper eq. 4.4, 4.16-4.18, 5.10; derivations/corrected.py.
"""

import casadi as ca
import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import motion_arrays
from nec_casadi.comparisons.bundle import triangulate
from nec_casadi.comparisons.constrained import measurements
from nec_casadi.data.tracks import noise_metric
from nec_casadi.objective import corrected as oc
from nec_casadi.objective import functions as ob
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.manifold import MotionManifold
from tests.conftest import scene


def _point(rng, m):
    x = np.concatenate([np.r_[rng.normal(size=2) * 0.4, 1.0] for _ in range(m)])
    xbar = x + np.concatenate([np.r_[rng.normal(size=2) * 0.01, 0.0] for _ in range(m)])
    K2 = np.array([[300.0, 2.0], [0.0, 280.0]])
    Dj = np.zeros((3, 3))
    Dj[:2, :2] = np.linalg.inv(K2) @ np.linalg.inv(K2).T
    w = np.ones(2 * m - 3)
    if m >= 3:
        w[1] = 0.0  # a reduced constraint set must differentiate the same way
    return x, xbar, np.tile(Dj.T.reshape(-1), m), w


@pytest.mark.parametrize("m", [2, 3, 4, 6])
def test_equals_fn_4_18_at_the_measured_points(m):
    rng = np.random.default_rng(m)
    x, _, D, w = _point(rng, m)
    R, P, V = motion_arrays(MotionManifold(m).random_point(rng))
    e, _ = ob.motion_jets_5_10(m)(R, P, V)
    a = float(oc.normalized_epipolar_corrected_4_18(m)(x, x, D, e, w))
    b = float(ob.normalized_epipolar_4_18(m)(x, D, e, w))
    assert a == pytest.approx(b, rel=1e-12)


@pytest.mark.parametrize("m", [2, 3, 4])
@pytest.mark.parametrize("seed", range(2))
def test_structured_hessian_matches_ad_in_the_essential_entries(m, seed):
    rng = np.random.default_rng(seed)
    x, xbar, D, w = _point(rng, m)
    R, P, V = motion_arrays(MotionManifold(m).random_point(rng))
    e, Je = ob.motion_jets_5_10(m)(R, P, V)
    es = ca.SX.sym("e", 9 * (2 * m - 3))
    t = oc.normalized_epipolar_corrected_4_18(m)(x, xbar, D, es, w)
    ref = ca.Function("ref", [es], [t, ca.gradient(t, es), ca.hessian(t, es)[0]])
    t0, ge, He = (np.array(v) for v in ref(e))
    F, dF, W, S, Y = (np.array(v) for v in oc.normalized_epipolar_corrected_4_18_pieces(m)(x, xbar, D, e, Je, w))
    Je = np.array(Je)
    Dbig = np.zeros((3 * m, 3 * m))
    for j in range(m):
        Dbig[3 * j: 3 * j + 3, 3 * j: 3 * j + 3] = D[9 * j: 9 * j + 9].reshape(3, 3).T
    H_struct = 2 * W.T @ S - 2 * Y.T @ Dbig @ Y
    assert F.item() == pytest.approx(t0.item(), rel=1e-12)
    assert np.allclose(dF, ge, rtol=1e-10, atol=1e-12 * np.abs(ge).max())
    H_ad = Je.T @ He @ Je
    assert np.abs(H_struct - H_ad).max() <= 1e-9 * np.abs(H_ad).max()


@pytest.mark.parametrize("motions,seed", [("XY", 0), ("XX-YY-XY", 1)])
def test_fixed_point_is_the_optimal_triangulation(motions, seed):
    tr = scene(motions, points=15, noise=1.0, seed=seed)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    cost = ConstrainedReducedCost(x, D, np.ones((tr.n, 2 * tr.m - 3)))
    proj = cost.project(tr.truth.normalized())
    assert proj.converged
    # feasible: every epipolar constraint of (4.4) holds at x~
    R, P, V = motion_arrays(tr.truth.normalized())
    e, _ = ob.motion_jets_5_10(tr.m)(R, P, V)
    e = np.array(e).ravel()
    xt = proj.points.T.reshape(tr.n, tr.m, 3)
    for l, (j, k) in enumerate(ob.constraint_pairs(tr.m)):
        E = e[9 * l: 9 * l + 9].reshape(3, 3).T
        assert np.abs(np.einsum("ia,ab,ib->i", xt[:, j], E, xt[:, k])).max() < 1e-13
    # t / 4 is the squared correction in pixels and the 3D triangulation's residual
    px = np.einsum("jab,ijb->ija", tr.K, xt)[:, :, :2] - tr.points
    assert np.allclose(proj.terms / 4, np.sum(px**2, axis=(1, 2)), rtol=1e-8)
    structure = triangulate(measurements(tr), tr.truth.normalized())
    assert np.sum(proj.terms) / 4 == pytest.approx(structure.sum_squares, rel=1e-8)
