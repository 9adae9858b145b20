"""The refinement's least squares in a fixed arithmetic (diagnostics/householder.py) against np.linalg.lstsq.

Full rank (back substitution), rank deficient (the Jacobi SVD with lstsq's cutoff: the minimum-norm
step), ill-conditioned, fewer rows than columns, a zero column, and a stack equal to one call per system.
"""

import numpy as np
import pytest

from nec_casadi.diagnostics.householder import householder_steps


def _lstsq(J, r):
    return np.array([np.linalg.lstsq(Ji, -ri, rcond=None)[0] for Ji, ri in zip(J, r)])


@pytest.mark.parametrize("kind", ["full", "rank2", "ill", "short", "zero_column"])
def test_householder_steps_are_lstsq_minimum_norm_steps(kind):
    rng = np.random.default_rng(7)
    k, N = 4, 30
    J = rng.normal(size=(k, N, 5)) * np.array([1e3, 1e3, 1e3, 10.0, 10.0])
    if kind == "rank2":
        J = rng.normal(size=(k, N, 2)) @ rng.normal(size=(k, 2, 5))
    if kind == "ill":
        J[:, :, 4] = J[:, :, 3] + 1e-6 * rng.normal(size=(k, N))
    if kind == "short":
        J = J[:, :3]
    if kind == "zero_column":
        J[:, :, 2] = 0.0
    r = rng.normal(size=J.shape[:2])
    got, want = householder_steps(J, r), _lstsq(J, r)
    tol = 1e-6 if kind == "ill" else 1e-10
    assert np.abs(got - want).max() <= tol * np.abs(want).max()
    res_got = np.linalg.norm(np.einsum("kni,ki->kn", J, got) + r, axis=1)
    res_want = np.linalg.norm(np.einsum("kni,ki->kn", J, want) + r, axis=1)
    assert np.allclose(res_got, res_want, rtol=1e-12)


def test_a_stack_is_each_system_alone_bitwise():
    rng = np.random.default_rng(8)
    J, r = rng.normal(size=(3, 12, 5)), rng.normal(size=(3, 12))
    stack = householder_steps(J, r)
    for i in range(3):
        assert np.array_equal(stack[i], householder_steps(J[i:i + 1], r[i:i + 1])[0])
