"""The per-view pixel noise metric: D (4.9) generalized to isotropic noise in pixels.

With x = K^-1 x_im (2.7) and isotropic noise on the pixel coordinates, the
reprojection error in pixels is sum_j dx_j^T M_j dx_j, M_j = diag(K2^T K2, 0)
(K2 the upper-left 2x2 of K_j).  Repeating (4.6)-(4.15) with M_j replaces the
blocks of D by D_j = diag(K2^-1 K2^-T, 0), the covariance that unit pixel noise
induces on calibrated coordinates; for K = f I (plus principal point) D_j = D / f^2.
For m = 2 the resulting F_n is 4 times the Sampson error in pixels of
F = K1^-T E K2^-1.

References: paper eq. 2.7, 4.6-4.15, 4.17; nec_casadi.data.tracks.noise_metric.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from nec_casadi.derivations.common import E3, Section, bound_text, check, is_zero, latex, mat3

TOL = 1e-12


def camera(name: str = "") -> sp.Matrix:
    """A generic K of the form (2.7); ``name`` distinguishes the cameras of different views."""
    kx, s, tx, ky, ty = sp.symbols(f"k_x{name} s{name} t_x{name} k_y{name} t_y{name}", real=True)
    return sp.Matrix([[kx, s, tx], [0, ky, ty], [0, 0, 1]])


def pixel_D(K: sp.Matrix) -> sp.Matrix:
    K2i = K[:2, :2].inv()
    return sp.diag(K2i * K2i.T, 0)


def _symbolic() -> dict:
    K = camera()
    du, dv = sp.symbols("du dv", real=True)
    dxim = sp.Matrix([du, dv, 0])
    Dk = pixel_D(K)
    Kinv = K.inv()
    res = {}
    dx = Kinv * dxim
    res["perturbation"] = is_zero(dx[2]) and is_zero(sp.Matrix(dx[:2]) - K[:2, :2].inv() * sp.Matrix([du, dv]))
    res["covariance"] = is_zero(Kinv * sp.diag(1, 1, 0) * Kinv.T - Dk)
    M = sp.diag(K[:2, :2].T * K[:2, :2], 0)
    d = sp.Matrix([*sp.symbols("d1 d2", real=True), 0])
    res["pixel_error"] = is_zero(((K * d).T * (K * d))[0] - (d.T * M * d)[0])
    res["projection"] = is_zero(Dk * M * Dk - Dk) and is_zero(Dk * M * d - d) and is_zero(Dk * E3)
    f, cx, cy = sp.symbols("f c_x c_y", positive=True)
    Kf = sp.Matrix([[f, 0, cx], [0, f, cy], [0, 0, 1]])
    res["reduces"] = is_zero(pixel_D(Kf) - sp.diag(1, 1, 0) / f**2)
    # m = 2 against the Sampson error of F = K1^-T E K2^-1 on pixel points
    K1, K2 = camera("1"), camera("2")
    E = mat3("e")
    u1 = sp.Matrix([*sp.symbols("u1 v1", real=True), 1])
    u2 = sp.Matrix([*sp.symbols("u2 v2", real=True), 1])
    x1, x2 = K1.inv() * u1, K2.inv() * u2
    F = K1.inv().T * E * K2.inv()
    num_ok = is_zero((u1.T * F * u2)[0] - (x1.T * E * x2)[0])
    a, b = F * u2, F.T * u1
    den_s = a[0] ** 2 + a[1] ** 2 + b[0] ** 2 + b[1] ** 2
    den_n = ((E * x2).T * pixel_D(K1) * (E * x2))[0] + ((E.T * x1).T * pixel_D(K2) * (E.T * x1))[0]
    res["sampson"] = num_ok and is_zero(den_s - den_n)
    return res


def _library() -> tuple[float, float]:
    """nec_casadi.data.tracks.noise_metric vs diag(K2^-1 K2^-T, 0); library F_n (m = 2, pixel) vs 4 Sampson."""
    from nec_casadi.data.tracks import noise_metric
    from nec_casadi.geometry import essential, so3_exp
    from nec_casadi.objective.constraints import grammians

    rng = np.random.default_rng(77)
    Ks = np.array([[[300 + 50 * rng.random(), 3 * rng.random(), 250], [0, 280 + 40 * rng.random(), 240],
                    [0, 0, 1]] for _ in range(2)])
    D = noise_metric(Ks, 2, "pixel")
    worst_d = 0.0
    for j in range(2):
        Ds = np.array(pixel_D(sp.Matrix(Ks[j].tolist())).evalf(), dtype=float)
        worst_d = max(worst_d, np.max(np.abs(D[j] - Ds)) / np.max(np.abs(Ds)))
    R, p = so3_exp(rng.normal(size=3) * 0.3), rng.normal(size=3)
    E = essential(R, p)
    F = np.linalg.inv(Ks[0]).T @ E @ np.linalg.inv(Ks[1])
    u = np.concatenate([rng.uniform(0, 500, size=(5, 2, 2)), np.ones((5, 2, 1))], axis=2)
    x = np.einsum("jab,ijb->ija", np.linalg.inv(Ks), u)
    b, G = grammians(x, [E], D, [(0, 1)])
    fn = b[:, 0] ** 2 / G[:, 0, 0]
    a, c = u[:, 1] @ F.T, u[:, 0] @ F
    samp = np.einsum("ia,ab,ib->i", u[:, 0], F, u[:, 1]) ** 2 / (a[:, 0] ** 2 + a[:, 1] ** 2 + c[:, 0] ** 2
                                                                  + c[:, 1] ** 2)
    return worst_d, float(np.max(np.abs(fn - 4 * samp) / (4 * samp)))


def derive() -> Section:
    r = _symbolic()
    wd, ws = _library()
    K = camera()
    checks = (
        check("2.7/4.9", "pixel noise (du, dv, 0) maps to dx = (K2^-1 (du, dv), 0): zero third coordinate; "
              "its covariance is diag(K2^-1 K2^-T, 0) (generic K of 2.7)", r["perturbation"] and r["covariance"]),
        check("4.6-4.15", "||K dx||^2 = dx^T M dx with M = diag(K2^T K2, 0); D_K = diag(K2^-1 K2^-T, 0) "
              "satisfies D_K M D_K = D_K, D_K M dx = dx and D_K e3 = 0, so (4.7)-(4.15) hold with D_K in place "
              "of D and the pixel reprojection error", r["pixel_error"] and r["projection"]),
        check("4.9", "K = [[f, 0, cx], [0, f, cy], [0, 0, 1]] gives D_K = D / f^2, so F_n(pixel) = f^2 F_n",
              r["reduces"]),
        check("4.17", "m = 2 with per-view K1, K2 (generic): the pixel-metric F_n = 4 (u1^T F u2)^2 / "
              "((F u2)_1^2 + (F u2)_2^2 + (F^T u1)_1^2 + (F^T u1)_2^2), F = K1^-T E K2^-1 (Sampson in pixels)",
              r["sampson"]),
        check("4.9", "nec_casadi.data.tracks.noise_metric('pixel') equals diag(K2^-1 K2^-T, 0), and the library's "
              "m = 2 pixel-metric F_n equals 4 x the Sampson error in pixels (random K with skew)",
              wd < TOL and ws < 1e-10, "symbolic+numeric",
              {"noise_metric_max_relative_difference": bound_text(wd, TOL),
               "sampson_max_relative_difference": bound_text(ws, 1e-10)}),
    )
    text = f"""\
With $x = K^{{-1}} x_{{im}}$ and $K = {latex(K)}$ (2.7), a pixel perturbation $(\\delta u, \\delta v, 0)$ becomes
$\\delta x = (K_2^{{-1}}(\\delta u, \\delta v), 0)$, $K_2$ the upper-left $2\\times 2$ block.  The reprojection error
in pixels is $\\sum_j \\Delta x_j^T M_j \\Delta x_j$ with $M_j = \\mathrm{{diag}}(K_2^T K_2, 0)$.  The stationarity
condition (4.6) becomes $2 M_j(\\tilde x_j - x_j) + \\dots + \\beta_j e_3 = 0$; multiplying by
$$D_j = \\mathrm{{diag}}(K_{{2}}^{{-1}} K_{{2}}^{{-T}}, 0) = {latex(pixel_D(K))}$$
(the covariance of $\\delta x$ for unit pixel noise) removes $\\beta_j$ because $D_j e_3 = 0$ and gives
$2\\Delta x = D\\,(E\\cdot\\tilde X)\\alpha$ with $D = \\mathrm{{diag}}(D_1, \\dots, D_m)$; since
$D_j M_j D_j = D_j$, (4.14)-(4.15) and hence (4.18) hold verbatim with this $D$.  For $K = fI$ plus a principal
point, $D_j = \\mathrm{{diag}}(1,1,0)/f^2$ and $F_n^{{pixel}} = f^2 F_n$.  For $m = 2$,
$$F_n^{{pixel}} = \\frac{{4\\,(u_1^T F u_2)^2}}{{(F u_2)_1^2 + (F u_2)_2^2 + (F^T u_1)_1^2 + (F^T u_1)_2^2}},\\qquad
F = K_1^{{-T}} E_{{12}} K_2^{{-1}},$$
four times the Sampson error in pixels (symbolic, generic $K_1 \\ne K_2$ and $E$).
"""
    return Section("pixel_metric", "The per-view pixel noise metric", text, checks)
