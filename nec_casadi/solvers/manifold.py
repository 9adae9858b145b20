"""The motion manifold M = SO(3)^(m-1) x S^(3m-4) of Section 5.

Tangent vectors are given by their coordinates delta in the orthonormal basis
(5.6)-(5.7): delta = (omega_1, ..., omega_{m-1}, c) with X_R = R_i hat(omega_i)
and X_P = V c, V an orthonormal basis of P's orthogonal complement.  The metric
(5.5) is then the Euclidean inner product of coordinates.  Method names follow
pymanopt.

References: paper eq. 5.3-5.9.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.geometry import so3_exp, so3_exp_stack, so3_log, sphere_exp, sphere_log


def sphere_basis(P: np.ndarray) -> np.ndarray:
    """Orthonormal V with V^T P = 0 (the V_P^i of 5.7), by a Householder reflection.

    Deterministic and smooth away from P = -e_1.  References: paper eq. 5.7.
    """
    P = np.asarray(P, float)
    N = P.size
    k = int(np.argmax(np.abs(P)))
    cols, eye = _basis_columns(N, k)
    v = P.copy()
    v[k] = P[k] - (1.0 if P[k] >= 0 else -1.0)  # v = P - s e_k
    nv = v @ v
    if nv < 1e-30:
        return eye.copy()
    # the columns other than k of Hm = I - 2 v v^T / nv, which maps s e_k to P: they span P's complement
    return eye - 2.0 * np.multiply.outer(v, v[cols]) / nv


@cache
def _basis_columns(N: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The indices other than k of N, and those columns of the identity (read-only)."""
    cols = np.array([i for i in range(N) if i != k])
    eye = np.eye(N)[:, cols]
    eye.flags.writeable = False
    return cols, eye


class MotionManifold:
    """SO(3)^(m-1) x S^(3m-4) with the metric (5.5)."""

    def __init__(self, m: int):
        if m < 2:
            raise ValueError("the motion manifold needs m >= 2 views")
        self.m = m
        self.dim = 6 * m - 7

    def basis(self, point: Motion) -> np.ndarray:
        """V of (5.7) at the point (the rotation part of (5.6) is the identity in coordinates)."""
        return sphere_basis(point.stacked_translation)

    def inner_product(self, point: Motion, u: np.ndarray, v: np.ndarray) -> float:
        """Phi(X, Y) of (5.5) in basis coordinates."""
        return float(np.dot(u, v))

    def norm(self, point: Motion, u: np.ndarray) -> float:
        return float(np.linalg.norm(u))

    def exp(self, point: Motion, delta: np.ndarray, t: float = 1.0) -> Motion:
        """The geodesic (5.8)-(5.9) at time t."""
        m = self.m
        delta = np.asarray(delta, float) * t
        Rs = point.rotations @ so3_exp_stack(delta[: 3 * (m - 1)].reshape(m - 1, 3))
        V = self.basis(point)
        P = sphere_exp(point.stacked_translation, V @ delta[3 * (m - 1):])
        P = P / np.linalg.norm(P)
        return Motion(Rs, P.reshape(m - 1, 3))

    retraction = exp

    def log(self, point: Motion, other: Motion) -> np.ndarray:
        """Coordinates delta with exp(point, delta) = other."""
        m = self.m
        w = [so3_log(point.rotations[i].T @ other.rotations[i]) for i in range(m - 1)]
        X = sphere_log(point.stacked_translation, other.normalized().stacked_translation)
        return np.concatenate(w + [self.basis(point).T @ X])

    def dist(self, a: Motion, b: Motion) -> float:
        return float(np.linalg.norm(self.log(a, b)))

    def random_point(self, rng: np.random.Generator) -> Motion:
        Rs = np.array([so3_exp(rng.normal(size=3)) for _ in range(self.m - 1)])
        P = rng.normal(size=3 * (self.m - 1))
        return Motion(Rs, (P / np.linalg.norm(P)).reshape(-1, 3))

    def random_tangent_vector(self, point: Motion, rng: np.random.Generator) -> np.ndarray:
        v = rng.normal(size=self.dim)
        return v / np.linalg.norm(v)

    def zero_vector(self, point: Motion) -> np.ndarray:
        return np.zeros(self.dim)


def taylor_slopes(
    manifold: MotionManifold,
    cost: Callable[[Motion], float],
    point: Motion,
    direction: np.ndarray,
    gradient: np.ndarray,
    hessian: np.ndarray | None = None,
    ts: np.ndarray | None = None,
) -> float:
    """Slope of log|remainder| against log t along the geodesic (pymanopt's check).

    First order (hessian None): remainder f(exp(tX)) - f - t <g, X> ~ t^2, slope 2.
    Second order: minus t^2/2 X^T H X, remainder ~ t^3, slope 3.
    Returns the fitted slope over the middle of the range of t.
    """
    ts = np.logspace(-4, -1, 9) if ts is None else ts
    f0 = cost(point)
    res = []
    for t in ts:
        ft = cost(manifold.exp(point, direction, t))
        r = ft - f0 - t * gradient @ direction
        if hessian is not None:
            r -= 0.5 * t**2 * direction @ hessian @ direction
        res.append(abs(r))
    res = np.maximum(np.array(res), 1e-300)
    slope = np.polyfit(np.log(ts), np.log(res), 1)[0]
    return float(slope)


def check_gradient(manifold, cost, grad, point, rng) -> float:
    """Taylor slope of the first-order remainder (should be about 2)."""
    d = manifold.random_tangent_vector(point, rng)
    return taylor_slopes(manifold, cost, point, d, grad(point))


def check_hessian(manifold, cost, grad, hess, point, rng) -> float:
    """Taylor slope of the second-order remainder (should be about 3)."""
    d = manifold.random_tangent_vector(point, rng)
    return taylor_slopes(manifold, cost, point, d, grad(point), hess(point))
