"""The corrected estimator in the generated C (nec_corrected.c) against the Python one.

Value, gradient, Hessian, terms and corrected points of ``CCorrectedCost`` equal
``ConstrainedReducedCost`` (m = 2, 3, 4, 6); Taylor slopes 2 and 3 of the C evaluation; the
C Newton (``solve_c_corrected``) takes the steps of the Python Newton on the Python cost;
``estimate_motion(backend="c", estimator="corrected")`` equals the Python backend; gaps off the chart
path and robust losses are one-line input errors (Python and C API; gaps on the chart path:
test_corrected_gaps_c.py); the new C code runs clean under
valgrind and ASan/UBSan (a small driver on the committed M = 3 code, both paths: chart and kkt).
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from nec_casadi.backends.c_build import cflags, load_library
from nec_casadi.backends.generated_c import result_type, solve_c
from nec_casadi.backends.generated_corrected import CCorrectedCost, solve_c_corrected
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import noise_metric
from nec_casadi.errors import InputError
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate import estimate_motion, initial_motion
from nec_casadi.solvers.newton import riemannian_newton
from tests.codegen.test_codegen import CORRECTED_DRIVER_INPUTS, build_driver, write_corrected_input
from tests.codegen.test_reader import SANITIZE, sanitizers_supported
from tests.conftest import assert_taylor_slopes

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
MOTIONS = {2: "XY", 3: "XY-YZ", 4: "XY-YZ-ZX", 6: "XY-YZ-ZX-XY-YZ"}


def problem(m: int, n: int, seed: int, noise: float = 1.0):
    tr = simulate(SceneSpec(motions=MOTIONS[m], points=n, noise_px=noise, seed=seed, rotation_deg=10.0))
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    return tr, x, D, np.ones((n, 2 * m - 3))


def rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300))


@pytest.mark.parametrize("m,n", [(2, 30), (3, 25), (4, 20), (6, 15)])
def test_c_evaluation_equals_python(m, n):
    tr, x, D, mask = problem(m, n, seed=m)
    mask[3, -1] = 0.0  # a reduced constraint set for one point
    motions = [tr.truth.normalized(), initial_motion(x, tr.visible).normalized()]
    py, c = ConstrainedReducedCost(x, D, mask), CCorrectedCost(x, D, mask)
    for mot in motions:
        ep, ec = py.evaluate(mot), c.evaluate(mot)
        assert rel(ec.value, ep.value) < 1e-12
        assert rel(ec.terms, ep.terms) < 1e-9
        assert rel(ec.gradient, ep.gradient) < 1e-9
        assert rel(ec.hessian, ep.hessian) < 1e-9
        assert np.abs(c.last.points - py.last.points).max() < 1e-9  # both within rtol 1e-10 of the fixed point
        assert c.last.stuck == py.last.stuck == 0
        assert rel(c.terms(mot), ep.terms) < 1e-9 and rel(c.value(mot), ep.value) < 1e-12


@pytest.mark.parametrize("m,n,seed,path", [(3, 25, 11, "kkt"), (4, 25, 11, "kkt"), (3, 20, 33, "chart"),
                                         (4, 20, 34, "chart"), (6, 20, 36, "chart")])
def test_c_evaluation_taylor_slopes(m, n, seed, path):
    """Slopes 2 and 3 of the Taylor remainders at the 8-point start, on both evaluation paths."""
    tr, x, D, mask = problem(m, n, seed=seed)
    c = CCorrectedCost(x, D, mask, path=path)
    mot = initial_motion(x, tr.visible).normalized()
    ev = c.evaluate(mot)
    if path == "chart":
        assert c.charted.all()
    assert_taylor_slopes(c, mot, ev, np.random.default_rng(5), ts=np.array([1e-2, 5e-3, 2.5e-3, 1.25e-3]))


@pytest.mark.parametrize("m,n,seed", [(2, 40, 0), (3, 25, 1), (4, 20, 2)])
def test_c_newton_equals_python_newton(m, n, seed):
    tr, x, D, mask = problem(m, n, seed)
    start = initial_motion(x, tr.visible).normalized()
    rp = riemannian_newton(ConstrainedReducedCost(x, D, mask), start)
    rc = solve_c_corrected(x, D, mask, start)
    assert rc.status == rp.status and rc.iterations == rp.iterations
    assert np.abs(rc.motion.rotations - rp.motion.rotations).max() < 1e-8
    assert np.abs(rc.motion.translations - rp.motion.translations).max() < 1e-8
    assert rel(rc.value, rp.value) < 1e-9
    via = solve_c(x, D, mask, start, estimator="corrected")
    assert np.array_equal(via.motion.rotations, rc.motion.rotations)


def test_estimate_motion_backend_c_equals_python():
    tr, *_ = problem(4, 30, seed=4)
    ep = estimate_motion(tr, backend="python", estimator="corrected")
    ec = estimate_motion(tr, backend="c", estimator="corrected")
    assert ec.status == ep.status and ec.iterations == ep.iterations
    assert np.abs(ec.motion.rotations - ep.motion.rotations).max() < 1e-8
    assert not any("ran in Python" in note for note in ec.notes)


def test_gaps_off_the_chart_and_robust_losses_are_one_line_input_errors():
    """Tracks with gaps take the chart path only (tests/codegen/test_corrected_gaps_c.py); the KKT path, the F_n
    stage and robust losses with them are refused, in Python and in the C API."""
    tr, x, D, mask = problem(3, 20, seed=6)
    start = tr.truth.normalized()
    gappy = x.copy()
    gappy[2, 1] = np.nan
    vis = np.ones((20, 3), bool)
    vis[2, 1] = False
    for call in (lambda: CCorrectedCost(gappy, D, mask, path="kkt"),
                 lambda: CCorrectedCost(x, D, mask, visible=vis, path="kkt"),
                 lambda: solve_c_corrected(x, D, mask, start, visible=vis, path="kkt"),
                 lambda: solve_c_corrected(x, D, mask, start, visible=vis, newton_start="fn"),
                 lambda: CCorrectedCost(x, D, mask, loss="huber"),
                 lambda: solve_c(x, D, mask, start, loss="cauchy", estimator="corrected"),
                 lambda: solve_c(x, D, mask, start, estimator="bundle")):
        with pytest.raises(InputError) as err:
            call()
        assert "\n" not in str(err.value) and str(err.value)
    # the C API itself refuses gaps and robust losses with a message
    lib = load_library(3, cflags())
    res = result_type(3)()
    X, Dc = np.ascontiguousarray(x.reshape(20, 9)), np.ascontiguousarray(D.reshape(3, 9))
    R, p = np.ascontiguousarray(start.rotations.ravel()), np.ascontiguousarray(start.translations.ravel())
    V = np.ones(60, np.int32)
    V[7] = 0
    rc = lib.nec_corrected_newton_path(20, X.ctypes.data, Dc.ctypes.data, V.ctypes.data, mask.ctypes.data,
                                       R.ctypes.data, p.ctypes.data, None, 1, ctypes.byref(res), None)  # NEC_PATH_KKT
    assert rc == -1 and b"complete tracks" in res.message


DRIVER = CORRECTED_DRIVER_INPUTS + r"""
/* evaluates and solves: the chart path, then the KKT path, then the chart path with gaps */
#define GAP_POINTS 4
int main(int argc, char **argv) {
    READ_CORRECTED_INPUTS;
    rc = nec_corrected_evaluate(n, x, D, NULL, mask, R, p, &v, g, H, t, pts, &info);
    printf("%d %.17g %d\n", rc, v, info.stuck);
    rc = nec_corrected_newton(n, x, D, NULL, mask, R, p, NULL, &res, hist);
    printf("%d %d %.17g\n", rc, res.iterations, res.value);
    rc = nec_corrected_evaluate_path(n, x, D, NULL, mask, R, p, NEC_PATH_KKT, &v, g, H, t, pts, &info, NULL);
    printf("%d %.17g %d\n", rc, v, info.stuck);
    rc = nec_corrected_newton_path(n, x, D, NULL, mask, R, p, NULL, NEC_PATH_KKT, &res, hist);
    printf("%d %d %.17g\n", rc, res.iterations, res.value);
    {  /* tracks with gaps (GAP_POINTS unseen in the last view): the chart of their seen views */
        int *vis = malloc(sizeof(int) * NEC_M * n), i;
        for (i = 0; i < NEC_M * n; ++i) vis[i] = 1;
        for (i = 1; i <= GAP_POINTS && i < n; ++i) vis[i * NEC_M + NEC_M - 1] = 0;
        rc = nec_corrected_evaluate(n, x, D, vis, mask, R, p, &v, g, H, t, pts, &info);
        printf("%d %.17g %d\n", rc, v, info.stuck);
        rc = nec_corrected_newton(n, x, D, vis, mask, R, p, NULL, &res, hist);
        printf("%d %d %.17g\n", rc, res.iterations, res.value);
        free(vis);
    }
    FREE_CORRECTED_INPUTS;
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver_input(tmp_path_factory):
    d = tmp_path_factory.mktemp("corrected_driver")
    tr, x, D, mask = problem(3, 20, seed=8)
    mask[0, 2] = 0.0
    x0 = initial_motion(x, tr.visible).normalized()
    write_corrected_input(d / "input.bin", x, D, mask, x0)
    (d / "driver.c").write_text(DRIVER)
    vis = np.ones(x.shape[:2], bool)
    vis[1:5, -1] = False  # the driver's GAP_POINTS
    return d, (solve_c_corrected(x, D, mask, x0), solve_c_corrected(x, D, mask, x0, visible=vis))


def _check_output(out: str, expected) -> None:
    """The chart path (evaluation, Newton), then the KKT path: the same numbers; then the chart path with gaps:
    the numbers of the Python call."""
    ev, nt, ev_kkt, nt_kkt, ev_gaps, nt_gaps = out.split("\n")[:6]
    assert ev.split()[0] == "0" and ev.split()[2] == "0" and ev_kkt.split()[0] == "0" and ev_gaps.split()[0] == "0"
    assert abs(float(ev_kkt.split()[1]) - float(ev.split()[1])) < 1e-12 * float(ev.split()[1])
    for line, exp in ((nt, expected[0]), (nt_kkt, expected[0]), (nt_gaps, expected[1])):
        rc, it, value = line.split()
        assert int(rc) == 0 and int(it) == exp.iterations and abs(float(value) - exp.value) < 1e-9 * exp.value


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_corrected_c_valgrind_clean(driver_input, tmp_path):
    d, expected = driver_input
    shutil.copy(d / "driver.c", tmp_path / "driver.c")
    exe = build_driver(tmp_path, "-O2 -g")
    proc = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "-q", str(exe), str(d / "input.bin")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    _check_output(proc.stdout, expected)


def test_corrected_c_sanitizers_clean(driver_input, tmp_path):
    d, expected = driver_input
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    shutil.copy(d / "driver.c", tmp_path / "driver.c")
    exe = build_driver(tmp_path, SANITIZE)
    proc = subprocess.run([str(exe), str(d / "input.bin")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    _check_output(proc.stdout, expected)


def test_points_that_do_not_settle_give_finite_equal_values_in_c_and_python():
    """Rectilinear XX-XX-XX seed 19: near the F_n minimum some points' correction does not settle
    (nearly singular G); both costs keep their start, stay finite and agree.  The KKT path of both
    (the chart, the default, has no stuck points here: tests/codegen/test_chart_c.py)."""
    from nec_casadi.backends.generated_corrected import CCorrectedCost
    from nec_casadi.data.tracks import noise_metric
    from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
    from nec_casadi.solvers.estimate import estimate_motion
    from tests.conftest import scene

    tr = scene("XX-XX-XX", points=50, noise=1.0, seed=19)
    est = estimate_motion(tr, estimator="fn")
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    py = ConstrainedReducedCost(x, D, est.selection.mask, path="kkt")
    c = CCorrectedCost(x, D, est.selection.mask, path="kkt")
    rng = np.random.default_rng(0)
    stuck = 0
    for _ in range(12):
        pt = py.manifold.exp(est.motion, py.manifold.random_tangent_vector(est.motion, rng), 0.05 * rng.random())
        a, b = py.evaluate(pt), c.evaluate(pt)
        stuck += py.last.stuck
        assert np.isfinite(a.value) and np.isfinite(b.value)
        assert b.value == pytest.approx(a.value, rel=1e-6)
        assert np.abs(a.gradient - b.gradient).max() <= 1e-5 * np.abs(a.gradient).max()
    assert stuck >= 1  # the case exercises the rule (measured: points stuck at 2 of the 12 motions)
