"""The diagnostics batched over the consecutive pairs give the per-pair results (seeded invariants).

(nec_casadi.diagnostics.rotation_only and .two_view: the pure-rotation fit and the two-view pieces.)

Batching must not couple the pairs: a stack of k pairs gives what k one-pair calls give, each
pair with its own stop rules.  The closed-form whitening of the transfer residuals is checked
against the 2 x 2 algebra done with matrices.  The comparison with the previous per-pair code
on 103 whole estimates is benchmarks/compare_whole_call.py.
"""

import numpy as np
import pytest

from nec_casadi.data.tracks import noise_metric
from nec_casadi.diagnostics.rotation_only import (
    CACHE_ELEMENTS,
    rotation_only_residual,
    rotation_only_residuals,
    transfer_batch,
)
from nec_casadi.diagnostics.two_view import (
    pair_residuals_batch,
    pair_score,
    pair_scores,
    refine_pair,
    refine_pairs,
)
from nec_casadi.geometry import so3_exp
from tests.conftest import scene


def _pairs(motions="XX-YY-XY", points=40, noise=1.0, seed=3, metric="pixel"):
    tr = scene(motions, points=points, noise=noise, seed=seed)
    x = np.swapaxes(tr.calibrated(), 0, 1)
    D = noise_metric(tr.K, tr.m, metric)
    return tr, x[:-1], x[1:], D[:-1], D[1:]


@pytest.mark.parametrize("backend", ["python", "c"])
@pytest.mark.parametrize("stop", [None, 1e-3, 1.0])
def test_rotation_only_residuals_batch_is_each_pair_alone(stop, backend):
    """The batch (numpy, or the generated C: nec_rotation_only.c) gives each pair's one-pair numpy fit."""
    from nec_casadi.backends.generated_rotation_only import rotation_only_residuals_c

    _, a, b, Da, Db = _pairs("XX-YY-ZX-YZ-XX", points=60)
    D1, D2 = Da[:, :2, :2], Db[:, :2, :2]
    alone = np.array([rotation_only_residual(a[j], b[j], D1[j], D2[j]) for j in range(len(a))])
    bound = None if stop is None else stop * alone  # 1e-3: settled early; 1.0: at the verdict's edge
    batched = rotation_only_residuals if backend == "python" else rotation_only_residuals_c
    batch = batched(a, b, D1, D2, stop_above=bound)
    single = [rotation_only_residual(a[j], b[j], D1[j], D2[j], stop_above=None if bound is None else bound[j])
              for j in range(len(a))]
    # C: its own rounding (normal equations, FMA) through the 1 / FD_STEP of the Jacobian; about 1e-12
    # after an early stop (S_R off its minimum, first order in the step), 1e-15 at the minimum
    rtol = 1e-12 if backend == "python" else 1e-9
    assert np.allclose(batch, single, rtol=rtol, atol=0)
    assert np.all(batch >= alone * (1 - rtol))  # an early stop only ever leaves S_R higher


def test_rotation_only_residuals_cache_blocks_do_not_change_the_result():
    """More points than one cache block: the blocks give the one-pass residuals."""
    _, a, b, Da, Db = _pairs("XX-YY", points=3 * CACHE_ELEMENTS // 8)
    D1, D2 = Da[:, :2, :2], Db[:, :2, :2]
    R = np.stack([so3_exp([0.1, -0.2, 0.05 * j]) for j in range(2)])[:, None].repeat(4, axis=1)
    aT, bT = np.swapaxes(a, 1, 2).copy(), np.swapaxes(b[:, :, :2], 1, 2).copy()
    z, behind = transfer_batch(R, aT, bT, D1, D2)
    parts = [transfer_batch(R[:, :1], aT[:, :, i:i + 50], bT[:, :, i:i + 50], D1, D2)[0]
             for i in range(0, a.shape[1], 50)]
    assert np.allclose(z[:, :1], np.concatenate(parts, axis=3), rtol=1e-14, atol=1e-300)
    assert not behind.any()


@pytest.mark.parametrize("general", [False, True])
def test_transfer_whitening_is_the_cholesky_factor_of_the_inverse_covariance(general):
    """z = L^T r with L L^T = (D2 + J D1 J^T)^-1, J = d pi(R x) / dx, formed with 2 x 2 matrices."""
    rng = np.random.default_rng(5)
    n = 7
    a = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), np.ones(n)]
    b = np.c_[rng.uniform(-0.5, 0.5, (n, 2)), np.ones(n)]
    D1, D2 = np.diag([2e-6, 2e-6]), np.diag([1e-6, 3e-6])
    if general:  # a skewed pixel grid: off-diagonal metric terms
        D1 = np.array([[2e-6, 4e-7], [4e-7, 1e-6]])
    R = so3_exp([0.05, -0.1, 0.2])
    z, _ = transfer_batch(R[None, None], a.T[None].copy(), b[:, :2].T[None].copy(), D1[None], D2[None])
    z = z[0, 0].T  # (n, 2)
    for i in range(n):
        y = R @ a[i]
        J = (R[:2, :2] - np.outer(y[:2] / y[2], R[2, :2])) / y[2]
        C = D2 + J @ D1 @ J.T
        L = np.linalg.cholesky(np.linalg.inv(C))
        r = b[i, :2] - y[:2] / y[2]
        assert np.allclose(z[i], L.T @ r, rtol=1e-10, atol=0)


def test_pair_scores_batch_is_each_pair_alone():
    tr, a, b, Da, Db = _pairs()
    Rs, ps = tr.truth.rotations, tr.truth.translations
    value, predicted, R, p = pair_scores(a, b, Da, Db, Rs, ps)
    for j in range(len(a)):
        one = pair_score(a[j], b[j], Da[j], Db[j], Rs[j], ps[j])
        assert np.allclose([value[j], predicted[j]], one[:2], rtol=1e-12, atol=0)
        assert np.allclose(R[j], one[2], atol=1e-14) and np.allclose(p[j], one[3], atol=1e-14)
        assert predicted[j] <= value[j]


def test_refine_pairs_batch_is_each_run_alone():
    """Runs of different pairs, starts and stop rules stepped together: each as refine_pair alone."""
    tr, a, b, Da, Db = _pairs("XX-YY-XY-YY", points=30, noise=3.0, seed=1)
    rng = np.random.default_rng(2)
    Rs = np.stack([so3_exp(rng.normal(scale=0.05, size=3)) @ R for R in tr.truth.rotations])
    ps = tr.truth.translations + rng.normal(scale=0.1, size=tr.truth.translations.shape)
    stops = np.array([0.0, 1e-3, 1.0, 100.0])[: len(a)]
    start, alone, R, p, conv = refine_pairs(a, b, Da, Db, Rs, ps, stops)
    for j in range(len(a)):
        one = refine_pair(a[j], b[j], Da[j], Db[j], Rs[j], ps[j], stop_below=stops[j])
        assert np.allclose([start[j], alone[j]], one[:2], rtol=1e-12, atol=0), j
        assert np.allclose(R[j], one[2], atol=1e-12) and conv[j] == one[4]
        assert alone[j] <= start[j]


def test_padded_scores_are_the_unpadded_ones():
    """Pairs of different point counts in one pass: padding points (weight 0) change nothing."""
    tr, a, b, Da, Db = _pairs(points=40)
    Rs, ps = tr.truth.rotations, tr.truth.translations
    counts = [40, 31, 25][: len(a)]
    weight = np.array([np.arange(40) < c for c in counts], float)
    got = pair_scores(a, b, Da, Db, Rs, ps, weight)
    for j, c in enumerate(counts):
        one = pair_score(a[j, :c], b[j, :c], Da[j], Db[j], Rs[j], ps[j])
        assert np.allclose([got[0][j], got[1][j]], one[:2], rtol=1e-12, atol=0)
        assert np.allclose(got[2][j], one[2], atol=1e-14) and np.allclose(got[3][j], one[3], atol=1e-14)


@pytest.mark.parametrize("skew", [0.0, 3e-7])
def test_pair_residuals_of_a_large_stack_are_each_small_call_bitwise(skew):
    """A large stack (6 motions of each pair, 300 points) gives, bitwise, what each small call gives
    (the written-out products do not depend on the stack's shape; the C mirror relies on it)."""
    tr, a, b, Da, Db = _pairs(points=300)
    Da = Da.copy()
    Da[:, 0, 1] = Da[:, 1, 0] = skew  # 0: the diagonal fast path; else the general products
    rng = np.random.default_rng(3)
    k, q = len(a), 6
    Rs = np.stack([[so3_exp(rng.normal(scale=0.1, size=3)) @ R for _ in range(q)] for R in tr.truth.rotations])
    ps = tr.truth.translations[:, None] + rng.normal(scale=0.1, size=(k, q, 3))
    z = pair_residuals_batch(Rs, ps, a, b, Da, Db)
    for j in range(k):
        for i in range(q):
            small = pair_residuals_batch(Rs[j:j + 1, i:i + 1], ps[j:j + 1, i:i + 1], a[j:j + 1, :100], b[j:j + 1, :100],
                                         Da[j:j + 1], Db[j:j + 1])
            assert np.array_equal(z[j, i, :100], small[0, 0])
