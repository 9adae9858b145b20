"""The pure-rotation test in the generated C (nec_rotation_only.c) against the Python one.

On 40 seeded cases (m = 2..10, n = 8, 20, 100, 1000; generic motions, pure rotations with
noise, tiny baselines, tracks with gaps, a K with skew (non-diagonal D), the "calibrated"
metric, rays reversed behind the camera): S_R of
:func:`rotation_only_residuals_c` equals :func:`rotation_only_residuals` to 1e-9 relative with
and without ``stop_above``, and ``judge_degeneracy(..., backend="c")`` gives the Python verdicts
(PairTest.observable, Degeneracy.status and notes).  Points behind a camera (at the start: inf;
at a probe: the start's value), the corner cases (no points, two points, zero steps), input
errors, and the C code under ASan/UBSan and valgrind (a small driver on the committed M = 3 code).
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from nec_casadi.backends.generated_rotation_only import (
    rotation_only_packed,
    rotation_only_residuals_c,
)
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.degeneracy import judge_degeneracy
from nec_casadi.diagnostics.rotation_only import rotation_only_residual, rotation_only_residuals
from nec_casadi.errors import InputError
from nec_casadi.geometry import project_to_so3
from nec_casadi.solvers.estimate import estimate_motion
from tests.codegen.test_reader import SANITIZE, sanitizers_supported
from tests.conftest import REPO

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
MOTIONS = "XY-YZ-ZX-XX-YY-ZZ-YX-ZY-XZ"
SIZES = (8, 20, 100, 1000)
SKEW_K = np.array([[820.0, 35.0, 320.0], [0.0, 610.0, 240.0], [0.0, 0.0, 1.0]])


def _cases() -> list[tuple[str, int, int, int]]:
    """(kind, m, n, seed): 40 cases."""
    out = []
    for kind, ms in (("generic", range(2, 11)), ("rotation", range(2, 11)), ("tiny", range(2, 11)),
                     ("gaps", (3, 4, 6, 10)), ("skew", (2, 3, 5, 8)), ("calibrated", (2, 4, 7)), ("behind", (2, 3))):
        for i, m in enumerate(ms):
            out.append((kind, m, SIZES[(i + len(out)) % 4], 100 + len(out)))
    return out


CASES = _cases()


def case_tracks(kind: str, m: int, n: int, seed: int) -> tuple[Tracks, str]:
    """The case's tracks and noise metric."""
    ratio = {"rotation": 0.0, "tiny": 1e-3}.get(kind, 1.0)
    extra = {"fov_deg": 120.0, "rotation_deg": 45.0} if kind == "behind" else {}
    tr = simulate(SceneSpec(motions=MOTIONS[:3 * (m - 1) - 1], points=n, noise_px=1.0, tr_ratio=ratio, seed=seed,
                            **extra))
    if kind == "skew":  # the same calibrated points through a K with skew: D not diagonal
        x = tr.calibrated()
        tr = Tracks((x @ SKEW_K.T)[..., :2], SKEW_K, tr.truth)
    if kind == "gaps":  # every third point unseen in one view (a different one for each)
        pts = tr.points.copy()
        for i in range(0, n, 3):
            pts[i, (i // 3) % m] = np.nan
        tr = Tracks(pts, tr.K, tr.truth)
    return tr, "calibrated" if kind == "calibrated" else "pixel"


def pair_points(tr: Tracks, metric: str, behind: bool = False):
    """Per consecutive pair its points seen in both views: a, b (lists of (n_j, 3)), D1, D2 (k, 2, 2);
    ``behind``: two rays of the first pair reversed (behind the camera: S_R inf)."""
    x, vis = tr.calibrated(), tr.visible
    D = noise_metric(tr.K, tr.m, metric)[:, :2, :2]
    a, b = [], []
    for j in range(tr.m - 1):
        ok = vis[:, j] & vis[:, j + 1]
        a.append(x[ok, j])
        b.append(x[ok, j + 1])
    if behind:
        a[0][[0, len(a[0]) // 2]] *= -1.0
    return a, b, D[:-1].copy(), D[1:].copy()


def python_residuals(a, b, D1, D2, stop=None) -> np.ndarray:
    """rotation_only_residuals: one batch when the counts are equal, else pair by pair."""
    if len({len(p) for p in a}) == 1:
        return rotation_only_residuals(np.stack(a), np.stack(b), D1, D2, stop_above=stop)
    return np.array([rotation_only_residual(a[j], b[j], D1[j], D2[j], stop_above=None if stop is None else stop[j])
                     for j in range(len(a))])


def assert_same(c: np.ndarray, py: np.ndarray, rtol: float = 1e-9) -> None:
    assert np.array_equal(np.isinf(c), np.isinf(py)), (c, py)
    fin = np.isfinite(py)
    assert np.all(np.abs(c[fin] - py[fin]) <= rtol * np.abs(py[fin])), (c, py)


@pytest.mark.parametrize("kind,m,n,seed", CASES)
def test_c_residuals_equal_python(kind, m, n, seed):
    tr, metric = case_tracks(kind, m, n, seed)
    a, b, D1, D2 = pair_points(tr, metric, behind=kind == "behind")
    full = python_residuals(a, b, D1, D2)
    assert np.isinf(full[0]) == (kind == "behind")
    assert_same(rotation_only_residuals_c(a, b, D1, D2), full)
    for frac in (1e-3, 1.0):  # the verdict settled early; at the verdict's edge
        stop = frac * np.where(np.isfinite(full), full, 1.0)
        assert_same(rotation_only_residuals_c(a, b, D1, D2, stop_above=stop), python_residuals(a, b, D1, D2, stop))


@pytest.mark.parametrize("kind,m,n,seed", CASES)
def test_c_verdicts_equal_python(kind, m, n, seed):
    tr, metric = case_tracks(kind, m, n, seed)
    est = estimate_motion(tr, metric=metric, backend="c", estimator="fn")
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, metric)
    # converged=True whatever the solve's status (a stalled solve of a pure rotation would be "untested"):
    # what is checked is that C and Python judge the same inputs alike
    args = (x, tr.visible, tr.K, metric, est.objective, est.selection.mask, est.motion, est.hessian, True, D)
    py, c = judge_degeneracy(*args, backend="python"), judge_degeneracy(*args, backend="c")
    assert c.status == py.status and c.notes == py.notes and c.degenerate == py.degenerate
    assert [t.observable for t in c.pairs] == [t.observable for t in py.pairs]
    assert [t.pair for t in c.pairs] == [t.pair for t in py.pairs]
    for tc, tp in zip(c.pairs, py.pairs):
        assert abs(tc.statistic - tp.statistic) <= 1e-9 * abs(tp.statistic)


def test_the_cases_cover_both_verdicts():
    """The set is not one-sided: cases with every pair observable and cases with a pair not observable."""
    statuses = []
    for kind, m, n, seed in CASES:
        if kind in ("generic", "tiny") and m <= 5:
            tr, metric = case_tracks(kind, m, n, seed)
            est = estimate_motion(tr, metric=metric, backend="c", estimator="fn")
            x, D = tr.calibrated(), noise_metric(tr.K, tr.m, metric)
            statuses.append(judge_degeneracy(x, tr.visible, tr.K, metric, est.objective, est.selection.mask,
                                             est.motion, est.hessian, True, D, backend="c").status)
    assert {"observable", "translation_unobservable"} <= set(statuses), statuses


def _pair(n=200, seed=5):
    tr = simulate(SceneSpec(motions="XY", points=n, noise_px=1.0, seed=seed))
    x, D = tr.calibrated(), noise_metric(tr.K, 2, "pixel")[:, :2, :2]
    return x[:, 0].copy(), x[:, 1].copy(), D[:1].copy(), D[1:].copy()


def test_a_point_behind_at_the_start_gives_inf():
    a, b, D1, D2 = _pair()
    a[[3, 17]] *= -1.0  # the same rays reversed: behind the camera after any nearby rotation
    py = rotation_only_residual(a, b, D1[0], D2[0])
    assert py == np.inf
    assert rotation_only_residuals_c([a], [b], D1, D2)[0] == np.inf


def test_a_probe_behind_stops_at_the_start():
    """A point at depth about 5e-8 |a| under the start rotation: a probe (1e-7 rad) puts it behind,
    so no step is taken and S_R is the start's (finite) value, in both."""
    a, b, D1, D2 = _pair()
    a[0] = [1.0, 0.0, 1.0]
    for _ in range(8):  # the fixed point of: a_0 with depth 5e-8 under the Procrustes start of all points
        na = a / np.linalg.norm(a, axis=1)[:, None]
        nb = b / np.linalg.norm(b, axis=1)[:, None]
        R = project_to_so3(nb.T @ na)
        a[0] = R.T @ np.array([1.0, 0.3, 5e-8])
        a[0] /= a[0, 2]
    py = rotation_only_residual(a, b, D1[0], D2[0])
    c = rotation_only_residuals_c([a], [b], D1, D2)[0]
    assert np.isfinite(py) and abs(c - py) <= 1e-9 * py
    assert py == rotation_only_residual(a, b, D1[0], D2[0], steps=0)  # no step taken
    assert py > rotation_only_residual(a[1:], b[1:], D1[0], D2[0])


def test_corner_cases():
    a, b, D1, D2 = _pair(n=30)
    assert rotation_only_residuals_c([a[:0]], [b[:0]], D1, D2)[0] == 0.0  # no points: nothing to fit
    two = rotation_only_residuals_c([a[:2]], [b[:2]], D1, D2)[0]
    assert np.isfinite(two) and two == pytest.approx(rotation_only_residual(a[:2], b[:2], D1[0], D2[0]), rel=1e-9)
    assert rotation_only_residuals_c([a], [b], D1, D2, steps=0)[0] == pytest.approx(
        rotation_only_residual(a, b, D1[0], D2[0], steps=0), rel=1e-12)  # the Procrustes start alone
    assert rotation_only_residuals_c(np.empty((0, 5, 3)), np.empty((0, 5, 3)), np.empty((0, 2, 2)),
                                     np.empty((0, 2, 2))).shape == (0,)


def test_input_errors_are_one_line():
    a, b, D1, D2 = _pair(n=30)
    with pytest.raises(InputError, match="same number"):
        rotation_only_residuals_c([a], [b[:-1]], D1, D2)
    with pytest.raises(InputError, match=r"\(1, 2, 2\)"):
        rotation_only_residuals_c([a], [b], D1[0], D2)
    with pytest.raises(InputError, match="must be"):
        rotation_only_residuals_c(a, b, D1, D2)
    with pytest.raises(InputError, match="non-negative"):
        rotation_only_residuals_c([a], [b], D1, D2, steps=-1)


def test_c_rejects_negative_counts():
    from nec_casadi.errors import SolverError

    a, b, D1, D2 = _pair(n=30)
    with pytest.raises(SolverError, match="code -1"):
        rotation_only_packed(np.array([-1], np.int32), a, b, D1, D2)


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "nec_solver.h"

/* reads k, counts (k), a, b (3 sum counts each), D1, D2 (4 k each), stop (k) as doubles; prints S with
 * and without stop_above, then the error code of bad calls */
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb");
    double kd, *buf, *a, *b, *D1, *D2, *stop, *S;
    int k, j, total = 0, *counts, rc;
    if (argc < 2 || !f || fread(&kd, 8, 1, f) != 1) return 3;
    k = (int)kd;
    counts = malloc(sizeof(int) * k);
    buf = malloc(sizeof(double) * k);
    if (fread(buf, 8, k, f) != (size_t)k) return 3;
    for (j = 0; j < k; ++j) total += counts[j] = (int)buf[j];
    a = malloc(sizeof(double) * 3 * total); b = malloc(sizeof(double) * 3 * total);
    D1 = malloc(sizeof(double) * 4 * k); D2 = malloc(sizeof(double) * 4 * k);
    stop = malloc(sizeof(double) * k); S = malloc(sizeof(double) * k);
    if (fread(a, 8, 3 * total, f) + fread(b, 8, 3 * total, f) + fread(D1, 8, 4 * k, f) + fread(D2, 8, 4 * k, f)
        + fread(stop, 8, k, f) == 0) return 3;
    fclose(f);
    rc = nec_rotation_only(k, counts, a, b, D1, D2, 5, NULL, S);
    printf("%d", rc);
    for (j = 0; j < k; ++j) printf(" %.17g", S[j]);
    rc = nec_rotation_only(k, counts, a, b, D1, D2, 5, stop, S);
    printf("\n%d", rc);
    for (j = 0; j < k; ++j) printf(" %.17g", S[j]);
    printf("\n%d %d\n", nec_rotation_only(-1, counts, a, b, D1, D2, 5, NULL, S),
           nec_rotation_only(k, counts, a, b, D1, D2, -1, NULL, S));
    free(counts); free(buf); free(a); free(b); free(D1); free(D2); free(stop); free(S);
    return 0;
}
"""


@pytest.mark.parametrize("tool", ["sanitizers", "valgrind"])
def test_rotation_only_c_memory_clean(tool, tmp_path):
    """Pairs of different counts (one of them with a point behind, one with two points) under ASan/UBSan
    or valgrind: no report, the numbers of the cached library (to 1e-9: -O1 without FMA against -O3
    -march=native), the error codes of bad calls."""
    if tool == "sanitizers" and not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    if tool == "valgrind" and shutil.which("valgrind") is None:
        pytest.skip("valgrind not installed")
    tr, metric = case_tracks("gaps", 4, 20, 3)
    a, b, D1, D2 = pair_points(tr, metric)
    a[1] = a[1].copy()
    a[1][2] *= -1.0  # behind: inf
    a[2], b[2] = a[2][:2], b[2][:2]
    stop = np.ones(3)  # far below S_R: the settled-verdict stop
    counts = [len(p) for p in a]
    data = np.concatenate([[len(a)], counts, np.concatenate(a).ravel(), np.concatenate(b).ravel(), D1.ravel(),
                           D2.ravel(), stop])
    (tmp_path / "input.bin").write_bytes(data.astype("<f8").tobytes())
    for f in (REPO / "codegen" / "gen" / "m3").iterdir():
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "driver.c").write_text(DRIVER)
    # the kernel and what it calls (nec_i_mat3_mul, nec_eigh): seconds, not the whole library's build
    flags = SANITIZE.split() if tool == "sanitizers" else ["-O2", "-g"]
    cmd = ["gcc", *flags, "-std=c99", "-Wall", f"-I{tmp_path}",
           *(str(tmp_path / f) for f in ("driver.c", "nec_rotation_only.c", "nec_linalg.c", "nec_eigen.c")),
           "-lm", "-o", str(tmp_path / "driver")]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    run = [str(tmp_path / "driver"), str(tmp_path / "input.bin")]
    if tool == "valgrind":
        run = ["valgrind", "--error-exitcode=9", "--leak-check=full", "-q", *run]
    proc = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    lines = proc.stdout.split("\n")
    for line, st in ((lines[0], None), (lines[1], stop)):
        rc, *vals = line.split()
        assert rc == "0"
        assert_same(np.array([float(v) for v in vals]), rotation_only_residuals_c(a, b, D1, D2, stop_above=st))
    assert lines[2].split() == ["-1", "-1"]
    assert np.isinf(float(lines[0].split()[2]))  # the pair with a point behind


@pytest.mark.parametrize("layout", ["few", "fewer", "split"])
def test_judge_pairs_with_a_pair_left_out(layout):
    """Gaps: view 2 sees 1 point (pairs 1-2 and 2-3 left out), 12 points (pairs of different sizes), or
    view 2 sees the first 20 points and view 3 the others (pair 2-3 left out: pairs 1-2 and 3-4, not
    consecutive); C and Python give the same S_R per pair."""
    from nec_casadi.diagnostics.degeneracy import pair_plans, rotation_only_c, rotation_only_python

    tr = simulate(SceneSpec(motions="XY-YZ-ZX", points=40, noise_px=1.0, seed=21))
    pts = tr.points.copy()
    if layout == "split":
        pts[20:, 1] = np.nan
        pts[:20, 2] = np.nan
    else:
        pts[(1 if layout == "few" else 12):, 1] = np.nan
    tr = Tracks(pts, tr.K, tr.truth)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    plans = pair_plans(tr.visible, np.ones((tr.n, 3)), 100)
    assert [p[0] for p in plans] == {"few": [2], "fewer": [0, 1, 2], "split": [0, 2]}[layout]
    stops = [5.0 * p[4] for p in plans]
    py, c = rotation_only_python(x, plans, D, stops), rotation_only_c(x, plans, D, stops)
    assert py.keys() == c.keys()
    assert_same(np.array([c[j] for j in py]), np.array([py[j] for j in py]))
