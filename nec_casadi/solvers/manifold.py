"""The motion manifold M = SO(3)^(m-1) x S^(3m-4) of Section 5.

Tangent vectors are given by their coordinates delta in the orthonormal basis
(5.6)-(5.7): delta = (omega_1, ..., omega_{m-1}, c) with X_R = R_i hat(omega_i)
and X_P = V c, V an orthonormal basis of P's orthogonal complement.  The metric
(5.5) is then the Euclidean inner product of coordinates.  Method names follow
pymanopt.

References: paper eq. 5.3-5.9.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from numbers import Integral, Real

import numpy as np

from nec_casadi.data.motion import Motion, check_motion
from nec_casadi.errors import InputError
from nec_casadi.geometry import so3_exp, so3_exp_stack, so3_log, sphere_exp, sphere_log

MAX_VIEWS = 10**4  # m; the dense 6m - 7 Hessian of more views would not fit in memory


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
        if isinstance(m, bool) or not isinstance(m, Integral) or not 2 <= m <= MAX_VIEWS:
            raise InputError(f"the motion manifold needs an integer number of views m in [2, {MAX_VIEWS}], got {m!r}")
        self.m = int(m)
        self.dim = 6 * self.m - 7

    def check_point(self, point, name: str = "point") -> Motion:
        """``point`` if it is a Motion of m views, else an InputError naming the argument."""
        return check_motion(point, self.m, name, "the manifold")

    def check_tangent(self, delta) -> np.ndarray:
        """``delta`` as float coordinates of length dim = 6m - 7, else an InputError."""
        try:
            d = np.asarray(delta, float)
        except (TypeError, ValueError):
            raise InputError(f"a tangent vector must be {self.dim} numbers, got {type(delta).__name__}") from None
        if d.shape != (self.dim,):
            raise InputError(f"a tangent vector of m = {self.m} views has {self.dim} coordinates (6m - 7); "
                             f"got shape {d.shape}")
        if not np.isfinite(d).all():
            raise InputError("a tangent vector has NaN or infinite coordinates")
        return d

    @staticmethod
    def check_time(t) -> float:
        """``t`` as a float if it is a finite real number (not a bool; a numpy scalar or a 0-d integer or
        floating array included), else an InputError naming it."""
        if isinstance(t, np.ndarray) and t.ndim == 0 and t.dtype.kind in "iuf":
            t = t[()]  # the numpy scalar
        if isinstance(t, bool) or not isinstance(t, Real):
            raise InputError(f"the geodesic time t must be a real number, got {type(t).__name__} {str(t)[:20]!r}")
        try:
            v = float(t)
        except OverflowError:
            raise InputError("the geodesic time t must be finite, got an integer beyond the float range") from None
        if not math.isfinite(v):
            raise InputError(f"the geodesic time t must be finite, got {str(t)[:20]}")
        return v

    def basis(self, point: Motion) -> np.ndarray:
        """V of (5.7) at the point (the rotation part of (5.6) is the identity in coordinates)."""
        return sphere_basis(self.check_point(point).stacked_translation)

    def inner_product(self, point: Motion, u: np.ndarray, v: np.ndarray) -> float:
        """Phi(X, Y) of (5.5) in basis coordinates."""
        return float(np.dot(u, v))

    def norm(self, point: Motion, u: np.ndarray) -> float:
        return float(np.linalg.norm(u))

    def exp(self, point: Motion, delta: np.ndarray, t: float = 1.0) -> Motion:
        """The geodesic (5.8)-(5.9) at time t."""
        m = self.m
        delta = self.check_tangent(delta) * self.check_time(t)
        Rs = self.check_point(point).rotations @ so3_exp_stack(delta[: 3 * (m - 1)].reshape(m - 1, 3))
        V = self.basis(point)
        P = sphere_exp(point.stacked_translation, V @ delta[3 * (m - 1):])
        P = P / np.linalg.norm(P)
        return Motion(Rs, P.reshape(m - 1, 3))

    retraction = exp

    def log(self, point: Motion, other: Motion) -> np.ndarray:
        """Coordinates delta with exp(point, delta) = other."""
        m = self.m
        self.check_point(point)
        self.check_point(other, "other")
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
