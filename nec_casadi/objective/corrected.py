"""The re-linearized ("corrected") normalized epipolar constraint as named CasADi Functions.

F_n (4.18) linearizes the constraints c(x~) = 0 of (4.4) at the measured points x.
Linearizing them instead at points xbar (on the image planes),

    c(xbar) + dc(xbar) (x~ - xbar) = 0,       dc(xbar) = A(xbar)^T,  A = E.Xbar (4.10),

and eliminating the multipliers exactly as in (4.12)-(4.16) gives, per point,

    t(xbar) = bt^T G^-1 bt,   bt = A(xbar)^T (2 x - xbar),   G = A(xbar)^T D A(xbar),

(the paper's scale: 4 x the squared correction, as F_n; at xbar = x, bt = (E.X)^T x and
t is the term of (4.18)) with the minimizing correction

    x~ = x - D A(xbar) G^-1 bt / 2.

Iterating xbar <- x~ at a fixed motion is the multi-view iterated Sampson correction; its
fixed point is the exact constrained optimum (4.3)-(4.4) of the point at that motion, and
there t / 4 = |x~ - x|^2 exactly.  Derived in derivations/corrected.py.

For fixed xbar, t has the structure of F_n (b linear, G quadratic in the essential
entries e), so the exact Hessian in the motion is the same chain rule as in
:mod:`nec_casadi.objective.functions`, with A built from xbar and b from z = 2x - xbar:

    dt  = 2 alpha^T db - alpha^T dG alpha,      alpha = G^-1 bt,
    d2t = 2 W^T G^-1 W - 2 Y^T D Y + (dt/de) . e''.

References: paper eq. 4.4, 4.10-4.18, 5.10, 5.15.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.objective.functions import chol_solve


def _symbols(m: int):
    L = 2 * m - 3
    return (ca.SX.sym("x", 3 * m), ca.SX.sym("xbar", 3 * m), ca.SX.sym("D", 9 * m),
            ca.SX.sym("e", 9 * L), ca.SX.sym("w", L))


def _split(v, m, size):
    return [v[size * j: size * j + size] for j in range(m)]


def _linearization(x, xbar, D, e, w, m):
    """A = E.Xbar (masked), z = 2x - xbar, bt = A^T z, G = A^T D A + diag(1 - w).

    References: paper eq. 4.10-4.14 (with Xbar in place of X~).
    """
    L = 2 * m - 3
    xb = _split(xbar, m, 3)
    Ds = [ca.reshape(d, 3, 3) for d in _split(D, m, 9)]
    Es = [ca.reshape(e[9 * l: 9 * l + 9], 3, 3) for l in range(L)]
    cols = []
    for l, (j, k) in enumerate(constraint_pairs(m)):
        blocks = [ca.SX.zeros(3, 1) for _ in range(m)]
        blocks[j] = Es[l] @ xb[k] * w[l]
        blocks[k] = Es[l].T @ xb[j] * w[l]
        cols.append(ca.vertcat(*blocks))
    A = ca.horzcat(*cols)
    Dbig = ca.diagcat(*Ds)
    z = 2 * x - xbar
    bt = A.T @ z
    G = A.T @ Dbig @ A + ca.diag(1 - w)
    return A, Dbig, z, bt, G


@cache
def normalized_epipolar_corrected_4_18(m: int) -> ca.Function:
    """One point's term bt^T G(xbar)^-1 bt: (4.18) with the constraints linearized at xbar.

    Equals normalized_epipolar_4_18 at xbar = x.  References: paper eq. 4.16-4.18.
    """
    x, xbar, D, e, w = _symbols(m)
    _, _, _, bt, G = _linearization(x, xbar, D, e, w, m)
    t = ca.dot(bt, chol_solve(G, bt))
    return ca.Function(f"normalized_epipolar_corrected_4_18_m{m}", [x, xbar, D, e, w], [t],
                       ["x", "xbar", "D", "e", "w"], ["F"])


@cache
def corrected_points_4_16(m: int) -> ca.Function:
    """The minimizing correction x~ = x - D A G^-1 bt / 2 of the linearized problem, and t.

    References: paper eq. 4.12, 4.14, 4.16 (linearized at xbar).
    """
    x, xbar, D, e, w = _symbols(m)
    A, Dbig, _, bt, G = _linearization(x, xbar, D, e, w, m)
    alpha = chol_solve(G, bt)
    xt = x - Dbig @ A @ alpha / 2
    return ca.Function(f"corrected_points_4_16_m{m}", [x, xbar, D, e, w], [xt, ca.dot(bt, alpha)],
                       ["x", "xbar", "D", "e", "w"], ["xt", "F"])


@cache
def normalized_epipolar_corrected_4_18_pieces(m: int) -> ca.Function:
    """Per-point factors of the exact Hessian in the motion at fixed xbar.

    Inputs x, xbar (3m), D (9m), e (9L), Je (9L x d, d = 6m-7), w (L).  Outputs F = t,
    dF_de (9L), W (L x d), GinvW = G^-1 W, Y (3m x d): the Riemannian Hessian is
    sum_i (2 W_i^T GinvW_i - 2 Y_i^T D Y_i) + curvature_5_15(sum_i dF_de_i).
    References: paper eq. 4.18, 5.10, 5.15.
    """
    x, xbar, D, e, w = _symbols(m)
    L, d = 2 * m - 3, 6 * m - 7
    Je = ca.SX.sym("Je", 9 * L, d)
    A, Dbig, z, bt, G = _linearization(x, xbar, D, e, w, m)
    xb, zs = _split(xbar, m, 3), _split(z, m, 3)
    alpha = chol_solve(G, bt)
    t = ca.dot(bt, alpha)
    rs = _split(Dbig @ A @ alpha, m, 3)
    ge, bprime, Atr = [], [], []
    Yblocks = [ca.SX.zeros(3, d) for _ in range(m)]
    I3 = ca.SX.eye(3)
    for l, (j, k) in enumerate(constraint_pairs(m)):
        Jl = Je[9 * l: 9 * l + 9, :]
        Mj = ca.kron(xb[k].T, I3) @ Jl  # d(E xbar_k)
        Nk = ca.kron(I3, xb[j].T) @ Jl  # d(E^T xbar_j)
        Yblocks[j] += alpha[l] * w[l] * Mj
        Yblocks[k] += alpha[l] * w[l] * Nk
        bprime.append(w[l] * ((ca.kron(xb[k], zs[j]) + ca.kron(zs[k], xb[j])).T @ Jl))
        Atr.append(w[l] * (rs[j].T @ Mj + rs[k].T @ Nk))
        g3 = 2 * alpha[l] * w[l] * ((zs[j] - rs[j]) @ xb[k].T + xb[j] @ (zs[k] - rs[k]).T)
        ge.append(ca.vec(g3))
    Y = ca.vertcat(*Yblocks)
    W = ca.vertcat(*bprime) - ca.vertcat(*Atr) - A.T @ Dbig @ Y
    S = chol_solve(G, W)
    return ca.Function(
        f"normalized_epipolar_corrected_4_18_pieces_m{m}",
        [x, xbar, D, e, Je, w], [t, ca.vertcat(*ge), W, S, Y],
        ["x", "xbar", "D", "e", "Je", "w"], ["F", "dF_de", "W", "GinvW", "Y"],
    )


@cache
def constrained_kkt_4_5(m: int, d: int | None = None) -> ca.Function:
    """The KKT blocks of one point's constrained problem (4.3)-(4.5) at its optimum x~.

    Lagrangian l(u, lambda; e) = |x~ - x|^2_D + sum_l w_l lambda_l x~_j^T E_l x~_k with
    u the 2m image-plane coordinates of x~ and the multipliers lambda = G^-1 bt of the
    correction linearized at xbar = x~ (at the fixed point: the exact multipliers).
    Outputs K = d2l/dy2 + diag(0, 1 - w) (y = (u, lambda)), B = d2l/dy de Je, and
    l_e = dl/de.  The reduced objective min_x~ |x~ - x|^2 has Riemannian Hessian
    sum_i (-B_i^T K_i^-1 B_i) + curvature_5_15(sum_i l_e,i) (sensitivity of the KKT point).
    ``d``: the columns of Je (default 6m-7; a point seen in m of M views uses 6M-7).
    References: paper eq. 4.3-4.7.
    """
    x, xt, D, e, w = _symbols(m)
    L, d = 2 * m - 3, 6 * m - 7 if d is None else d
    Je = ca.SX.sym("Je", 9 * L, d)
    A, _, _, bt, G = _linearization(x, xt, D, e, w, m)
    lam_value = chol_solve(G, bt)
    u = ca.SX.sym("u", 2 * m)
    lam = ca.SX.sym("lam", L)
    xs = [ca.vertcat(u[2 * j: 2 * j + 2], 1) for j in range(m)]
    Ds = [ca.reshape(dd, 3, 3) for dd in _split(D, m, 9)]
    ell = 0
    for j in range(m):
        Dj = Ds[j][:2, :2]
        det = Dj[0, 0] * Dj[1, 1] - Dj[0, 1] * Dj[1, 0]
        Dinv = ca.vertcat(ca.horzcat(Dj[1, 1], -Dj[0, 1]), ca.horzcat(-Dj[1, 0], Dj[0, 0])) / det
        dx = u[2 * j: 2 * j + 2] - x[3 * j: 3 * j + 2]
        ell += ca.dot(dx, Dinv @ dx)
    for l, (j, k) in enumerate(constraint_pairs(m)):
        El = ca.reshape(e[9 * l: 9 * l + 9], 3, 3)
        ell += w[l] * lam[l] * ca.dot(xs[j], El @ xs[k])
    y = ca.vertcat(u, lam)
    gy = ca.gradient(ell, y)
    K = ca.jacobian(gy, y) + ca.diag(ca.vertcat(ca.SX.zeros(2 * m), 1 - w))
    B = ca.jacobian(gy, e) @ Je
    le = ca.gradient(ell, e)
    u_value = ca.vertcat(*[xt[3 * j: 3 * j + 2] for j in range(m)])
    K, B, le = ca.substitute([K, B, le], [u, lam], [u_value, lam_value])
    name = f"constrained_kkt_4_5_m{m}" + ("" if d == 6 * m - 7 else f"_d{d}")
    return ca.Function(name, [x, xt, D, e, Je, w], [K, B, le],
                       ["x", "xt", "D", "e", "Je", "w"], ["K", "B", "l_e"])
