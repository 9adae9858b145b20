"""The chart of a fully constrained point: its corrected points as projections of one 3D point.

For a point seen in r views with all 2r-3 constraints of (4.4) kept, the corrected cost
(4.3) can be evaluated with 3 unknowns instead of the 4r-3 of its KKT system
(nec_casadi.objective.chart, solvers/corrected_chart.py): the projections
$\\tilde x_k = \\pi([A_k | b_k] X)$ of a homogeneous 3D point $X$, with $[A_1 | b_1] = [I | 0]$,
$A_{k+1} = R_k A_k$, $b_{k+1} = R_k b_k + p_k$, lie on the constraints of (4.4) for every
$X$ (checked symbolically for 3 views: the two consecutive pairs with $E$ of (4.2) and the
next-but-one pair with $E$ of (5.14), generic rotations and translations, $X$ symbolic).
The map $c \\mapsto \\pi(P_k (\\hat X + N c))$ into the $2r$ image-plane coordinates has rank 3 at
a generic point (exact rationals, $N$ a basis of $\\hat X^\\perp$): the chart is a 3-dimensional
immersed piece of the feasible set, which is itself 3-dimensional where its $2r-3$
constraints are independent (derivations ``grammian_rank``, ``missing_views``), so near a
regular point the two sets coincide and the per-point minimum, gradient and Hessian in the
motion follow from the chart.

**Why the chart does not matter.** With $f(c, a)$ the point's term in the chart
coordinates $c$ and the camera entries $a$, and $g_c = 0$ at the minimum, the reduced
Hessian $H_{aa} - H_{ac} H_{cc}^{-1} H_{ca}$ is the Hessian of $\\min_c f(c, a)$ (implicit
function theorem) and is unchanged by any smooth change of chart $c = \\varphi(c')$ with
$\\varphi(0) = 0$, invertible $T = \\varphi'(0)$: $H'_{cc} = T^T H_{cc} T$ (the term
$\\sum_i (g_c)_i \\varphi_i''$ vanishes), $H'_{ac} = H_{ac} T$.  Checked symbolically
(generic quadratic data, generic $T$ and second-order part of $\\varphi$) and on the
library's kernel: the bases $N$ and $N' = N Q + \\hat X w^T$ ($Q$ a rotation; $X' = \\hat X (1 +
w^T c) + N Q c$ is the projective point of $Q c / (1 + w^T c)$, a nonlinear change of chart)
give the same reduced Hessian at the minimum and different ones away from it.

**Where the two differ.** Near a point on the plane of three camera centres (the trifocal
plane of views k, k+1, k+2) the epipolar lines of x~_k and x~_{k+1} in view k+2 coincide
and (4.4) no longer pins x~_{k+2}: its feasible set contains points that are the projections
of no 3D point (checked below with exact rationals); rectilinear motion (Comment 2) puts
every point there.  The chart's value is then the (higher) minimum over projections of 3D
points, the reprojection error; the KKT path's the minimum over (4.4).  Measured
(benchmarks/bench_chart.py m10_n1000, trial 1, at the KKT path's final motion): one point of
1000 differs (KKT 65.127, chart 65.195; its x~ satisfy (4.4) to 3e-15 but other pairs'
epipolar constraints only to 3e-4), the one closest to a trifocal plane of consecutive
views (sine of the angle 1.2e-6; median over the points 0.1); the others agree to 1e-9.
The paper states the condition (Section 3, Fig. 3.2: two coplanarity constraints suffice when
"Centers of camera and the point are not coplanar"); the chart needs no such condition.

**The Gauss-Newton model.** With $d = \\pi(h) - x$, the term $t = 4 d^T W d$ has
$t_{hh} = 8 J_\\pi^T W J_\\pi + (\\text{terms linear in } d)$ and $t_h = 8 J_\\pi^T W d$; the bilinear
$h = [A | b] X$ adds $\\partial^2 h / \\partial a \\partial c$, met only by $t_h$, and the cameras'
curvature in the motion is met only by $g_a$, linear in $d$ too.  Dropping every term linear in
the residuals leaves the reduced Hessian of the whitened residuals, $J_a^T (I - \\Pi_c) J_a$,
positive semi-definite (Newton's step where the exact Hessian is indefinite, solvers/newton.py),
and equal to the exact one where the residuals vanish (checked symbolically: the difference of
the two $t_{hh}$ is linear in $x$ and zero at $x = \\pi(h)$, where $t_h = 0$).  Not in the paper.

**Note (the paper is silent).** The paper eliminates $\\tilde x$ through the multipliers of
(4.5)-(4.16) and iterates "between the camera motion and triangulated structure" (after
(4.17)) without saying how; it does not use the parametrization by the 3D point nor the
reduced Hessian.  Not an erratum: what the library adds.

References: paper eq. 4.2-4.5, 4.17, 5.14.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from nec_casadi.derivations.common import (
    ExactRNG,
    Section,
    bound_text,
    check,
    hat,
    is_zero,
    quaternion_rotation,
    vec3,
)


def _quaternion_polynomial(name: str):
    """n R for the generic rotation R of quaternion (a, b, c, d), n = a^2 + b^2 + c^2 + d^2: a
    polynomial matrix (so (n R)^T (n R) = n^2 I, identically)."""
    q = sp.symbols(f"{name}a {name}b {name}c {name}d", real=True)
    n = sum(v**2 for v in q)
    return (quaternion_rotation(*q) * n).applyfunc(sp.expand), n


def _on_constraints() -> bool:
    """h_j^T E_jk h_k = 0 identically (the numerator of x~_j^T E_jk x~_k, x~ = h / h[2]).

    Cameras [A_k | b_k] from generic (R_1, p_1), (R_2, p_2): A_2 = R_1, b_2 = p_1,
    A_3 = R_2 R_1, b_3 = R_2 p_1 + p_2; E_12, E_23 of (4.2), E_13 of (5.14).  Every h_k and E
    is multiplied by the positive denominators n_1, n_2 of the rotations (the constraints are
    homogeneous in each), so the check is an exact polynomial expansion."""
    Q1, n1 = _quaternion_polynomial("r")
    Q2, n2 = _quaternion_polynomial("s")
    p1, p2 = vec3("p"), vec3("t")
    X = sp.Matrix(sp.symbols("X1:5", real=True))
    X3, X4 = X[:3, 0], X[3]
    h = [X3, Q1 * X3 + n1 * p1 * X4, Q2 * Q1 * X3 + (n1 * Q2 * p1 + n1 * n2 * p2) * X4]  # n_1 [A_2|b_2] X, ...
    E = {(0, 1): Q1.T * hat(p1), (1, 2): Q2.T * hat(p2),
         (0, 2): Q1.T * hat(p1) * Q2.T + Q1.T * Q2.T * hat(p2)}  # (5.14): E_12 R_2^T + R_1^T E_23, times n_1 n_2
    gens = sorted(set().union(*(M.free_symbols for M in h + list(E.values()))), key=str)

    def poly(M):  # sparse polynomial arithmetic (expanding the triple product as expressions is slow)
        return [[sp.Poly(e, *gens, domain="ZZ") for e in M.row(i)] for i in range(M.rows)]

    ok = True
    for (j, k), Ejk in E.items():
        hj, hk, Ep = poly(h[j].T)[0], [r[0] for r in poly(h[k])], poly(Ejk)
        v = [sum((Ep[a][b] * hk[b] for b in range(3)), sp.Poly(0, *gens, domain="ZZ")) for a in range(3)]
        ok &= sum((hj[a] * v[a] for a in range(3)), sp.Poly(0, *gens, domain="ZZ")).is_zero
    return ok


def _rank_of_chart(r: int = 3) -> tuple[bool, bool]:
    """Exact rationals: d pi(P_k X) / dX (2r x 4) has rank 3 with X in its kernel, and
    times a basis N of X's complement rank 3."""
    rng = ExactRNG(31)
    P = [sp.eye(3).row_join(sp.zeros(3, 1))]
    A, b = sp.eye(3), sp.zeros(3, 1)
    for _ in range(r - 1):
        R = rng.rotation()
        A, b = R * A, R * b + rng.vector()
        P.append(A.row_join(b))
    Xs = sp.Matrix(sp.symbols("X1:5", real=True))
    u = sp.Matrix.vstack(*[sp.Matrix([(Pk * Xs)[0] / (Pk * Xs)[2], (Pk * Xs)[1] / (Pk * Xs)[2]]) for Pk in P])
    X0 = rng.vector(3, -1, 1).col_join(sp.Matrix([1])) + sp.Matrix([0, 0, 4, 0])  # in front of the cameras
    J = u.jacobian(Xs).subs(dict(zip(Xs, X0)))
    N = sp.Matrix.hstack(*sp.Matrix([X0.T]).nullspace())
    return J.rank() == 3 and is_zero(J * X0), (J * N).rank() == 3


def _trifocal_plane() -> tuple[bool, bool, bool]:
    """Exact rationals, 3 views: for X on the plane of the three camera centres, the points
    x~_3(s) = P_3 X + s v with v along the (common) epipolar line of view 3 satisfy the three
    constraints of (4.4) for every s, but for s = 1 no 3D point projects to (x~_1, x~_2, x~_3(s))."""
    rng = ExactRNG(7)
    P = [sp.eye(3).row_join(sp.zeros(3, 1))]
    for _ in range(2):
        P.append(rng.rotation().row_join(rng.vector()))
    C = [-(Pk[:, :3].T * Pk[:, 3]) for Pk in P]  # centres in view 1's frame (C_1 = 0)
    X = (C[1] * sp.Rational(1, 3) + C[2] * sp.Rational(1, 2)).col_join(sp.Matrix([1]))
    x = [Pk * X for Pk in P]

    def E(j, k):  # (4.2) for the pair j < k: R_kj^T hat(p_kj)
        Rkj = P[k][:, :3] * P[j][:, :3].T
        return Rkj.T * hat(P[k][:, 3] - Rkj * P[j][:, 3])

    s_ = sp.Symbol("s")
    v = (E(0, 2).T * x[0]).cross(x[2])  # along the epipolar line of x~_1 in view 3
    x3 = x[2] + s_ * v
    on = all(is_zero((a.T * E(j, k) * b)[0]) for (j, k), a, b in (((0, 1), x[0], x[1]), ((1, 2), x[1], x3),
                                                                    ((0, 2), x[0], x3)))
    stack = sp.Matrix.vstack(*[hat(xk) * Pk for xk, Pk in zip([x[0], x[1], x3.subs(s_, 1)], P)])
    at0 = sp.Matrix.vstack(*[hat(xk) * Pk for xk, Pk in zip(x, P)])
    return on, stack.rank() == 4, at0.rank() == 3


def _chart_change_symbolic() -> bool:
    """H_aa - H_ac H_cc^-1 H_ca at a stationary c is the same in the chart c = T c' + phi2(c')."""
    nc, na = 2, 2
    c, a = sp.Matrix(sp.symbols("c1:3")), sp.Matrix(sp.symbols("a1:3"))
    cp = sp.Matrix(sp.symbols("d1:3"))
    z = c.col_join(a)
    Hs = sp.Matrix(4, 4, lambda i, j: sp.Symbol(f"H{min(i, j)}{max(i, j)}"))
    ga = sp.Matrix(sp.symbols("g1:3"))
    f = (z.T * Hs * z)[0] / 2 + (ga.T * a)[0]  # no linear term in c: stationary at c = 0
    T = sp.Matrix(2, 2, sp.symbols("T1:5"))
    Q = [sp.Matrix(2, 2, sp.symbols(f"Q{i}_1:5")) for i in range(nc)]
    phi = T * cp + sp.Matrix([(cp.T * Q[i] * cp)[0] for i in range(nc)])
    fp = f.subs(dict(zip(c, phi)), simultaneous=True)
    zero = {s: 0 for s in list(c) + list(cp) + list(a)}

    def reduced(expr, u):
        H = sp.hessian(expr, list(u) + list(a)).subs(zero)
        Hcc, Hac, Haa = H[:nc, :nc], H[nc:, :nc], H[nc:, nc:]
        return Haa - Hac * Hcc.inv() * Hac.T, sp.Matrix([sp.diff(expr, s) for s in a]).subs(zero)

    (R1, g1), (R2, g2) = reduced(f, c), reduced(fp, cp)
    return is_zero(R1 - R2) and is_zero(g1 - g2) and na == 2


def _chart_change_library() -> dict:
    """The library's kernel (reprojection_chart_4_3) with bases N and N Q at the polished
    minimum of a point, and 1e-3 away from it: relative differences of H_red."""
    from nec_casadi.objective.chart import reprojection_chart_4_3
    from nec_casadi.solvers.manifold import sphere_basis

    rng = np.random.default_rng(3)
    f = reprojection_chart_4_3()
    cams, A, b = [np.r_[np.eye(3).ravel(), np.zeros(3)]], np.eye(3), np.zeros(3)
    for _ in range(3):
        q, _ = np.linalg.qr(np.eye(3) + 0.2 * rng.normal(size=(3, 3)))
        R = q * np.sign(np.linalg.det(q))
        A, b = R @ A, R @ b + 0.3 * rng.normal(size=3)
        cams.append(np.r_[A.T.ravel(), b])
    X = np.r_[0.2, -0.1, 5.0, 1.0]
    X /= np.linalg.norm(X)
    W = np.eye(2) * 1e6
    obs = []
    for a in cams:
        h = a[:9].reshape(3, 3).T @ X[:3] + a[9:] * X[3]
        obs.append(h[:2] / h[2] + 1e-3 * rng.normal(size=2))

    def pieces(Xh, N):
        out = [[np.array(v) for v in f(x, W, Xh, N, a)] for x, a in zip(obs, cams)]
        g_c = sum(o[1] for o in out).ravel()
        H_cc = sum(o[2] for o in out)
        H_ac = np.vstack([o[5] for o in out[1:]])
        H_aa = np.zeros((36, 36))
        for k in range(1, 4):
            H_aa[12 * (k - 1): 12 * k, 12 * (k - 1): 12 * k] = out[k][4]
        return g_c, H_cc, H_aa - H_ac @ np.linalg.solve(H_cc, H_ac.T)

    Xh = X.copy()
    for _ in range(8):
        N = sphere_basis(Xh)
        g_c, H_cc, _ = pieces(Xh, N)
        Xh = Xh - N @ np.linalg.solve(H_cc, g_c)
        Xh /= np.linalg.norm(Xh)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    out = {}
    for name, at in (("minimum", Xh), ("away", Xh + 1e-3 * sphere_basis(Xh)[:, 0])):
        at = at / np.linalg.norm(at)
        N = sphere_basis(at)
        # N' = N Q + Xh w^T: X' = Xh (1 + w.c) + N Q c, projectively the point of c'' = Q c / (1 + w.c)
        Ha, Hb = pieces(at, N)[2], pieces(at, N @ Q + np.outer(at, [0.3, -0.2, 0.5]))[2]
        out[name] = float(np.linalg.norm(Ha - Hb) / np.linalg.norm(Ha))
    return out


def _gauss_newton_part() -> tuple[bool, bool]:
    """t_hh - 8 Ju^T W Ju is linear in x and vanishes with t_h at x = pi(h) (symbolic h, x, W)."""
    h = sp.Matrix(sp.symbols("h0:3"))
    x = sp.Matrix(sp.symbols("x0:2"))
    w0, w1, w2 = sp.symbols("w0:3")
    W = sp.Matrix([[w0, w1], [w1, w2]])
    u = sp.Matrix([h[0] / h[2], h[1] / h[2]])
    d = u - x
    t = 4 * (d.T * W * d)[0, 0]
    t_h = sp.Matrix([t]).jacobian(h).T
    Ju = u.jacobian(h)
    rest = (sp.hessian(t, h) - 8 * Ju.T * W * Ju).applyfunc(sp.simplify)
    linear = all(is_zero(sp.diff(e, xa, xb)) for e in rest for xa in x for xb in x)
    at_zero = {x[0]: u[0], x[1]: u[1]}
    zero = is_zero(rest.subs(at_zero)) and is_zero(t_h.subs(at_zero))
    return linear, zero


def derive() -> Section:
    on = _on_constraints()
    rank_x, rank_c = _rank_of_chart()
    sym = _chart_change_symbolic()
    tri = _trifocal_plane()
    lib = _chart_change_library()
    gn_linear, gn_zero = _gauss_newton_part()
    text = __doc__.split("\n\n", 1)[1].split("References:")[0].strip()
    checks = (
        check("4.4 (chart)", "for 3 views with generic rotations and translations, the projections "
              "x~_k = pi([A_k | b_k] X) of a symbolic X satisfy x~_j^T E_jk x~_k = 0 for the pairs (1,2), (2,3) "
              "with E of (4.2) and (1,3) with E of (5.14), identically", on),
        check("4.4 (chart)", "exact rationals, 3 views: the 6 x 4 Jacobian of the image-plane points "
              "pi(P_k X) in X has rank 3 with X in its kernel, and the 6 x 3 Jacobian in the chart "
              "c (X = Xh + N c, N a basis of Xh's complement) has rank 3", rank_x and rank_c),
        check("chart change", "at a stationary c the reduced Hessian H_aa - H_ac H_cc^-1 H_ca and the gradient "
              "g_a are unchanged by a chart change c = T c' + (quadratic in c') (generic symbols, 2 + 2 "
              "unknowns)", sym),
        check("chart change", "library kernel reprojection_chart_4_3 (4 views): bases N and N Q + Xh w^T give the same "
              f"reduced Hessian at the polished minimum (relative difference {bound_text(lib['minimum'], 1e-9)}) "
              f"and a different one 1e-3 away from it ({'above' if lib['away'] > 1e-6 else 'below'} 1e-6)",
              lib["minimum"] < 1e-9 and lib["away"] > 1e-6, "symbolic+numeric"),
    )
    checks += (
        check("4.4 (sufficiency)", "exact rationals, 3 views: for a point on the plane of the three camera "
              "centres the constraints of (4.4) are satisfied by a 1-parameter family x~_3(s) along the common "
              "epipolar line, of which only s = 0 is the projection of a 3D point (rank 4 of the stacked "
              "hat(x~_k) P_k at s = 1, rank 3 at s = 0): there (4.4)'s feasible set is larger than the chart's",
              all(tri)),
        check("Gauss-Newton model", "t = 4 d^T W d, d = pi(h) - x (symbolic h, x, symmetric W): t_hh - 8 J_pi^T W J_pi "
              "is linear in x and vanishes, with t_h, at x = pi(h): the model equals the exact Hessian at zero "
              "residual", gn_linear and gn_zero),
    )
    return Section("chart", "The chart of a fully constrained point (3D point parametrization)", text, checks)
