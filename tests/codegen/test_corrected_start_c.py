"""The measured start of the corrected points in the generated C (NEC_START_MEASURED) against Python.

``CCorrectedCost(start="measured")`` equals ``ConstrainedReducedCost(start="measured")`` (value,
terms, gradient, Hessian, model Hessian, corrected points) at m = 2 (the default there) and m = 3,
with a point on the epipoles (the fallback) and a point without its constraint; the C Newton takes
the Python Newton's steps; the flag is checked; the committed M = 2 code runs clean under ASan/UBSan
and valgrind with it (the two-view pass, the second-order test, the fallback).
References: paper eq. 4.3-4.4, 4.16; docs/optimality.md "The two-view start".
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from nec_casadi.backends.generated_corrected import (
    CCorrectedCost,
    corrected_library,
    solve_c_corrected,
)
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import noise_metric
from nec_casadi.errors import InputError
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import initial_motion
from nec_casadi.solvers.newton import riemannian_newton
from tests.codegen.test_codegen import CORRECTED_DRIVER_INPUTS, build_driver, write_corrected_input
from tests.codegen.test_corrected_c import problem, rel
from tests.codegen.test_reader import SANITIZE, sanitizers_supported

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def _with_special_points(x, mask):
    """Point 0 on both epipoles of the forward motion (I, e_z) (G = 0 at x there: the fallback; the
    triangulated start of such a point differs between the C and Python, so the motions below keep it
    off the epipoles); point 1 without its first constraint."""
    x, mask = x.copy(), mask.copy()
    x[0] = [0.0, 0.0, 1.0]
    mask[1, 0] = 0.0
    return x, mask


@pytest.mark.parametrize("m,path", [(2, "chart"), (2, "kkt"), (3, "chart"), (3, "kkt")])
def test_c_measured_start_equals_python(m, path):
    tr, x, D, mask = problem(m, 30, seed=20 + m, noise=3.0)
    x, mask = _with_special_points(x, mask)
    py = ConstrainedReducedCost(x, D, mask, path=path, start="measured")
    c = CCorrectedCost(x, D, mask, path=path, start="measured")
    for mot in (tr.truth.normalized(), initial_motion(x, tr.visible).normalized()):
        a, b = py.evaluate(mot), c.evaluate(mot)
        assert np.isfinite(b.value) and abs(b.value - a.value) <= 1e-10 * a.value
        assert rel(b.terms, a.terms) < 1e-10 and rel(b.gradient, a.gradient) < 1e-10
        assert rel(b.hessian, a.hessian) < 1e-10
        assert np.abs(c.last.points - py.last.points).max() < 1e-9
        assert c.last.stuck == py.last.stuck
        if path == "chart":
            assert rel(c.model_hessian(mot), py.model_hessian(mot)) < 1e-10
            assert c.charted.sum() == py.last.chart


@pytest.mark.parametrize("path", ["chart", "kkt"])
def test_c_fallback_of_a_point_whose_passes_do_not_settle(path):
    """Small baseline, 3 px, seed 8, at the true motion: point 80's passes from x do not settle
    (tests/solvers/test_corrected_start.py); it takes the triangulated start, and the measured cost
    equals the triangulated one, in C as in Python.  On the chart path C = Python; on the KKT path the
    triangulated start of point 80 itself differs (the C's LM stops at 1e-12, Python's at 1e-14; from
    the C's start the passes settle, 92.10, from Python's they wander and keep the first pass, 93.21)."""
    tr = simulate(SceneSpec(motions="ZY", points=100, noise_px=3.0, tr_ratio=0.02, seed=8))
    x, D, mask = tr.calibrated(), noise_metric(tr.K, tr.m), np.ones((100, 1))
    mot = tr.truth.normalized()
    c = CCorrectedCost(x, D, mask, path=path, start="measured")
    b, t = c.evaluate(mot), CCorrectedCost(x, D, mask, path=path, start="triangulated").evaluate(mot)
    assert rel(b.terms, t.terms) < 1e-10 and rel(b.gradient, t.gradient) < 1e-9 and rel(b.hessian, t.hessian) < 1e-9
    assert b.terms[80] == t.terms[80]
    if path == "chart":
        assert c.charted.tolist() == [i == 80 for i in range(100)]
        a = ConstrainedReducedCost(x, D, mask, path=path, start="measured").evaluate(mot)
        assert rel(b.terms, a.terms) < 1e-10 and rel(b.gradient, a.gradient) < 1e-10
        assert rel(b.hessian, a.hessian) < 1e-10


def test_c_measured_start_is_the_default_at_two_views():
    tr, x, D, mask = problem(2, 30, seed=3)
    mot = tr.truth.normalized()
    d, mea, tri = (CCorrectedCost(x, D, mask, start=s) for s in (None, "measured", "triangulated"))
    assert np.array_equal(d.evaluate(mot).hessian, mea.evaluate(mot).hessian)
    assert tri.evaluate(mot).hessian.tolist() != mea.evaluate(mot).hessian.tolist()  # another path, same numbers
    assert tri.charted.all() and not mea.charted.any()


@pytest.mark.parametrize("seed,noise", [(0, 1.0), (1, 3.0), (2, 3.0)])
def test_c_newton_with_the_measured_start_equals_python_and_the_triangulated_start(seed, noise):
    tr, x, D, mask = problem(2, 40, seed, noise)
    start = initial_motion(x, tr.visible).normalized()
    rp = riemannian_newton(ConstrainedReducedCost(x, D, mask, start="measured"), start)
    rc = solve_c_corrected(x, D, mask, start, start="measured", newton_start="given")  # rp's steps: no F_n stage
    rt = solve_c_corrected(x, D, mask, start, start="triangulated", newton_start="given")
    assert rc.status == rp.status and rc.iterations == rp.iterations <= rt.iterations
    for r in (rp, rt):
        assert np.abs(rc.motion.rotations - r.motion.rotations).max() < 1e-9
        assert np.abs(rc.motion.translations - r.motion.translations).max() < 1e-9
    assert rel(rc.value, rt.value) < 1e-10


def test_c_lanes_with_outliers_agree_across_evaluations_and_with_python():
    """m = 2, 37 points (four whole groups of NEC_MEASURED_LANES lanes and one of five), half of them moved
    by 0.01 to 3 (calibrated units) in one image: some points' passes do not settle (the fallback).  The
    value alone, the gradient and the Hessian evaluations (the second-order test made by lanes_check, or by
    lanes_hessian2 with its own factorization) take the same points and the same terms, equal to Python's."""
    tr, x, D, mask = problem(2, 37, seed=4)
    rng = np.random.default_rng(4)
    x = x.copy()
    x[::2, 1, :2] += np.geomspace(1e-2, 3.0, 19)[:, None] * rng.standard_normal((19, 2))
    mot = tr.truth.normalized()
    c = CCorrectedCost(x, D, mask, start="measured")
    proj = c.project(mot)  # the value alone
    charted = c.charted.copy()
    b = c.evaluate(mot)
    a = ConstrainedReducedCost(x, D, mask, start="measured").evaluate(mot)
    assert 0 < charted.sum() < 10 and np.array_equal(c.charted, charted)
    assert np.abs(c.last.points - proj.points).max() < 1e-12 and rel(proj.terms, b.terms) < 1e-12
    assert rel(b.terms, a.terms) < 1e-10
    assert rel(b.gradient, a.gradient) < 1e-10 and rel(b.hessian, a.hessian) < 1e-10
    assert rel(c.model_hessian(mot), ConstrainedReducedCost(x, D, mask, start="measured").model_hessian(mot)) < 1e-10


def test_the_flag_is_checked():
    tr, x, D, mask = problem(2, 10, seed=1)
    with pytest.raises(InputError) as err:
        CCorrectedCost(x, D, mask, start="random")
    assert "\n" not in str(err.value) and "start" in str(err.value)
    lib = corrected_library(2)
    mot = tr.truth.normalized()
    X, Dc = np.ascontiguousarray(x.reshape(10, 6)), np.ascontiguousarray(D.reshape(2, 9))
    R, p = np.ascontiguousarray(mot.rotations.ravel()), np.ascontiguousarray(mot.translations.ravel())
    v = ctypes.c_double()
    for path, rc in ((3, 0), (7, 0), (8, -1), (-1, -1)):  # NEC_START_FN (4) is the Newton's: ignored here
        assert lib.nec_corrected_evaluate_path(10, X.ctypes.data, Dc.ctypes.data, None, mask.ctypes.data, R.ctypes.data,
                                               p.ctypes.data, path, ctypes.byref(v), None, None, None, None, None,
                                               None) == rc
    H = np.zeros((5, 5))
    assert lib.nec_corrected_model_path(10, X.ctypes.data, Dc.ctypes.data, None, mask.ctypes.data, R.ctypes.data,
                                        p.ctypes.data, 3, H.ctypes.data) == -1  # the model is the chart path's


DRIVER = CORRECTED_DRIVER_INPUTS + r"""
/* the measured start on both paths, then its Gauss-Newton model */
int main(int argc, char **argv) {
    int path;
    READ_CORRECTED_INPUTS;
    for (path = NEC_PATH_CHART; path <= NEC_PATH_KKT; ++path) {
        rc = nec_corrected_evaluate_path(n, x, D, NULL, mask, R, p, path | NEC_START_MEASURED, &v, g, H, t, pts, &info,
                                         NULL);
        printf("%d %.17g %d\n", rc, v, info.stuck);
        rc = nec_corrected_newton_path(n, x, D, NULL, mask, R, p, NULL, path | NEC_START_MEASURED, &res, hist);
        printf("%d %d %.17g\n", rc, res.iterations, res.value);
    }
    rc = nec_corrected_model_path(n, x, D, NULL, mask, R, p, NEC_PATH_CHART | NEC_START_MEASURED, H);
    printf("%d %.17g\n", rc, H[0]);
    FREE_CORRECTED_INPUTS;
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver_input(tmp_path_factory):
    d = tmp_path_factory.mktemp("start_driver")
    tr, x, D, mask = problem(2, 20, seed=8, noise=3.0)
    x, mask = _with_special_points(x, mask)
    x0 = initial_motion(x, tr.visible).normalized()
    write_corrected_input(d / "input.bin", x, D, mask, x0)
    return d, solve_c_corrected(x, D, mask, x0, start="measured", newton_start="given")  # the driver's path


def _driver(tmp_path, flags: str):
    """The committed M = 2 code built into libnec.a with ``flags`` and the driver linked against it."""
    (tmp_path / "driver.c").write_text(DRIVER)
    return build_driver(tmp_path, flags, m=2)


def _check(out: str, expected) -> None:
    lines = out.split("\n")
    ev, nt, ev_kkt, nt_kkt, model = lines[:5]
    assert ev.split()[0] == ev_kkt.split()[0] == "0" and ev.split()[2] == "0"
    assert abs(float(ev_kkt.split()[1]) - float(ev.split()[1])) < 1e-12 * float(ev.split()[1])
    for line in (nt, nt_kkt):
        rc, it, value = line.split()
        assert int(rc) == 0 and int(it) == expected.iterations and abs(float(value) - expected.value) < 1e-9 * expected.value
    assert model.split()[0] == "0" and np.isfinite(float(model.split()[1]))


def test_measured_start_sanitizers_clean(driver_input, tmp_path):
    d, expected = driver_input
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    proc = subprocess.run([str(_driver(tmp_path, SANITIZE)), str(d / "input.bin")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    _check(proc.stdout, expected)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_measured_start_valgrind_clean(driver_input, tmp_path):
    d, expected = driver_input
    exe = _driver(tmp_path, "-O2 -g")
    proc = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "-q", str(exe), str(d / "input.bin")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    _check(proc.stdout, expected)
