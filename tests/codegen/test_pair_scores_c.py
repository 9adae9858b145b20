"""The pair-consistency scores in the generated C (nec_pair_scores.c) against the numpy ones.

On 44 seeded cases (m = 3..10; n = 8, 20, 100, 1000; 1 and 3 px; tracks with gaps, so the pairs
have unequal point counts; a non-diagonal noise metric; wrong minima and a wrong motion whose
pairs are refined): the C scores (value, predicted decrease, R and p after the Gauss-Newton step)
equal diagnostics.two_view.pair_scores to 1e-10 relative, and pair_consistency with backend "c"
gives the Python verdict (status, notes, statistics to 1e-9; measured 4e-14).  The refinement in C
(refine_pairs_c) takes the Python steps (its least squares in one arithmetic: diagnostics/householder.py); rank-deficient Jacobians take lstsq's
minimum-norm step; bad counts and indices are one-line input errors; the C entry points run
clean under ASan/UBSan (a driver on the committed M = 3 code).  The existing consistency tests
run with both backends (tests/diagnostics/test_consistency.py).  References: paper eq. 4.17.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from nec_casadi.backends.generated_pair_scores import (
    pair_scores_c,
    refine_pairs_c,
    view_pair_refine_c,
    view_pair_scores_c,
)
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.consistency import pair_consistency, shift_degs, used_points
from nec_casadi.diagnostics.two_view import pair_scores, refine_pairs
from nec_casadi.errors import InputError
from nec_casadi.geometry import so3_exp
from nec_casadi.solvers.estimate import estimate_motion
from tests.codegen.test_codegen import build_driver
from tests.codegen.test_reader import SANITIZE, sanitizers_supported
from tests.conftest import scene

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="the C backend needs gcc")
AXES = ("XX", "YY", "ZX", "YZ")


def motions(m: int) -> str:
    return "-".join(AXES[j % 4] for j in range(m - 1))


# (m, n, noise, seed, kind): kind "plain", "gaps" (30% of the observations dropped), "skew" (a
# non-diagonal metric), "wrong" (XX-YY-XY 3 px seeds of wrong local minima), "temple" (a wrong motion)
CASES = ([(m, n, 1.0 + 2.0 * ((m + i) % 2), m + 10 * i, "plain") for m in range(3, 11) for i, n in
          enumerate((8, 20, 100, 1000))]
         + [(m, 40, 1.0, m, "gaps") for m in (3, 4, 6, 8)]
         + [(m, 30, 1.0, m, "skew") for m in (3, 5, 7)]
         + [(4, 20, 3.0, s, "wrong") for s in (217, 162, 41)]
         + [(3, 20, 1.0, 6, "temple"), (5, 25, 2.0, 3, "temple")])


def case_inputs(m, n, noise, seed, kind):
    """(x, visible, D, mask, motion) as the estimate passes them to pair_consistency."""
    if kind == "wrong":
        tr = scene("XX-YY-XY", points=n, noise=noise, seed=seed)
    else:
        tr = scene(motions(m), points=n, noise=noise, seed=seed, **({"fov_deg": 20.0} if kind == "temple" else {}))
    if kind == "gaps":
        pts = tr.points.copy()
        drop = np.random.default_rng(seed).random(pts.shape[:2]) < 0.3
        drop[:, :2] = False  # every track seen at least twice
        pts[drop] = np.nan
        tr = Tracks(pts, tr.K, tr.truth)
    est = estimate_motion(tr, backend="c")
    D = noise_metric(tr.K, tr.m, "pixel")
    if kind == "skew":
        D = D.copy()
        D[:, 0, 1] = D[:, 1, 0] = 0.3 * D[:, 0, 0]
    motion = est.motion
    if kind == "temple":  # the second translation collapsed to 5%, its rotation 17 deg off
        Rs, ps = motion.rotations.copy(), motion.translations.copy()
        Rs[1] = so3_exp([0.0, 0.0, 0.3]) @ Rs[1]
        ps[1] = 0.05 * ps[1]
        motion = type(motion)(Rs, ps)
    return tr.calibrated(), tr.visible, D, est.selection.mask, motion


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def python_scores(x, D, idx, counts, R, p):
    """diagnostics.two_view.pair_scores on the pairs padded to the largest count (consistency's layout)."""
    parts = np.split(idx, np.cumsum(counts)[:-1])
    size = max(counts)
    pad = [np.concatenate([u, np.full(size - len(u), u[0])]) for u in parts]
    weight = np.array([np.arange(size) < len(u) for u in parts], float)
    return pair_scores(np.stack([x[u, j] for j, u in enumerate(pad)]), np.stack([x[u, j + 1] for j, u in enumerate(pad)]),
                       D[:-1], D[1:], R, p, weight)


@pytest.mark.parametrize("m,n,noise,seed,kind", CASES)
def test_c_scores_and_verdict_equal_python(m, n, noise, seed, kind):
    x, visible, D, mask, motion = case_inputs(m, n, noise, seed, kind)
    idx, counts = used_points(visible, mask, x.shape[1])
    R0, p0 = motion.rotations, motion.translations
    py = python_scores(x, D, idx, counts, R0, p0)
    c = view_pair_scores_c(x, D, np.arange(x.shape[1] - 1), counts, idx, R0, p0)
    for name, a, b in zip(("value", "predicted", "R", "p"), c[:4], py):
        assert rel(a, b) < 1e-10 if name in ("value", "predicted") else np.abs(a - b).max() < 1e-10, name
    assert np.allclose(c[4], shift_degs(R0, p0, py[2], py[3]), rtol=0, atol=1e-6)
    vp = pair_consistency(x, visible, D, mask, motion, backend="python")
    vc = pair_consistency(x, visible, D, mask, motion, backend="c")
    assert vc.status == vp.status and vc.notes == vp.notes and len(vc.pairs) == len(vp.pairs)
    assert vp.status == "untested" or abs(vc.sigma2 - vp.sigma2) <= 1e-9 * vp.sigma2
    for a, b in zip(vc.pairs, vp.pairs):  # refined pairs too: the refinements take the same steps
        assert (a.pair, a.points, a.threshold) == (b.pair, b.points, b.threshold)
        assert rel(a.at_estimate, b.at_estimate) < 1e-10 and rel(a.alone, b.alone) < 1e-10
        assert abs(a.statistic - b.statistic) <= 1e-9 * max(abs(b.statistic), 1.0)
        assert abs(a.rotation_shift_deg - b.rotation_shift_deg) < 1e-6
        assert abs(a.translation_shift_deg - b.translation_shift_deg) < 1e-6
    if kind == "gaps":
        assert len(set(counts.tolist())) > 1  # unequal pair counts in one C call
    if kind == "temple":  # the gated path: pairs refined (in C) and the wrong motion named
        assert vc.status == "inconsistent" and not vc.pairs[1].consistent


def test_wrong_minimum_cases_gate_some_pair():
    """At least one wrong-minimum case refines a pair (alone below value - predicted), so the C
    refinement path is compared above."""
    gated = 0
    for case in [c for c in CASES if c[4] in ("wrong", "temple")]:
        x, visible, D, mask, motion = case_inputs(*case)
        idx, counts = used_points(visible, mask, x.shape[1])
        value, predicted = view_pair_scores_c(x, D, np.arange(x.shape[1] - 1), counts, idx, motion.rotations,
                                              motion.translations)[:2]
        verdict = pair_consistency(x, visible, D, mask, motion, backend="c")
        gated += sum(f.alone < v - q - 1e-9 * v for f, v, q in zip(verdict.pairs, value, predicted))
    assert gated >= 1


def test_c_refinement_reaches_the_python_minima():
    """Runs of different pairs, starts, point counts and stop rules in one C call: the Python
    refine_pairs' start values, minima and iterates (the least squares of both in the same
    arithmetic, diagnostics/householder.py: the same steps), and where it stops."""
    tr = scene("XX-YY-XY-YY", points=30, noise=3.0, seed=1)
    x = np.swapaxes(tr.calibrated(), 0, 1)
    D = noise_metric(tr.K, tr.m, "pixel")
    rng = np.random.default_rng(2)
    Rs = np.stack([so3_exp(rng.normal(scale=0.05, size=3)) @ R for R in tr.truth.rotations])
    ps = tr.truth.translations + rng.normal(scale=0.1, size=tr.truth.translations.shape)
    stops = np.array([0.0, 1e-3, 1.0, 100.0])
    counts = [30, 21, 30, 12]
    py = [refine_pairs(x[j:j + 1, :c], x[j + 1:j + 2, :c], D[j:j + 1], D[j + 1:j + 2], Rs[j:j + 1], ps[j:j + 1],
                       stops[j:j + 1]) for j, c in enumerate(counts)]
    a = np.concatenate([x[j, :c] for j, c in enumerate(counts)])
    b = np.concatenate([x[j + 1, :c] for j, c in enumerate(counts)])
    start, alone, R, p, conv = refine_pairs_c(counts, a, b, D[:-1], D[1:], Rs, ps, stops)
    idx = np.concatenate([np.arange(c) for c in counts])
    via = view_pair_refine_c(tr.calibrated(), D, np.arange(4), counts, idx, Rs, ps, stops)
    for j, one in enumerate(py):
        assert rel(start[j], one[0][0]) < 1e-12 and rel(alone[j], one[1][0]) < 1e-12, j
        assert np.abs(R[j] - one[2][0]).max() < 1e-12 and np.abs(p[j] - one[3][0]).max() < 1e-12, j
        assert conv[j] == one[4][0], j
        assert alone[j] <= start[j]
    for got, want in zip(via[:4], (start, alone, R, p)):
        assert np.array_equal(got, want)
    assert np.array_equal(via[5], conv)
    assert np.allclose(via[4], shift_degs(Rs, ps, R, p), atol=1e-6)


def test_rank_deficient_jacobian_takes_the_minimum_norm_step():
    """Every point the same: J has rank 1; C drops the same directions as lstsq (SVD cutoff)."""
    pt = np.array([0.1, -0.2, 1.0])
    a = np.tile(pt, (2, 12, 1))
    b = np.tile(so3_exp([0.01, 0.02, 0.0]) @ pt + [0.01, 0.0, 0.0], (2, 12, 1))
    b[1] *= 1.0 + 1e-3  # a second pair, a little different
    D = np.tile(np.diag([1e-6, 1e-6, 0.0]), (2, 1, 1))
    R = np.stack([so3_exp([0.01, 0.02, 0.03])] * 2)
    p = np.array([[1.0, 0.1, 0.2], [0.3, 1.0, -0.2]])
    py = pair_scores(a, b, D, D, R, p)
    c = pair_scores_c([12, 12], a.reshape(-1, 3), b.reshape(-1, 3), D, D, R, p)
    for got, want in zip(c, py):
        assert np.allclose(got, want, rtol=1e-9, atol=1e-12)


def test_bad_counts_and_indices_are_one_line_input_errors():
    tr = scene("XX-YY", points=20, noise=1.0, seed=0)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    R, p = tr.truth.rotations, tr.truth.translations
    calls = (lambda: view_pair_scores_c(x, D, [0, 1], [20, 20], np.arange(39), R, p),  # indices short
             lambda: view_pair_scores_c(x, D, [0, 1], [20, 20], np.r_[np.arange(20), np.arange(1, 21)], R, p),
             lambda: view_pair_scores_c(x, D, [0, 2], [20, 20], np.r_[np.arange(20), np.arange(20)], R, p),
             lambda: pair_scores_c([20, 0], x[:, 0], x[:, 1], D[:2], D[1:], R, p),
             lambda: pair_scores_c([20], x[:, 0], x[:, 1], D[:1], D[1:2], R, p))
    for call in calls:
        with pytest.raises(InputError) as err:
            call()
        assert str(err.value) and "\n" not in str(err.value)


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "nec_solver.h"
/* reads n, m, then x (n m 3), D (9 m), R (9 (m-1)), p (3 (m-1)) as doubles; scores and refines
 * every consecutive pair over all points, then calls with bad counts and indices */
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb");
    double hdr[2], *x, *D, *R, *p, *a, *b, *out, *stop, v[64], pr[64], Rn[576], pn[192], st[64], be[64];
    int n, m, k, i, j, c, rc, *views, *counts, *idx, conv[64], bad[1] = {0};
    if (!f || argc < 2 || fread(hdr, 8, 2, f) != 2) return 3;
    n = (int)hdr[0]; m = (int)hdr[1]; k = m - 1;
    x = malloc(sizeof(double) * 3 * m * n); D = malloc(sizeof(double) * 9 * m);
    R = malloc(sizeof(double) * 9 * k); p = malloc(sizeof(double) * 3 * k);
    a = malloc(sizeof(double) * 3 * n * k); b = malloc(sizeof(double) * 3 * n * k);
    out = malloc(sizeof(double) * 17 * k); stop = malloc(sizeof(double) * k);
    views = malloc(sizeof(int) * k); counts = malloc(sizeof(int) * k); idx = malloc(sizeof(int) * n * k);
    if (fread(x, 8, 3 * m * n, f) + fread(D, 8, 9 * m, f) + fread(R, 8, 9 * k, f) + fread(p, 8, 3 * k, f)
        != (size_t)(3 * m * n + 9 * m + 12 * k)) return 3;
    fclose(f);
    for (j = 0; j < k; ++j) {
        views[j] = j; counts[j] = n - j; stop[j] = 1e-3;  /* unequal counts: pair j uses n - j points */
        for (i = 0; i < n - j; ++i) {
            idx[j * n - j * (j - 1) / 2 + i] = i;
            for (c = 0; c < 3; ++c) {
                a[3 * (j * n - j * (j - 1) / 2 + i) + c] = x[3 * (i * m + j) + c];
                b[3 * (j * n - j * (j - 1) / 2 + i) + c] = x[3 * (i * m + j + 1) + c];
            }
        }
    }
    rc = nec_pair_scores(k, counts, a, b, D, D + 9, R, p, v, pr, Rn, pn);
    printf("%d", rc);
    for (j = 0; j < k; ++j) printf(" %.17g %.17g", v[j], pr[j]);
    printf("\n");
    rc = nec_pair_scores_views(n, m, x, D, k, views, counts, idx, R, p, out);
    printf("%d", rc);
    for (j = 0; j < k; ++j) printf(" %.17g %.17g", out[j], out[k + j]);
    printf("\n");
    rc = nec_pair_refine(k, counts, a, b, D, D + 9, R, p, stop, st, be, Rn, pn, conv);
    printf("%d", rc);
    for (j = 0; j < k; ++j) printf(" %.17g %.17g %d", st[j], be[j], conv[j]);
    printf("\n");
    rc = nec_pair_refine_views(n, m, x, D, k, views, counts, idx, R, p, stop, out);
    printf("%d", rc);
    for (j = 0; j < k; ++j) printf(" %.17g %.17g %d", out[j], out[k + j], (int)out[16 * k + j]);
    printf("\n");
    idx[0] = n;  /* out of range */
    printf("%d %d %d %d\n", nec_pair_scores_views(n, m, x, D, k, views, counts, idx, R, p, out),
           nec_pair_scores(1, bad, a, b, D, D + 9, R, p, v, pr, Rn, pn), nec_pair_scores(0, counts, a, b, D, D, R, p,
           v, pr, Rn, pn), nec_pair_refine(-1, counts, a, b, D, D, R, p, stop, st, be, Rn, pn, conv));
    free(x); free(D); free(R); free(p); free(a); free(b); free(out); free(stop); free(views); free(counts); free(idx);
    return 0;
}
"""


def test_pair_scores_c_sanitizers_clean(tmp_path):
    """The four entry points on the committed M = 3 code (the code does not depend on M, here m = 4
    views) under ASan/UBSan: the numbers of the library build, and bad input codes, no report."""
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    tr = scene("XX-YY-XY", points=25, noise=1.0, seed=2)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    n, m = x.shape[:2]
    R = np.stack([so3_exp([0.01, -0.02, 0.01]) @ r for r in tr.truth.rotations])
    p = tr.truth.translations
    data = np.concatenate([[n, m], x.ravel(), D.ravel(), R.ravel(), p.ravel()])
    (tmp_path / "input.bin").write_bytes(data.astype("<f8").tobytes())
    (tmp_path / "driver.c").write_text(DRIVER)
    exe = build_driver(tmp_path, SANITIZE)
    proc = subprocess.run([str(exe), str(tmp_path / "input.bin")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr[-2000:]
    lines = proc.stdout.split("\n")
    counts = [n - j for j in range(m - 1)]
    idx = np.concatenate([np.arange(c) for c in counts])
    want = view_pair_scores_c(x, D, np.arange(m - 1), counts, idx, R, p)
    refined = view_pair_refine_c(x, D, np.arange(m - 1), counts, idx, R, p, np.full(m - 1, 1e-3))
    for line in lines[:2]:
        tok = line.split()
        assert tok[0] == "0"
        got = np.array(tok[1:], float).reshape(m - 1, 2)
        assert rel(got[:, 0], want[0]) < 1e-12 and rel(got[:, 1], want[1]) < 1e-9
    for line in lines[2:4]:
        tok = line.split()
        assert tok[0] == "0"
        got = np.array(tok[1:], float).reshape(m - 1, 3)
        assert rel(got[:, 0], refined[0]) < 1e-12 and rel(got[:, 1], refined[1]) < 1e-9
        assert np.array_equal(got[:, 2] > 0.5, refined[5])
    assert lines[4].split() == ["-1", "-1", "0", "-1"]
