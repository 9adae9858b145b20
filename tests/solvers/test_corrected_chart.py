"""The chart evaluation of the corrected cost (solvers/corrected_chart.py) against the KKT path.

A point with every constraint of (4.4) kept is evaluated from its 3D point (3 unknowns);
its term, gradient and Hessian must be the KKT path's (objective/corrected.py
constrained_kkt_4_5), for complete tracks, gaps and robust losses; a masked point takes the
KKT path and the mixture stays consistent; the estimator reaches the same minimum.
References: paper eq. 4.3-4.4, 5.7, 5.10, 5.15; docs/optimality.md "The chart evaluation".
"""

import numpy as np
import pytest

import nec_casadi.solvers.corrected as corrected
import nec_casadi.solvers.estimate as estimate
from nec_casadi.backends.casadi_vm import motion_arrays
from nec_casadi.data.tracks import noise_metric
from nec_casadi.errors import InputError
from nec_casadi.objective.chart import camera_poses_jets, reprojection_chart_4_3
from nec_casadi.solvers.corrected_chart import (
    block_cameras,
    camera_derivatives,
    chart_points,
    sphere_bases,
)
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import sphere_basis
from nec_casadi.studies.bench.cases import case_trials, simulated_case
from tests.conftest import assert_taylor_slopes, scene
from tests.solvers.test_corrected_general import _gappy

CASES = {  # name: (tracks, loss, scale)
    "m3": (lambda: scene("XY-YZ", points=25, seed=11), "trivial", None),
    "m6": (lambda: scene("XY-YZ-ZX-XY-YZ", points=25, seed=3), "trivial", None),
    "gaps": (lambda: _gappy(seed=5), "trivial", None),
    "gaps_cauchy": (lambda: _gappy(seed=6), "cauchy", 4.0),
    "m4_huber": (lambda: scene("XY-YZ-ZX", points=25, seed=7), "huber", 2.0),
}


def _costs(tr, mask=None, loss="trivial", scale=None):
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    mask = np.ones((tr.n, 2 * tr.m - 3)) if mask is None else mask
    vis = None if np.all(tr.visible) else tr.visible
    return [ConstrainedReducedCost(x, D, mask, visible=vis, loss=loss, loss_scale=scale, path=p)
            for p in ("chart", "kkt")]


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def _perturbed(cost, motion, seed=0, size=0.02):
    d = cost.manifold.random_tangent_vector(motion, np.random.default_rng(seed))
    return cost.manifold.exp(motion, d / np.linalg.norm(d), size)


def test_sphere_bases_is_sphere_basis_row_by_row():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(50, 4))
    P[:5] = [[1, 1, 0, 0], [0, -1, 1, 0], [-1, 0, 0, 0], [0, 0, 0, 1], [0.5, -0.5, 0.5, -0.5]]  # ties, axes
    P /= np.linalg.norm(P, axis=1)[:, None]
    B = sphere_bases(P)
    for p, b in zip(P, B):
        assert np.abs(b - sphere_basis(p)).max() <= 1e-15
        assert np.abs(b.T @ p).max() < 1e-15 and np.allclose(b.T @ b, np.eye(3), atol=1e-15)


def test_the_structured_derivatives_are_the_casadi_kernel():
    """Second path: corrected_chart's numpy structure (t_h, t_hh, M) against
    objective/chart.py reprojection_chart_4_3 per (point, view)."""
    tr = scene("XY-YZ-ZX", points=6, seed=9)
    cost = _costs(tr)[0]
    pt = _perturbed(cost, tr.truth.normalized(), seed=2)
    cost.evaluate(pt)
    b = cost.blocks[0]
    a = np.array(camera_poses_jets(tr.m)(*motion_arrays(pt))[0]).ravel()
    P = block_cameras(b.views, a)
    structure = chart_points(b.chart, np.arange(tr.n), np.random.default_rng(0).normal(
        [0, 0, 5], 0.5, size=(tr.n, 3)), P)[0]  # any point, not only the minimum
    g, Haa, Hac = camera_derivatives(structure)
    f = reprojection_chart_4_3()
    cams = np.concatenate([P[:, :, :3].transpose(0, 2, 1).reshape(-1, 9), P[:, :, 3]], axis=1)
    assert structure.index.size == tr.n
    for i in range(tr.n):
        H_cc = np.zeros((3, 3))
        for j in range(tr.m):
            t, g_c, Hc, g_a, H_aa, H_ac = (np.array(v) for v in f(
                b.chart.x[j, i], b.chart.W[j], structure.Xh[i], structure.N[i], cams[j]))
            scale = np.abs(H_aa).max()
            assert np.abs(g_a.ravel() - g[i, j]).max() <= 1e-12 * np.abs(g_a).max()
            assert np.abs(H_aa - Haa[i, j]).max() <= 1e-12 * scale
            assert np.abs(H_ac - Hac[i, j]).max() <= 1e-12 * np.abs(H_ac).max()
            H_cc += Hc
        L = structure.L[i]
        assert np.abs(L @ L.T - H_cc).max() <= 1e-11 * np.abs(H_cc).max()


@pytest.mark.parametrize("name", sorted(CASES))
def test_chart_equals_kkt_on_fully_constrained_points(name):
    make, loss, scale = CASES[name]
    tr = make()
    chart, kkt = _costs(tr, loss=loss, scale=scale)
    pt = tr.truth.normalized()
    for motion in (pt, _perturbed(chart, pt)):
        a, b = chart.evaluate(motion), kkt.evaluate(motion)
        assert chart.last.chart == tr.n and kkt.last.chart == 0
        assert np.max(np.abs(a.terms - b.terms) / b.terms) < 1e-10
        assert a.value == pytest.approx(b.value, rel=1e-10)
        assert _rel(a.gradient, b.gradient) < 1e-8, _rel(a.gradient, b.gradient)
        assert _rel(a.hessian, b.hessian) < 1e-8, _rel(a.hessian, b.hessian)
        assert np.abs(chart.last.points - kkt.last.points).max() < 1e-9  # the KKT path's rtol is 1e-10


@pytest.mark.parametrize("name", ["m3", "m6", "gaps"])
def test_taylor_slopes_of_the_chart_path(name):
    tr = CASES[name][0]()
    cost = _costs(tr)[0]
    pt = _perturbed(cost, tr.truth.normalized(), seed=1, size=0.01)
    ev = cost.evaluate(pt)
    assert_taylor_slopes(cost, pt, ev, np.random.default_rng(2))


def _finite_differences(cost, pt, ev, seed, t=1e-5):
    rng = np.random.default_rng(seed)
    f0 = cost.value(pt)
    for _ in range(2):
        d = cost.manifold.random_tangent_vector(pt, rng)
        fp, fm = (cost.value(cost.manifold.exp(pt, d, h)) for h in (t, -t))
        assert (fp - fm) / (2 * t) == pytest.approx(ev.gradient @ d, rel=1e-5)
        assert (fp - 2 * f0 + fm) / t**2 == pytest.approx(d @ ev.hessian @ d, rel=1e-4)


@pytest.mark.parametrize("gaps", [False, True])
def test_a_masked_point_takes_the_kkt_path_and_the_mixture_is_consistent(gaps):
    tr = _gappy(seed=5) if gaps else scene("XY-YZ-ZX", points=25, seed=8)
    mask = np.ones((tr.n, 2 * tr.m - 3))
    mask[[0, 3], [1, 0]] = 0.0
    chart, kkt = _costs(tr, mask)
    pt = _perturbed(chart, tr.truth.normalized(), seed=3, size=0.01)
    a, b = chart.evaluate(pt), kkt.evaluate(pt)
    assert chart.last.chart == tr.n - 2
    assert np.max(np.abs(a.terms - b.terms) / b.terms) < 1e-10
    assert _rel(a.gradient, b.gradient) < 1e-8 and _rel(a.hessian, b.hessian) < 1e-8
    _finite_differences(chart, pt, a, seed=4)


@pytest.mark.parametrize("motions,seed", [("XY-YZ-ZX", 2), ("XY-YZ-ZX-XY-YZ", 5)])
def test_the_estimator_reaches_the_same_minimum_on_both_paths(motions, seed, monkeypatch):
    tr = scene(motions, points=30, noise=1.0, seed=seed)
    chart = estimate_motion(tr, estimator="corrected")
    base = corrected.refine_corrected
    monkeypatch.setattr(estimate, "refine_corrected", lambda *a, **k: base(*a, **{**k, "path": "kkt"}))
    kkt = estimate_motion(tr, estimator="corrected")
    assert chart.converged and kkt.converged, (chart.status, kkt.status)
    assert chart.objective == pytest.approx(kkt.objective, rel=1e-9)
    assert np.allclose(chart.motion.normalized().stacked_translation,
                       kkt.motion.normalized().stacked_translation, atol=1e-7)


def test_a_point_the_kkt_path_leaves_stuck_is_smooth_with_the_chart():
    """m10_n100_1px trial 0 (the benchmark's scene) at its 8-point start, every constraint
    kept: the KKT path's fixed-point passes do not settle for two points (``stuck``: they keep
    their triangulated term, a kink in the objective); the chart evaluates every point, and
    finite differences of the objective match the chart's gradient and Hessian there."""
    trial = case_trials(simulated_case(10, 100, 1.0, 1))[0]
    x, D = trial.tracks.calibrated(), noise_metric(trial.tracks.K, trial.tracks.m)
    mask = np.ones((trial.tracks.n, 17))
    chart, kkt = (ConstrainedReducedCost(x, D, mask, path=p) for p in ("chart", "kkt"))
    assert kkt.project(trial.initial).stuck >= 1, "the KKT path no longer leaves a point stuck here: pick another"
    ev = chart.evaluate(trial.initial)
    assert chart.last.stuck == 0 and chart.last.chart == trial.tracks.n
    _finite_differences(chart, trial.initial, ev, seed=7)


def test_path_option_errors():
    tr = scene("XY", points=10, seed=0)
    with pytest.raises(InputError, match="unknown corrected-cost path"):
        ConstrainedReducedCost(tr.calibrated(), noise_metric(tr.K, tr.m), np.ones((10, 1)), path="nope")
