"""One shared mixin every manifold and cost passes (pymanopt style)."""

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.tracks import noise_metric
from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.solvers.manifold import MotionManifold, check_gradient, check_hessian, sphere_basis
from tests.conftest import scene


class ManifoldContract:
    """Checks every manifold implementation must pass."""

    manifold: MotionManifold

    def test_basis_orthonormal(self):
        rng = np.random.default_rng(1)
        x = self.manifold.random_point(rng)
        V = self.manifold.basis(x)
        P = x.stacked_translation
        assert np.allclose(V.T @ V, np.eye(V.shape[1]), atol=1e-12)
        assert np.allclose(V.T @ P, 0, atol=1e-12)
        assert V.shape[1] + 3 * (self.manifold.m - 1) == self.manifold.dim

    def test_exp_stays_on_manifold_and_log_inverts(self):
        rng = np.random.default_rng(2)
        x = self.manifold.random_point(rng)
        v = 0.4 * self.manifold.random_tangent_vector(x, rng)
        y = self.manifold.exp(x, v)
        for R in y.rotations:
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
            assert np.isclose(np.linalg.det(R), 1.0)
        assert np.isclose(np.linalg.norm(y.stacked_translation), 1.0)
        assert np.allclose(self.manifold.log(x, y), v, atol=1e-9)

    def test_exp_tangent_at_zero(self):
        rng = np.random.default_rng(3)
        x = self.manifold.random_point(rng)
        v = self.manifold.random_tangent_vector(x, rng)
        h = 1e-6
        d = (self.manifold.log(x, self.manifold.exp(x, v, h)) - self.manifold.log(x, self.manifold.exp(x, v, -h))) / (2 * h)
        assert np.allclose(d, v, atol=1e-6)

    def test_inner_product_is_metric_5_5(self):
        rng = np.random.default_rng(4)
        x = self.manifold.random_point(rng)
        u, v = (self.manifold.random_tangent_vector(x, rng) for _ in range(2))
        assert np.isclose(self.manifold.inner_product(x, u, v), u @ v)


@pytest.mark.parametrize("m", [2, 3, 4, 6])
class TestMotionManifold(ManifoldContract):
    @pytest.fixture(autouse=True)
    def _setup(self, m):
        self.manifold = MotionManifold(m)


MOTIONS = {2: "XY", 3: "XX-YY", 4: "XX-YY-XY"}


class CostContract:
    """Checks every cost on the motion manifold must pass (Taylor slopes, truth)."""

    def make(self, noise, seed=0):
        raise NotImplementedError

    @pytest.mark.parametrize("seed", range(3))
    def test_gradient_and_hessian_taylor_slopes(self, seed):
        cost, truth = self.make(1.0, seed)
        rng = np.random.default_rng(100 + seed)
        x = cost.manifold.exp(truth, 0.1 * cost.manifold.random_tangent_vector(truth, rng))
        s1 = check_gradient(cost.manifold, cost.value, cost.gradient, x, rng)
        s2 = check_hessian(cost.manifold, cost.value, cost.gradient, cost.hessian, x, rng)
        assert 1.9 < s1 < 2.2, s1
        assert 2.85 < s2 < 3.2, s2

    def test_zero_at_noise_free_truth(self):
        cost, truth = self.make(0.0)
        ev = cost.evaluate(truth)
        lam = np.linalg.eigvalsh(ev.hessian)
        assert ev.value < 1e-18 * lam[-1]
        assert np.linalg.norm(ev.gradient) < 1e-8 * lam[-1]
        assert lam[0] > 1e-6 * lam[-1]  # positive definite: rank 6m-7 for generic motion
        assert lam.size == 6 * cost.m - 7


@pytest.mark.parametrize("m", [2, 3, 4])
class TestNormalizedEpipolarCost(CostContract):
    @pytest.fixture(autouse=True)
    def _setup(self, m):
        self.m = m

    def make(self, noise, seed=0):
        tr = scene(MOTIONS[self.m], points=25, noise=noise, seed=seed)
        D = noise_metric(tr.K, self.m)
        cost = NormalizedEpipolarCost(tr.calibrated(), D, np.ones((tr.n, len(constraint_pairs(self.m)))))
        return cost, tr.truth.normalized()


def test_sphere_basis_deterministic_and_smooth_away_from_reflection():
    P = np.array([0.6, 0.0, 0.8])
    V1, V2 = sphere_basis(P), sphere_basis(P + 1e-9 * np.array([0, 1, 0]))
    assert np.allclose(V1, V2, atol=1e-8)
