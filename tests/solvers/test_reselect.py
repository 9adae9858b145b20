"""The re-selection inside estimate_motion: near the first minimum, then one solve to the end.

Before (main up to this change) the first solve ran to full convergence on the start's
masks, the selection rule was re-applied there and a second full solve followed.  Now the
first solve stops once the Newton step is within RESELECT_STD standard deviations
(:func:`nec_casadi.solvers.estimate.coarse_rtol`; finished first when that stop is not
:func:`~nec_casadi.solvers.estimate.settled`), the rule is applied at the Newton prediction
of the minimum and the second solve finishes on the final masks.  Same masks, same
minimum, fewer iterations.
References: paper Section 5, Comment 1.
"""

import numpy as np
import pytest

from nec_casadi.data.tracks import noise_metric
from nec_casadi.diagnostics.observability import motion_covariance, reselect
from nec_casadi.objective.constraints import select
from nec_casadi.solvers.corrected import keep_noise_flagged, refine_corrected
from nec_casadi.solvers.estimate import DEFAULT_GRAMMIAN_THRESHOLD, estimate_motion, make_cost
from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.solvers.newton import NewtonOptions, riemannian_newton
from nec_casadi.solvers.reselection import RESELECT_STD, coarse_rtol, predicted_minimum, settled
from nec_casadi.studies.bench.cases import case_trials, simulated_case


def trial(m: int, seed: int):
    return case_trials(simulated_case(m, 100, 1.0, seed + 1))[seed]


def previous_flow(t):
    """The rule before: full solve on the start's masks, re-select at its minimum, full re-solve
    (the corrected estimator's masks: solvers.corrected.keep_noise_flagged)."""
    x = t.tracks.calibrated()
    D = noise_metric(t.tracks.K, t.tracks.m, "auto")
    sel = keep_noise_flagged(select(x, D, t.initial, DEFAULT_GRAMMIAN_THRESHOLD, True, None), None)
    res, _ = refine_corrected(x, D, sel.mask, t.initial)
    again = reselect(x, D, res, sel, DEFAULT_GRAMMIAN_THRESHOLD, True, None, masks=lambda s: keep_noise_flagged(s, None))
    if again is not None and again[1] is not None:
        sel = again[0]
        res, _ = refine_corrected(x, D, sel.mask, res.motion)
    return res, sel


# (m, seed, iterations on main before this change, iterations measured now)
CASES = [(8, 0, 19, 6), (10, 1, 24, 9)]


@pytest.mark.parametrize("m,seed,before,now", CASES)
def test_same_minimum_in_fewer_iterations(m, seed, before, now):
    t = trial(m, seed)
    est = estimate_motion(t.tracks, initial=t.initial)
    assert est.converged, est.status
    ref, sel = previous_flow(t)
    assert np.array_equal(est.selection.mask, sel.mask)
    assert est.objective == pytest.approx(ref.value, rel=1e-9)
    assert est.iterations <= now  # main: `before`


def fig6_2_pair(noise: float, trial: int, pair: int):
    """A two-view problem of ``nec reproduce fig6.2`` (20 points)."""
    import dataclasses

    from nec_casadi.data.scenes import simulate
    from nec_casadi.studies.reproduce import figure_specs
    from nec_casadi.studies.reproduce.trials import pair_tracks, scene_seed

    sp = [s for s in figure_specs("fig6.2", trials=trial + 1) if (s.scene.noise_px, s.trial) == (noise, trial)][0]
    scene = dataclasses.replace(sp.scene, seed=scene_seed(sp.seed, sp.figure, sp.setting_index, sp.trial))
    return pair_tracks(simulate(scene), pair)


def test_fig6_2_two_view_case_keeps_its_masks_and_minimum():
    """fig6.2, 5 px, trial 6, views 2-3 (F_n): an early version stopped the first solve after one
    step at F = 6958 (minimum 929.6, indefinite Hessian; the noise rule relative to the coarse
    tolerance) and re-selected there: other masks, F 318.0; 1 std is 6-9 deg in these trials
    (now: NOISE_RTOL, and settled needs a Newton step <= SETTLED_STEP)."""
    tr = fig6_2_pair(5.0, 6, 1)
    est = estimate_motion(tr, estimator="fn")
    x, D = tr.calibrated(), noise_metric(tr.K, 2, "auto")
    sel = select(x, D, est.initial, DEFAULT_GRAMMIAN_THRESHOLD, True, None)
    cost = make_cost(x, D, sel.mask)
    full = riemannian_newton(cost, est.initial)
    again = reselect(x, D, full, sel, DEFAULT_GRAMMIAN_THRESHOLD, True, None)
    mask = sel.mask if again is None else again[0].mask
    ref = riemannian_newton(make_cost(x, D, mask), full.motion)
    assert np.array_equal(est.selection.mask, mask)
    assert est.objective == pytest.approx(ref.value, rel=1e-9)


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
    assert settled(res)
    # the selection is applied at the Newton prediction of the minimum: second order in the step
    M = MotionManifold(6)
    near, far = M.dist(predicted_minimum(res).motion, full.motion), M.dist(res.motion, full.motion)
    assert near < 0.1 * far and near < 10 * far**2, (near, far)


@pytest.mark.parametrize("m,seed", [(4, 0), pytest.param(8, 0, marks=pytest.mark.slow)])
def test_python_equals_c(m, seed):
    """The same rules in nec_newton.c: the same iterations and minimum (m = 8: builds the m = 8 C, ~20 s)."""
    t = trial(m, seed)
    py = estimate_motion(t.tracks, initial=t.initial)
    c = estimate_motion(t.tracks, initial=t.initial, backend="c")
    assert c.iterations == py.iterations
    assert c.objective == pytest.approx(py.objective, rel=1e-9)
    assert np.array_equal(c.selection.mask, py.selection.mask)


def test_settled_rule():
    from nec_casadi.data.motion import Motion
    from nec_casadi.solvers.newton import NewtonResult
    from nec_casadi.status import Status

    m = Motion(np.eye(3)[None], np.array([[1.0, 0.0, 0.0]]))
    pd, indefinite = np.diag([1.0, 2.0, 3.0, 4.0, 5.0]), np.diag([-1.0, 2.0, 3.0, 4.0, 5.0])

    def result(H, values, g=np.zeros(5)):
        hist = tuple((F, 1.0, 0.3) for F in values)
        return NewtonResult(m, values[-1], g, H, len(values) - 1, Status.CONVERGED_DECREMENT, hist)

    assert settled(result(pd, [120.0, 100.0, 100.0]))  # the last step lowered F by 20%
    assert not settled(result(pd, [200.0, 100.0, 100.0]))  # by 50%: not yet near the minimum
    assert not settled(result(indefinite, [100.5, 100.0, 100.0]))
    assert not settled(result(pd, [100.0]))  # stopped at the start: no step to judge by
    assert settled(result(pd, [120.0, 100.0, 100.0], np.full(5, 0.004)))  # Newton step 0.0048
    assert not settled(result(pd, [120.0, 100.0, 100.0], np.full(5, 0.01)))  # 0.012 > SETTLED_STEP


@pytest.mark.parametrize("backend", ["python", "c"])
@pytest.mark.parametrize("seed", [0, 3])
def test_two_views_corrected_is_one_whole_solve(backend, seed):
    """m = 2, corrected: one constraint per point and the noise-flagged points kept, so the masks move
    only with an exact rank loss; the first solve is the whole solve (no coarse stop, no second solve):
    the estimate is refine_corrected from the start on the start's masks, iteration for iteration."""
    t = trial(2, seed)
    est = estimate_motion(t.tracks, initial=t.initial, backend=backend)
    x = t.tracks.calibrated()
    D = noise_metric(t.tracks.K, 2, "auto")
    sel = keep_noise_flagged(select(x, D, t.initial, DEFAULT_GRAMMIAN_THRESHOLD, True, None), None)
    ref, _ = refine_corrected(x, D, sel.mask, t.initial, backend=backend)
    assert est.converged and np.array_equal(est.selection.mask, sel.mask)
    assert est.iterations == ref.iterations
    assert est.objective == ref.value
    # the coarse rule of the other cases would split it into two solves: the same minimum
    coarse = NewtonOptions(decrement_rtol=coarse_rtol(sel.mask, 2))
    first, _ = refine_corrected(x, D, sel.mask, t.initial, coarse, backend=backend)
    assert first.iterations < ref.iterations


@pytest.mark.parametrize("backend", ["python", "c"])
def test_two_view_re_solve_starts_at_the_corrected_result(monkeypatch, backend):
    """A re-solve of the corrected estimator at m = 2 (forced here: the first solve judged not settled, the C
    one-call estimate deferring to the Python steps) runs the corrected Newton from the first solve's result
    (newton_start "given"), not the F_n stage again: the same minimum, at most one further iteration."""
    import nec_casadi.backends.generated_estimate as ge
    import nec_casadi.solvers.estimate as est

    t = trial(2, 3)
    plain = estimate_motion(t.tracks, t.initial, backend=backend)
    calls = []

    def spy(*args, **kw):
        out = refine_corrected(*args, **kw)
        calls.append((kw.get("newton_start"), out[0].iterations))
        return out

    monkeypatch.setattr(est, "refine_corrected", spy)
    monkeypatch.setattr(est, "settled", lambda res, eigen: False)
    monkeypatch.setattr(ge, "estimate_two_view_c", lambda *args, **kw: None)
    forced = estimate_motion(t.tracks, t.initial, backend=backend)
    assert [c[0] for c in calls] == [None, "given"]
    assert calls[1][1] <= 1
    assert forced.iterations == plain.iterations + calls[1][1]
    R, p = forced.motion.rotations, forced.motion.translations
    assert np.abs(R - plain.motion.rotations).max() < 1e-9 and np.abs(p - plain.motion.translations).max() < 1e-9
