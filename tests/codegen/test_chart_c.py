"""The chart evaluation of the corrected cost in the generated C (nec_chart.c, path "chart").

The C chain through h_k equals the CasADi kernel reprojection_chart_4_3; the cameras' jets of the C (forward recursion for Ja, adjoints for the curvature, mapped to the
tangent coordinates) equal objective/chart.py camera_poses_jets / camera_poses_curvature; the C
chart path equals the C KKT path and the Python KKT path (value, terms, gradient, Hessian) at
the truth and at a perturbed motion (m = 3, 4, 6); a point with a dropped constraint takes the
KKT path; the C Newton reaches the same minimum on both paths.  Taylor slopes 2 and 3 of both
paths, and valgrind / ASan of the chart code: tests/codegen/test_corrected_c.py (its driver
evaluates both paths).
"""

from __future__ import annotations

import inspect
import shutil

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import motion_arrays
from nec_casadi.backends.generated_corrected import (
    CCorrectedCost,
    corrected_library,
    solve_c_corrected,
)
from nec_casadi.errors import InputError
from nec_casadi.objective.chart import camera_poses_curvature, camera_poses_jets
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import initial_motion
from tests.codegen.test_corrected_c import problem, rel

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def python_kkt(x, D, mask) -> ConstrainedReducedCost:
    """The Python cost on its KKT path (the parameter exists once the Python chart is merged)."""
    if "path" in inspect.signature(ConstrainedReducedCost).parameters:
        return ConstrainedReducedCost(x, D, mask, path="kkt")
    return ConstrainedReducedCost(x, D, mask)


def perturbed(motion, seed: int):
    from nec_casadi.solvers.manifold import MotionManifold

    man = MotionManifold(motion.views)
    rng = np.random.default_rng(seed)
    return man.exp(motion, man.random_tangent_vector(motion, rng), 0.02)


@pytest.mark.parametrize("m", [3, 4, 6])
def test_camera_jets_equal_casadi(m):
    tr, *_ = problem(m, 5, seed=m)
    mot = perturbed(tr.truth.normalized(), m)
    R, P, V = motion_arrays(mot)
    a_ref, Ja_ref = (np.array(v) for v in camera_poses_jets(m)(R, P, V))
    s = np.random.default_rng(1).normal(size=12 * (m - 1))
    H_ref = np.array(camera_poses_curvature(m)(R, P, V, s))
    lib = corrected_library(m)
    d = 6 * m - 7
    a, Ja, H = np.zeros(12 * (m - 1)), np.zeros((12 * (m - 1), d)), np.zeros((d, d))
    Rc = np.ascontiguousarray(mot.rotations.reshape(-1))
    Pc = np.ascontiguousarray(mot.stacked_translation)
    assert lib.nec_camera_poses_jets(Rc.ctypes.data, Pc.ctypes.data, s.ctypes.data, a.ctypes.data,
                                     Ja.ctypes.data, H.ctypes.data) == 0
    assert rel(a, a_ref.ravel()) < 1e-12
    assert rel(Ja, Ja_ref) < 1e-12
    assert rel(H, H_ref) < 1e-12


@pytest.mark.parametrize("m,n", [(3, 25), (4, 20), (6, 15)])
def test_chart_equals_kkt(m, n):
    tr, x, D, mask = problem(m, n, seed=10 + m)
    mask[2, -1] = 0.0  # this point keeps the KKT path
    py = python_kkt(x, D, mask)
    chart, kkt = CCorrectedCost(x, D, mask, path="chart"), CCorrectedCost(x, D, mask, path="kkt")
    for mot in (tr.truth.normalized(), perturbed(tr.truth.normalized(), m)):
        ep, ec, ek = py.evaluate(mot), chart.evaluate(mot), kkt.evaluate(mot)
        assert chart.charted.sum() == n - 1 and not chart.charted[2] and not kkt.charted.any()
        for e in (ec, ek):
            assert rel(e.value, ep.value) < 1e-12
            assert rel(e.terms, ep.terms) < 1e-9
            assert rel(e.gradient, ep.gradient) < 1e-9
            assert rel(e.hessian, ep.hessian) < 1e-9
        assert rel(ec.gradient, ek.gradient) < 1e-9 and rel(ec.hessian, ek.hessian) < 1e-9
        assert np.abs(chart.last.points - py.last.points).max() < 1e-9
        assert chart.value(mot) == pytest.approx(ec.value, rel=1e-14)


def test_newton_reaches_the_same_minimum_on_both_paths():
    tr, x, D, mask = problem(4, 30, seed=21)
    start = initial_motion(x, tr.visible).normalized()
    rc, rk = solve_c_corrected(x, D, mask, start, path="chart"), solve_c_corrected(x, D, mask, start, path="kkt")
    assert rc.status == rk.status
    assert np.abs(rc.motion.rotations - rk.motion.rotations).max() < 1e-9
    assert np.abs(rc.motion.translations - rk.motion.translations).max() < 1e-9
    assert rel(rc.value, rk.value) < 1e-9


def test_unknown_path_is_a_one_line_input_error():
    tr, x, D, mask = problem(3, 10, seed=2)
    for call in (lambda: CCorrectedCost(x, D, mask, path="schur"),
                 lambda: solve_c_corrected(x, D, mask, tr.truth, path="")):
        with pytest.raises(InputError) as err:
            call()
        assert "\n" not in str(err.value) and "path" in str(err.value)


def test_chain_equals_the_casadi_kernel():
    """nec_chart.c's derivatives through h (t, g_c, H_cc, g_a, H_aa, H_ac) = reprojection_chart_4_3."""
    from nec_casadi.objective.chart import reprojection_chart_4_3
    from nec_casadi.solvers.manifold import sphere_basis

    lib = corrected_library(3)
    rng = np.random.default_rng(7)
    f = reprojection_chart_4_3()
    for _ in range(20):
        A = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        a = np.r_[A.ravel(order="F"), rng.normal(size=3)]
        Xh = np.r_[rng.normal(size=2), 4.0 + rng.random(), 1.0]
        Xh /= np.linalg.norm(Xh)
        N = np.asfortranarray(sphere_basis(Xh))
        h = A @ Xh[:3] + a[9:] * Xh[3]
        x = h[:2] / h[2] + 1e-3 * rng.normal(size=2)
        W = np.linalg.inv(np.array([[2.0, 0.3], [0.3, 1.0]]) * 1e-6)
        scale = max(float(np.abs(np.array(v)).max()) for v in f(x, W, Xh, N, a))
        Wc, Nc = W.ravel(order="F").copy(), N.ravel(order="F").copy()
        diff = lib.nec_chart_kernel_difference(x.ctypes.data, Wc.ctypes.data, Xh.ctypes.data, Nc.ctypes.data,
                                               a.ctypes.data)
        assert diff < 1e-12 * scale, (diff, scale)
