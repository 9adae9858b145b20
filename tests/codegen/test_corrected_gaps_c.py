"""The corrected estimator's C on tracks with gaps (nec_corrected.c, nec_chart.c, nec_triangulation.c).

A point with gaps is evaluated in the chart of its seen views, as the Python cost's chart path: value,
gradient, Hessian, the Gauss-Newton model, terms and corrected points of ``CCorrectedCost`` equal
``ConstrainedReducedCost`` (m = 3, 4, 6); Taylor slopes 2 and 3 of the C evaluation; the C Newton equals
the Python Newton; ``estimate_motion(backend="c")`` with gaps runs in C (no "ran in Python" note) and
equals the Python backend; a point with gaps that must take the KKT path (a dropped constraint) makes the C
give up (``GapsUnsupported``) and the estimate run in Python, with a note; a point seen once adds nothing
(as in Python); the KKT path with gaps is an input error.  Every random case is seeded.

References: paper eq. 4.3-4.4 (the constraints of a point's seen views), 5.10-5.12.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nec_casadi.backends.generated_corrected import (
    CCorrectedCost,
    GapsUnsupported,
    solve_c_corrected,
)
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.errors import InputError
from nec_casadi.objective.constraints import select
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import riemannian_newton
from tests.conftest import assert_taylor_slopes

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
MOTIONS = {3: "XX-YY", 4: "XX-YY-XY", 6: "XX-YY-ZX-YZ-XX"}


def gappy(m: int, n: int = 40, seed: int = 0, fraction: float = 0.25) -> Tracks:
    """A Table 6.1 scene with each observation beyond the first two views dropped with probability ``fraction``."""
    tr = simulate(SceneSpec(motions=MOTIONS[m], points=n, noise_px=1.0, seed=seed))
    pts = tr.points.copy()
    gap = np.random.default_rng(seed).random(pts.shape[:2]) < fraction
    gap[:, :2] = False
    pts[gap] = np.nan
    return Tracks(pts, tr.K, tr.truth)


def problem(m: int, seed: int = 0):
    t = gappy(m, seed=seed)
    x, vis, D = t.calibrated(), t.visible, noise_metric(t.K, m, "pixel")
    mask = select(x, D, t.truth, visible=vis, reduce=False).mask
    assert not vis.all()
    return t, x, vis, D, mask


@pytest.mark.parametrize("m", [3, 4, 6])
def test_c_equals_python_with_gaps(m):
    t, x, vis, D, mask = problem(m, seed=m)
    py, c = ConstrainedReducedCost(x, D, mask, visible=vis), CCorrectedCost(x, D, mask, visible=vis)
    point = t.truth.normalized()
    a, b = py.evaluate(point), c.evaluate(point)
    assert b.value == pytest.approx(a.value, rel=1e-12)
    assert np.abs(b.gradient - a.gradient).max() <= 1e-9 * np.abs(a.gradient).max()
    assert np.abs(b.hessian - a.hessian).max() <= 1e-10 * np.abs(a.hessian).max()
    pa, pc = py.project(point), c.project(point)
    assert np.allclose(pc.terms, pa.terms, rtol=1e-11, atol=1e-18)
    assert np.abs(pc.points - pa.points).max() < 1e-11  # an unseen view's corrected point 0 in both
    assert c.charted.all()
    ma, mc = py.model_hessian(point), c.model_hessian(point)
    assert np.abs(mc - ma).max() <= 1e-10 * np.abs(ma).max()


def test_c_evaluation_with_gaps_has_taylor_slopes_2_and_3():
    t, x, vis, D, mask = problem(4, seed=1)
    cost, point = CCorrectedCost(x, D, mask, visible=vis), t.truth.normalized()
    assert_taylor_slopes(cost, point, cost.evaluate(point), np.random.default_rng(4))


def test_c_newton_with_gaps_equals_the_python_newton():
    t, x, vis, D, mask = problem(4, seed=2)
    start = t.truth.normalized()
    rc = solve_c_corrected(x, D, mask, start, visible=vis)
    rp = riemannian_newton(ConstrainedReducedCost(x, D, mask, visible=vis), start)
    assert rc.iterations == rp.iterations and str(rc.status) == str(rp.status)
    assert np.abs(rc.motion.rotations - rp.motion.rotations).max() < 1e-10
    assert rc.value == pytest.approx(rp.value, rel=1e-12)


@pytest.mark.parametrize("m", [3, 6])
def test_estimate_with_gaps_runs_in_c_and_equals_python(m):
    t = gappy(m, n=80, seed=10 + m, fraction=0.2)
    ec, ep = estimate_motion(t, backend="c"), estimate_motion(t, backend="python")
    assert not any("ran in Python" in note for note in ec.notes), ec.notes
    assert ec.iterations == ep.iterations and ec.status == ep.status
    assert np.abs(ec.motion.rotations - ep.motion.rotations).max() < 1e-9
    assert ec.objective == pytest.approx(ep.objective, rel=1e-10)


def test_a_gap_point_off_the_chart_runs_the_python_with_a_note():
    """A point with gaps whose constraint is dropped must take the KKT path: the C gives up, the Python solves."""
    t, x, vis, D, mask = problem(3, seed=3)
    i = int(np.nonzero(~vis.all(axis=1))[0][0])  # a point seen in 2 of 3 views: 1 constraint
    mask = mask.copy()
    mask[i, 0] = 0.0
    with pytest.raises(GapsUnsupported):
        CCorrectedCost(x, D, mask, visible=vis).evaluate(t.truth.normalized())
    from nec_casadi.solvers.corrected import refine_corrected

    res, cost = refine_corrected(x, D, mask, t.truth.normalized(), visible=vis, backend="c")
    ref, _ = refine_corrected(x, D, mask, t.truth.normalized(), visible=vis, backend="python")
    assert isinstance(cost, ConstrainedReducedCost)
    assert np.array_equal(res.motion.rotations, ref.motion.rotations)


def test_a_point_seen_once_adds_nothing_as_in_python():
    t, x, vis, D, mask = problem(3, seed=4)
    vis = vis.copy()
    vis[0] = [True, False, False]
    point = t.truth.normalized()
    a = ConstrainedReducedCost(x, D, mask, visible=vis).evaluate(point)
    c = CCorrectedCost(x, D, mask, visible=vis)
    b = c.evaluate(point)
    assert b.value == pytest.approx(a.value, rel=1e-12) and b.terms[0] == 0.0 == a.terms[0]
    assert np.abs(b.hessian - a.hessian).max() <= 1e-10 * np.abs(a.hessian).max()
    assert not c.charted[0] and np.all(c.project(point).points[:, 0] == 0.0)


def test_the_kkt_path_and_two_views_with_gaps_are_input_errors():
    t, x, vis, D, mask = problem(3, seed=5)
    with pytest.raises(InputError, match="KKT path needs complete tracks"):
        CCorrectedCost(x, D, mask, visible=vis, path="kkt")
    two = vis[:, :2].copy()
    two[0, 1] = False  # at two views a gap leaves the point no constraint
    for call in (lambda: CCorrectedCost(x[:, :2], D[:2], mask[:, :1], visible=two),
                 lambda: solve_c_corrected(x[:, :2], D[:2], mask[:, :1], t.truth.normalized(), visible=two,
                                           newton_start="given")):
        with pytest.raises(InputError, match="at two views needs complete tracks"):
            call()
