"""The multipliers alpha (4.14) and the reprojection error ||Delta x||^2 (4.15).

Symbolic for m = 2 and m = 3 (generic matrices E_jk, generic points, generic
multipliers; G a generic symmetric matrix where its inverse is needed), numeric
for m = 4 and 5 against a direct solve (KKT system) of the constrained quadratic
problem linearized at x~.

References: paper eq. 4.12-4.15.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from nec_casadi.derivations.common import Section, bound_text, check, is_zero, mat3, vec3
from nec_casadi.derivations.multiview import big_D, pairs, pseudo_array, stack

TOL = 1e-9


def _generic(m: int):
    xt = [vec3(f"xt{j}_") for j in range(1, m + 1)]
    x = [vec3(f"x{j}_") for j in range(1, m + 1)]
    E = {pq: mat3(f"E{pq[0]}{pq[1]}_") for pq in pairs(m)}
    return xt, x, E


def _symbolic(m: int) -> dict:
    xt, _, E = _generic(m)
    L = 2 * m - 3
    A = pseudo_array(E, xt, m)
    D = big_D(m)
    G = A.T * D * A
    alpha = sp.Matrix(sp.symbols(f"alpha1:{L + 1}"))
    dx = D * A * alpha / 2  # (4.12)
    X = stack(xt)
    # A~^T x = A~^T (x~ + dx) = A~^T x~ + G alpha / 2, and A~^T x~ = 2 c = 0 on the constraints
    ok_414 = is_zero(A.T * (X + dx) - A.T * X - G * alpha / 2)
    ok_norm = is_zero((dx.T * dx)[0] - (alpha.T * G * alpha)[0] / 4)
    # with alpha = 2 G^-1 b: alpha^T G alpha / 4 = b^T G^-1 b, G generic symmetric invertible
    g = sp.symbols(f"g1:{L * (L + 1) // 2 + 1}")
    it = iter(g)
    Gs = sp.zeros(L, L)
    for i in range(L):
        for j in range(i, L):
            Gs[i, j] = Gs[j, i] = next(it)
    b = sp.Matrix(sp.symbols(f"b1:{L + 1}"))
    a = 2 * Gs.inv() * b
    ok_415 = is_zero((a.T * Gs * a)[0] / 4 - (b.T * Gs.inv() * b)[0])
    return {"4.14": ok_414, "norm": ok_norm, "4.15": ok_415}


def _m2_direct() -> bool:
    """m = 2 with nothing generic left: alpha = 2 b / G substituted into ||D A alpha / 2||^2."""
    xt, x, E = _generic(2)
    A = pseudo_array(E, xt, 2)
    D = big_D(2)
    G = (A.T * D * A)[0]
    b = (A.T * stack(x))[0]
    dx = D * A * (2 * b / G) / 2
    return is_zero((dx.T * dx)[0] - b**2 / G)


def _numeric(m: int, seed: int) -> tuple[float, float, float]:
    """Max relative differences (alpha, ||dx||^2, dx) of (4.14)-(4.15) vs a KKT solve."""
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.objective.constraints import constraint_pairs, grammians
    from nec_casadi.solvers.estimate import essentials_of

    motions = "-".join(["XY", "YZ", "ZX", "XZ"][: m - 1])
    tr = simulate(SceneSpec(motions=motions, points=6, noise_px=0.0, seed=seed))
    xt = tr.calibrated()
    rng = np.random.default_rng(seed)
    noise = rng.normal(scale=1.0 / 250.0, size=xt.shape)
    noise[:, :, 2] = 0.0
    x = xt + noise
    Es = essentials_of(tr.truth)
    pl = constraint_pairs(m)
    D = np.zeros((m, 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    worst = [0.0, 0.0, 0.0]
    for i in range(xt.shape[0]):
        A = np.zeros((3 * m, len(pl)))
        for l, (j, k) in enumerate(pl):
            A[3 * j: 3 * j + 3, l] += Es[l] @ xt[i, k]
            A[3 * k: 3 * k + 3, l] += Es[l].T @ xt[i, j]
        xv = x[i].reshape(-1)
        Z = np.zeros((m, 3 * m))
        for j in range(m):
            Z[j, 3 * j + 2] = 1.0
        C = np.vstack([A.T, Z])
        r = np.concatenate([A.T @ xv, np.zeros(m)])
        n = 3 * m
        K = np.block([[2 * np.eye(n), -C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
        sol = np.linalg.solve(K, np.concatenate([np.zeros(n), r]))
        dx_kkt, lam = sol[:n], sol[n: n + len(pl)]
        _, G = grammians(xt[i: i + 1], Es, D, pl)
        alpha = 2 * np.linalg.solve(G[0], A.T @ xv)  # (4.14)
        dx = np.kron(np.eye(m), np.diag([1.0, 1.0, 0.0])) @ A @ alpha / 2  # (4.12)
        f415 = xv @ A @ np.linalg.solve(G[0], A.T @ xv)  # (4.15)
        worst[0] = max(worst[0], np.max(np.abs(alpha - lam)) / np.max(np.abs(lam)))
        worst[1] = max(worst[1], abs(f415 - dx_kkt @ dx_kkt) / (dx_kkt @ dx_kkt))
        worst[2] = max(worst[2], np.max(np.abs(dx - dx_kkt)) / np.max(np.abs(dx_kkt)))
    return tuple(worst)


def derive() -> Section:
    sym = {m: _symbolic(m) for m in (2, 3)}
    ok_m2 = _m2_direct()
    num = {m: _numeric(m, seed=10 + m) for m in (4, 5)}
    num_ok = all(max(v) < TOL for v in num.values())
    checks = (
        check("4.12/4.14", "A~^T x = G alpha / 2 when 2 dx = D (E.X~) alpha and the constraints hold, "
              "hence alpha = 2 G^-1 (E.X~)^T x (m = 2, 3, generic matrices)",
              all(s["4.14"] for s in sym.values())),
        check("4.15", "||dx||^2 = alpha^T G alpha / 4 (uses D^T D = D) and, with alpha of (4.14), "
              "= x^T (E.X~) G^-1 (E.X~)^T x (m = 2, 3, generic matrices, G generic symmetric)",
              all(s["norm"] and s["4.15"] for s in sym.values())),
        check("4.15", "m = 2 fully substituted: ||dx||^2 = b^2 / G", ok_m2),
        check("4.14/4.15", "m = 4 and 5: alpha, dx and ||dx||^2 of (4.12)-(4.15) equal the KKT solution of "
              "min ||dx||^2 s.t. (E.X~)^T dx = (E.X~)^T x, dx_z = 0 (x~ on the constraints, 1 px noise)",
              num_ok, "symbolic+numeric",
              {f"m{m}_max_relative_difference": bound_text(max(v), TOL) for m, v in num.items()}),
    )
    text = """\
With $A = E\\cdot\\tilde X$ and $G = A^T D A$: on the constraints $\\tilde x^T A = 0$ (4.13), so
$A^T x = A^T(\\tilde x + \\Delta x) = A^T D A\\,\\alpha/2 = G\\alpha/2$ by (4.12), which gives (4.14)
$\\alpha = 2 G^{-1} A^T x$; and $\\|\\Delta x\\|^2 = \\alpha^T A^T D^T D A \\alpha / 4 = \\alpha^T G \\alpha/4
= x^T A G^{-1} A^T x$ (4.15), using $D^T D = D$.  SymPy verifies each step for $m = 2$ and $m = 3$ with
generic matrices; for $m = 4, 5$ the formulas are compared with a direct KKT solve of the quadratic problem
$\\min \\|\\Delta x\\|^2$ s.t. $A^T \\Delta x = A^T x$, $e_3^T\\Delta x_j = 0$ (the constraints linearized
at a point $\\tilde x$ that satisfies them), whose multipliers are $\\alpha$.

Note that (4.14)-(4.15) hold at the exact constrained point $\\tilde x$, where $A^T x = A^T \\Delta x$;
the relation of (4.18), where $\\tilde x$ is replaced by $x$, to the minimum is the subject of the
section on $F_n$ versus the reprojection error.
"""
    return Section("multipliers", "Multipliers (4.14) and the reprojection error (4.15)", text, checks)
