"""The extreme eigenvalues of the C selection (nec_i_extreme_eigenvalues, nec_eigen.c) and its
reciprocal condition (nec_i_masked_rcond, nec_select.c) against numpy.

The selection needs lambda_min / lambda_max of each point's diagonally scaled Grammian (4.14) only:
Householder tridiagonalization, then Laguerre's iteration from outside the spectrum at both ends.
Both ends must agree with LAPACK's eigvalsh to a few eps * max|lambda| (the accuracy of any
backward-stable method) on band matrices like G, dense, indefinite, singular, diagonal and tiny
ones, and the reciprocal condition with objective.constraints.masked_rcond on random masks.
References: paper eq. 4.14, Comment 1.
"""

from __future__ import annotations

import ctypes
import shutil

import numpy as np
import pytest

from nec_casadi.objective import constraints as C

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="the C backend needs gcc")
M = 6  # L = 9: band matrices wider than their bandwidth 4
L = 2 * M - 3


@pytest.fixture(scope="module")
def lib():
    from nec_casadi.backends.c_build import cflags, load_library

    lib = load_library(M, cflags())
    vp = ctypes.c_void_p
    lib.nec_i_extreme_eigenvalues.argtypes = [ctypes.c_int, vp, ctypes.c_int, vp, vp]
    lib.nec_i_extreme_eigenvalues.restype = None
    lib.nec_i_masked_rcond.argtypes = [vp, ctypes.c_int, vp, vp]
    lib.nec_i_masked_rcond.restype = ctypes.c_double
    return lib


def extremes(lib, A: np.ndarray, psd: bool = False) -> tuple[float, float]:
    a = np.ascontiguousarray(A, dtype=float).copy()
    lo, hi = ctypes.c_double(), ctypes.c_double()
    lib.nec_i_extreme_eigenvalues(a.shape[0], a.ctypes.data, int(psd), ctypes.byref(lo), ctypes.byref(hi))
    return lo.value, hi.value


def band_gram(n: int, rng, rank: int | None = None) -> np.ndarray:
    """B^T B with B sparse as E.X: column l touches the rows of two 'views' (a band of width 4)."""
    views = (n + 4) // 2
    B = np.zeros((3 * views, n))
    for l, (j, k) in enumerate(C.constraint_pairs(views)[:n]):
        B[3 * j: 3 * j + 3, l] = rng.standard_normal(3)
        B[3 * k: 3 * k + 3, l] = rng.standard_normal(3)
    if rank is not None:  # dependent columns: a singular G
        B[:, rank:] = B[:, :rank] @ rng.standard_normal((rank, n - rank))
    G = B.T @ B
    d = np.sqrt(np.diag(G))
    return G / d[:, None] / d[None, :]


def matrices(rng):
    """(matrix, positive semi-definite) pairs."""
    out = []
    for n in range(1, L + 1):
        out.append((band_gram(n, rng), True))
        S = rng.standard_normal((n, n))
        out.append((S + S.T, False))  # dense, indefinite
        out.append((np.diag(rng.standard_normal(n)), False))  # already tridiagonal (every reflector skipped)
        out.append((np.zeros((n, n)), True))
        if n >= 3:
            out.append((band_gram(n, rng, rank=n - 1), True))  # singular: lambda_min at rounding level
            Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
            near = Q @ np.diag(np.geomspace(1e-9, 1.0, n)) @ Q.T
            out.append((near, True))  # nearly singular, dense
            out.append((1e-200 * near, True))  # tiny and huge entries: scaled by a power of 2
            out.append((1e200 * (S + S.T), False))
            out.append((np.ones((n, n)), True))  # one eigenvalue n, the rest 0
    return out


def test_extreme_eigenvalues_equal_lapack(lib):
    rng = np.random.default_rng(11)
    for A, psd in matrices(rng):
        ev = np.linalg.eigvalsh(A)
        tol = 8 * np.finfo(float).eps * max(np.max(np.abs(ev)), 1e-300)
        for known in {psd, False}:
            lo, hi = extremes(lib, A, known)
            assert abs(lo - ev[0]) <= tol and abs(hi - ev[-1]) <= tol, (A.shape, known, lo - ev[0], hi - ev[-1], tol)


def test_extreme_eigenvalues_of_non_finite_input_are_nan(lib):
    A = band_gram(L, np.random.default_rng(2))
    for bad in (np.nan, np.inf):
        A[3, 4] = A[4, 3] = bad
        assert all(np.isnan(extremes(lib, A))) and all(np.isnan(extremes(lib, A, True)))


def test_masked_rcond_equals_the_python_one(lib):
    rng = np.random.default_rng(12)
    for trial in range(60):
        G = band_gram(L, rng, rank=None if trial % 3 else L - 2) * rng.uniform(0.5, 2.0, L)[:, None]
        G = 0.5 * (G + G.T)
        ref = np.full(L, 1e-3) if trial % 4 else np.diag(G) * 1e15  # a vanished column (G_ll <= 1e-14 ref)
        w = (rng.random(L) < 0.7).astype(float)
        want = C.masked_rcond(G[None], w[None], ref[None])[0]
        got = lib.nec_i_masked_rcond(np.ascontiguousarray(G).ctypes.data, L, w.ctypes.data, ref.ctypes.data)
        assert abs(got - want) <= 1e-14, (trial, got, want)


@pytest.mark.parametrize("cov_scale", [None, 3e-3, 3e-2])
@pytest.mark.parametrize("gaps", [False, True])
def test_select_c_equals_python_at_m6(cov_scale, gaps):
    """select(backend="c") at M = 6 (L = 9), complete tracks and gaps (spans up to 4 in the pair table),
    with and without a motion covariance (the epipoles' forms computed in C, nec_noise_forms): the
    same masks, decisions, rcond, snr and sigma as the Python rule."""
    from nec_casadi.data.tracks import Tracks, noise_metric
    from nec_casadi.solvers.manifold import MotionManifold
    from tests.conftest import scene

    rng = np.random.default_rng(21)
    tr = scene("XY-YZ-ZX-XY-YZ", points=60, seed=3)
    if gaps:
        pts = tr.points.copy()
        pts[rng.random(pts.shape[:2]) < 0.25] = np.nan
        pts[::5, 1:M - 1] = np.nan
        tr = Tracks(pts, tr.K, tr.truth)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    vis = None if np.all(tr.visible) else tr.visible
    d = 6 * M - 7
    B = rng.standard_normal((d, d)) * (cov_scale or 0.0)
    kw = {} if cov_scale is None else {"covariance": B @ B.T}
    motion = MotionManifold(M).exp(tr.truth.normalized(), 0.01 * rng.standard_normal(d))
    for sigma in (None, 0.01):
        c = C.select(x, D, motion, 1e-9, True, vis, sigma=sigma, backend="c", **kw)
        py = C.select(x, D, motion, 1e-9, True, vis, sigma=sigma, **kw)
        assert np.array_equal(c.mask, py.mask)
        assert (c.reduced, c.unobservable, c.unseen, c.noise_k) == (py.reduced, py.unobservable, py.unseen, py.noise_k)
        np.testing.assert_allclose(c.rcond, py.rcond, rtol=1e-8, atol=1e-14)
        assert c.sigma == pytest.approx(py.sigma, rel=1e-10)
        fin = np.isfinite(py.snr)
        assert np.array_equal(np.isfinite(c.snr), fin)
        np.testing.assert_allclose(c.snr[fin], py.snr[fin], rtol=1e-8)
