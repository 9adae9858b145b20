"""The corrected C solve returns its final projection (nec_corrected_newton_terms, issue 13 item 5).

``solve_c_corrected_projected`` takes the same iterates as ``solve_c_corrected`` (motion, value,
gradient, Hessian, history, status: bit for bit) and its projection (terms, corrected points,
iterations, stuck) equals ``CCorrectedCost.project(result.motion)`` of a fresh cost bit for bit:
seeded cases at m = 2, 3, 4, 6, 10, n = 20, 100, 1000, 1 and 3 px, both paths, a solve whose last
step is rejected, max_iterations 0 and 1, a point on a baseline (KKT path inside the chart path) and
points whose correction does not settle (stuck).  ``estimate_motion(backend="c")`` gives the same
terms and notes with the kept projection as with one more evaluation.  The new C runs clean under
ASan/UBSan (a driver on the committed M = 3 code).

References: paper eq. 4.3-4.4, 4.16; Section 5.
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from nec_casadi.backends import generated_estimate
from nec_casadi.backends.generated_corrected import (
    CCorrectedCost,
    solve_c_corrected,
    solve_c_corrected_projected,
)
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import noise_metric
from nec_casadi.solvers.corrected_cost import default_newton_start
from nec_casadi.solvers.estimate import estimate_motion, initial_motion
from nec_casadi.solvers.newton import NewtonOptions
from nec_casadi.studies.bench.cases import GENERIC
from tests.codegen.test_codegen import build_driver
from tests.codegen.test_reader import SANITIZE, sanitizers_supported
from tests.conftest import scene
from tests.diagnostics.test_noise_grammian import _baseline_case

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

# (m, n, noise px, seed, path)
CASES = [(2, 20, 1.0, 0, "chart"), (2, 100, 1.0, 1, "chart"), (2, 1000, 1.0, 2, "chart"), (2, 100, 3.0, 3, "chart"),
         (3, 20, 1.0, 4, "chart"), (3, 100, 1.0, 5, "chart"), (3, 100, 3.0, 6, "chart"), (3, 1000, 1.0, 7, "chart"),
         (3, 100, 1.0, 8, "kkt"), (4, 20, 1.0, 9, "chart"), (4, 100, 1.0, 10, "chart"), (4, 100, 3.0, 11, "chart"),
         (4, 100, 1.0, 12, "kkt"), (6, 20, 1.0, 13, "chart"), (6, 100, 1.0, 14, "chart"), (6, 100, 3.0, 15, "chart"),
         (6, 20, 1.0, 16, "kkt"), (10, 20, 1.0, 17, "chart"), (10, 100, 1.0, 18, "chart"), (10, 100, 3.0, 19, "chart")]


def generic(m: int, n: int, noise: float, seed: int):
    """A Table 6.1 generic scene (the bench's motions), its x, D, full masks and 8-point start."""
    tr = simulate(SceneSpec(motions=GENERIC[m], points=n, noise_px=noise, seed=seed))
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    return tr, x, D, np.ones((n, 2 * m - 3)), initial_motion(x, tr.visible).normalized()


def motion_bytes(mot) -> bytes:
    return np.ascontiguousarray(mot.rotations).tobytes() + np.ascontiguousarray(mot.translations).tobytes()


def assert_same_solve_and_projection(x, D, mask, start, options=None, path="chart"):
    """The new entry's iterates are the old one's, bit for bit; its projection is project()'s."""
    old = solve_c_corrected(x, D, mask, start, options, path=path)
    res, proj = solve_c_corrected_projected(x, D, mask, start, options, path=path)
    assert motion_bytes(res.motion) == motion_bytes(old.motion)
    assert res.value == old.value or (np.isnan(res.value) and np.isnan(old.value))
    assert res.gradient.tobytes() == old.gradient.tobytes() and res.hessian.tobytes() == old.hessian.tobytes()
    assert (res.iterations, res.status, res.history) == (old.iterations, old.status, old.history)
    ref = CCorrectedCost(x, D, mask, path=path).project(res.motion)  # a fresh cost: evaluated
    assert proj.terms.tobytes() == ref.terms.tobytes()
    assert proj.points.tobytes() == ref.points.tobytes()
    assert (proj.iterations, proj.converged, proj.stuck) == (ref.iterations, ref.converged, ref.stuck)
    if np.isfinite(res.value):
        assert float(np.sum(proj.terms)) == pytest.approx(res.value, rel=1e-12)
    return res, proj


@pytest.mark.parametrize("m,n,noise,seed,path", CASES)
def test_projection_equals_project_at_the_result(m, n, noise, seed, path):
    tr, x, D, mask, start = generic(m, n, noise, seed)
    res, _ = assert_same_solve_and_projection(x, D, mask, start, path=path)
    assert res.status.startswith("converged")


@pytest.mark.parametrize("m,seed,k", [(2, 0, 0), (2, 0, 1), (3, 1, 0), (3, 1, 1), (6, 2, 0), (6, 2, 1)])
def test_max_iterations_zero_and_one(m, seed, k):
    """0: the start's own evaluation is the answer; 1: one step, accepted or not (in each stage: the F_n stage
    at m = 2, corrected_cost.default_newton_start)."""
    tr, x, D, mask, start = generic(m, 100, 1.0, seed)
    res, _ = assert_same_solve_and_projection(x, D, mask, start, NewtonOptions(max_iterations=k))
    assert res.iterations == k * (2 if default_newton_start(m) == "fn" else 1)


def rejected_step(x, D, mask, start):
    """The first iteration whose trial step is rejected (1-based; the F at the next iteration is the same), or None."""
    F = [h[0] for h in solve_c_corrected(x, D, mask, start).history]
    return next((i + 1 for i in range(len(F) - 1) if F[i + 1] == F[i]), None)


@pytest.mark.parametrize("m,seed", [(3, 6), (6, 7)])
def test_a_solve_whose_last_step_is_rejected(m, seed):
    """3 px, the first trial step rejected; stopped right after it (max_iterations = that iteration): the
    trial's slot holds the rejected motion, the result is the motion before the step."""
    tr, x, D, mask, start = generic(m, 100, 3.0, seed)
    k = rejected_step(x, D, mask, start)
    assert k is not None
    res, _ = assert_same_solve_and_projection(x, D, mask, start, NewtonOptions(max_iterations=k))
    before = solve_c_corrected(x, D, mask, start, NewtonOptions(max_iterations=k - 1))
    assert motion_bytes(res.motion) == motion_bytes(before.motion)  # the step was rejected
    assert_same_solve_and_projection(x, D, mask, start)  # and the whole solve


def test_point_on_a_baseline_takes_the_kkt_path():
    """The F_n selection reduces the baseline point 7: the chart path evaluates it by its KKT system."""
    tr = _baseline_case(3)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    fn = estimate_motion(tr, estimator="fn")
    mask = fn.selection.mask
    assert mask[7].sum() < mask.shape[1]
    start = initial_motion(x, tr.visible).normalized()
    res, _ = assert_same_solve_and_projection(x, D, mask, start)
    cost = CCorrectedCost(x, D, mask)
    cost.evaluate(res.motion)
    assert not cost.charted[7] and cost.charted.sum() == tr.n - 1


def test_points_that_do_not_settle():
    """Rectilinear XX-XX-XX seed 19 on the KKT path from the F_n minimum: stuck points (nearly singular G)."""
    tr = scene("XX-XX-XX", points=50, noise=1.0, seed=19)
    est = estimate_motion(tr, estimator="fn")
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    stuck = 0
    for k in (0, 1, 100):
        _, proj = assert_same_solve_and_projection(x, D, est.selection.mask, est.motion,
                                                   NewtonOptions(max_iterations=k), path="kkt")
        stuck += proj.stuck
    assert stuck > 0


def test_cost_project_returns_the_kept_projection_for_the_same_motion_only():
    tr, x, D, mask, start = generic(3, 50, 1.0, 3)
    res, proj = solve_c_corrected_projected(x, D, mask, start)
    cost = CCorrectedCost(x, D, mask)
    cost.keep(res.motion, proj)
    copy = replace(res.motion, rotations=res.motion.rotations.copy(), translations=res.motion.translations.copy())
    assert cost.project(res.motion) is proj and cost.project(copy) is proj  # same values: kept
    other = cost.project(start)
    assert other is not proj and other.terms.tobytes() == CCorrectedCost(x, D, mask).project(start).terms.tobytes()


ESTIMATES = [("generic", 2, 100, 1.0, 0), ("generic", 3, 100, 3.0, 1), ("generic", 6, 100, 1.0, 2),
             ("generic", 4, 20, 1.0, 3), ("baseline", 3, 0, 0.0, 3)]


def tracks_of(kind, m, n, noise, seed):
    if kind == "baseline":
        return _baseline_case(seed)
    return simulate(SceneSpec(motions=GENERIC[m], points=n, noise_px=noise, seed=seed))


@pytest.mark.parametrize("kind,m,n,noise,seed", ESTIMATES)
def test_estimate_terms_and_notes_unchanged(kind, m, n, noise, seed, monkeypatch):
    """With the kept projection (no evaluation after the solve) and without (keep disabled: project evaluates)."""
    tr = tracks_of(kind, m, n, noise, seed)
    kept, returned = [], []
    keep, project = CCorrectedCost.keep, CCorrectedCost.project

    def spy_keep(self, point, projection):
        kept.append(projection)
        keep(self, point, projection)

    def spy_project(self, point):
        returned.append(project(self, point))
        return returned[-1]

    monkeypatch.setattr(CCorrectedCost, "keep", spy_keep)
    monkeypatch.setattr(CCorrectedCost, "project", spy_project)
    monkeypatch.setattr(generated_estimate, "ENABLED", False)  # the Python steps' wiring (m = 2: not one C call)
    new = estimate_motion(tr, backend="c")
    assert returned and returned[-1] is kept[-1]  # the estimate's projection is the solve's own
    monkeypatch.setattr(CCorrectedCost, "keep", lambda self, point, projection: None)
    old = estimate_motion(tr, backend="c")
    assert new.terms.tobytes() == old.terms.tobytes()
    assert new.notes == old.notes
    assert motion_bytes(new.motion) == motion_bytes(old.motion)
    assert new.to_json() == old.to_json()


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "nec_solver.h"
/* reads n, then x (n 3M), D (9M), mask (n L), R0, p0 as doubles; for max_iterations 0, 1, 100 and both
 * paths: nec_corrected_newton_terms against nec_corrected_newton_path and nec_corrected_evaluate_path */
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb");
    double nd, *x, D[9 * NEC_M], *mask, R[9 * (NEC_M - 1)], p[3 * (NEC_M - 1)], v, hist[300];
    double *t, *pts, *t2, *pts2;
    nec_corrected_info info, info2;
    nec_result res, res2;
    nec_options opt;
    int n, rc, rc2, k, path, its[3] = {0, 1, 100};
    if (argc < 2 || !f || fread(&nd, 8, 1, f) != 1) return 3;
    n = (int)nd;
    x = malloc(sizeof(double) * 3 * NEC_M * n); mask = malloc(sizeof(double) * NEC_L * n);
    t = malloc(sizeof(double) * n); pts = malloc(sizeof(double) * 3 * NEC_M * n);
    t2 = malloc(sizeof(double) * n); pts2 = malloc(sizeof(double) * 3 * NEC_M * n);
    if (fread(x, 8, 3 * NEC_M * n, f) + fread(D, 8, 9 * NEC_M, f) + fread(mask, 8, NEC_L * n, f)
        + fread(R, 8, 9 * (NEC_M - 1), f) + fread(p, 8, 3 * (NEC_M - 1), f) == 0) return 3;
    fclose(f);
    nec_default_options(&opt);
    for (path = 0; path < 2; ++path)
        for (k = 0; k < 3; ++k) {
            opt.max_iterations = its[k];
            rc = nec_corrected_newton_terms(n, x, D, NULL, mask, R, p, &opt, path, &res, hist, t, pts, &info);
            rc2 = nec_corrected_newton_path(n, x, D, NULL, mask, R, p, &opt, path, &res2, hist);
            if (rc != rc2 || memcmp(res.R, res2.R, sizeof(res.R)) || memcmp(res.p, res2.p, sizeof(res.p))
                || res.iterations != res2.iterations) { printf("iterates differ\n"); return 4; }
            rc2 = nec_corrected_evaluate_path(n, x, D, NULL, mask, &res.R[0][0], &res.p[0][0], path, &v, NULL, NULL,
                                              t2, pts2, &info2, NULL);
            if (rc2 || memcmp(t, t2, sizeof(double) * n) || memcmp(pts, pts2, sizeof(double) * 3 * NEC_M * n)
                || info.stuck != info2.stuck || info.iterations != info2.iterations) { printf("projection differs\n"); return 5; }
            rc2 = nec_corrected_newton_terms(n, x, D, NULL, mask, R, p, &opt, path, &res2, hist, t2, NULL, NULL);
            if (memcmp(t, t2, sizeof(double) * n)) { printf("terms without points differ\n"); return 6; }
            printf("%d %d %d %d\n", path, its[k], rc, res.iterations);
        }
    free(x); free(mask); free(t); free(pts); free(t2); free(pts2);
    return 0;
}
"""


def test_newton_terms_sanitizers_clean(tmp_path):
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    tr = simulate(SceneSpec(motions="XY-YZ", points=20, noise_px=1.0, seed=8, rotation_deg=10.0))
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    mask = np.ones((20, 3))
    mask[0, 2] = 0.0  # one point by its KKT system on the chart path
    x0 = initial_motion(x, tr.visible).normalized()
    data = np.concatenate([[20.0], x.ravel(), D.ravel(), mask.ravel(), x0.rotations.ravel(), x0.translations.ravel()])
    (tmp_path / "input.bin").write_bytes(data.astype("<f8").tobytes())
    (tmp_path / "driver.c").write_text(DRIVER)
    exe = build_driver(tmp_path, SANITIZE)
    proc = subprocess.run([str(exe), str(tmp_path / "input.bin")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stdout + proc.stderr
    lines = proc.stdout.split("\n")[:6]
    assert [tuple(s.split()[:2]) for s in lines] == [(str(p), str(k)) for p in (0, 1) for k in (0, 1, 100)]
    full = solve_c_corrected(x, D, mask, x0)
    assert int(lines[2].split()[3]) == full.iterations and int(lines[2].split()[2]) >= 0
