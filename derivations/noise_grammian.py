"""Issue 13 item 2: the Grammian rule grounded in the noise.

The columns of E.X (4.14) are the gradients of the constraints c_l = x_j^T E_l x_k in the
image points.  They are computed from noisy points and an estimated motion, so each has a
noise of its own; a gradient within k standard deviations of that noise carries no
information (a point at an epipole, Comment 1).  Checked here:

1. the column of pair (j, k) is E x_k in view j and E^T x_j in view k (symbolic derivative);
2. E c_l^2 = sigma^2 G_ll to first order (noise of covariance sigma^2 D), so the median of
   c_l^2 / G_ll over points and constraints estimates sigma^2 (chi^2_1 median 0.4549);
3. the noise of x moves gradient l by E|dA_l|_D^2 = sigma^2 u_l, u_l = 2 tr(D_j E D_k E^T);
4. a motion error d (covariance C, the motion's 8 sigma^2 H^-1) moves it by
   tr(C Y^T D_j Y) + tr(C Z^T D_k Z), Y_a = E_a x_k, Z_a = E_a^T x_j (E_a = dE / d delta_a);
5. the library's gradient_noise equals (3) on an exact rational case.

The rule (nec_casadi.objective.constraints): constraint l of a point is not informative when
G_ll < k^2 (sigma^2 u_l + the epipole term), k = 3.

References: paper eq. 4.9, 4.14, 4.16, Comment 1; issue 13 item 2.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from nec_casadi.derivations.common import ExactRNG, Section, check, is_zero, vec3


def _sym3(name: str) -> sp.Matrix:
    a, b, c, d, e, f = sp.symbols(f"{name}11 {name}12 {name}13 {name}22 {name}23 {name}33", real=True)
    return sp.Matrix([[a, b, c], [b, d, e], [c, e, f]])


def _lower(name: str) -> sp.Matrix:
    a, b, c, d, e, f = sp.symbols(f"{name}11 {name}21 {name}22 {name}31 {name}32 {name}33", real=True)
    return sp.Matrix([[a, 0, 0], [b, c, 0], [d, e, f]])


def _expect_quadratic(expr, z) -> sp.Expr:
    """E[expr] for z ~ N(0, I), expr a quadratic form in z: the sum of its z_i^2 coefficients."""
    poly = sp.Poly(sp.expand(expr), *z)
    return sum(poly.coeff_monomial(zi**2) for zi in z)


def derive() -> Section:
    E = sp.Matrix(3, 3, sp.symbols("e1:10", real=True))
    xj, xk = vec3("xj"), vec3("xk")
    c = (xj.T * E * xk)[0]
    ok1 = is_zero(sp.Matrix([sp.diff(c, v) for v in xj]) - E * xk) and \
        is_zero(sp.Matrix([sp.diff(c, v) for v in xk]) - E.T * xj)

    # noise dx_j = sigma Lj z_j, dx_k = sigma Lk z_k with D = L L^T
    sigma = sp.symbols("sigma", positive=True)
    Lj, Lk = _lower("lj"), _lower("lk")
    Dj, Dk = Lj * Lj.T, Lk * Lk.T
    zj, zk = vec3("zj"), vec3("zk")
    z = list(zj) + list(zk)
    dxj, dxk = sigma * Lj * zj, sigma * Lk * zk
    aj, ak = E * xk, E.T * xj
    dc = (aj.T * dxj + ak.T * dxk)[0]  # first-order change of c
    G_ll = (aj.T * Dj * aj + ak.T * Dk * ak)[0]
    ok2 = is_zero(_expect_quadratic(dc**2, z) - sigma**2 * G_ll)
    daj, dak = E * dxk, E.T * dxj  # the gradient's own noise
    size = (daj.T * Dj * daj + dak.T * Dk * dak)[0]
    u = 2 * (Dj * E * Dk * E.T).trace()
    ok3 = is_zero(_expect_quadratic(size, z) - sigma**2 * u)

    # motion error delta (2 directions here; the algebra is the same for 6m - 7) with covariance C = B B^T
    B = sp.Matrix(2, 2, sp.symbols("b1:5", real=True))
    w = sp.Matrix(sp.symbols("w1:3", real=True))
    Ea = [sp.Matrix(3, 3, sp.symbols(f"f{a}_1:10", real=True)) for a in range(2)]
    d = B * w
    dE = Ea[0] * d[0] + Ea[1] * d[1]
    Dj0, Dk0 = _sym3("dj"), _sym3("dk")
    size_m = ((dE * xk).T * Dj0 * (dE * xk) + (dE.T * xj).T * Dk0 * (dE.T * xj))[0]
    C = B * B.T
    Y = sp.Matrix.hstack(*[Ea[a] * xk for a in range(2)])
    Z = sp.Matrix.hstack(*[Ea[a].T * xj for a in range(2)])
    formula = (C * Y.T * Dj0 * Y).trace() + (C * Z.T * Dk0 * Z).trace()
    ok4 = is_zero(_expect_quadratic(size_m, list(w)) - formula)

    # the library on an exact rational case
    from nec_casadi.objective.epipolar_noise import gradient_noise

    rng = ExactRNG(13)
    En = sp.Matrix(3, 3, [rng.rational(-5, 5) for _ in range(9)])
    Ln = [sp.Matrix([[rng.rational(1, 4), 0, 0], [rng.rational(-1, 1), rng.rational(1, 4), 0], [0, 0, 0]])
          for _ in range(2)]
    Dn = [L * L.T for L in Ln]
    want = float(2 * (Dn[0] * En * Dn[1] * En.T).trace())
    got = float(gradient_noise([np.array(En, float)], np.array([np.array(Dd, float) for Dd in Dn]), [(0, 1)])[0])
    err = abs(got - want) / abs(want)
    checks = (
        check("4.14", "column l of E.X: E x_k in view j, E^T x_j in view k (d c_l / d x)", ok1),
        check("4.16", "E c_l^2 = sigma^2 G_ll to first order (noise covariance sigma^2 D)", ok2),
        check("4.14", "noise of gradient l: E|dA_l|_D^2 = 2 sigma^2 tr(D_j E D_k E^T)", ok3),
        check("4.14", "epipole uncertainty: E|dE x_k|_Dj^2 + E|dE^T x_j|_Dk^2 = tr(C Y^T D_j Y) + tr(C Z^T D_k Z)",
              ok4),
        check("4.14", "nec_casadi.objective.constraints.gradient_noise = 2 tr(D_j E D_k E^T) (exact case)",
              err < 1e-12, "symbolic+numeric", err),
    )
    text = """\
The columns of $E.X$ in (4.14) are the gradients of the constraints $c_l = x_j^T E_l x_k$ in the image
points: $E_l x_k$ in view $j$ and $E_l^T x_j$ in view $k$.  Computed from noisy points and an estimated
motion they carry noise of their own.  With noise of covariance $\\sigma^2 D$, to first order
$\\mathrm{E}\\,c_l^2 = \\sigma^2 G_{ll}$ (so the median of $c_l^2/G_{ll}$ over points and constraints,
divided by 0.4549, the median of $\\chi^2_1$, estimates $\\sigma^2$, robustly to outliers and to
nearly singular $G$), and the gradient itself moves by
$\\mathrm{E}|\\delta A_l|_D^2 = \\sigma^2 u_l$, $u_l = 2\\,\\mathrm{tr}(D_j E_l D_k E_l^T)$.  The estimated
epipoles move too: with motion covariance $C$ (at an $F_n$ minimum $8\\sigma^2 H^{-1}$) the gradient moves by
$\\mathrm{tr}(C Y^T D_j Y) + \\mathrm{tr}(C Z^T D_k Z)$, $Y_a = (\\partial E_l/\\partial\\delta_a) x_k$,
$Z_a = (\\partial E_l/\\partial\\delta_a)^T x_j$.

**Rule** (`nec_casadi.objective.constraints`, the selection and `grammian_report` alike): constraint $l$ of a
point is not informative when $G_{ll} < k^2$ times its noise ($k = 3$); such a point keeps its informative
constraints (a reduced set, Comment 1).  The reciprocal condition of the scaled $G$ stays as the test for
*dependent* constraints (a point in the plane of three camera centres; every point under rectilinear motion):
there the weakest combination of gradients is within the noise too, but dropping constraints for it tripled
the rotation error of XX-XX-XX at 1 px (0.51 to 1.74 deg, 8 seeds), so it is not a reason to drop them.
When the noise rule flags most points the whole configuration is degenerate (pure rotation, a tiny baseline;
`nec_casadi.diagnostics.degeneracy`) and the per-point rule is not applied.  The rule is applied at the start
and once more at the converged estimate with its covariance (re-solving from there when the masks change),
never inside Newton, so $F_n$ stays smooth in each solve.
"""
    return Section("noise_grammian", "A Grammian rule grounded in the noise (issue 13 item 2)", text, checks)


__all__ = ["derive"]
