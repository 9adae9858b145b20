"""The C Newton's last eigendecomposition, returned with its result (nec_result.eigen_valid).

When the loop ends at a point whose Hessian it decomposed (a converged decrement), the result
carries that decomposition; reselection.hessian_eigen and finalize_estimate then use it instead
of a second eigh.  It must be the eigendecomposition of the symmetrized returned Hessian, and
absent whenever the returned point was not decomposed (an accepted last step, max_iterations).
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.data.tracks import noise_metric
from nec_casadi.objective.constraints import select
from nec_casadi.solvers.estimate import estimate_motion, initial_motion
from nec_casadi.solvers.newton import NewtonOptions
from nec_casadi.solvers.reselection import hessian_eigen
from tests.conftest import scene

pytest.importorskip("nec_casadi.backends.generated_c")


def problem(motions: str, points: int, seed: int):
    tr = scene(motions, points=points, noise=1.0, seed=seed)
    x = tr.calibrated()
    D = noise_metric(tr.K, tr.m, "pixel")
    start = initial_motion(x, tr.visible)
    return x, D, select(x, D, start).mask, start


def assert_is_eigh_of(res) -> None:
    lam, Q = res.eigen
    H = (res.hessian + res.hessian.T) / 2
    want = np.linalg.eigh(H)[0]
    scale = np.max(np.abs(want))
    assert np.all(np.diff(lam) >= 0)
    assert np.max(np.abs(lam - want)) <= 1e-12 * scale
    assert np.allclose(Q.T @ Q, np.eye(Q.shape[0]), atol=1e-12)
    assert np.max(np.abs(H @ Q - Q * lam)) <= 1e-11 * scale


@pytest.mark.parametrize("estimator", ["fn", "corrected"])
@pytest.mark.parametrize("motions,points,seed", [("XY", 40, 0), ("XX-YY", 60, 1), ("XX-YY-ZX-YZ-XX", 100, 2)])
def test_converged_result_carries_the_decomposition_of_its_hessian(estimator, motions, points, seed):
    from nec_casadi.backends.generated_c import solve_c

    x, D, mask, start = problem(motions, points, seed)
    res = solve_c(x, D, mask, start, estimator=estimator)
    assert res.status == "converged_decrement"
    assert res.eigen is not None
    assert_is_eigh_of(res)
    assert hessian_eigen(res) is res.eigen


@pytest.mark.parametrize("estimator", ["fn", "corrected"])
def test_no_decomposition_when_the_returned_point_was_not_decomposed(estimator):
    from nec_casadi.backends.generated_c import solve_c

    x, D, mask, start = problem("XX-YY", 60, 3)
    for opts in (NewtonOptions(max_iterations=1), NewtonOptions(max_iterations=0)):
        res = solve_c(x, D, mask, start, opts, estimator=estimator)
        assert res.status == "max_iterations" and res.eigen is None
        lam, _ = hessian_eigen(res)  # computed then
        assert np.allclose(lam, np.linalg.eigh((res.hessian + res.hessian.T) / 2)[0])


@pytest.mark.parametrize("seed", [0, 1])
def test_estimate_reports_the_same_spectrum_with_either_decomposition(seed):
    """backend "c" (the solver's decomposition) and "python" (numpy's) give the same eigenvalues."""
    tr = scene("XX-YY-XY", points=60, noise=1.0, seed=seed)
    c = estimate_motion(tr, backend="c")
    py = estimate_motion(tr, backend="python")
    scale = np.max(np.abs(py.hessian_eigenvalues))
    assert np.max(np.abs(c.hessian_eigenvalues - py.hessian_eigenvalues)) <= 1e-6 * scale
    assert c.status == py.status and c.notes == py.notes
