"""The re-selection inside estimate_motion: at 1 std of the first minimum, then one solve to the end.

Before (main up to this change) the first solve ran to full convergence on the start's
masks, the selection rule was re-applied there and a second full solve followed.  Now the
first solve stops once the Newton step is within RESELECT_STD standard deviations
(:func:`nec_casadi.solvers.estimate.coarse_rtol`), re-selects there and the second solve
finishes on the final masks.  Same masks, same minimum, fewer iterations.
References: paper Section 5, Comment 1.
"""

import numpy as np
import pytest

from nec_casadi.data.tracks import noise_metric
from nec_casadi.diagnostics.observability import motion_covariance, reselect
from nec_casadi.objective.constraints import select
from nec_casadi.solvers.corrected import refine_corrected
from nec_casadi.solvers.estimate import (
    DEFAULT_GRAMMIAN_THRESHOLD,
    RESELECT_STD,
    coarse_rtol,
    estimate_motion,
)
from nec_casadi.solvers.newton import NewtonOptions
from nec_casadi.studies.bench.cases import case_trials, simulated_case


def trial(m: int, seed: int):
    return case_trials(simulated_case(m, 100, 1.0, seed + 1))[seed]


def previous_flow(t):
    """The rule before: full solve on the start's masks, re-select at its minimum, full re-solve."""
    x = t.tracks.calibrated()
    D = noise_metric(t.tracks.K, t.tracks.m, "auto")
    sel = select(x, D, t.initial, DEFAULT_GRAMMIAN_THRESHOLD, True, None)
    res, _ = refine_corrected(x, D, sel.mask, t.initial)
    again = reselect(x, D, res, sel, DEFAULT_GRAMMIAN_THRESHOLD, True, None)
    if again is not None:
        sel = again[0]
        res, _ = refine_corrected(x, D, sel.mask, res.motion)
    return res, sel


# (m, seed, iterations on main before this change, iterations measured now)
CASES = [(8, 0, 19, 6), (10, 1, 24, 10)]


@pytest.mark.parametrize("m,seed,before,now", CASES)
def test_same_minimum_in_fewer_iterations(m, seed, before, now):
    t = trial(m, seed)
    est = estimate_motion(t.tracks, initial=t.initial)
    assert est.converged, est.status
    ref, sel = previous_flow(t)
    assert np.array_equal(est.selection.mask, sel.mask)
    assert est.objective == pytest.approx(ref.value, rel=1e-9)
    assert est.iterations <= now  # main: `before`


def test_first_solve_stops_within_the_std_of_its_minimum():
    """The coarse decrement rule against the motion covariance 8 sigma^2 H^-1 of the diagnostics."""
    t = trial(6, 0)
    x = t.tracks.calibrated()
    D = noise_metric(t.tracks.K, 6, "auto")
    sel = select(x, D, t.initial, DEFAULT_GRAMMIAN_THRESHOLD, True, None)
    coarse = NewtonOptions(decrement_rtol=coarse_rtol(sel.mask, 6))
    res, _ = refine_corrected(x, D, sel.mask, t.initial, coarse)
    full, _ = refine_corrected(x, D, sel.mask, t.initial)
    assert res.converged and res.iterations < full.iterations
    cov = motion_covariance(res.hessian, res.value, int(np.count_nonzero(sel.mask)), 6)[0]
    p = -np.linalg.solve(res.hessian, res.gradient)
    std2 = float(p @ np.linalg.solve(cov, p))  # the Newton step in standard deviations, squared
    assert std2 <= RESELECT_STD**2
    # and the full solve ends within that distance of where the coarse one stopped
    d = full.motion.normalized()
    gap = res.motion.normalized()
    assert np.max(np.abs(d.stacked_translation - gap.stacked_translation)) < 3 * RESELECT_STD * np.sqrt(np.max(np.diag(cov)))


@pytest.mark.parametrize("m,seed", [(4, 0), pytest.param(8, 0, marks=pytest.mark.slow)])
def test_python_equals_c(m, seed):
    """The same rules in nec_newton.c: the same iterations and minimum (m = 8: builds the m = 8 C, ~20 s)."""
    t = trial(m, seed)
    py = estimate_motion(t.tracks, initial=t.initial)
    c = estimate_motion(t.tracks, initial=t.initial, backend="c")
    assert c.iterations == py.iterations
    assert c.objective == pytest.approx(py.objective, rel=1e-9)
    assert np.array_equal(c.selection.mask, py.selection.mask)
