"""Stationarity of the Lagrangian (4.5)-(4.7) and the matrix form (4.9), (4.12)-(4.13).

For m = 3 and m = 4 views with generic 3x3 matrices E_jk (the identities do not
need the essential structure), generic multipliers alpha, beta and free image
points x~_j, SymPy differentiates the Lagrangian (4.5) and compares with (4.6);
multiplies by hat(e3)^T hat(e3) and recovers (4.7); stacks (4.7) and recovers
(4.12) with the recursive pseudo-array multiplication (4.10)-(4.11).

References: paper eq. 4.4-4.13.
"""

from __future__ import annotations

import sympy as sp
from nec_casadi.derivations.common import (
    D_PAPER,
    E3,
    Erratum,
    Section,
    check,
    hat,
    is_zero,
    latex,
    mat3,
    vec3,
)
from nec_casadi.derivations.multiview import big_D, pairs, pseudo_array, stack


def _symbols(m: int):
    xt = [vec3(f"xt{j}_") for j in range(1, m + 1)]
    x = [vec3(f"x{j}_") for j in range(1, m + 1)]
    E = {pq: mat3(f"E{pq[0]}{pq[1]}_") for pq in pairs(m)}
    alpha = {pq: sp.Symbol(f"alpha_{pq[0]}{pq[1]}") for pq in pairs(m)}
    beta = [sp.Symbol(f"beta_{j}") for j in range(1, m + 1)]
    return xt, x, E, alpha, beta


def _lagrangian(m, xt, x, E, alpha, beta):
    """(4.5) for one point."""
    L = 0
    for j in range(1, m + 1):
        d = xt[j - 1] - x[j - 1]
        L += (d.T * d)[0] + beta[j - 1] * ((xt[j - 1].T * E3)[0] - 1)
        for k in (j + 1, j + 2):
            if k <= m and (j, k) in E:
                L += alpha[(j, k)] * (xt[j - 1].T * E[(j, k)] * xt[k - 1])[0]
    return L


def _sum_4_6(m, j, xt, E, alpha):
    """The two sums of (4.6) for view j (indices as in (4.6): k = j+1..j+2 and k = j-2..j-1)."""
    s = sp.zeros(3, 1)
    for k in (j + 1, j + 2):
        if k <= m:
            s += alpha[(j, k)] * E[(j, k)] * xt[k - 1]
    for k in (j - 2, j - 1):
        if k >= 1:
            s += alpha[(k, j)] * E[(k, j)].T * xt[k - 1]
    return s


def _check_m(m: int) -> dict:
    xt, x, E, alpha, beta = _symbols(m)
    L = _lagrangian(m, xt, x, E, alpha, beta)
    ok_46 = ok_47 = True
    rhs47 = []
    for j in range(1, m + 1):
        grad = sp.Matrix([sp.diff(L, v) for v in xt[j - 1]])
        s = _sum_4_6(m, j, xt, E, alpha)
        ok_46 &= is_zero(grad - (2 * (xt[j - 1] - x[j - 1]) + s + beta[j - 1] * E3))
        # (4.7): D grad with third coordinates equal to 1 (the last constraint of 4.4)
        on_plane = {xt[j - 1][2]: 1, x[j - 1][2]: 1}
        Dg = (D_PAPER * grad).subs(on_plane)
        ok_47 &= is_zero(Dg - (-(2 * (x[j - 1] - xt[j - 1])) + D_PAPER * s).subs(on_plane))
        rhs47.append(D_PAPER * s)
    A = pseudo_array(E, xt, m)
    avec = sp.Matrix([alpha[pq] for pq in pairs(m)])
    ok_412 = is_zero(stack(rhs47) - big_D(m) * A * avec)
    c = sp.Matrix([(xt[j - 1].T * E[(j, k)] * xt[k - 1])[0] for j, k in pairs(m)])
    ok_413 = is_zero((stack(xt).T * A).T - 2 * c)
    return {"4.6": ok_46, "4.7": ok_47, "4.12": ok_412, "4.13": ok_413}


def derive() -> Section:
    D = D_PAPER
    ok_D = is_zero(hat(E3).T * hat(E3) - sp.diag(1, 1, 0))
    ok_proj = is_zero(D * D - D) and is_zero(D * E3) and is_zero(D - D.T)
    dx = sp.Matrix([*sp.symbols("dx dy", real=True), 0])
    ok_dx = is_zero(D * dx - dx)
    res = {m: _check_m(m) for m in (3, 4)}
    ms = "m = 3 and m = 4"
    checks = (
        check("4.9", "hat(e3)^T hat(e3) = diag(1, 1, 0)", ok_D),
        check("4.9/4.13", "D is a symmetric projection: D^2 = D, D e3 = 0", ok_proj),
        check("4.13", "D dx = dx for every dx with zero third coordinate (x~ and x on the plane z = 1)",
              ok_dx),
        check("4.5/4.6", f"the gradient of the Lagrangian (4.5) in x~_j is (4.6) ({ms}, generic E_jk)",
              all(r["4.6"] for r in res.values())),
        check("4.7", f"multiplying (4.6) by hat(e3)^T hat(e3) eliminates beta_j and gives (4.7) ({ms})",
              all(r["4.7"] for r in res.values())),
        check("4.10-4.12", f"stacking (4.7) over j gives 2 dx = D (E.X~) alpha with the recursive E.X~ of "
              f"(4.10)-(4.11), multipliers ordered as (4.8) ({ms})", all(r["4.12"] for r in res.values())),
        check("4.13", f"x~^T (E.X~) = 2 (x~_j^T E_jk x~_k) over the pairs of (4.4) ({ms})",
              all(r["4.13"] for r in res.values())),
    )
    text = f"""\
Per point, the Lagrangian (4.5) is
$\\sum_j \\|\\tilde x_j - x_j\\|^2 + \\sum_{{(j,k)}} \\alpha_{{jk}} \\tilde x_j^T E_{{jk}} \\tilde x_k
+ \\sum_j \\beta_j (\\tilde x_j^T e_3 - 1)$ over the pairs of (4.4).
SymPy differentiates it in $\\tilde x_j$ (free 3-vectors, generic $3\\times 3$ matrices $E_{{jk}}$)
for {ms} and obtains exactly (4.6):
$$2(\\tilde x_j - x_j) + \\sum_{{k=j+1}}^{{j+2}} \\alpha_{{jk}} E_{{jk}} \\tilde x_k 1_{{k\\le m}}
+ \\sum_{{k=j-2}}^{{j-1}} \\alpha_{{kj}} E_{{kj}}^T \\tilde x_k 1_{{k \\ge 1}} + \\beta_j e_3 = 0.$$
With $\\hat e_3^T \\hat e_3 = {latex(D)}$, a symmetric projection with $D e_3 = 0$ and
$D\\,\\Delta x_j = \\Delta x_j$ when both points lie on $z = 1$, the product with $D$ removes
$\\beta_j$ and gives (4.7); stacking the views gives (4.12), $2\\Delta x = D\\,(E\\cdot\\tilde X)\\,\\alpha$,
where $E\\cdot\\tilde X$ is built by the recursion (4.10)-(4.11) and the multipliers are ordered as in (4.8):
$(1,2), (1,3), (2,3), (2,4), (3,4), \\dots$  Finally $\\tilde x^T (E\\cdot\\tilde X)$ is twice the vector of
the epipolar constraints (4.13): each column of $E\\cdot \\tilde X$ contributes
$\\tilde x_j^T E_{{jk}} \\tilde x_k + \\tilde x_k^T E_{{jk}}^T \\tilde x_j$.
"""
    errata = (
        Erratum(
            "4.4, 4.7",
            "(4.4): x~_i^{iT} E_{j,j+1} x~_{i+1}^i; (4.7): sums over k = i+1..j+2 and k = i-2..j-1; "
            "text after (4.6): 'to eliminate beta_i^i'",
            "(4.4): x~_j^{iT} E_{j,j+1} x~_{j+1}^i; (4.7): k = j+1..j+2 and k = j-2..j-1 (as in (4.6)); "
            "beta_j^i",
            "Index typos (view index j printed as the point index i) in the project's copy of the paper; "
            "SymPy's gradient of (4.5) has the ranges of (4.6).",
            "nec_casadi.objective.constraints.constraint_pairs uses the pairs (j, j+1), (j, j+2).",
        ),
    )
    return Section("lagrangian", "Lagrangian, stationarity and the matrix form", text, checks, errata)
