"""The null distribution of the pure-rotation statistic: a linearized parametric bootstrap.

The observability test of :mod:`nec_casadi.diagnostics.degeneracy` compares the rotation-only
residual of a pair with the noise level from F_n, T = (S_R / (2 n_j - 3)) / sigma^2,
sigma^2 = (F_n / 4) / (N - (6m - 7)).  Under the null (the pair is a pure rotation) T is not
about 1: the translation direction of a pure rotation is not determined, and F_n's minimum over
it is the minimum of a noise field over the sphere of directions, below a chi-square with
N - (6m - 7) degrees of freedom by O(sqrt(n)) (a non-regular likelihood ratio, the sup over a
nuisance parameter that exists only under the alternative).  Measured on F_n's solves of a
noisy pure rotation (m = 2, 1 px, 150 seeds): mean T 2.02, 1.43, 1.24, 1.13 at n = 20, 40, 100, 300,
so the fixed threshold 1 + z sqrt(2 / dof_r + 2 / dof) the test used before passed 35%, 15%, 6% and 3%
of them as "observable" (meant: 1%).

Here the null is drawn instead, to first order about the best rotation R of the pair:
the whitened transfer residuals z_i ~ N(0, I_2) (z = L^T r, C = D_{j+1} + J D_j J^T = (L L^T)^-1,
as rotation_only.transfer_block), S_R* = |z|^2 less its projection on the rotation's three
columns; for an epipole direction p the epipolar residual of point i is the component of z_i along
u_i(p) = L_i^-1 l_i / |L_i^-1 l_i|, l_i = (pi(R x_j) ; 1) x p (the line through the transferred
point and the epipole: the first-order F_n term, 4 x the reprojection error), so the pair's F_n/4
is S_E* = min over p (a fixed grid of directions on the half sphere, finer for fewer points:
:func:`directions`; p and -p give the same lines)
of sum (u_i . z_i)^2 less its projection on the rotation's columns.  sigma^2* = (sum over the
tested pairs of S_E* + chi^2(the other degrees of freedom)) / dof, T* = (S_R* / dof_r) / sigma^2*,
and the threshold is T*'s 99th percentile.  The samples are seeded: the verdict is deterministic.
Checked against the solves (m = 2, 1 px, one scene's geometry): T*'s mean 1.44, 1.24, 1.13 at
n = 40, 100, 300 against the solves' 1.43, 1.24, 1.13 over 150 scenes; against a direct draw-by-draw
evaluation and the solves in tests/diagnostics/test_rotation_null.py.  It is drawn only for pairs
whose T is near the null (:func:`cap`), so a generic scene pays nothing; a pure rotation pays
about 22, 11, 6.5 and 6.5 ms a pair at n = 20, 40, 100 and 200 or more (the finer grid of the smaller pairs).

References: paper Section 6.1 (T/R ratio, pure rotation), eq. 4.9 (D), 4.18 (F_n).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.diagnostics.rotation_only import (
    procrustes_rotation,
    transfer_covariance,
    transfer_jacobian,
)

SAMPLES = 200      # draws of the null per test
DIRECTIONS = 150   # epipole directions on the half sphere at MAX_POINTS points (directions(n) below)
MAX_DIRECTIONS = 1500  # the finest grid (at n <= 20)
LEVEL = 0.99       # the threshold is this quantile of T* (1% of pure rotations called observable)
CAP_FACTOR = 5.0   # the null is drawn only for T below 1 + CAP_FACTOR (nominal threshold - 1): above, observable
MAX_POINTS = 200   # the null of a pair with more points uses an even subset of this many, its sums scaled
SEED = 20011       # the draws' seed (the paper's year and a 1)


def directions(n: int) -> int:
    """The grid's size for a pair of n points: DIRECTIONS x MAX_POINTS direction-points a draw, so a smaller
    pair gets a finer grid, between DIRECTIONS and MAX_DIRECTIONS (the per-direction work dominates: 22 ms a
    pair at n = 20 against 6.5 ms at 200).  A grid's
    minimum is above the field's minimum over the sphere, so a coarse grid draws too light a tail of T*:
    two-view pure rotations at n = 20 (200 seeds) called observable 8 times with 150 directions, 4 with 1500
    (n = 40: 3 and 2 with 750; n = 100: 2 and 2 with 300).  References: Section 6.1."""
    return int(min(MAX_DIRECTIONS, max(DIRECTIONS, DIRECTIONS * MAX_POINTS // max(n, 1))))


def half_sphere(count: int) -> np.ndarray:
    """``count`` nearly even unit directions with z > 0 (a Fibonacci lattice), (count, 3)."""
    i = np.arange(count) + 0.5
    z = i / count
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def pair_geometry(a: np.ndarray, b: np.ndarray, D1: np.ndarray, D2: np.ndarray):
    """For the pair's points a, b (n, 3; calibrated, third coordinate 1) and metrics D1, D2 (2, 2):
    the line directions (U0, U1) (each (G, n)) of every grid epipole, the whitened rotation columns of
    the epipolar residuals B (3, G, n) and of the transfer residuals Wr (2n, 3).  The per-point 2 x 2
    algebra element-wise, by rotation_only's transfer_jacobian and transfer_covariance.  References: eq. 4.9.
    """
    n = a.shape[0]
    R = procrustes_rotation(a, b)
    y = a @ R.T
    w = y[:, 2]
    if np.any(w <= 1e-12 * np.linalg.norm(a, axis=1)):  # transferred behind the camera: no transfer residual
        raise np.linalg.LinAlgError("a point transferred behind the camera")
    u0, u1 = y[:, 0] / w, y[:, 1] / w
    Jp = np.zeros((n, 2, 3))  # d pi(y) / dy
    Jp[:, 0, 0] = Jp[:, 1, 1] = 1.0 / w
    Jp[:, 0, 2], Jp[:, 1, 2] = -u0 / w, -u1 / w
    c11, c12, c22 = transfer_covariance(transfer_jacobian(R, u0, u1, 1.0 / w), (D1[0, 0], D1[0, 1], D1[1, 1]),
                                        (D2[0, 0], D2[0, 1], D2[1, 1]))  # C = D2 + J D1 J^T
    # C^-1 = L L^T (z = L^T r), L lower: l22 = 1 / sqrt(c22), (l11, l21) = (c22, -c12) / sqrt(c22 det C)
    s22 = np.sqrt(c22)
    det = c11 * c22 - c12 * c12
    l11, l21, l22 = s22 / np.sqrt(det), -c12 / (s22 * np.sqrt(det)), 1.0 / s22
    yx = np.zeros((n, 3, 3))  # [y]x: d(pi(exp(omega) y)) / d omega = -Jp [y]x
    yx[:, 0, 1], yx[:, 0, 2], yx[:, 1, 2] = -y[:, 2], y[:, 1], -y[:, 0]
    yx[:, 1, 0], yx[:, 2, 0], yx[:, 2, 1] = y[:, 2], -y[:, 1], y[:, 0]
    Jr = Jp @ yx  # (n, 2, 3)
    Wr = np.stack([l11[:, None] * Jr[:, 0] + l21[:, None] * Jr[:, 1], l22[:, None] * Jr[:, 1]], axis=1)  # L^T Jr
    P = half_sphere(directions(n))
    l0 = P[:, None, 2] * u1 - P[:, None, 1]  # the first two entries of (u0, u1, 1) x p, (G, n)
    l1 = P[:, None, 0] - P[:, None, 2] * u0
    q0, q1 = l0 / l11, (l1 - l21 * l0 / l11) / l22  # L^-1 l (L lower triangular)
    norm = np.sqrt(q0 * q0 + q1 * q1)
    U0, U1 = q0 / norm, q1 / norm
    B = np.stack([U0 * Wr[:, 0, j] + U1 * Wr[:, 1, j] for j in range(3)])  # (3, G, n)
    return U0, U1, B, Wr.reshape(2 * n, 3)


def pair_draws(a: np.ndarray, b: np.ndarray, D1: np.ndarray, D2: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """(S_R*, S_E*) of SAMPLES draws of the null for one pair (module docstring).
    References: Section 6.1, eq. 4.18.
    """
    U0, U1, B, Wr = pair_geometry(a, b, D1, D2)
    n = a.shape[0]
    Z = rng.standard_normal((SAMPLES, n, 2))
    Zf = Z.reshape(SAMPLES, 2 * n)
    Q = np.linalg.qr(Wr)[0]
    ZQ = Zf @ Q
    s_r = np.einsum("ki,ki->k", Zf, Zf) - np.einsum("kj,kj->k", ZQ, ZQ)
    H = np.einsum("ign,jgn->gij", B, B)
    Hi = np.linalg.inv(H)
    z0, z1 = Z[:, :, 0], Z[:, :, 1]
    V0, V1 = U0.T, U1.T  # (n, G)
    # sum_i (u_i . z_i)^2 and g = sum_i (u_i . z_i) b_i for every draw and direction as (K, n) @ (n, G)
    # products (u . z = U0 z0 + U1 z1 expanded): no (K, G, n) array
    aa = (z0 * z0) @ (V0 * V0) + 2.0 * (z0 * z1) @ (V0 * V1) + (z1 * z1) @ (V1 * V1)
    g = [z0 @ (V0 * B[j].T) + z1 @ (V1 * B[j].T) for j in range(3)]  # 3 x (K, G)
    quad = sum(g[i] * (Hi[:, i, i] * g[i]) for i in range(3)) + 2.0 * sum(
        g[i] * (Hi[:, i, j] * g[j]) for i in range(3) for j in range(i + 1, 3))  # g^T H^-1 g
    return s_r, np.min(aa - quad, axis=1)


def null_thresholds(pairs: list, dof: int) -> list[float | None]:
    """The LEVEL quantile of T* for each tested pair, drawn jointly (None: not drawn, keep the nominal).

    ``pairs``: (a, b, D1, D2, dof_r, n_used) of each pair under test (its points, possibly an even
    subset of the used ones, and the pair's constraint count n_used in F_n); ``dof`` F_n's degrees of
    freedom N - (6m - 7).  The tested pairs' S_E* are summed (their translations all flat under the
    null) with a chi-square for the rest of F_n.  A pair whose linearization is not defined (a point
    transferred behind the camera, a singular metric, too few points for the rotation's columns) gets
    None and a chi-square for its part.  References: Section 6.1.
    """
    rng = np.random.default_rng(SEED)
    draws = [pair_sample(a, b, D1, D2, rng) for a, b, D1, D2, _, _ in pairs]
    rest = max(dof - sum(nu - 5 for *_, nu in pairs), 0)
    rest += sum(max(nu - 5, 0) for d, (*_, nu) in zip(draws, pairs) if d is None)
    sigma2 = (sum(d[1] for d in draws if d is not None) + (rng.chisquare(rest, SAMPLES) if rest else 0.0)) / dof
    return [None if d is None else float(np.quantile((d[0] / p[4]) / sigma2, LEVEL)) for d, p in zip(draws, pairs)]


def pair_sample(a: np.ndarray, b: np.ndarray, D1: np.ndarray, D2: np.ndarray, rng):
    """:func:`pair_draws` on an even subset of at most MAX_POINTS points, its sums scaled to the pair's
    count; None where the linearization is not defined.  References: Section 6.1.
    """
    idx = np.arange(a.shape[0])[:: max(1, -(-a.shape[0] // MAX_POINTS))]
    if idx.size < 4 or not (np.isfinite(a[idx]).all() and np.isfinite(b[idx]).all()):  # too few, or NaN
        return None
    with np.errstate(all="ignore"):
        try:
            s_r, s_e = pair_draws(a[idx], b[idx], D1, D2, rng)
        except np.linalg.LinAlgError:
            return None
    if not (np.all(np.isfinite(s_r)) and np.all(np.isfinite(s_e)) and np.all(s_e > 0)):
        return None
    scale = a.shape[0] / idx.size
    return s_r * scale, s_e * scale


def cap(nominal: float) -> float:
    """The T below which a pair's null is drawn: 1 + CAP_FACTOR (nominal - 1), ``nominal`` the fixed
    threshold 1 + z sqrt(2 / dof_r + 2 / dof) (measured null quantiles: 3.7, 2.2, 1.5, 1.25 at
    n = 20, 40, 100, 300 against caps of 6.0, 4.3, 3.1, 2.2).  References: Section 6.1.
    """
    return 1.0 + CAP_FACTOR * (nominal - 1.0)
