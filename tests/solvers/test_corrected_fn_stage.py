"""The F_n stage of the corrected Newton (newton_start="fn", NEC_START_FN; the default at m = 2).

F_n's Newton (4.18) first, then the corrected Newton from its minimum, its first step on F_n's Hessian:
the C (one call) takes the Python mirror's steps (refine_corrected backend "python"), counts both stages'
iterations and history, returns the exact Hessian at its result (also when no corrected step is accepted),
and ends at the minimum of the corrected Newton without the stage (newton_start="given") to the
convergence tolerance.  References: paper eq. 4.3-4.4, 4.18; Section 5; docs/optimality.md "The F_n stage".
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nec_casadi.backends.generated_c import solve_c
from nec_casadi.backends.generated_corrected import CCorrectedCost, solve_c_corrected
from nec_casadi.errors import InputError
from nec_casadi.solvers.corrected import refine_corrected
from nec_casadi.solvers.corrected_cost import FN_STAGE_RTOL, default_newton_start
from nec_casadi.solvers.estimate import initial_motion
from nec_casadi.solvers.newton import NewtonOptions
from tests.codegen.test_corrected_c import problem, rel

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

TIGHT = NewtonOptions(decrement_rtol=1e-22, decrement_atol=1e-40)  # to the rounding of F: the minimum itself


def distance(a, b) -> float:
    """The largest entry difference of two motions' rotations and translations."""
    return float(max(np.abs(a.rotations - b.rotations).max(), np.abs(a.translations - b.translations).max()))


def test_the_default_and_the_values():
    assert default_newton_start(2) == "fn" and default_newton_start(3) == default_newton_start(6) == "given"
    assert default_newton_start(2, "given") == "given"
    tr, x, D, mask = problem(2, 12, seed=0)
    with pytest.raises(InputError) as err:
        solve_c_corrected(x, D, mask, tr.truth, newton_start="bogus")
    assert "\n" not in str(err.value) and "bogus" in str(err.value)


@pytest.mark.parametrize("seed,noise", [(0, 1.0), (1, 3.0)])
def test_c_takes_the_python_steps_and_counts_both_stages(seed, noise):
    tr, x, D, mask = problem(2, 40, seed, noise)
    start = initial_motion(x, tr.visible).normalized()
    rp, _ = refine_corrected(x, D, mask, start, backend="python", newton_start="fn")
    rc, _ = refine_corrected(x, D, mask, start, backend="c")  # the default at m = 2
    assert rc.status == rp.status and rc.status.startswith("converged")
    assert rc.iterations == rp.iterations and len(rc.history) == len(rp.history)
    assert distance(rc.motion, rp.motion) < 1e-9 and rel(rc.value, rp.value) < 1e-12
    fn = solve_c(x, D, mask, start, NewtonOptions(decrement_rtol=FN_STAGE_RTOL))  # the stage alone
    k = len(fn.history)
    assert np.array_equal(np.array(rc.history[:k]), np.array(fn.history))
    assert rc.iterations == fn.iterations + len(rc.history) - k - 1 >= fn.iterations + 1


@pytest.mark.parametrize("seed,noise,n", [(0, 1.0, 100), (1, 3.0, 40), (2, 3.0, 100)])
def test_the_same_minimum_as_without_the_stage(seed, noise, n):
    """Both end within the decrement tolerance of the minimum (a tight solve): the motion to 1e-7 (measured
    1.8e-9 at 1 px, 2e-8 at 3 px for either), the value to 1e-12."""
    tr, x, D, mask = problem(2, n, seed, noise)
    start = initial_motion(x, tr.visible).normalized()
    ref = solve_c_corrected(x, D, mask, start, TIGHT, newton_start="given")
    for ns in ("fn", "given"):
        res = solve_c_corrected(x, D, mask, start, newton_start=ns)
        assert res.status.startswith("converged") and distance(res.motion, ref.motion) < 1e-7
        assert rel(res.value, ref.value) < 1e-12


def test_the_first_step_model_and_the_exact_hessian_at_the_result():
    """F_n's Hessian at its minimum is the corrected one there to 1e-3 (measured 2e-5..9e-5 at 1 px); the
    result's Hessian is the exact one at the result, also when no corrected step is taken (max_iterations 0:
    the first point, evaluated once more)."""
    tr, x, D, mask = problem(2, 60, seed=3)
    start = initial_motion(x, tr.visible).normalized()
    cost = CCorrectedCost(x, D, mask)
    fn = solve_c(x, D, mask, start, NewtonOptions(decrement_rtol=FN_STAGE_RTOL))
    assert rel(fn.hessian, cost.evaluate(fn.motion).hessian) < 1e-3
    for opt in (None, NewtonOptions(max_iterations=0)):
        res = solve_c_corrected(x, D, mask, start, opt)
        ev = cost.evaluate(res.motion)
        assert rel(res.hessian, ev.hessian) < 1e-10 and rel(res.gradient, ev.gradient) < 1e-8
        lam = np.linalg.eigvalsh(0.5 * (res.hessian + res.hessian.T))
        assert res.eigen is not None and rel(res.eigen[0], lam) < 1e-10
    py, _ = refine_corrected(x, D, mask, start, NewtonOptions(max_iterations=0), backend="python")
    assert rel(py.hessian, res.hessian) < 1e-10 and py.iterations == res.iterations == 0
