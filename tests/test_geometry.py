import numpy as np
import pytest

from nec_casadi.data.motion import Motion
from nec_casadi.geometry import (
    essential,
    essential_skip,
    hat,
    rotation_error_deg,
    so3_exp,
    so3_log,
    sphere_exp,
    sphere_log,
    translation_error_deg,
)


@pytest.mark.parametrize("seed", range(5))
def test_hat_is_cross_product(seed):
    rng = np.random.default_rng(seed)
    p, q = rng.normal(size=3), rng.normal(size=3)
    assert np.allclose(hat(p) @ q, np.cross(p, q))


@pytest.mark.parametrize("seed", range(5))
def test_so3_exp_log_roundtrip(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=3)
    w *= rng.uniform(0, 3.1) / np.linalg.norm(w)
    R = so3_exp(w)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(so3_log(R), w, atol=1e-9)


def test_so3_log_small_and_near_pi():
    assert np.allclose(so3_log(so3_exp(np.array([1e-10, 0, 0]))), [1e-10, 0, 0])
    w = np.array([0, 0, np.pi - 1e-6])
    assert np.allclose(so3_log(so3_exp(w)), w, atol=1e-6)


@pytest.mark.parametrize("seed", range(3))
def test_sphere_exp_log(seed):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=6)
    P /= np.linalg.norm(P)
    X = rng.normal(size=6)
    X -= (X @ P) * P
    X *= 0.7 / np.linalg.norm(X)
    Q = sphere_exp(P, X)
    assert np.isclose(np.linalg.norm(Q), 1)
    assert np.allclose(sphere_log(P, Q), X)


@pytest.mark.parametrize("seed", range(5))
def test_epipolar_constraint_and_5_14(seed):
    rng = np.random.default_rng(seed)
    mo = Motion(np.array([so3_exp(rng.normal(size=3)) for _ in range(2)]), rng.normal(size=(2, 3)))
    q1 = rng.normal(size=3) + [0, 0, 5]
    q2 = mo.rotations[0] @ q1 + mo.translations[0]
    q3 = mo.rotations[1] @ q2 + mo.translations[1]
    E12 = essential(mo.rotations[0], mo.translations[0])
    E23 = essential(mo.rotations[1], mo.translations[1])
    E13 = essential(*mo.pair(0, 2))
    assert abs(q1 @ E12 @ q2) < 1e-10 and abs(q1 @ E13 @ q3) < 1e-10
    assert np.allclose(E13, essential_skip(E12, mo.rotations[0], E23, mo.rotations[1]))


def test_error_measures():
    R = so3_exp(np.radians(3.0) * np.array([0, 1.0, 0]))
    assert np.isclose(rotation_error_deg(R, np.eye(3)), 3.0)
    assert np.isclose(translation_error_deg(np.array([1, 0, 0.0]), np.array([1, 1, 0.0])), 45.0)
