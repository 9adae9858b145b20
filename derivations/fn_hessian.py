"""The structured Hessian of F_n used by nec_casadi.objective.functions (chain rule through G).

With A = E.X linear in the entries e of the essential matrices, b = A^T x,
G = A^T D A, alpha = G^-1 b, and a path e(s) = e0 + s e1 + s^2 e2 / 2:

    t   = b^T G^-1 b
    t'  = 2 alpha^T b' - alpha^T G' alpha
    t'' = 2 W^T G^-1 W - 2 Y^T D Y + (dt/de) . e2,
    W = b' - G' alpha,  Y = A' alpha,  (dt/de) . e2 = 2 alpha^T A(e2)^T (x - D A alpha).

SymPy verifies t' and t'' for m = 2 with generic e0, e1, e2, x and a generic
symmetric per-view metric; the library's Riemannian gradient and Hessian (sum of
H1 plus curvature_5_15) are compared, for m = 2, 3, 4, with CasADi automatic
differentiation of an independent construction of F_n along the geodesics.

References: paper eq. 4.18, 5.10, 5.14, 5.15; nec_casadi/objective.py.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import sympy as sp
from nec_casadi.derivations.common import Section, bound_text, check, image_point, is_zero, mat3

TOL = 1e-8


def _metric_block(name):
    a, b, c = sp.symbols(f"{name}a {name}b {name}c", real=True)
    return sp.Matrix([[a, b, 0], [b, c, 0], [0, 0, 0]])


def _A(E, x1, x2):
    return sp.Matrix.vstack(E * x2, E.T * x1)


def _symbolic_m2() -> tuple[bool, bool]:
    """Two exact steps: the Taylor coefficients of b(s), G(s) in terms of A0, A1, A2 (polynomial
    identities, generic everything), then t', t'' of b(s)^2 / G(s) in terms of those coefficients."""
    s = sp.Symbol("s", real=True)
    E0, E1, E2 = mat3("e"), mat3("f"), mat3("g")
    x1, x2 = image_point("x1"), image_point("x2")
    x = sp.Matrix.vstack(x1, x2)
    D = sp.diag(_metric_block("p"), _metric_block("q"))
    A = _A(E0 + s * E1 + s**2 / 2 * E2, x1, x2)
    A0, A1, A2 = _A(E0, x1, x2), _A(E1, x1, x2), _A(E2, x1, x2)
    b = sp.expand((A.T * x)[0])
    G = sp.expand((A.T * D * A)[0])
    Q = (A1.T * D * A1)[0]
    coeff_ok = all([
        is_zero(b.coeff(s, 0) - (A0.T * x)[0]), is_zero(b.coeff(s, 1) - (A1.T * x)[0]),
        is_zero(2 * b.coeff(s, 2) - (A2.T * x)[0]),
        is_zero(G.coeff(s, 0) - (A0.T * D * A0)[0]),
        is_zero(G.coeff(s, 1) - (A1.T * D * A0 + A0.T * D * A1)[0]),
        is_zero(2 * G.coeff(s, 2) - (2 * Q + (A2.T * D * A0)[0] + (A0.T * D * A2)[0])),
    ])
    b0, b1, b2, G0, G1, G2, q = sp.symbols("b0 b1 b2 G0 G1 G2 Q", real=True)
    t = (b0 + b1 * s + b2 * s**2 / 2) ** 2 / (G0 + G1 * s + G2 * s**2 / 2)
    al = b0 / G0
    W = b1 - G1 * al
    # the library's form: 2 W G^-1 W - 2 Y^T D Y + 2 alpha A2^T (x - D A0 alpha), written with
    # Y^T D Y = alpha^2 Q, alpha A2^T x = alpha b2 and alpha^2 A2^T D A0 = alpha^2 (G2 - 2 Q) / 2
    t1 = 2 * al * b1 - al**2 * G1
    t2 = 2 * W**2 / G0 - 2 * al**2 * q + 2 * al * b2 - al**2 * (G2 - 2 * q)
    ok1 = is_zero(sp.diff(t, s).subs(s, 0) - t1)
    ok2 = is_zero(sp.diff(t, s, 2).subs(s, 0) - t2)
    return coeff_ok and ok1, coeff_ok and ok2


def _geodesic_e(R, P, V, delta, m, pairs):
    """e(delta) along (5.8)-(5.9), written independently of nec_casadi (series exact to order 2)."""
    def hat(v):
        return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0))

    c = delta[3 * (m - 1):]
    X = V @ c
    s2 = ca.dot(X, X)
    Pt = P * (1 - s2 / 2) + X * (1 - s2 / 6)  # P cos(sigma) + U sin(sigma), U sigma = X
    Rs, ps = [], []
    for i in range(m - 1):
        W = hat(delta[3 * i: 3 * i + 3])
        Rs.append(R[i] @ (ca.DM.eye(3) + W + W @ W / 2 + W @ W @ W / 6))
        ps.append(Pt[3 * i: 3 * i + 3])
    out = []
    for j, k in pairs:
        Rk, pk = ca.DM.eye(3), ca.DM.zeros(3)
        for i in range(j, k):
            Rk, pk = Rs[i] @ Rk, Rs[i] @ pk + ps[i]
        out.append(Rk.T @ hat(pk))  # (4.2) on the composed motion
    return out


def _numeric(m: int, seed: int) -> tuple[float, float]:
    from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.data.tracks import noise_metric
    from nec_casadi.objective.constraints import constraint_pairs
    from nec_casadi.solvers.manifold import MotionManifold, sphere_basis

    motions = "-".join(["XY", "YZ", "ZX"][: m - 1])
    tr = simulate(SceneSpec(motions=motions, points=12, noise_px=1.0, seed=seed))
    x = tr.calibrated()
    D = noise_metric(tr.K, m, "pixel")
    pl = constraint_pairs(m)
    rng = np.random.default_rng(seed)
    M = MotionManifold(m)
    pt = M.exp(tr.truth.normalized(), 0.05 * M.random_tangent_vector(tr.truth, rng))
    ev = NormalizedEpipolarCost(x, D, np.ones((x.shape[0], len(pl)))).evaluate(pt)
    delta = ca.SX.sym("delta", 6 * m - 7)
    P = pt.stacked_translation
    Es = _geodesic_e([ca.DM(r) for r in pt.rotations], ca.DM(P), ca.DM(sphere_basis(P)), delta, m, pl)
    F = 0
    for i in range(x.shape[0]):
        cols = []
        for l, (j, k) in enumerate(pl):
            blocks = [ca.SX.zeros(3, 1) for _ in range(m)]
            blocks[j] = Es[l] @ ca.DM(x[i, k])
            blocks[k] = Es[l].T @ ca.DM(x[i, j])
            cols.append(ca.vertcat(*blocks))
        A = ca.horzcat(*cols)
        b = A.T @ ca.DM(x[i].reshape(-1))
        G = A.T @ ca.DM(_blockdiag(D)) @ A
        F += ca.dot(b, ca.solve(G, b))
    H, g = ca.hessian(F, delta)
    f = ca.Function("fn_geodesic_ad", [delta], [F, g, H])
    _, g0, H0 = f(np.zeros(6 * m - 7))
    g0, H0 = np.array(g0).ravel(), np.array(H0)
    eg = np.max(np.abs(ev.gradient - g0)) / np.max(np.abs(g0))
    eh = np.max(np.abs(ev.hessian - H0)) / np.max(np.abs(H0))
    return float(eg), float(eh)


def _blockdiag(D):
    m = D.shape[0]
    out = np.zeros((3 * m, 3 * m))
    for j in range(m):
        out[3 * j: 3 * j + 3, 3 * j: 3 * j + 3] = D[j]
    return out


def _moment_identities() -> bool:
    """The two rearrangements of the C code (docs/codegen.md, "Moments"), for generic symbols.

    With B_0(E) = E x_k (side 0: the view j of pair (j, k)) and B_1(E) = E^T x_j (side 1):
    (B_sa(P))^T D (B_sb(Q)) = sum D[d, d'] y[o] z[o'] P[r, c] Q[r', c'] with (d, o) = (r, c) on
    side 0, (c, r) on side 1, y and z the pairs' coordinates in their other views; and
    g^T B_0(P) = vec(g x_k^T) . vec(P), g^T B_1(P) = vec(x_j g^T) . vec(P).
    """
    P, Q = mat3("P"), mat3("Q")
    d11, d12, d13, d22, d23, d33 = sp.symbols("d11 d12 d13 d22 d23 d33", real=True)
    D = sp.Matrix([[d11, d12, d13], [d12, d22, d23], [d13, d23, d33]])
    xa = (image_point("aj"), image_point("ak"))
    xb = (image_point("bj"), image_point("bk"))
    g = sp.Matrix(sp.symbols("g1:4", real=True))

    def B(E, side, x):
        return E * x[1] if side == 0 else E.T * x[0]

    ok = True
    for sa in (0, 1):
        for sb in (0, 1):
            y, z = xa[1 - sa], xb[1 - sb]
            lhs = (B(P, sa, xa).T * D * B(Q, sb, xb))[0]
            rhs = 0
            for r in range(3):
                for c in range(3):
                    d, o = (r, c) if sa == 0 else (c, r)
                    for r2 in range(3):
                        for c2 in range(3):
                            d2, o2 = (r2, c2) if sb == 0 else (c2, r2)
                            rhs += D[d, d2] * y[o] * z[o2] * P[r, c] * Q[r2, c2]
            ok = ok and is_zero(lhs - rhs)
    xj, xk = xa
    ok = ok and is_zero((g.T * P * xk)[0] - sum(g[r] * xk[c] * P[r, c] for r in range(3) for c in range(3)))
    ok = ok and is_zero((g.T * P.T * xj)[0] - sum(xj[r] * g[c] * P[r, c] for r in range(3) for c in range(3)))
    return ok


def derive() -> Section:
    ok1, ok2 = _symbolic_m2()
    num = {m: _numeric(m, 30 + m) for m in (2, 3, 4)}
    worst = max(max(v) for v in num.values())
    checks = (
        check("5.10", "t' = 2 alpha^T b' - alpha^T G' alpha along any path of E (m = 2, generic E, e', x, "
              "generic symmetric per-view metric)", ok1),
        check("5.10/5.15", "t'' = 2 W^T G^-1 W - 2 Y^T D Y + (dt/de) . e'' with W = b' - G' alpha, Y = A' alpha "
              "(m = 2, generic)", ok2),
        check("5.10/5.15", "the C code's rearrangements of H1: Y^T D Y summed by 3x3 moments, (B_a P)^T D (B_b Q) = "
              "D (x) y z^T on the entries of E for all four sides, and the rows of W as 9-vectors times dE "
              "(generic E directions, points and symmetric metric)", _moment_identities()),
        check("5.10/5.15", "nec_casadi's Riemannian gradient and Hessian (sum H1 + curvature_5_15) equal CasADi AD "
              "of an independent F_n along the geodesics (m = 2, 3, 4; 12 points, 1 px, pixel metric)",
              worst < TOL, "symbolic+numeric",
              {f"m{m}_max_relative_difference": bound_text(max(v), TOL) for m, v in num.items()}),
    )
    text = """\
$A = E\\cdot X$ is linear in the entries $e$ of the essential matrices, so along a path
$e(s) = e_0 + s e_1 + \\tfrac{s^2}{2} e_2$: $b' = A_1^T x$, $G' = A_1^T D A_0 + A_0^T D A_1$,
$G'' = 2A_1^T D A_1 + A_2^T D A_0 + A_0^T D A_2$ and, with $\\alpha = G^{-1} b$, $\\alpha' = G^{-1} W$,
$$t' = 2\\alpha^T b' - \\alpha^T G'\\alpha,\\qquad
t'' = 2 W^T G^{-1} W - 2 Y^T D Y + 2\\alpha^T A_2^T(x - D A_0 \\alpha),\\quad W = b' - G'\\alpha,\\ Y = A_1\\alpha.$$
The last term is $(\\partial t/\\partial e)\\cdot e_2$: the first-order term applied to the second derivatives of the
essential matrices (5.15), which the library adds once for all points (`curvature_5_15` of
$\\sum_i \\partial t_i/\\partial e$).  SymPy verifies $t'$ and $t''$ for $m = 2$ with everything generic
(including a symmetric per-view metric, so the pixel metric is covered); the matrix form used by the library is
the polarization (5.11) of $t''$ over the basis directions, compared numerically with CasADi automatic
differentiation of an independently written $F_n$ along the geodesics (5.8)-(5.9) for $m = 2, 3, 4$.

The generated C code (docs/codegen.md, "Moments") rearranges $H_1$ without changing it: with
$B_0(E) = E x_k$ and $B_1(E) = E^T x_j$ the two ways a constraint $(j, k)$ enters the view blocks of $A$,
$(B_a P)^T D_v (B_b Q) = \\sum D_v[d, d']\\, y_o z_{o'}\\, P_{rc} Q_{r'c'}$ ($D_v$ on one index of $E$, the points
$y, z$ of the other views on the other), so $\\sum_i Y_i^T D Y_i$ needs only the 3x3 moments
$\\sum_i d_1 c_a c_b\\, y_i z_i^T$; and each row of $W$ is a sum of 9-vectors times $\\partial e/\\partial u$.
SymPy verifies both identities for generic symbols.
"""
    return Section("fn_hessian", "The structured Hessian of F_n", text, checks)
