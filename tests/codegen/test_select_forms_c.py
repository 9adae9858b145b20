"""The epipoles' uncertainty forms in C (nec_noise_forms, nec_noise_forms.c) against the Python reference.

The re-selection at an estimate judges each gradient against its noise including the motion's
uncertainty: per pair (j, k) the 3 x 3 forms A, B of S = dE^T Cov dE
(objective.epipolar_noise.noise_forms of essential_derivatives).  nec_select_noise computes them
from the covariance itself; here the C forms equal the Python ones to 1e-12 (relative to the
largest entry) for m = 2, 3, 4, 6, 10, random motions, every position and sign of the largest
entry of P (the Householder basis of solvers.manifold.sphere_basis), spans 1 and 2 (the pairs of
(4.4)) and longer ones (visibility patterns with gaps).  The selection with a covariance is
compared in tests/objective/test_constraints_fast.py and tests/codegen/test_select_c.py; the
entry points run clean under ASan/UBSan (a driver on the committed M = 3 code).
References: paper eq. 4.2, 4.14, 5.6-5.9.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from nec_casadi.data.motion import Motion
from nec_casadi.geometry import so3_exp
from nec_casadi.objective.epipolar_noise import essential_derivatives, noise_forms
from tests.codegen.test_codegen import build_driver
from tests.codegen.test_reader import SANITIZE, sanitizers_supported

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="the C backend needs gcc")
VP = ctypes.c_void_p


def library(m: int):
    from nec_casadi.backends.c_build import cflags, load_library

    return load_library(m, cflags())  # nec_noise_forms declared with the rest (backends/c_abi.py)


def forms_c(lib, motion: Motion, pairs, D: np.ndarray, cov: np.ndarray) -> tuple[int, np.ndarray]:
    j = np.ascontiguousarray([p[0] for p in pairs], dtype=np.int32)
    k = np.ascontiguousarray([p[1] for p in pairs], dtype=np.int32)
    R = np.ascontiguousarray(motion.rotations.reshape(-1))
    P = np.ascontiguousarray(motion.stacked_translation)
    Dc, C = np.ascontiguousarray(D.reshape(-1)), np.ascontiguousarray(cov)
    out = np.zeros(18 * max(len(pairs), 1))
    rc = lib.nec_noise_forms(len(pairs), j.ctypes.data, k.ctypes.data, R.ctypes.data, P.ctypes.data,
                             Dc.ctypes.data, C.ctypes.data, out.ctypes.data)
    return rc, out[: 18 * len(pairs)].reshape(len(pairs), 2, 3, 3)


def random_motion(m: int, rng, argmax: int | None = None, negative: bool = False) -> Motion:
    """A unit-P motion whose largest |P| entry is at ``argmax`` (random when None), negative if asked."""
    Rs = np.array([so3_exp(rng.normal(size=3)) for _ in range(m - 1)])
    P = rng.normal(size=3 * (m - 1))
    if argmax is not None:
        P[argmax] = 2.0 * np.max(np.abs(P)) + 0.1
    i = int(np.argmax(np.abs(P)))
    P[i] = -abs(P[i]) if negative else abs(P[i])
    return Motion(Rs, (P / np.linalg.norm(P)).reshape(m - 1, 3))


def random_metric(m: int, rng) -> np.ndarray:
    B = rng.normal(size=(m, 3, 3))
    return B @ np.swapaxes(B, 1, 2) + 0.1 * np.eye(3)


def all_pairs(m: int) -> list[tuple[int, int]]:
    return [(j, k) for j in range(m) for k in range(j + 1, m)]


@pytest.mark.parametrize("m", [2, 3, 4, 6, 10])
def test_c_forms_equal_the_python_forms(m):
    """Every pair (spans 1 and 2 of (4.4), longer ones of gapped patterns), every argmax position of
    P with both signs, a random symmetric covariance and random non-diagonal metric blocks."""
    rng = np.random.default_rng(100 + m)
    lib = library(m)
    d, N = 6 * m - 7, 3 * (m - 1)
    pairs = all_pairs(m)
    spans = {k - j for j, k in pairs}
    assert {1} <= spans and (m < 3 or 2 in spans)
    for argmax in range(N):
        for negative in (False, True):
            mo = random_motion(m, rng, argmax, negative)
            assert int(np.argmax(np.abs(mo.stacked_translation))) == argmax
            D = random_metric(m, rng)
            B = rng.normal(size=(d, d))
            cov = B @ B.T * 10.0 ** rng.uniform(-6, 0)
            rc, got = forms_c(lib, mo, pairs, D, cov)
            assert rc == 0
            js, ks = [j for j, _ in pairs], [k for _, k in pairs]
            A, Bf = noise_forms(essential_derivatives(mo, pairs), D[js], D[ks], cov)
            want = np.stack([A, Bf], axis=1)
            scale = np.max(np.abs(want), axis=(1, 2, 3))[:, None, None, None]
            assert np.max(np.abs(got - want) / scale) <= 1e-12, (m, argmax, negative)


def test_c_forms_of_a_non_symmetric_covariance_and_bad_pairs():
    """The formula, not its symmetric special case; a pair outside 0 <= j < k < m is an input error."""
    rng = np.random.default_rng(7)
    m = 4
    lib = library(m)
    mo, D = random_motion(m, rng), random_metric(m, rng)
    cov = rng.normal(size=(6 * m - 7, 6 * m - 7))
    pairs = [(0, 1), (0, 2), (1, 3), (0, 3)]
    rc, got = forms_c(lib, mo, pairs, D, cov)
    js, ks = [j for j, _ in pairs], [k for _, k in pairs]
    A, Bf = noise_forms(essential_derivatives(mo, pairs), D[js], D[ks], cov)
    assert rc == 0
    np.testing.assert_allclose(got, np.stack([A, Bf], axis=1), rtol=0, atol=1e-12 * np.max(np.abs(A)))
    for bad in ([(1, 1)], [(2, 1)], [(0, 4)], [(-1, 2)]):
        assert forms_c(lib, mo, bad, D, cov)[0] != 0


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include "nec_solver.h"

int main(void)
{
    FILE *f = fopen("input.bin", "rb");
    double hdr[2], *x, *D, R[9 * (NEC_M - 1)], P[3 * (NEC_M - 1)], cov[NEC_D * NEC_D], forms[18 * 3], info[2];
    double *mask, *rcond, *snr;
    int n, i, rc, vis_rows, *visible, *group, j[3] = {0, 0, 1}, k[3] = {1, 2, 2};
    if (!f || fread(hdr, sizeof(double), 2, f) != 2) return 3;
    n = (int)hdr[0];
    vis_rows = (int)hdr[1];
    x = malloc(sizeof(double) * 3 * NEC_M * n);
    D = malloc(sizeof(double) * 9 * NEC_M);
    mask = malloc(sizeof(double) * NEC_L * n);
    rcond = malloc(sizeof(double) * n);
    snr = malloc(sizeof(double) * n);
    visible = malloc(sizeof(int) * NEC_M * n);
    group = malloc(sizeof(int) * n);
    if (fread(x, sizeof(double), 3 * NEC_M * n, f) != (size_t)(3 * NEC_M * n)) return 3;
    if (fread(D, sizeof(double), 9 * NEC_M, f) != 9 * NEC_M) return 3;
    if (fread(R, sizeof(double), 9 * (NEC_M - 1), f) != 9 * (NEC_M - 1)) return 3;
    if (fread(P, sizeof(double), 3 * (NEC_M - 1), f) != 3 * (NEC_M - 1)) return 3;
    if (fread(cov, sizeof(double), NEC_D * NEC_D, f) != NEC_D * NEC_D) return 3;
    for (i = 0; i < NEC_M * n; ++i) {
        double v;
        if (fread(&v, sizeof(double), 1, f) != 1) return 3;
        visible[i] = (int)v;
    }
    for (i = 0; i < n; ++i) {
        double v;
        if (fread(&v, sizeof(double), 1, f) != 1) return 3;
        group[i] = (int)v;
    }
    fclose(f);
    rc = nec_noise_forms(3, j, k, R, P, D, cov, forms);
    printf("forms %d %.17g %.17g\n", rc, forms[0], forms[18 * 3 - 1]);
    k[0] = 3;
    printf("bad %d\n", nec_noise_forms(3, j, k, R, P, D, cov, forms));
    rc = nec_select_noise(n, x, D, NULL, NULL, 1, R, P, 1e-9, 1, 3.0, NAN, cov, mask, rcond, snr, info);
    printf("full %d %.17g %.17g\n", rc, info[0], mask[0]);
    rc = nec_select_noise(n, x, D, visible, group, vis_rows, R, P, 1e-9, 1, 3.0, NAN, cov, mask, rcond, snr, info);
    printf("gaps %d %.17g %.17g\n", rc, info[0], mask[0]);
    free(x); free(D); free(mask); free(rcond); free(snr); free(visible); free(group);
    return 0;
}
"""


def test_select_noise_with_a_covariance_sanitizers_clean(tmp_path):
    """nec_noise_forms and nec_select_noise with a covariance (complete tracks and gaps) on the
    committed M = 3 code under ASan/UBSan: runs, no report, the bad pair refused."""
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    rng = np.random.default_rng(5)
    m, n = 3, 30
    mo = random_motion(m, rng, negative=True)
    x = np.concatenate([rng.normal(size=(n, m, 2)) * 0.3, np.ones((n, m, 1))], axis=2)
    D = np.tile(np.diag([1.0, 1.0, 0.0]), (m, 1, 1))
    d = 6 * m - 7
    B = rng.normal(size=(d, d)) * 1e-2
    visible = rng.random((n, m)) < 0.8
    visible[:5] = True
    pats, group = np.unique(visible, axis=0, return_inverse=True)
    data = np.concatenate([[n, len(pats)], x.ravel(), D.ravel(), mo.rotations.ravel(), mo.stacked_translation,
                           (B @ B.T).ravel(), visible.astype(float).ravel(), np.asarray(group, float).ravel()])
    (tmp_path / "input.bin").write_bytes(data.astype("<f8").tobytes())
    (tmp_path / "driver.c").write_text(DRIVER)
    exe = build_driver(tmp_path, SANITIZE)
    run = subprocess.run([str(exe)], capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr, run.stderr
    lines = dict(line.split(" ", 1) for line in run.stdout.splitlines())
    assert lines["forms"].startswith("0 ") and lines["bad"] != "0"
    assert lines["full"].startswith("0 ") and lines["gaps"].startswith("0 ")
