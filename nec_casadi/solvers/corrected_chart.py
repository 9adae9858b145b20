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

All points of a block are evaluated at once, in numpy batches, by the structure of the
kernel of objective/chart.py reprojection_chart_4_3 (which the tests compare with): the
term of view k depends on (c, a) only through h = P_k X (P_k = [A_k | b_k], X = Xh + N c),
linear in a for fixed X and in c for fixed a, so with t_h, t_hh its derivatives in h,
M = P_k N and a = vec(P_k) (column-major, 12 entries):

    g_c = M^T t_h,   H_cc = M^T t_hh M,   g_a = X (x) t_h,   H_aa = (X X^T) (x) t_hh,
    H_ac[3p + i, j] = N[p, j] t_h[i] + X_p (t_hh M)[i, j].

The Gauss-Newton model (:func:`chart_motion_derivatives` with ``gauss_newton``): t = |r|^2 with the
whitened residuals r_k = 2 W_k^(1/2) d_k, so t_hh = 8 Ju^T W Ju + (terms linear in d), and the bilinear
h = P_k X adds d^2 h / da dc, met only by t_h (linear in d).  Dropping every term linear in the
residuals (those, and the cameras' curvature) leaves H_gn = Ja^T Jr_a^T (I - Pi_c) Jr_a Ja, Pi_c the
projection on the range of Jr_c = d r / d c: positive semi-definite, and equal to the exact reduced
Hessian where the residuals vanish (derivations/chart.py; tests/solvers/test_corrected_model.py).

References: paper eq. 4.1, 4.3-4.4, 5.7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POLISH_STEPS = 5
STEP_TOL = 1e-13
SMALL_STEP = 1e-8  # a step this small is accepted even if t rises by rounding (see the docstring)
PIVOT_TOL = 1e-12
DEPTH_TOL = 1e-12


@dataclass(frozen=True)
class ChartPoints:
    """The chart points of one block at one motion (block-local ``index``, k of them, r views).

    Per view j (first axis): h, t_h (r, k, 3), t_hh and M = P_j N (r, k, 3, 3); L: the
    Cholesky factor of H_cc (k, 3, 3), all at the per-point minimum Xh.
    """

    index: np.ndarray  # (k,) positions in the block
    Xh: np.ndarray  # (k, 4) unit homogeneous 3D points at the per-point minimum
    N: np.ndarray  # (k, 4, 3) sphere_basis(Xh)
    terms: np.ndarray  # (k,) t = 4 sum_j d_j^T W_j d_j
    points: np.ndarray  # (3r, k) the corrected points x~ = [h[:2] / h[2], 1] per view
    t_h: np.ndarray
    t_hh: np.ndarray
    M: np.ndarray
    L: np.ndarray
    steps: int  # polish steps taken (the most of any point)
    h: np.ndarray | None = None  # (r, k, 3) the views' h = P_j Xh


@dataclass(frozen=True)
class _Local:
    """One evaluation of the points' terms and c-derivatives (see ChartPoints)."""

    t: np.ndarray
    g_c: np.ndarray
    H_cc: np.ndarray
    h: np.ndarray
    t_h: np.ndarray
    t_hh: np.ndarray
    M: np.ndarray


def projection_jacobian(h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z = 1 / h[2], u = pi(h), Ju = d pi / d h (..., 2, 3)) of the projection pi(h) = h[:2] / h[2]."""
    with np.errstate(invalid="ignore", divide="ignore"):
        z = 1.0 / h[..., 2]
        u = h[..., :2] * z[..., None]
        Ju = np.zeros(h.shape[:-1] + (2, 3))
        Ju[..., 0, 0] = Ju[..., 1, 1] = z
        Ju[..., :, 2] = -u * z[..., None]
    return z, u, Ju


def gauss_newton_hh(h: np.ndarray, W: np.ndarray, Ju: np.ndarray | None = None) -> np.ndarray:
    """8 Ju^T W Ju: the part of reprojection_h's t_hh without the residual d (Ju = d pi / d h).

    h (..., 3), W (..., 2, 2) broadcast against it; ``Ju``: :func:`projection_jacobian`'s, when known.
    References: paper eq. 4.1, 4.3.
    """
    Ju = projection_jacobian(h)[2] if Ju is None else Ju
    with np.errstate(invalid="ignore"):
        return 8.0 * np.einsum("...ab,...ac,...cd->...bd", Ju, W, Ju)


def reprojection_h(x: np.ndarray, W: np.ndarray, h: np.ndarray):
    """t = 4 d^T W d with d = h[:2] / h[2] - x and its first two derivatives in h:
    t_hh = :func:`gauss_newton_hh` + the curvature of pi met by the residual.

    x (..., 2), W (..., 2, 2) broadcast against h (..., 3).  References: paper eq. 4.1, 4.3.
    """
    z, u, Ju = projection_jacobian(h)
    t_hh = gauss_newton_hh(h, W, Ju)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = u - x
        Wd = np.einsum("...ab,...b->...a", W, d)
        t = 4.0 * np.einsum("...a,...a->...", d, Wd)
        t_h = 8.0 * np.einsum("...ab,...a->...b", Ju, Wd)
        cross = -8.0 * Wd * (z * z)[..., None]
        t_hh[..., :2, 2] += cross
        t_hh[..., 2, :2] += cross
        t_hh[..., 2, 2] += 16.0 * np.einsum("...a,...a->...", Wd, u) * z * z
    return t, t_h, t_hh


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


class ChartData:
    """One block's measured points and metrics: x (n, r, 2) image-plane points, W (r, 2, 2)
    the inverses of D's 2x2 blocks."""

    def __init__(self, x: np.ndarray, W: np.ndarray):
        self.n, self.r = x.shape[0], x.shape[1]
        self.x = np.ascontiguousarray(x.transpose(1, 0, 2))  # (r, n, 2)
        self.W = W

    def local(self, which: np.ndarray, Xh: np.ndarray, N: np.ndarray, P: np.ndarray) -> _Local:
        """Terms and c-derivatives of the points ``which`` at Xh (k, 4), N (k, 4, 3); P (r, 3, 4)."""
        h = np.einsum("jab,kb->jka", P, Xh)
        t, t_h, t_hh = reprojection_h(self.x[:, which], self.W[:, None], h)
        M = np.einsum("jab,kbc->jkac", P, N)
        g = np.einsum("jkac,jka->kc", M, t_h)
        H = np.einsum("jkac,jkab,jkbd->kcd", M, t_hh, M, optimize=True)
        return _Local(t.sum(axis=0), g, H, h, t_h, t_hh, M)


def chart_points(data: ChartData, which: np.ndarray, X: np.ndarray, P: np.ndarray) -> tuple[ChartPoints, np.ndarray]:
    """Polish and check the candidate points ``which`` (block-local) from their starts X (k, 3).

    P: (r, 3, 4) the cameras [A | b] of the block's views.  Returns the accepted chart points
    and the rejected candidates (for the KKT path).
    References: paper eq. 4.3-4.4 (the per-point minimum), 5.7 (the chart's basis).
    """
    Xh = np.concatenate([X, np.ones((X.shape[0], 1))], axis=1)
    Xh /= np.linalg.norm(Xh, axis=1)[:, None]
    N = sphere_bases(Xh)
    cur = data.local(which, Xh, N, P)
    active, steps = np.ones(which.size, bool), 0
    for _ in range(POLISH_STEPS):
        L, piv = cholesky3(cur.H_cc)
        active &= chol_ok(piv)
        c = np.zeros((which.size, 3))
        if active.any():
            c[active] = -backward3(L[active], forward3(L[active], cur.g_c[active][:, :, None]))[:, :, 0]
        size = np.linalg.norm(c, axis=1)
        active &= size > STEP_TOL
        act = np.nonzero(active)[0]
        if act.size == 0:
            break
        steps += 1
        Xn = Xh[act] + np.einsum("kab,kb->ka", N[act], c[act])
        Xn /= np.linalg.norm(Xn, axis=1)[:, None]
        Nn = sphere_bases(Xn)
        new = data.local(which[act], Xn, Nn, P)
        better = (new.t <= cur.t[act]) | (size[act] <= SMALL_STEP)
        up = act[better]
        Xh[up], N[up] = Xn[better], Nn[better]
        for name in ("t", "g_c", "H_cc"):
            getattr(cur, name)[up] = getattr(new, name)[better]
        for name in ("h", "t_h", "t_hh", "M"):
            getattr(cur, name)[:, up] = getattr(new, name)[:, better]
        active[act[~better]] = False
    L, piv = cholesky3(cur.H_cc)
    h = cur.h
    depth = np.abs(h[:, :, 2]) > DEPTH_TOL * np.linalg.norm(h, axis=2)
    diag = np.max(np.abs(np.einsum("kaa->ka", cur.H_cc)), axis=1)
    good = (np.all(np.isfinite(piv) & (piv > PIVOT_TOL * diag[:, None]), axis=1) & depth.all(axis=0)
            & np.isfinite(cur.t))
    k = int(good.sum())
    with np.errstate(invalid="ignore", divide="ignore"):
        xt = np.concatenate([h[:, good, :2] / h[:, good, 2:3], np.ones((h.shape[0], k, 1))], axis=2)
    pts = xt.transpose(0, 2, 1).reshape(3 * h.shape[0], k)  # k may be 0 (no candidate passes)
    return ChartPoints(which[good], Xh[good], N[good], cur.t[good], pts, cur.t_h[:, good], cur.t_hh[:, good],
                       cur.M[:, good], L[good], steps, h[:, good]), which[~good]


def split_points(data: ChartData, eligible: np.ndarray, X: np.ndarray, P: np.ndarray):
    """The block's chart points (None if there are none) and its KKT-path points (block-local).

    eligible: the points whose constraints are all kept; X (n, 3) every point's triangulated
    start; P (r, 3, 4) the cameras of the block's views.
    """
    cand = eligible[np.isfinite(X[eligible]).all(axis=1)]
    if cand.size == 0:
        return None, np.arange(data.n)
    ch, _ = chart_points(data, cand, X[cand], P)
    kkt = np.ones(data.n, bool)
    kkt[ch.index] = False
    return ch, np.nonzero(kkt)[0]


def cams_matrices(cams: np.ndarray) -> np.ndarray:
    """[A | b] (r, 3, 4) from the stacked cameras (r, 12): vec(A) column-major, then b."""
    A = cams[:, :9].reshape(-1, 3, 3).transpose(0, 2, 1)
    return np.concatenate([A, cams[:, 9:, None]], axis=2)


IDENTITY_CAMERA = np.r_[np.eye(3).ravel(), np.zeros(3)]  # view 1's [I | 0] in the 12-entry layout


def block_cameras(views, a: np.ndarray) -> np.ndarray:
    """[A | b] (r, 3, 4) of the given global views from a (the 12(m-1) cameras of views 2..m)."""
    return cams_matrices(np.stack([IDENTITY_CAMERA if v == 0 else a[12 * (v - 1): 12 * v] for v in views]))


def camera_derivatives(ch: ChartPoints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """g_a (k, r, 12), H_aa (k, r, 12, 12) and H_ac (k, r, 12, 3) per point and view
    (a = vec([A | b]) column-major), from the structure in the module docstring."""
    X, N = ch.Xh, ch.N
    k, r = X.shape[0], ch.t_h.shape[0]
    g = np.einsum("kp,jka->kjpa", X, ch.t_h).reshape(k, r, 12)
    Haa = np.einsum("kp,kq,jkab->kjpaqb", X, X, ch.t_hh).reshape(k, r, 12, 12)
    TM = np.einsum("jkab,jkbc->jkac", ch.t_hh, ch.M)
    Hac = np.einsum("kpc,jka->kjpac", N, ch.t_h) + np.einsum("kp,jkac->kjpac", X, TM)
    return g, Haa, Hac.reshape(k, r, 12, 3)


def chart_motion_derivatives(ch: ChartPoints, views, w: np.ndarray, w2: np.ndarray | None,
                             Ja: np.ndarray, W: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The chart points' part of the gradient in a and of the Hessian in the motion.

    s_a = sum_i w_i g_a,i (12(m-1)); H = Ja^T [sum_i w_i H_red,i] Ja + sum_i w2_i (Ja^T g_a,i)
    (Ja^T g_a,i)^T with H_red = H_aa - H_ac H_cc^-1 H_ca (w = rho', w2 = rho''; None for the
    trivial loss), without the curvature of the cameras (camera_poses_curvature(s_a)).  View
    1's camera is fixed: its derivatives are dropped.  ``W`` (r, 2, 2), the block's metrics:
    instead the Gauss-Newton model of the module docstring (t_hh -> 8 Ju^T W Ju, no N t_h term,
    H_cc of the model), positive semi-definite.  References: paper eq. 5.10, 5.15.
    """
    loc = [j for j, v in enumerate(views) if v > 0]
    slots = np.array([views[j] - 1 for j in loc])
    Jv = Ja.reshape(-1, 12, Ja.shape[1])[slots]  # (r', 12, d)
    model = W is not None
    thh_all = gauss_newton_hh(ch.h, W[:, None]) if model else ch.t_hh
    X, th, thh = ch.Xh, ch.t_h[loc], thh_all[loc]
    s = np.zeros((Ja.shape[0] // 12, 12))
    s[slots] = np.einsum("k,kp,jka->jpa", w, X, th, optimize=True).reshape(len(loc), 12)
    Haa = np.einsum("k,kp,kq,jkab->jpaqb", w, X, X, thh, optimize=True).reshape(len(loc), 12, 12)
    H = np.einsum("jad,jab,jbe->de", Jv, Haa, Jv, optimize=True)
    # H_ac L^-T, projected on the motion: G_i = sum_j Jv_j^T H_ac,ij L_i^-T  (k, d, 3)
    TM = np.einsum("jkab,jkbc->jkac", thh, ch.M[loc])
    Jp = Jv.reshape(len(loc), 4, 3, -1)  # rows (p, a) of vec([A | b])
    JX = np.einsum("jpae,kp->jkae", Jp, X, optimize=True)  # d h_j / d delta at fixed X
    Hd = np.einsum("jkae,jkac->kec", JX, TM, optimize=True)
    L = ch.L
    if model:  # H_cc of the model over every view (a point whose factorization fails keeps H_aa: PSD)
        L, piv = cholesky3(np.einsum("jkac,jkab,jkbd->kcd", ch.M, thh_all, ch.M, optimize=True))
        bad = ~chol_ok(piv)
        L[bad] = 0.0
        L[bad, np.arange(3)[:, None], np.arange(3)[:, None]] = np.inf  # L^-1 = 0: no reduction
    else:  # d^2 h / da dc, met by t_h
        Hd += np.einsum("jpae,kpc,jka->kec", Jp, ch.N, th, optimize=True)
    Linv = forward3(L, np.broadcast_to(np.eye(3), L.shape).copy())
    G = np.einsum("kec,kdc->ked", Hd, Linv)
    H -= np.einsum("k,ked,kfd->ef", w, G, G, optimize=True)
    if w2 is not None and not model:  # (the model keeps w = rho' >= 0 only: IRLS)
        q = np.einsum("jkae,jka->ke", JX, th, optimize=True)
        H += np.einsum("k,kd,ke->de", w2, q, q, optimize=True)
    return s.ravel(), H
