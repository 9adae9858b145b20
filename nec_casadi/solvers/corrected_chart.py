"""The chart evaluation of the corrected cost: a fully constrained point by its 3D point.

For a point whose 2r-3 constraints of (4.4) are all kept (mask 1), the feasible set is
locally the set of projections x~_k = pi([A_k | b_k] X) of one homogeneous 3D point X
(objective/chart.py), so the point's minimum t, its gradient g_a and its reduced Hessian
H_red = H_aa - H_ac H_cc^-1 H_ca in the cameras a follow from 3 unknowns per point instead
of the KKT system of size 4r-3.  The rule (the same in the generated C, nec_chart*.c):

1. Xh = (X, 1) / |(X, 1)| from the triangulated start X, N = sphere_basis(Xh).
2. Polish: up to :data:`POLISH_STEPS` Newton steps c = -H_cc^-1 g_c (Cholesky; stop if it
   fails or |c| <= :data:`STEP_TOL`), Xh <- normalize(Xh + N c) accepted only if t does not
   increase or |c| <= :data:`SMALL_STEP`, N recomputed at the new Xh.  (The second clause is
   this module's addition to the lead's rule: from the triangulated start |c| is often
   1e-10, whose decrease of t, ~|c|^2 |H_cc|, is below t's rounding, so the step was
   rejected by rounding and the gradient, first order in the error of c, was off by 1e-8
   relative; the Newton step of a positive definite H_cc that small is in the quadratic region.)
3. Final check at the last accepted Xh: every Cholesky pivot L_jj^2 > PIVOT_TOL max_j
   H_cc[j, j] and |h_k[2]| > DEPTH_TOL |h_k| in every visible view; otherwise the point takes
   the KKT path (solvers/corrected_cost.py).

All points of a block are evaluated at once: the per-(point, view) kernels are mapped over
columns (view-major: column j k + i is view j of point i), the 3x3 factorizations and the
Schur complements are numpy batches.  References: paper eq. 4.1, 4.3-4.4, 5.7.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from nec_casadi.objective.chart import reprojection_chart_4_3, reprojection_chart_polish_4_3

POLISH_STEPS = 5
STEP_TOL = 1e-13
SMALL_STEP = 1e-8  # a step this small is accepted even if t rises by rounding (see the docstring)
PIVOT_TOL = 1e-12
DEPTH_TOL = 1e-12


@dataclass(frozen=True)
class ChartPoints:
    """The chart points of one block at one motion (block-local ``index``, k of them)."""

    index: np.ndarray  # (k,) positions in the block
    Xh: np.ndarray  # (k, 4) unit homogeneous 3D points at the per-point minimum
    N: np.ndarray  # (k, 4, 3) sphere_basis(Xh)
    terms: np.ndarray  # (k,) t = 4 sum_k d_k^T W_k d_k
    points: np.ndarray  # (3r, k) the corrected points x~ = [h[:2] / h[2], 1] per view
    steps: int  # polish steps taken (the most of any point)


@dataclass(frozen=True)
class ChartDerivatives:
    """Per point and view: g_a (k, r, 12), H_aa (k, r, 12, 12) and F = H_ac L^-T (k, r, 12, 3)."""

    g_a: np.ndarray
    H_aa: np.ndarray
    F: np.ndarray


def sphere_bases(P: np.ndarray) -> np.ndarray:
    """solvers.manifold.sphere_basis for every row of P (k, N): (k, N, N-1), the same arithmetic."""
    k, n = P.shape
    idx = np.argmax(np.abs(P), axis=1)
    rows = np.arange(k)
    s = np.where(P[rows, idx] >= 0, 1.0, -1.0)
    v = P.copy()
    v[rows, idx] -= s
    nv = np.einsum("ka,ka->k", v, v)
    safe = np.where(nv < 1e-30, 1.0, nv)
    Hm = np.eye(n)[None] - 2.0 * (v[:, :, None] * v[:, None, :]) / safe[:, None, None]
    Hm[nv < 1e-30] = np.eye(n)
    keep = np.ones((k, n), bool)
    keep[rows, idx] = False
    return Hm.transpose(0, 2, 1)[keep].reshape(k, n - 1, n).transpose(0, 2, 1)


def cholesky3(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Batched Cholesky L L^T = H of (k, 3, 3); returns L and the pivots L_jj^2 (k, 3).

    A non-positive or non-finite pivot makes the rest of that L meaningless (checked by the caller).
    """
    k = H.shape[0]
    L, piv = np.zeros((k, 3, 3)), np.zeros((k, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        for j in range(3):
            d = H[:, j, j] - np.einsum("ka,ka->k", L[:, j, :j], L[:, j, :j])
            piv[:, j] = d
            L[:, j, j] = np.sqrt(np.where(d > 0, d, np.nan))
            for i in range(j + 1, 3):
                L[:, i, j] = (H[:, i, j] - np.einsum("ka,ka->k", L[:, i, :j], L[:, j, :j])) / L[:, j, j]
    return L, piv


def chol_ok(piv: np.ndarray) -> np.ndarray:
    """The factorization succeeded: every pivot positive and finite."""
    return np.all(np.isfinite(piv) & (piv > 0), axis=1)


def forward3(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """L^-1 B for lower-triangular (k, 3, 3) L and (k, 3, q) B."""
    Y = np.zeros_like(B)
    for j in range(3):
        Y[:, j] = (B[:, j] - np.einsum("ka,kaq->kq", L[:, j, :j], Y[:, :j])) / L[:, j, j][:, None]
    return Y


def backward3(L: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """L^-T Y for lower-triangular (k, 3, 3) L and (k, 3, q) Y."""
    Z = np.zeros_like(Y)
    for j in (2, 1, 0):
        Z[:, j] = (Y[:, j] - np.einsum("ka,kaq->kq", L[:, j + 1:, j], Z[:, j + 1:])) / L[:, j, j][:, None]
    return Z


@cache
def _mapped(name: str, count: int) -> ca.Function:
    f = reprojection_chart_4_3() if name == "full" else reprojection_chart_polish_4_3()
    return f.map(count, "serial")


class ChartData:
    """One block's measured points, metrics and cameras in the column layout of the kernels.

    x: (n, r, 2) image-plane measurements, W: (r, 2, 2) inverses of D's 2x2 blocks.
    """

    def __init__(self, x: np.ndarray, W: np.ndarray):
        self.n, self.r = x.shape[0], x.shape[1]
        self.x = np.ascontiguousarray(x.transpose(1, 0, 2))  # (r, n, 2)
        self.W = W

    def columns(self, which: np.ndarray, Xh: np.ndarray, N: np.ndarray, cams: np.ndarray) -> list:
        """Kernel inputs for the points ``which`` (Xh (k, 4), N (k, 4, 3)), cams (r, 12)."""
        k, r = Xh.shape[0], self.r
        x = self.x[:, which].reshape(r * k, 2).T
        W = np.repeat(self.W, k, axis=0).transpose(1, 0, 2).reshape(2, 2 * r * k)
        Xc = np.tile(Xh, (r, 1)).T
        Nc = np.tile(N, (r, 1, 1)).transpose(1, 0, 2).reshape(4, 3 * r * k)
        a = np.repeat(cams, k, axis=0).T
        return [x, W, Xc, Nc, a]

    def polish_eval(self, which, Xh, N, cams):
        """t (k,), g_c (k, 3), H_cc (k, 3, 3) summed over the views."""
        k, r = Xh.shape[0], self.r
        t, g, H = (np.array(v) for v in _mapped("polish", r * k)(*self.columns(which, Xh, N, cams)))
        t = t.reshape(r, k).sum(axis=0)
        g = g.T.reshape(r, k, 3).sum(axis=0)
        H = H.reshape(3, r, k, 3).transpose(1, 2, 0, 3).sum(axis=0)
        return t, g, H

    def full_eval(self, which, Xh, N, cams) -> tuple[np.ndarray, ChartDerivatives]:
        """H_cc (k, 3, 3) and the derivatives in the cameras of the block's views."""
        k, r = Xh.shape[0], self.r
        _, _, Hcc, ga, Haa, Hac = (np.array(v) for v in _mapped("full", r * k)(*self.columns(which, Xh, N, cams)))
        Hcc = Hcc.reshape(3, r, k, 3).transpose(1, 2, 0, 3).sum(axis=0)
        ga = ga.T.reshape(r, k, 12).transpose(1, 0, 2)
        Haa = Haa.reshape(12, r, k, 12).transpose(2, 1, 0, 3)
        Hac = Hac.reshape(12, r, k, 3).transpose(2, 1, 0, 3)
        L, piv = cholesky3(Hcc)
        # F = H_ac L^-T, so that H_ac H_cc^-1 H_ca = F F^T
        Ft = forward3(L, Hac.reshape(k, 12 * r, 3).transpose(0, 2, 1))
        return piv, ChartDerivatives(ga, Haa, Ft.transpose(0, 2, 1).reshape(k, r, 12, 3))


def chart_points(data: ChartData, which: np.ndarray, X: np.ndarray, cams: np.ndarray) -> tuple[ChartPoints, np.ndarray]:
    """Polish and check the candidate points ``which`` (block-local) from their starts X (k, 3).

    Returns the accepted chart points and the rejected candidates (for the KKT path).
    References: paper eq. 4.3-4.4 (the per-point minimum), 5.7 (the chart's basis).
    """
    Xh = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)
    Xh /= np.linalg.norm(Xh, axis=1)[:, None]
    N = sphere_bases(Xh)
    t, g, H = data.polish_eval(which, Xh, N, cams)
    active, steps = np.ones(which.size, bool), 0
    for _ in range(POLISH_STEPS):
        L, piv = cholesky3(H)
        active &= chol_ok(piv)
        c = np.zeros((which.size, 3))
        if active.any():
            c[active] = -backward3(L[active], forward3(L[active], g[active][:, :, None]))[:, :, 0]
        active &= np.linalg.norm(c, axis=1) > STEP_TOL
        act = np.nonzero(active)[0]
        if act.size == 0:
            break
        steps += 1
        Xn = Xh[act] + np.einsum("kab,kb->ka", N[act], c[act])
        Xn /= np.linalg.norm(Xn, axis=1)[:, None]
        Nn = sphere_bases(Xn)
        tn, gn, Hn = data.polish_eval(which[act], Xn, Nn, cams)
        better = (tn <= t[act]) | (np.linalg.norm(c[act], axis=1) <= SMALL_STEP)
        up = act[better]
        Xh[up], N[up], t[up], g[up], H[up] = Xn[better], Nn[better], tn[better], gn[better], Hn[better]
        active[act[~better]] = False
    _, piv = cholesky3(H)
    h = np.einsum("jab,kb->jka", cams_matrices(cams), Xh)  # (r, k, 3)
    depth = np.abs(h[:, :, 2]) > DEPTH_TOL * np.linalg.norm(h, axis=2)
    diag = np.max(np.abs(np.einsum("kaa->ka", H)), axis=1)
    good = (np.all(np.isfinite(piv) & (piv > PIVOT_TOL * diag[:, None]), axis=1) & depth.all(axis=0)
            & np.isfinite(t))
    xt = np.concatenate([h[:, good, :2] / h[:, good, 2:3], np.ones((h.shape[0], int(good.sum()), 1))], axis=2)
    pts = xt.transpose(0, 2, 1).reshape(-1, int(good.sum()))
    return ChartPoints(which[good], Xh[good], N[good], t[good], pts, steps), which[~good]


def cams_matrices(cams: np.ndarray) -> np.ndarray:
    """[A | b] (r, 3, 4) from the stacked cameras (r, 12): vec(A) column-major, then b."""
    A = cams[:, :9].reshape(-1, 3, 3).transpose(0, 2, 1)
    return np.concatenate([A, cams[:, 9:, None]], axis=2)


IDENTITY_CAMERA = np.r_[np.eye(3).ravel(), np.zeros(3)]  # view 1's [I | 0] in the 12-entry layout


def block_cameras(views, a: np.ndarray) -> np.ndarray:
    """(r, 12) cameras of the given global views from a (the 12(m-1) cameras of views 2..m)."""
    return np.stack([IDENTITY_CAMERA if v == 0 else a[12 * (v - 1): 12 * v] for v in views])


def chart_motion_derivatives(der: ChartDerivatives, views, w: np.ndarray, w2: np.ndarray | None,
                             Ja: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The chart points' part of the gradient in a and of the Hessian in the motion.

    s_a = sum_i w_i g_a,i (12(m-1)); H = Ja^T [sum_i w_i H_red,i] Ja + sum_i w2_i (Ja^T g_a,i)
    (Ja^T g_a,i)^T with H_red = H_aa - F F^T (w = rho', w2 = rho''; None for the trivial
    loss), without the curvature of the cameras (camera_poses_curvature(s_a)).  View 1's
    camera is fixed: its derivatives are dropped.  References: paper eq. 5.10, 5.15.
    """
    loc = [j for j, v in enumerate(views) if v > 0]
    slots = np.array([views[j] - 1 for j in loc])
    Jv = Ja.reshape(-1, 12, Ja.shape[1])[slots]  # (r', 12, d)
    ga, F = der.g_a[:, loc], der.F[:, loc]
    s = np.zeros((Ja.shape[0] // 12, 12))
    s[slots] = np.einsum("k,kja->ja", w, ga)
    Haa = np.einsum("k,kjab->jab", w, der.H_aa[:, loc])
    H = np.einsum("jad,jab,jbe->de", Jv, Haa, Jv, optimize=True)
    G = np.einsum("jad,kjac->kdc", Jv, F, optimize=True)
    H -= np.einsum("k,kdc,kec->de", w, G, G, optimize=True)
    if w2 is not None:
        q = np.einsum("jad,kja->kd", Jv, ga, optimize=True)
        H += np.einsum("k,kd,ke->de", w2, q, q, optimize=True)
    return s.ravel(), H
