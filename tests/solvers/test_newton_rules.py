"""The iteration-saving rules of Riemannian Newton: first radius, noise floor (issue 13 item 3).

first_radius: min(initial_radius, |p+|), p+ the Newton step on the positive part of H.
The noise rule: a rejected step whose predicted decrease is below NOISE_RTOL |F| (1e-11,
100x the default decrement tolerance) ends converged (the corrected cost is evaluated to ~1e-12 relative;
before, the radius shrank by 4 per rejected step until it collapsed: 10-15 wasted iterations).
References: paper Section 5.
"""

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import Evaluation
from nec_casadi.solvers.newton import NewtonOptions, first_radius, riemannian_newton
from nec_casadi.status import Status


def test_first_radius_is_the_positive_newton_step_clipped():
    assert first_radius(np.array([0.03, 0.04]), 0.3) == 0.05
    assert first_radius(np.array([3.0, 4.0]), 0.3) == 0.3
    assert first_radius(np.zeros(3), 0.3) == 0.3e-3  # a start at the minimum keeps a usable radius


class Point(np.ndarray):
    """A point of R^d as riemannian_newton sees a motion (``normalized``)."""

    def normalized(self):
        return self


class Euclidean:
    def __init__(self, d: int):
        self.dim = d

    def exp(self, x, p):
        return (np.asarray(x) + p).view(Point)


class NoisyQuadratic:
    """F = F0 + (x - c)^T A (x - c) / 2 on R^d evaluated with noise, as a projection leaves it.

    F has a relative error ``noise`` and the gradient an error whose model decrease
    g^T A^-1 g / 2 is about F's error (deterministic in x), so the minimum is known only to that level.
    """

    def __init__(self, d: int, noise: float):
        rng = np.random.default_rng(1)
        B = rng.normal(size=(d, d))
        self.A, self.c, self.noise = B @ B.T / d + np.eye(d), rng.normal(size=d), noise
        self.manifold = Euclidean(d)

    def evaluate(self, x) -> Evaluation:
        v = np.asarray(x) - self.c
        F0 = 1e3
        rng = np.random.default_rng(int(abs(float(np.sum(v))) * 1e15) % 2**32)
        jitter = self.noise * F0 * rng.uniform(-1.0, 1.0)
        eps = np.sqrt(2.0 * self.noise * F0) * rng.normal(size=v.size) / np.sqrt(v.size)
        return Evaluation(F0 + 0.5 * v @ self.A @ v + jitter, self.A @ v + eps, self.A.copy(), np.zeros(1))


def test_noise_floor_ends_converged_instead_of_collapsing_the_radius():
    cost = NoisyQuadratic(11, 1e-11)  # F's noise 1e-8, 100x the decrement tolerance 1e-13 F
    res = riemannian_newton(cost, (cost.c + 0.1).view(Point))
    assert res.status == Status.CONVERGED_DECREMENT
    assert res.iterations <= 4, (res.iterations, res.history)
    assert np.linalg.norm(np.asarray(res.motion) - cost.c) < 1e-3


def test_noise_free_quadratic_takes_one_newton_step():
    cost = NoisyQuadratic(11, 0.0)
    res = riemannian_newton(cost, (cost.c + 0.01).view(Point), NewtonOptions())
    assert first_radius(-np.linalg.solve(cost.A, cost.A @ np.full(11, 0.01)), 0.3) == pytest.approx(np.sqrt(11) * 0.01)
    assert res.converged and res.iterations == 1
    assert np.allclose(np.asarray(res.motion), cost.c, atol=1e-12)
