"""The normalized epipolar constraint F_n (4.18) as named CasADi Functions.

Every formula is a ``casadi.Function`` named after its equation; the names are
the C symbols of the generated code (codegen/).  The expression size does not
grow with the number of points n: one per-point kernel is mapped over them.

Exact derivatives use the structure of F_n (the chain rule through G):
with b = (E.X)^T x, G = (E.X)^T D (E.X), alpha = G^-1 b, r = D (E.X) alpha,
for any parameter path,

    t   = b^T G^-1 b
    dt  = 2 alpha^T db - alpha^T dG alpha
    d2t = 2 W^T G^-1 W - 2 Y^T D Y + (dt/de) . e''

where W_r = b'_r - G'_r alpha, Y_r = (E.X)'_r alpha and e are the entries of
the essential matrices.  Derived and checked in derivations/fn_hessian.py and
tests/test_objective.py (against CasADi AD of the plain expression and finite
differences).

References: paper eq. 4.2, 4.9-4.18, 5.10, 5.14-5.15.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from nec_casadi.objective.constraints import constraint_pairs


def hat(v):
    """The skew matrix hat(v) with hat(v) w = v x w (symbolic).  References: paper eq. 4.2."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


@cache
def essential_4_2() -> ca.Function:
    """E_jk = R_kj^T hat(p_kj).  References: paper eq. 4.2."""
    R, p = ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3)
    return ca.Function("essential_4_2", [R, p], [R.T @ hat(p)], ["R", "p"], ["E"])


@cache
def essential_5_14() -> ca.Function:
    """E_{j,j+2} = E_{j,j+1} R_{j+2,j+1}^T + R_{j+1,j}^T E_{j+1,j+2}.  References: paper eq. 5.14."""
    E1, R1, E2, R2 = (ca.SX.sym(n, 3, 3) for n in ("E1", "R1", "E2", "R2"))
    return ca.Function(
        "essential_5_14", [E1, R1, E2, R2], [E1 @ R2.T + R1.T @ E2], ["E1", "R1", "E2", "R2"], ["E13"]
    )


def _essentials(Rs, ps, m):
    """E_l for the pairs of (4.4), built by (4.2) and (5.14)."""
    ess = essential_4_2()
    skip = essential_5_14()
    Ec = [ess(Rs[i], ps[i]) for i in range(m - 1)]
    out = []
    for j, k in constraint_pairs(m):
        out.append(Ec[j] if k == j + 1 else skip(Ec[j], Rs[j], Ec[j + 1], Rs[j + 1]))
    return out


def geodesic_point(R, P, V, delta, m):
    """The motions (R_i, p_i) at tangent coordinates delta along second-order geodesics.

    Exact value, gradient and Hessian at delta = 0 (rotations R_i (I + W + W^2/2),
    sphere point P (1 - |xi|^2/2) + xi).  References: paper eq. 5.8-5.9.
    """
    Rs, ps = [], []
    xi = V @ delta[3 * (m - 1):]
    s = ca.dot(xi, xi)
    Pt = P * (1 - s / 2) + xi
    for i in range(m - 1):
        W = hat(delta[3 * i: 3 * i + 3])
        Ri = R[:, 3 * i: 3 * i + 3]
        Rs.append(Ri @ (ca.SX.eye(3) + W + W @ W / 2))
        ps.append(Pt[3 * i: 3 * i + 3])
    return Rs, ps


def motion_symbols(m):
    """Symbols R (3 x 3(m-1)), P (3m-3), V ((3m-3) x (3m-4)) and delta (6m-7) of an m-view motion.

    References: paper eq. 5.6-5.7 (the tangent basis).
    """
    R = ca.SX.sym("R", 3, 3 * (m - 1))
    P = ca.SX.sym("P", 3 * (m - 1))
    V = ca.SX.sym("V", 3 * (m - 1), 3 * m - 4)
    delta = ca.SX.sym("delta", 6 * m - 7)
    return R, P, V, delta


@cache
def motion_jets_5_10(m: int) -> ca.Function:
    """e (entries of all E_l, column-major) and de/ddelta along the geodesics.

    Inputs: R = [R_1 ... R_{m-1}] (3 x 3(m-1)), P (unit, 3m-3), V (basis of
    P's orthogonal complement, (3m-3) x (3m-4)).  References: paper eq. 5.6-5.10, 5.15.
    """
    R, P, V, delta = motion_symbols(m)
    Rs, ps = geodesic_point(R, P, V, delta, m)
    e = ca.vertcat(*[ca.vec(E) for E in _essentials(Rs, ps, m)])
    Je = ca.jacobian(e, delta)
    e0 = ca.substitute(e, delta, ca.DM.zeros(6 * m - 7))
    Je0 = ca.substitute(Je, delta, ca.DM.zeros(6 * m - 7))
    return ca.Function(f"motion_jets_5_10_m{m}", [R, P, V], [e0, Je0], ["R", "P", "V"], ["e", "Je"])


@cache
def curvature_5_15(m: int) -> ca.Function:
    """Hessian of s^T e(delta) at delta = 0 (the second derivatives of the E_l, 5.15)."""
    R, P, V, delta = motion_symbols(m)
    L = 2 * m - 3
    s = ca.SX.sym("s", 9 * L)
    Rs, ps = geodesic_point(R, P, V, delta, m)
    e = ca.vertcat(*[ca.vec(E) for E in _essentials(Rs, ps, m)])
    H = ca.hessian(ca.dot(s, e), delta)[0]
    H0 = ca.substitute(H, delta, ca.DM.zeros(6 * m - 7))
    return ca.Function(f"curvature_5_15_m{m}", [R, P, V, s], [H0], ["R", "P", "V", "s"], ["H"])


def chol_solve(G, B):
    """G^-1 B for symmetric positive definite G by an unrolled symbolic Cholesky factorization.

    CasADi's symbolic ``solve`` is an unpivoted QR that loses accuracy when G is
    ill-conditioned (near-degenerate points); Cholesky is backward stable for SPD G and
    needs fewer instructions.  The masked G = A^T D A + diag(1 - w) is SPD whenever the
    kept constraints are independent (constraints.select_constraints ensures that).
    """
    n = G.size1()
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = G[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k]
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            t = G[i, j]
            for k in range(j):
                t = t - L[i][k] * L[j][k]
            L[i][j] = t / L[j][j]
    rows = [B[i, :] for i in range(n)]
    y = []
    for i in range(n):
        r = rows[i]
        for k in range(i):
            r = r - L[i][k] * y[k]
        y.append(r / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        r = y[i]
        for k in range(i + 1, n):
            r = r - L[k][i] * x[k]
        x[i] = r / L[i][i]
    return ca.vertcat(*x)


def _point_symbols(m):
    L = 2 * m - 3
    x = ca.SX.sym("x", 3 * m)
    D = ca.SX.sym("D", 9 * m)
    e = ca.SX.sym("e", 9 * L)
    w = ca.SX.sym("w", L)
    return x, D, e, w


def _blocks(x, D, e, m):
    L = 2 * m - 3
    xs = [x[3 * j: 3 * j + 3] for j in range(m)]
    Ds = [ca.reshape(D[9 * j: 9 * j + 9], 3, 3) for j in range(m)]
    Es = [ca.reshape(e[9 * l: 9 * l + 9], 3, 3) for l in range(L)]
    return xs, Ds, Es


def _grammian(x, D, e, w, m):
    """A = E.X (masked), b = A^T x, G = A^T D A + diag(1 - w).  References: paper eq. 4.10-4.14."""
    xs, Ds, Es = _blocks(x, D, e, m)
    pairs = constraint_pairs(m)
    cols = []
    for l, (j, k) in enumerate(pairs):
        blocks = [ca.SX.zeros(3, 1) for _ in range(m)]
        blocks[j] = Es[l] @ xs[k] * w[l]
        blocks[k] = Es[l].T @ xs[j] * w[l]
        cols.append(ca.vertcat(*blocks))
    A = ca.horzcat(*cols)
    Dbig = ca.diagcat(*Ds)
    b = A.T @ x
    G = A.T @ Dbig @ A + ca.diag(1 - w)
    return A, Dbig, b, G


@cache
def grammian_4_14(m: int) -> ca.Function:
    """Observability Grammian G and b = (E.X)^T x of one point.  References: paper eq. 4.14."""
    x, D, e, w = _point_symbols(m)
    _, _, b, G = _grammian(x, D, e, w, m)
    return ca.Function(f"grammian_4_14_m{m}", [x, D, e, w], [G, b], ["x", "D", "e", "w"], ["G", "b"])


@cache
def normalized_epipolar_4_18(m: int) -> ca.Function:
    """One point's term b^T G^-1 b of F_n (4.18), masked constraint set."""
    x, D, e, w = _point_symbols(m)
    _, _, b, G = _grammian(x, D, e, w, m)
    t = ca.dot(b, chol_solve(G, b))
    return ca.Function(f"normalized_epipolar_4_18_m{m}", [x, D, e, w], [t], ["x", "D", "e", "w"], ["F"])


@cache
def normalized_epipolar_4_17() -> ca.Function:
    """Two-view closed form (4.17) of one point, with per-view metrics D1, D2."""
    x1, x2 = ca.SX.sym("x1", 3), ca.SX.sym("x2", 3)
    E = ca.SX.sym("E", 3, 3)
    D1, D2 = ca.SX.sym("D1", 3, 3), ca.SX.sym("D2", 3, 3)
    num = (ca.dot(x1, E @ x2) * 2) ** 2
    u, v = E @ x2, E.T @ x1
    den = ca.dot(u, D1 @ u) + ca.dot(v, D2 @ v)
    return ca.Function(
        "normalized_epipolar_4_17", [x1, x2, E, D1, D2], [num / den], ["x1", "x2", "E", "D1", "D2"], ["F"]
    )


def _derivative_pieces(m: int, d: int | None = None):
    """Symbols and the per-point pieces t, dt/de, W, G^-1 W, Y of the structured Hessian.

    d is the number of tangent coordinates the jets Je are taken in: 6m-7 for the
    m-view problem, or that of a larger problem when the m views are the visible
    sub-sequence of a track (nec_casadi.objective.visibility).
    """
    x, D, e, w = _point_symbols(m)
    L, d = 2 * m - 3, (6 * m - 7 if d is None else d)
    Je = ca.SX.sym("Je", 9 * L, d)
    A, Dbig, b, G = _grammian(x, D, e, w, m)
    xs, _, _ = _blocks(x, D, e, m)
    alpha = chol_solve(G, b)
    t = ca.dot(b, alpha)
    r = Dbig @ A @ alpha
    rs = [r[3 * j: 3 * j + 3] for j in range(m)]
    ge, bprime, Atr = [], [], []
    Yblocks = [ca.SX.zeros(3, d) for _ in range(m)]
    I3 = ca.SX.eye(3)
    for l, (j, k) in enumerate(constraint_pairs(m)):
        Jl = Je[9 * l: 9 * l + 9, :]
        xj, xk = xs[j], xs[k]
        Mj = ca.kron(xk.T, I3) @ Jl  # d(E x_k)
        Nk = ca.kron(I3, xj.T) @ Jl  # d(E^T x_j)
        Yblocks[j] += alpha[l] * w[l] * Mj
        Yblocks[k] += alpha[l] * w[l] * Nk
        bprime.append(2 * w[l] * (ca.kron(xk, xj).T @ Jl))
        Atr.append(w[l] * (rs[j].T @ Mj + rs[k].T @ Nk))
        g3 = 2 * alpha[l] * w[l] * (2 * xj @ xk.T - rs[j] @ xk.T - xj @ rs[k].T)
        ge.append(ca.vec(g3))
    Y = ca.vertcat(*Yblocks)
    W = ca.vertcat(*bprime) - ca.vertcat(*Atr) - A.T @ Dbig @ Y
    S = chol_solve(G, W)
    return (x, D, e, Je, w), t, ca.vertcat(*ge), W, S, Y, Dbig


@cache
def normalized_epipolar_4_18_derivatives(m: int, d: int | None = None) -> ca.Function:
    """One point's weighted term, its gradient in e and its Hessian part in delta.

    Inputs x (3m), D (9m), e (9L), Je (9L x d), w (L mask), weight (1).
    Outputs F = weight t, dF_de = weight dt/de (9L), H1 = weight (2 W^T G^-1 W - 2 Y^T D Y)
    (d x d); the full Riemannian Hessian is sum(H1) + curvature_5_15(sum(dF_de)).
    References: paper eq. 4.18, 5.10, 5.15.
    """
    (x, D, e, Je, w), t, ge, W, S, Y, Dbig = _derivative_pieces(m, d)
    weight = ca.SX.sym("weight")
    H1 = 2 * W.T @ S - 2 * Y.T @ Dbig @ Y
    H1 = (H1 + H1.T) / 2
    suffix = "" if d is None else f"_d{d}"
    return ca.Function(
        f"normalized_epipolar_4_18_derivatives_m{m}{suffix}",
        [x, D, e, Je, w, weight],
        [weight * t, weight * ge, weight * H1],
        ["x", "D", "e", "Je", "w", "weight"],
        ["F", "dF_de", "H1"],
    )


@cache
def normalized_epipolar_4_18_pieces(m: int) -> ca.Function:
    """The per-point factors of the structured Hessian, contracted over the points outside.

    Outputs F = t, dF_de = dt/de, W (L x d), GinvW = G^-1 W (L x d), Y (3m x d), so that
    H1 = sum_i 2 W_i^T GinvW_i - 2 Y_i^T D Y_i: the d x d products become one matrix
    product over all points (BLAS) instead of per-point symbolic code.
    References: paper eq. 4.18, 5.10.
    """
    (x, D, e, Je, w), t, ge, W, S, Y, _ = _derivative_pieces(m)
    return ca.Function(
        f"normalized_epipolar_4_18_pieces_m{m}",
        [x, D, e, Je, w],
        [t, ge, W, S, Y],
        ["x", "D", "e", "Je", "w"],
        ["F", "dF_de", "W", "GinvW", "Y"],
    )
