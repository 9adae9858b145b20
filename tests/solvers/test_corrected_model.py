"""The Gauss-Newton model of the corrected cost (ConstrainedReducedCost.model_hessian, nec_corrected_model)
and Newton's step on it where the exact Hessian is indefinite (solvers/newton.py step_hessian).

The model must be: the exact Hessian where the residuals vanish (noise-free data at the truth);
positive semi-definite everywhere; J_a^T (I - Pi_c) J_a of the whitened residuals by a second,
independent path (central differences of the residuals in the motion and in the point); the
same in Python and C; and the iteration on it must reach the same minimum as without it.
References: paper eq. 4.3-4.4, Section 5; derivations/chart.py "The Gauss-Newton model".
"""

import numpy as np
import pytest

from nec_casadi.backends.generated_corrected import CCorrectedCost, solve_c_corrected
from nec_casadi.data.tracks import noise_metric
from nec_casadi.solvers.corrected_chart import block_cameras
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.newton import NewtonOptions, riemannian_newton
from tests.conftest import scene


def _setup(motions="XY-YZ-ZX", points=15, noise=1.0, seed=4):
    tr = scene(motions, points=points, noise=noise, seed=seed)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    mask = np.ones((tr.n, 2 * tr.m - 3))
    return tr, x, D, mask


def _far(cost, motion, seed=1, size=0.08):
    d = cost.manifold.random_tangent_vector(motion, np.random.default_rng(seed))
    return cost.manifold.exp(motion, d / np.linalg.norm(d), size)


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def test_the_model_is_the_exact_hessian_at_zero_residual():
    tr, x, D, mask = _setup(noise=0.0)
    truth = tr.truth.normalized()
    for cost in (ConstrainedReducedCost(x, D, mask), CCorrectedCost(x, D, mask)):
        ev = cost.evaluate(truth)
        assert ev.value < 1e-18
        assert _rel(cost.model_hessian(truth), ev.hessian) < 1e-7


def test_the_model_is_positive_semidefinite_where_the_hessian_is_not():
    tr, x, D, mask = _setup(points=25, seed=8)
    cost = ConstrainedReducedCost(x, D, mask)
    found = 0
    for seed in range(6):
        pt = _far(cost, tr.truth.normalized(), seed=seed, size=0.25)
        lam = np.linalg.eigvalsh(cost.evaluate(pt).hessian)
        mod = np.linalg.eigvalsh(cost.model_hessian(pt))
        assert mod[0] >= -1e-10 * mod[-1]
        found += lam[0] < -1e-6 * lam[-1]
    assert found >= 1  # the case the model is for occurs in this set


def _residuals(cost, motion, block, Xh, N, c):
    """Whitened residuals r = 2 W^(1/2) (pi(P_k X) - x_k) of every point (n, 2r), X = Xh + N c."""
    P = block_cameras(block.views, cost._cameras(motion))
    X = Xh + np.einsum("kab,kb->ka", N, c)
    h = np.einsum("jab,kb->jka", P, X)
    d = h[..., :2] / h[..., 2:3] - block.chart.x
    Wh = np.stack([np.linalg.cholesky(w).T for w in block.chart.W])  # Wh^T Wh = W
    return 2.0 * np.einsum("jab,jkb->kja", Wh, d).reshape(X.shape[0], -1)


def test_the_model_is_the_reduced_gauss_newton_hessian_by_differences():
    """Second path: J_a, J_c of the whitened residuals by central differences at the per-point
    minimum, then sum_i 2 J_a^T (I - J_c (J_c^T J_c)^-1 J_c^T) J_a."""
    tr, x, D, mask = _setup()
    cost = ConstrainedReducedCost(x, D, mask)
    pt = _far(cost, tr.truth.normalized())
    ev = cost.evaluate(pt)
    model = cost.model_hessian(pt)
    block, ch = cost.blocks[0], cost._state[1][0]
    assert ch.index.size == tr.n
    Xh, N, dim, h = ch.Xh, ch.N, cost.manifold.dim, 1e-6
    r0 = _residuals(cost, pt, block, Xh, N, np.zeros((tr.n, 3)))
    assert np.allclose(np.sum(r0**2, axis=1), ev.terms[ch.index], rtol=1e-10)
    Ja = np.zeros(r0.shape + (dim,))
    for a in range(dim):
        e = np.eye(dim)[a]
        plus = _residuals(cost, cost.manifold.exp(pt, e, h), block, Xh, N, np.zeros((tr.n, 3)))
        minus = _residuals(cost, cost.manifold.exp(pt, e, -h), block, Xh, N, np.zeros((tr.n, 3)))
        Ja[:, :, a] = (plus - minus) / (2 * h)
    Jc = np.zeros(r0.shape + (3,))
    for j in range(3):
        c = np.zeros((tr.n, 3))
        c[:, j] = h
        Jc[:, :, j] = (_residuals(cost, pt, block, Xh, N, c) - _residuals(cost, pt, block, Xh, N, -c)) / (2 * h)
    ref = np.zeros((dim, dim))
    for A, C in zip(Ja, Jc):
        Pc = C @ np.linalg.solve(C.T @ C, C.T)
        ref += 2.0 * A.T @ (np.eye(A.shape[0]) - Pc) @ A
    assert _rel(model, ref) < 1e-6
    assert _rel(ev.hessian, ref) > 1e-4  # away from zero residual the exact Hessian differs


def test_c_model_equals_python_model():
    tr, x, D, mask = _setup(points=20, seed=6)
    py, c = ConstrainedReducedCost(x, D, mask), CCorrectedCost(x, D, mask)
    for seed in range(3):
        pt = _far(py, tr.truth.normalized(), seed=seed, size=0.15)
        assert _rel(c.model_hessian(pt), py.model_hessian(pt)) < 1e-10


def test_no_model_on_the_kkt_path():
    tr, x, D, mask = _setup(points=12)
    assert ConstrainedReducedCost(x, D, mask, path="kkt").model_hessian(tr.truth.normalized()) is None
    assert CCorrectedCost(x, D, mask, path="kkt").model_hessian(tr.truth.normalized()) is None


@pytest.mark.parametrize("seed", [0, 3])
def test_newton_on_the_model_reaches_the_same_minimum(seed):
    tr, x, D, mask = _setup("XY-YZ-ZX-XY-YZ", points=30, seed=seed)
    cost = ConstrainedReducedCost(x, D, mask)
    start = _far(cost, tr.truth.normalized(), seed=seed, size=0.2)
    runs = {}
    for model in (False, True):
        opt = NewtonOptions(model=model)
        py = riemannian_newton(cost, start, opt)
        cc = solve_c_corrected(x, D, mask, start, opt)
        assert py.converged and cc.converged
        assert cc.iterations == py.iterations and abs(cc.value - py.value) <= 1e-9 * py.value
        runs[model] = py
    assert abs(runs[True].value - runs[False].value) <= 1e-10 * runs[False].value
    assert runs[True].iterations <= runs[False].iterations
