"""The whole two-view estimate in one C call (nec_estimate_two_view) equals the Python path.

``estimate_motion(tracks, backend="c")`` at m = 2 takes the C path
(nec_casadi.backends.generated_estimate) when the estimate is clean; with the hook switched off
(``generated_estimate.ENABLED = False``) the same call runs the Python steps.  On 40 seeded
two-view scenes (lateral and forward motion, small baselines, n = 20..300, 0.3-3 px, pixel and
calibrated metrics, given starts and options) and both estimators the results are equal field by
field, and the C path is taken on most of them (counted); the defer cases (a pure rotation, a point
at the epipoles, a tiny baseline, outliers, a flip, too few points) give the Python's result exactly;
the committed M = 2 code runs clean under ASan/UBSan and valgrind.
References: paper Section 6.1, eq. 4.3-4.4, 4.14, 4.18, Comment 1, Section 5.
"""

from __future__ import annotations

import itertools
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import nec_casadi.backends.generated_estimate as ge
from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import NewtonOptions
from nec_casadi.studies.bench.cases import case_trials, simulated_case
from tests.codegen.test_codegen import CORRECTED_DRIVER_INPUTS, build_driver, write_corrected_input
from tests.codegen.test_reader import SANITIZE, sanitizers_supported

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

ESTIMATORS = ("corrected", "fn")


def scenes() -> list[tuple[Tracks, dict]]:
    """40 seeded two-view problems: (tracks, the keyword arguments of estimate_motion)."""
    out = []
    grid = itertools.product(("XX", "XY", "ZZ", "ZY", "YX"), (20, 60, 150, 300), (0.3, 1.0, 3.0), (1.0, 0.3, 0.1),
                             ("auto", "calibrated"))
    for i, (motions, n, noise, ratio, metric) in enumerate(grid):
        if i % 12 == 0:  # 30 of the 360
            out.append((simulate(SceneSpec(motions=motions, points=n, noise_px=noise, tr_ratio=ratio, seed=i)),
                        {"metric": metric}))
    bench = [t.tracks for t in case_trials(simulated_case(2, 100, 1.0, 6))]
    out += [(t, {}) for t in bench]
    out.append((bench[0], {"initial": bench[0].truth}))
    out.append((bench[1], {"options": NewtonOptions(decrement_rtol=1e-10, max_iterations=40)}))
    out.append((bench[2], {"grammian_threshold": 1e-4, "reduce": False}))
    out.append((bench[3], {"metric": "calibrated", "initial": Motion(bench[3].truth.rotations,
                                                                     2.0 * bench[3].truth.translations)}))
    return out


def both(tracks: Tracks, estimator: str, **kw):
    """(the C path's result, its NEC_EST code, the Python path's result) of one call."""
    try:
        ge.ENABLED = True
        a = estimate_motion(tracks, backend="c", estimator=estimator, **kw)
        code = ge.last_code
        ge.ENABLED = False
        b = estimate_motion(tracks, backend="c", estimator=estimator, **kw)
    finally:
        ge.ENABLED = True
    return a, code, b


def close(a, b, rtol: float, atol: float = 0.0) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= rtol * np.abs(b) + atol))


def same_json(a, b, path: str = "") -> list[str]:
    """Where the JSON trees differ (numbers: relative 1e-8, absolute 1e-12)."""
    if isinstance(b, dict):
        if not isinstance(a, dict) or a.keys() != b.keys():
            return [path]
        return [d for k in b for d in same_json(a[k], b[k], f"{path}/{k}")]
    if isinstance(b, list):
        if not isinstance(a, list) or len(a) != len(b):
            return [path]
        return [d for u, v in zip(a, b) for d in same_json(u, v, path)]
    if isinstance(b, float) and isinstance(a, float):
        return [] if (a == b or abs(a - b) <= 1e-8 * abs(b) + 1e-12) else [path]
    return [] if a == b else [path]


def assert_same(a, b) -> None:
    """The C path's MotionEstimate equals the Python's field by field.  The gradient at the minimum is
    rounding noise: fn's second solve starts at the predicted minimum, computed in C in another order than
    numpy's, so its norm is compared against the Hessian's scale (H times a 1e-14 move)."""
    for f in ("motion", "initial"):
        assert np.abs(getattr(a, f).rotations - getattr(b, f).rotations).max() <= 1e-12, f
        assert np.abs(getattr(a, f).translations - getattr(b, f).translations).max() <= 1e-12, f
    for f in ("iterations", "status", "converged", "degenerate", "degenerate_directions", "metric", "loss", "notes",
              "estimator", "null_rtol", "rejected_tracks"):
        assert getattr(a, f) == getattr(b, f), f
    assert abs(a.objective - b.objective) <= 1e-12 * abs(b.objective)
    scale = np.abs(b.hessian).max()
    assert abs(a.gradient_norm - b.gradient_norm) <= 1e-14 * scale
    # measured here: corrected bit for bit; fn within 2e-14 of the Hessian's scale, terms 8e-11 relative
    assert close(a.hessian, b.hessian, 0.0, 1e-12 * scale) and close(a.hessian_eigenvalues, b.hessian_eigenvalues,
                                                                       0.0, 1e-12 * scale)
    assert close(a.terms, b.terms, 1e-9, 1e-15)
    sa, sb = a.selection, b.selection
    assert np.array_equal(sa.mask, sb.mask) and sa.mask.shape == sb.mask.shape
    assert close(sa.rcond, sb.rcond, 1e-12) and close(sa.snr, sb.snr, 1e-12)
    assert abs(sa.sigma - sb.sigma) <= 1e-12 * sb.sigma
    for f in ("threshold", "unobservable", "reduced", "degenerate_configuration", "unseen", "noise_k", "noise_kept"):
        assert getattr(sa, f) == getattr(sb, f), f
    assert a.errors.keys() == b.errors.keys()
    for k in b.errors:
        assert close(a.errors[k], b.errors[k], 1e-8, 1e-10), k
    ja, jb = a.to_json(), b.to_json()
    ja.pop("gradient_norm"), jb.pop("gradient_norm")
    assert not same_json(ja, jb)


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_c_path_equals_python(estimator):
    taken = 0
    problems = scenes()
    for tracks, kw in problems:
        a, code, b = both(tracks, estimator, **kw)
        if code == 0:
            taken += 1
            assert_same(a, b)
        else:  # the Python ran in both
            assert a.to_json() == b.to_json()
    assert taken >= 0.75 * len(problems), (taken, len(problems))  # the C path is the common one


def _at_epipoles(tracks: Tracks) -> Tracks:
    """Point 0 moved onto the line through the two camera centres (its images are the epipoles)."""
    R, p = tracks.truth.rotations[0], tracks.truth.translations[0]
    C2 = -R.T @ p
    for s in (3.0, -3.0, 0.5):
        X = s * C2
        q = R @ X + p
        if X[2] > 0 and q[2] > 0:
            break
    K = tracks.K
    pts = tracks.points.copy()
    for j, v in enumerate((X, q)):
        h = K[j] @ (v / v[2])
        pts[0, j] = h[:2]
    return Tracks(pts, tracks.K, tracks.truth)


def _outliers(tracks: Tracks) -> Tracks:
    pts = tracks.points.copy()
    rng = np.random.default_rng(3)
    bad = rng.choice(tracks.n, tracks.n // 5, replace=False)
    pts[bad, 1] += rng.normal(scale=40.0, size=(bad.size, 2))
    return Tracks(pts, tracks.K, tracks.truth)


def defer_cases():
    base = simulate(SceneSpec(motions="ZZ", points=80, noise_px=1.0, seed=5))
    flip = Motion(base.truth.rotations, -base.truth.translations)
    return [
        ("pure rotation", simulate(SceneSpec(motions="XY", points=60, noise_px=1.0, tr_ratio=0.0, seed=2)), {}),
        ("tiny baseline", simulate(SceneSpec(motions="XY", points=100, noise_px=1.0, tr_ratio=0.02, seed=1)), {}),
        ("point at the epipoles", _at_epipoles(base), {}),
        ("outliers", _outliers(simulate(SceneSpec(motions="XX", points=100, noise_px=1.0, seed=4))), {}),
        ("flip", base, {"initial": flip}),
    ]


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_defer_cases_give_the_python_result(estimator):
    for name, tracks, kw in defer_cases():
        a, code, b = both(tracks, estimator, **kw)
        assert code > 0, name  # deferred: the Python ran, with its notes
        if name == "tiny baseline":  # the pure-rotation test explains the pair within the noise
            assert ge.DEFER_CODES[code] == "rotation_only" and "not observable" in b.notes[0]
        assert b.notes, name
        assert a.to_json() == b.to_json(), name
        assert a.notes == b.notes and np.array_equal(a.motion.translations, b.motion.translations), name


def test_too_few_points_raise_the_python_error():
    tracks = simulate(SceneSpec(motions="XX", points=6, noise_px=1.0, seed=1))
    messages, codes = [], []
    for enabled in (True, False):
        ge.ENABLED = enabled
        try:
            with pytest.raises(InputError) as err:
                estimate_motion(tracks, backend="c")
        finally:
            ge.ENABLED = True
        messages.append(str(err.value))
        codes.append(ge.last_code)
    assert messages[0] == messages[1] and ge.DEFER_CODES[codes[0]] == "unsupported"  # n < 8: the C defers


DRIVER = CORRECTED_DRIVER_INPUTS + f"#define PATH {ge.corrected_path()}\n" + r"""
int main(int argc, char **argv)
{
    nec_options opt;
    double *out;
    int e, s;
    READ_CORRECTED_INPUTS;
    (void)v; (void)g; (void)H; (void)hist; (void)info; (void)res; (void)rc;
    nec_default_options(&opt);
    out = malloc(sizeof(double) * NEC_EST_SIZE(n));
    for (e = 0; e < 2; ++e)
        for (s = 0; s < 2; ++s) {
            int code = nec_estimate_two_view(n, x, D, s ? R : NULL, s ? p : NULL, &opt, e, PATH, 1e-9, 1, out);
            printf("%d %.17g %d\n", code, code ? 0.0 : out[NEC_EST_VALUE], code ? 0 : (int)out[NEC_EST_ITERATIONS]);
        }
    free(out);
    FREE_CORRECTED_INPUTS;
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver_input(tmp_path_factory):
    d = tmp_path_factory.mktemp("estimate_driver")
    tracks = case_trials(simulated_case(2, 40, 1.0, 1))[0].tracks
    from nec_casadi.data.tracks import noise_metric

    x, D = tracks.calibrated(), noise_metric(tracks.K, 2, "auto")
    start = tracks.truth.normalized()
    write_corrected_input(d / "input.bin", x, D, np.ones((tracks.n, 1)), start)
    expected = []
    for est in ESTIMATORS:
        for init in (None, start):
            code, out, _ = ge.estimate_code(tracks, init, "auto", None, 1e-9, True, est)
            expected.append((code, out[24], int(out[60])))
    assert all(c == 0 for c, _, _ in expected)
    return d, expected


def _check(stdout: str, expected) -> None:
    lines = stdout.split("\n")[:4]
    for line, (code, value, iterations) in zip(lines, expected):
        c, v, it = line.split()
        assert int(c) == code and int(it) == iterations and abs(float(v) - value) <= 1e-9 * value


def test_estimate_sanitizers_clean(driver_input, tmp_path):
    d, expected = driver_input
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    (tmp_path / "driver.c").write_text(DRIVER)
    exe = build_driver(tmp_path, SANITIZE, m=2)
    proc = subprocess.run([str(exe), str(d / "input.bin")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    _check(proc.stdout, expected)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind not installed")
def test_estimate_valgrind_clean(driver_input, tmp_path):
    d, expected = driver_input
    (tmp_path / "driver.c").write_text(DRIVER)
    exe = build_driver(tmp_path, "-O2 -g", m=2)
    proc = subprocess.run(["valgrind", "--error-exitcode=9", "--leak-check=full", "-q", str(exe), str(d / "input.bin")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    _check(proc.stdout, expected)


def test_mirrored_constants_equal_the_python_ones():
    """Every EST_* constant nec_estimate.c copies from the Python steps it mirrors has the Python's value."""
    import inspect
    import re

    from nec_casadi.codegen import templates

    from nec_casadi.backends import generated_rotation_only
    from nec_casadi.diagnostics import degeneracy, notes, observability, rotation_null
    from nec_casadi.objective import epipolar_noise, losses
    from nec_casadi.solvers import initialization, reselection

    text = (Path(templates.__file__).parent / "nec_estimate.c").read_text()
    found = {k: float(v) for k, v in re.findall(r"#define EST_(\w+)\s+([0-9.eE+-]+)\s", text)}
    default = {name: p.default for name, p in inspect.signature(observability.motion_covariance).parameters.items()}
    steps = inspect.signature(generated_rotation_only.rotation_only_packed).parameters["steps"].default
    python = {
        "MIN_POINTS": initialization.MIN_POINTS, "NOISE_K": epipolar_noise.NOISE_K,
        "SETTLED_STEP": reselection.SETTLED_STEP, "SETTLED_DECREASE": reselection.SETTLED_DECREASE,
        "NULL_RTOL": default["null_rtol"], "Z_ONE_PERCENT": degeneracy.Z_ONE_PERCENT,
        "TEST_POINTS": degeneracy.TEST_POINTS, "ROTATION_STEPS": steps, "Z999": losses.Z999,
        "OUTLIER_FRACTION": notes.OUTLIER_FRACTION, "FRONT_FRACTION": notes.FRONT_FRACTION_NOTE,
        "CAP_FACTOR": rotation_null.CAP_FACTOR,
    }
    assert set(python) <= set(found), set(python) - set(found)
    assert {k: found[k] for k in python} == {k: float(v) for k, v in python.items()}
