"""The one cost contract, run over every cost: {python, c} x {complete tracks, tracks with gaps}.

Every F_n cost ``Cost(x, D, mask, visible, loss, loss_scale)`` (common contract of issue 12):
value = sum of rho(terms), zero residual and gradient at the noise-free truth, Taylor
slopes 2 and 3 of the Riemannian gradient and Hessian along the geodesic (5.8)-(5.9),
and the generated C equal to the CasADi VM.  References: paper eq. 4.18, 5.10-5.12.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.objective.constraints import select
from nec_casadi.objective.losses import make_loss
from nec_casadi.solvers.estimate import make_cost
from nec_casadi.solvers.manifold import taylor_slopes
from tests.conftest import scene

MOTIONS = {3: "XX-YY", 4: "XX-YY-XY"}
BACKENDS = ["python", pytest.param("c", marks=pytest.mark.skipif(shutil.which("gcc") is None,
                                                                   reason="the C backend needs gcc"))]


def _data(m: int, gaps: bool, noise: float, seed: int = 0):
    tr = scene(MOTIONS[m], points=30, noise=noise, seed=seed)
    if gaps:
        pts = tr.points.copy()
        rng = np.random.default_rng(seed + 10)
        hide = rng.random(pts.shape[:2]) < 0.25
        hide[:12] = False  # enough tracks seen by every view pair for any later use
        pts[hide] = np.nan
        tr = Tracks(pts, tr.K, tr.truth)
        assert not np.all(tr.visible)
    x, D, truth = tr.calibrated(), noise_metric(tr.K, m), tr.truth.normalized()
    visible = None if np.all(tr.visible) else tr.visible
    return x, D, select(x, D, truth, visible=visible).mask, visible, truth


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


@pytest.fixture(params=["complete", "gaps"])
def gaps(request):
    return request.param == "gaps"


@pytest.mark.parametrize("m", [3, 4])
@pytest.mark.parametrize("loss", ["trivial", "cauchy", "huber"])
def test_value_is_the_sum_of_the_loss_of_the_terms(backend, gaps, m, loss):
    x, D, mask, visible, truth = _data(m, gaps, 1.0)
    cost = make_cost(x, D, mask, visible, loss, 3.0, backend=backend)
    rng = np.random.default_rng(1)
    p = cost.manifold.exp(truth, 0.05 * cost.manifold.random_tangent_vector(truth, rng))
    t = cost.terms(p)
    assert t.shape == (x.shape[0],) and np.all(t >= 0)
    assert cost.value(p) == pytest.approx(float(np.sum(make_loss(loss, 3.0)(t)[0])), rel=1e-12)
    assert cost.evaluate(p).value == pytest.approx(cost.value(p), rel=1e-12)


@pytest.mark.parametrize("m", [3, 4])
def test_zero_residual_and_gradient_at_noise_free_truth(backend, gaps, m):
    x, D, mask, visible, truth = _data(m, gaps, 0.0)
    ev = make_cost(x, D, mask, visible, backend=backend).evaluate(truth)
    lam = np.linalg.eigvalsh(ev.hessian)
    assert lam.size == 6 * m - 7
    assert np.max(ev.terms) < 1e-20 * lam[-1] and ev.value < 1e-18 * lam[-1]
    assert np.linalg.norm(ev.gradient) < 1e-8 * lam[-1]
    assert lam[0] > 1e-6 * lam[-1]  # generic motion: positive definite


@pytest.mark.parametrize("m", [3, 4])
@pytest.mark.parametrize("loss", ["trivial", "cauchy"])
def test_taylor_slopes_two_and_three(backend, gaps, m, loss):
    x, D, mask, visible, truth = _data(m, gaps, 1.0, seed=2)
    cost = make_cost(x, D, mask, visible, loss, 5.0, backend=backend)
    M, rng = cost.manifold, np.random.default_rng(3)
    ts = np.logspace(-4, -2, 9)  # the Cauchy loss bends fast where terms exceed its scale
    p = M.exp(truth, 0.1 * M.random_tangent_vector(truth, rng))
    d = M.random_tangent_vector(p, rng)
    ev = cost.evaluate(p)
    s1 = taylor_slopes(M, cost.value, p, d, ev.gradient, ts=ts)
    s2 = taylor_slopes(M, cost.value, p, d, ev.gradient, ev.hessian, ts=ts)
    assert 1.9 < s1 < 2.2, s1
    assert 2.85 < s2 < 3.2, s2
    assert taylor_slopes(M, cost.value, p, d, ev.gradient, 0 * ev.hessian, ts=ts) < 2.3  # tells a wrong H


@pytest.mark.skipif(shutil.which("gcc") is None, reason="the C backend needs gcc")
@pytest.mark.parametrize("m", [3, 4])
@pytest.mark.parametrize("loss", ["trivial", "cauchy"])
def test_c_equals_python(gaps, m, loss):
    x, D, mask, visible, truth = _data(m, gaps, 1.0, seed=4)
    py = make_cost(x, D, mask, visible, loss, 2.0, backend="python")
    cc = make_cost(x, D, mask, visible, loss, 2.0, backend="c")
    p = py.manifold.exp(truth, 0.05 * py.manifold.random_tangent_vector(truth, np.random.default_rng(5)))
    a, b = py.evaluate(p), cc.evaluate(p)
    assert b.value == pytest.approx(a.value, rel=1e-10)
    np.testing.assert_allclose(b.terms, a.terms, rtol=1e-10, atol=1e-10 * a.terms.max())
    np.testing.assert_allclose(b.gradient, a.gradient, atol=1e-10 * np.abs(a.gradient).max())
    np.testing.assert_allclose(b.hessian, a.hessian, atol=1e-10 * np.abs(a.hessian).max())


@pytest.mark.parametrize("loss", ["trivial", "cauchy"])
def test_complete_tracks_take_the_fast_path_whatever_the_visibility_argument(loss):
    """visible all True and visible None are the same computation (identical results)."""
    x, D, mask, _, truth = _data(4, False, 1.0)
    a = NormalizedEpipolarCost(x, D, mask, None, loss=loss, loss_scale=2.0).evaluate(truth)
    b = NormalizedEpipolarCost(x, D, mask, np.ones(x.shape[:2], bool), loss=loss, loss_scale=2.0).evaluate(truth)
    assert a.value == b.value
    np.testing.assert_array_equal(a.gradient, b.gradient)
    np.testing.assert_array_equal(a.hessian, b.hessian)


def test_bad_loss_scale_is_an_input_error():
    from nec_casadi.errors import InputError

    x, D, mask, _, _ = _data(3, False, 1.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="loss scale"):
            NormalizedEpipolarCost(x, D, mask, loss="cauchy", loss_scale=bad)
    with pytest.raises(InputError, match="unknown loss"):
        NormalizedEpipolarCost(x, D, mask, loss="l1")
