"""The motion manifold of Section 5: scale invariance (5.2), metric and basis (5.5)-(5.7),
geodesics (5.8)-(5.9) and the derivatives of E_{j,j+1} along them (5.15).

References: paper eq. 5.1-5.9, 5.14, 5.15.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from nec_casadi.derivations.common import (
    Erratum,
    Section,
    bound_text,
    check,
    generic_rotation,
    hat,
    image_point,
    is_zero,
    mat3,
    vec3,
)
from nec_casadi.derivations.two_view import printed_4_17

TOL = 1e-12


def _scale_invariance() -> tuple[bool, bool]:
    """m = 2 closed form, and E_{13}(lambda P) = lambda E_{13}(P) for generic rotations (m = 3)."""
    lam = sp.Symbol("lambda", nonzero=True, real=True)
    R, p = generic_rotation("r"), vec3("p")
    x1, x2 = image_point("x1"), image_point("x2")
    f = lambda s: printed_4_17(R.T * hat(s * p), x1, x2, x1, x2)  # noqa: E731
    ok2 = is_zero(f(lam) - f(1))
    R2, p2 = generic_rotation("s"), vec3("t")
    E13 = lambda s: (R2 * R).T * hat(R2 * (s * p) + s * p2)  # noqa: E731
    ok3 = is_zero(E13(lam) - lam * E13(1))
    return ok2, ok3


def _scale_numeric() -> float:
    from nec_casadi.objective.functions import motion_jets_5_10, normalized_epipolar_4_18
    from nec_casadi.solvers.manifold import MotionManifold, sphere_basis

    rng = np.random.default_rng(52)
    worst = 0.0
    for m in (3, 4):
        M = MotionManifold(m)
        pt = M.random_point(rng)
        R = np.hstack(list(pt.rotations))
        P = pt.stacked_translation
        x = np.concatenate([np.r_[rng.normal(size=2), 1.0] for _ in range(m)])
        Dv = np.tile(np.diag([1.0, 1.0, 0.0]).reshape(-1), m)
        w = np.ones(2 * m - 3)
        f = normalized_epipolar_4_18(m)
        vals = []
        for s in (1.0, -2.5):
            e, _ = motion_jets_5_10(m)(R, s * P, sphere_basis(P))
            vals.append(float(f(x, Dv, e, w)))
        worst = max(worst, abs(vals[1] - vals[0]) / abs(vals[0]))
    return worst


def _metric_is_stiefel() -> bool:
    """omega^T omega = tr(X^T (I - R R^T / 2) X) for X = R hat(omega) (canonical Stiefel metric)."""
    R, w = generic_rotation("r"), vec3("w")
    X = R * hat(w)
    return is_zero((w.T * w)[0] - (X.T * (sp.eye(3) - R * R.T / 2) * X).trace())


def _basis_numeric() -> float:
    from nec_casadi.data.motion import Motion  # noqa: F401  (documents the convention)
    from nec_casadi.solvers.manifold import sphere_basis

    rng = np.random.default_rng(55)
    worst = 0.0
    for m in (2, 3, 4, 5):
        P = rng.normal(size=3 * m - 3)
        P /= np.linalg.norm(P)
        V = sphere_basis(P)
        worst = max(worst, np.max(np.abs(V.T @ V - np.eye(3 * m - 4))), np.max(np.abs(V.T @ P)))
        # (5.6): Phi(R e_j^, R e_k^) = tr((R e_j^)^T (I - R R^T/2) R e_k^) = delta_jk
        from nec_casadi.geometry import hat as nhat
        from nec_casadi.geometry import so3_exp

        Rm = so3_exp(rng.normal(size=3))
        Phi = np.array([[np.trace((Rm @ nhat(a)).T @ (Rm @ nhat(b))) / 2 for b in np.eye(3)] for a in np.eye(3)])
        worst = max(worst, np.max(np.abs(Phi - np.eye(3))))
    return worst


def _rodrigues(w, t):
    th = sp.sqrt((w.T * w)[0])
    W = hat(w)
    return sp.eye(3) + sp.sin(th * t) / th * W + (1 - sp.cos(th * t)) / th**2 * W * W


def _trig_zero(e, th, t) -> bool:
    """e == 0 identically, using sin^2 + cos^2 = 1 (exact polynomial remainder)."""
    S, C = sp.symbols("S C")
    e = sp.together(sp.expand(e.subs({sp.sin(th * t): S, sp.cos(th * t): C})))
    num, _ = sp.fraction(e)
    return sp.rem(sp.expand(num), S**2 + C**2 - 1, S) == 0


def _geodesics() -> dict:
    t = sp.Symbol("t", real=True)
    w = vec3("w")
    R = generic_rotation("r")
    Rt = R * _rodrigues(w, t)
    W = hat(w)
    out = {}
    # R(t) stays on SO(3): exp(t W)^T exp(t W) = I
    ex = _rodrigues(w, t)
    th = sp.sqrt((w.T * w)[0])
    out["so3"] = all(_trig_zero(e, th, t) for e in (ex.T * ex - sp.eye(3)))
    out["so3_tangent"] = is_zero(sp.diff(Rt, t).subs(t, 0) - R * W)
    # geodesic: the acceleration R''(t) = R(t) W^2 is normal (R(t) times a symmetric matrix)
    acc = sp.diff(ex, t, 2) - ex * W * W
    out["so3_geodesic"] = all(_trig_zero(e, th, t) for e in acc) and is_zero(W * W - (W * W).T)
    # the sphere: P(t) = P cos(sigma t) + U sin(sigma t), P^T P = U^T U = 1, P^T U = 0
    pp, uu, pu, sg = sp.symbols("PtP UtU PtU sigma", real=True)
    norm2 = pp * sp.cos(sg * t) ** 2 + 2 * pu * sp.cos(sg * t) * sp.sin(sg * t) + uu * sp.sin(sg * t) ** 2
    out["sphere"] = sp.simplify(norm2.subs({pp: 1, uu: 1, pu: 0}) - 1) == 0
    P, U = sp.Matrix(sp.symbols("P1:7", real=True)), sp.Matrix(sp.symbols("U1:7", real=True))
    Pt = P * sp.cos(sg * t) + U * sp.sin(sg * t)
    out["sphere_tangent"] = is_zero(sp.diff(Pt, t).subs(t, 0) - sg * U)
    out["sphere_geodesic"] = is_zero(sp.diff(Pt, t, 2) + sg**2 * Pt)
    return out


def _e_derivatives() -> dict:
    """d/dt and d^2/dt^2 of E_{12}(t) = (R exp(t w^))^T hat(p(t)) at t = 0, p(t) the first block of (5.9)."""
    t = sp.Symbol("t", real=True)
    w = vec3("w")
    R = mat3("r")  # the identities hold for any matrix R, in particular every rotation
    p, X1, X2 = vec3("p"), vec3("X"), vec3("Y")  # P = (p, q), X_P = (X1, X2) for m = 3
    res = {}
    for m in (2, 3):
        s2 = (X1.T * X1)[0] + ((X2.T * X2)[0] if m == 3 else 0)
        sg = sp.sqrt(s2)
        pt = p * sp.cos(sg * t) + X1 / sg * sp.sin(sg * t)  # first block of (5.9), U = X_P / sigma
        Et = (R * _rodrigues(w, t)).T * hat(pt)
        dE = sp.diff(Et, t).subs(t, 0)
        d2E = sp.diff(Et, t, 2).subs(t, 0)
        W, Ph, Xh = hat(w), hat(p), hat(X1)
        printed_d = W.T * R.T * Ph + R.T * Xh
        printed_h = W * W * R.T * Ph + 2 * W.T * R.T * Xh - (X1.T * X1)[0] * R.T * Ph
        corrected_h = W * W * R.T * Ph + 2 * W.T * R.T * Xh - s2 * R.T * Ph
        res[m] = {
            "dE": is_zero(dE - printed_d),
            "printed_hess": is_zero(d2E - printed_h),
            "corrected_hess": is_zero(d2E - corrected_h),
            "printed_minus_true": is_zero(printed_h - d2E - (s2 - (X1.T * X1)[0]) * R.T * Ph),
        }
    W = hat(vec3("w"))
    R = generic_rotation("r")
    res["transpose"] = is_zero(W.T * R.T - (R * W).T) and is_zero((W * W).T - W * W)
    return res


def derive() -> Section:
    ok_s2, ok_s3 = _scale_invariance()
    s_num = _scale_numeric()
    ok_metric = _metric_is_stiefel()
    b_num = _basis_numeric()
    geo = _geodesics()
    der = _e_derivatives()
    checks = (
        check("5.2", "F_n(R, lambda P) = F_n(R, P), lambda != 0: m = 2 closed form (generic rotation); for m = 3, "
              "E_13(lambda P) = lambda E_13(P), so b scales by lambda and G by lambda^2; numeric m = 3, 4 "
              "with nec_casadi (lambda = -2.5)", ok_s2 and ok_s3 and s_num < TOL, "symbolic+numeric",
              {"library_max_relative_difference": bound_text(s_num, TOL)}),
        check("5.5", "the metric (5.5) is the canonical Stiefel metric tr(X^T (I - R R^T/2) X) = omega^T omega "
              "on SO(3) (generic rotation)", ok_metric),
        check("5.6/5.7", "the basis (5.6)-(5.7) is orthonormal in (5.5): Phi(R e_j^, R e_k^) = delta_jk; "
              "nec_casadi.solvers.manifold.sphere_basis gives V^T V = I, V^T P = 0 (m = 2..5)", b_num < TOL,
              "symbolic+numeric", {"max_abs_deviation": bound_text(b_num, TOL)}),
        check("5.8", "R exp(t w^) stays on SO(3), has tangent R w^ at t = 0 and normal acceleration "
              "R(t) w^2 (a geodesic)", geo["so3"] and geo["so3_tangent"] and geo["so3_geodesic"]),
        check("5.9", "P cos(sigma t) + U sin(sigma t) stays on the unit sphere, has tangent sigma U = X_P at "
              "t = 0 and acceleration -sigma^2 P(t) (a great circle)",
              geo["sphere"] and geo["sphere_tangent"] and geo["sphere_geodesic"]),
        check("5.15", "dE_{j,j+1}(X) = w^T R^T p^ + R^T X_{j+1,j}^ as printed (m = 2, 3, any matrix R, so every rotation); "
              "w^T R^T = (R w^)^T", der[2]["dE"] and der[3]["dE"] and der["transpose"]),
        check("5.15", "Hess E_{j,j+1}(X, X) as printed holds for m = 2; (w^2)^T = w^2, so w^2 R^T needs no "
              "transpose", der[2]["printed_hess"] and der["transpose"]),
        check("5.15", "Hess E_{j,j+1}(X, X) for m >= 3: the last term is -||X_P||^2 R^T p^ (the whole stacked "
              "tangent), the printed -X_{j+1,j}^T X_{j+1,j} R^T p^ differs by -(||X_P||^2 - ||X_{j+1,j}||^2) "
              "R^T p^ (m = 3, errata)",
              der[3]["corrected_hess"] and der[3]["printed_minus_true"] and not der[3]["printed_hess"]),
    )
    text = """\
**Scale (5.2).** $E_{jk}$ is linear in $\\mathcal P$ (compositions $p_{j+2,j} = R_2 p_1 + p_2$ are linear),
so $b = (E\\cdot X)^T x$ scales by $\\lambda$ and $G$ by $\\lambda^2$: $b^T G^{-1} b$ is invariant.

**Metric and basis (5.5)-(5.7).** On $SO(3)$ the canonical Stiefel metric
$\\operatorname{tr}(X^T(I - \\tfrac12 R R^T)X)$ of $X = R\\hat\\omega$ is $\\omega^T\\omega$, so (5.5) is that metric and
$R\\hat e_j$ are orthonormal; on the sphere $P^T X_P = 0$ and the metric is Euclidean.

**Geodesics (5.8)-(5.9).** With Rodrigues' formula SymPy checks $e^{t\\hat\\omega}$ orthogonal, the tangent
$R\\hat\\omega$ at $t = 0$ and the acceleration $R(t)\\hat\\omega^2$ ($R(t)$ times a symmetric matrix: normal to
$SO(3)$); on the sphere $\\|\\mathcal P(t)\\| = 1$, $\\mathcal P'(0) = \\sigma U = X_{\\mathcal P}$,
$\\mathcal P'' = -\\sigma^2 \\mathcal P$.

**Derivatives of $E_{j,j+1}$ (5.15).** Differentiating
$E_{j,j+1}(t) = (R e^{t\\hat\\omega})^T \\widehat{p(t)}$, $p(t)$ the $j$-th block of (5.9):
$$dE_{j,j+1}(X) = \\hat\\omega^T R^T \\hat p + R^T \\hat X_{j+1,j},\\qquad
\\operatorname{Hess}E_{j,j+1}(X,X) = \\hat\\omega^2 R^T \\hat p + 2\\hat\\omega^T R^T \\hat X_{j+1,j}
- \\|X_{\\mathcal P}\\|^2 R^T \\hat p .$$
The printed $\\hat\\omega^T R^T\\hat p$ is $(R\\hat\\omega)^T \\hat p$ and $\\hat\\omega^2$ is symmetric, so both are right;
but the last printed term uses $X_{j+1,j}^T X_{j+1,j}$ where the geodesic (5.9) gives
$\\sigma^2 = \\|X_{\\mathcal P}\\|^2 = \\sum_i \\|X_{i+1,i}\\|^2$ (each block of $\\mathcal P(t)$ is
$p\\cos\\sigma t + \\dots$).  They agree only for $m = 2$ (errata).
"""
    errata = (
        Erratum(
            "5.15",
            "Hess E_{j,j+1}(X, X) = w^2 R^T p^ + 2 w^T R^T X_{j+1,j}^ - X_{j+1,j}^T X_{j+1,j} R^T p^",
            "Hess E_{j,j+1}(X, X) = w^2 R^T p^ + 2 w^T R^T X_{j+1,j}^ - ||X_P||^2 R^T p^, "
            "||X_P||^2 = sum_i X_{i+1,i}^T X_{i+1,i}",
            "Along the great circle (5.9) every block of P(t) has second derivative -sigma^2 p_{i+1,i} with "
            "sigma = ||X_P|| the norm of the whole stacked tangent; the printed form is correct only for m = 2. "
            "The terms w^T R^T p^ (= (R w^)^T p^) and w^2 R^T (w^2 symmetric) are correct as printed.",
            "nec_casadi.objective.functions.geodesic_point uses P (1 - |xi|^2/2) + xi with the total |xi|^2 "
            "(motion_jets_5_10, curvature_5_15).",
        ),
    )
    return Section("manifold", "The motion manifold and the derivatives of E (Section 5)", text, checks, errata)
