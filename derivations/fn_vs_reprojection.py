"""F_n (4.18) against the true minimum of the reprojection error (4.3) s.t. (4.4).

Series expansion in the noise: with x = x~0 + eps n (x~0 on the constraints,
n with zero third coordinates), (E.X)^T x = 2 c(x) = 2 eps (E.X~0)^T n + O(eps^2)
and G(x) = G0 + O(eps), so

    F_n = 4 eps^2 n^T A0 G0^-1 A0^T n + O(eps^3),

while the minimum of the reprojection error, to the same order, is the minimum of
the problem linearized at x~0, eps^2 n^T A0 G0^-1 A0^T n (4.15).  The factor is
4: replacing x~ by x in (4.16) doubles b = (E.X)^T x.  Confirmed with Ipopt
(casadi.nlpsol) on the constrained problem over x~ at the true motion.

References: paper eq. 4.3, 4.4, 4.15, 4.16, 4.18.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import sympy as sp
from nec_casadi.derivations.common import (
    Erratum,
    Section,
    bound_text,
    check,
    image_point,
    is_zero,
    mat3,
    rounded,
    vec3,
)
from nec_casadi.derivations.multiview import big_D, pairs, pseudo_array, stack

FACTOR = 4
MOTIONS = {2: "XY", 3: "XX-YY", 4: "XY-YZ-ZX"}
NOISES = (1.0, 0.01)  # pixels (focal length 250 px)
TOLS = {1.0: 1e-2, 0.01: 1e-4}


def _series_m2() -> bool:
    """Leading eps^2 coefficient of F_n is 4 times the linearized minimum (m = 2, generic E).

    Three exact steps: (i) with x~0 on the constraint (E[2, 2] solved for), b(eps) has no
    constant term and its eps-coefficient is 2 a^T n, a = E.X~0 (the constraint gradient);
    (ii) so F_n / eps^2 -> (2 a^T n)^2 / (a^T D a); (iii) the KKT system of min ||y - eps n||^2
    s.t. a^T y = 0, y_z = 0 (a generic) gives eps^2 (a^T n)^2 / (a^T D a).
    """
    eps = sp.Symbol("epsilon", positive=True)
    E = mat3("e")
    a1, a2 = image_point("a1"), image_point("a2")  # x~0
    n1 = sp.Matrix([*sp.symbols("n1x n1y", real=True), 0])
    n2 = sp.Matrix([*sp.symbols("n2x n2y", real=True), 0])
    nvec = stack([n1, n2])
    e33 = sp.solve((a1.T * E * a2)[0], E[2, 2])[0]  # its coefficient is 1 on the plane z = 1
    E = E.subs(E[2, 2], e33)
    x1, x2 = a1 + eps * n1, a2 + eps * n2
    A = pseudo_array({(1, 2): E}, [x1, x2], 2)
    b = sp.expand((A.T * stack([x1, x2]))[0])
    A0 = pseudo_array({(1, 2): E}, [a1, a2], 2)
    G0 = (A0.T * big_D(2) * A0)[0]
    step1 = b.subs(eps, 0) == 0 and is_zero(b.coeff(eps, 1) - 2 * (A0.T * nvec)[0])
    G = (A.T * big_D(2) * A)[0]
    step2 = is_zero(G.subs(eps, 0) - G0)
    # (iii) linearized minimum for a generic constraint gradient a
    a = sp.Matrix(sp.symbols("g1:7", real=True))
    y = sp.Matrix(sp.symbols("y1:7", real=True))
    lam = sp.symbols("l1:4")
    Lg = ((y - eps * nvec).T * (y - eps * nvec))[0] - lam[0] * (a.T * y)[0] - lam[1] * y[2] - lam[2] * y[5]
    unknowns = list(y) + list(lam)
    sol = sp.solve([sp.diff(Lg, v) for v in unknowns], unknowns, dict=True)[0]
    r = y.subs(sol) - eps * nvec
    lead_min = sp.cancel((r.T * r)[0] / eps**2)
    step3 = is_zero(lead_min - (a.T * nvec)[0] ** 2 / (a.T * big_D(2) * a)[0])
    # ratio of the leading terms: (2 a^T n)^2 / (a^T D a) over (a^T n)^2 / (a^T D a)
    lead_fn = (2 * (a.T * nvec)[0]) ** 2 / (a.T * big_D(2) * a)[0]
    step4 = is_zero(lead_fn - FACTOR * lead_min)
    return bool(step1 and step2 and step3 and step4)


def _series_m3() -> bool:
    """b(x~0 + eps n) = 2 c(x~0) + 2 eps A0^T n + 2 eps^2 (n_j^T E n_k) for generic E (m = 3)."""
    eps = sp.Symbol("epsilon")
    m = 3
    a = [vec3(f"a{j}_") for j in range(1, m + 1)]
    n = [vec3(f"n{j}_") for j in range(1, m + 1)]
    E = {pq: mat3(f"E{pq[0]}{pq[1]}_") for pq in pairs(m)}
    x = [a[j] + eps * n[j] for j in range(m)]
    b = pseudo_array(E, x, m).T * stack(x)
    A0 = pseudo_array(E, a, m)
    c0 = sp.Matrix([(a[j - 1].T * E[(j, k)] * a[k - 1])[0] for j, k in pairs(m)])
    q = sp.Matrix([(n[j - 1].T * E[(j, k)] * n[k - 1])[0] for j, k in pairs(m)])
    return is_zero(b - 2 * c0 - 2 * eps * A0.T * stack(n) - 2 * eps**2 * q)


def _ipopt_ratio(m: int, noise_px: float, seed: int) -> float:
    """F_n / min_{x~} sum ||x~ - x||^2 s.t. (4.4), at the true motion (calibrated metric)."""
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.objective.constraints import constraint_pairs, grammians
    from nec_casadi.solvers.estimate import essentials_of

    tr = simulate(SceneSpec(motions=MOTIONS[m], points=8, noise_px=noise_px, seed=seed))
    x = tr.calibrated()
    n = x.shape[0]
    Es = essentials_of(tr.truth.normalized())
    pl = constraint_pairs(m)
    D = np.zeros((m, 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    b, G = grammians(x, Es, D, pl)
    fn = float(sum(b[i] @ np.linalg.solve(G[i], b[i]) for i in range(n)))
    u = ca.SX.sym("u", 2 * n * m)
    f, g = 0, []
    for i in range(n):
        xt = [ca.vertcat(u[2 * (i * m + j)], u[2 * (i * m + j) + 1], 1) for j in range(m)]
        for j in range(m):
            f += ca.sumsqr(xt[j][:2] - x[i, j, :2])
        for l, (j, k) in enumerate(pl):
            g.append(ca.dot(xt[j], ca.DM(Es[l]) @ xt[k]))
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-14,
            "ipopt.max_iter": 200}
    solver = ca.nlpsol("reprojection_4_3", "ipopt", {"x": u, "f": f, "g": ca.vertcat(*g)}, opts)
    res = solver(x0=x[:, :, :2].reshape(-1), lbg=0, ubg=0)
    if not solver.stats()["success"]:
        return float("nan")
    return fn / float(res["f"])


def derive() -> Section:
    ok2 = _series_m2()
    ok3 = _series_m3()
    ratios = {(m, s): [_ipopt_ratio(m, s, seed) for seed in range(3)] for m in MOTIONS for s in NOISES}
    devs = {k: max(abs(r / FACTOR - 1) for r in v) for k, v in ratios.items()}
    num_ok = all(np.isfinite(devs[k]) and devs[k] < TOLS[k[1]] for k in devs)
    value = {"fn_vs_reprojection_factor": FACTOR}
    for (m, s), d in sorted(devs.items()):
        value[f"ipopt_m{m}_noise{s:g}px_max_abs(ratio/4-1)"] = bound_text(d, TOLS[s])
    checks = (
        check("4.18", "series in the noise, m = 2 (generic E, x~0 on the constraint): F_n = 4 eps^2 "
              "(a^T n)^2 / (a^T D a) + O(eps^3) and the linearized constrained minimum is eps^2 (a^T n)^2 / "
              "(a^T D a): F_n is 4 times the first-order minimum of (4.3) s.t. (4.4)", ok2),
        check("4.18", "series in the noise, m = 3 (generic E_jk): (E.X)^T x = 2 c(x~0) + 2 eps (E.X~0)^T n "
              "+ O(eps^2), so b doubles when x~ is replaced by x, for every m", ok3),
        check("4.18", "Ipopt (casadi.nlpsol) minimum of (4.3) s.t. (4.4) at the true motion vs F_n, "
              "m = 2, 3, 4, three seeded scenes each, 8 points, noise 1 px and 0.01 px",
              num_ok, "symbolic+numeric", value),
    )
    rows = "\n".join(
        f"| {m} | {MOTIONS[m]} | {s:g} | {rounded(float(np.mean(ratios[(m, s)])), 2)} | "
        f"{bound_text(devs[(m, s)], TOLS[s])} |"
        for m in MOTIONS for s in NOISES
    )
    text = f"""\
Write $x = \\tilde x_0 + \\varepsilon n$ with $\\tilde x_0$ on the constraints (4.4) and $e_3^T n_j = 0$.
Each column of $A(x) = E\\cdot X$ satisfies $A(x)^T x = 2 c(x)$ with $c_l = x_j^T E_{{jk}} x_k$, and
$c(x) = \\varepsilon A_0^T n + O(\\varepsilon^2)$, $A_0 = E\\cdot\\tilde X_0$ (verified for generic $E_{{jk}}$, $m = 3$).
Hence
$$F_n = b^T G^{{-1}} b = 4\\varepsilon^2\\, n^T A_0 G_0^{{-1}} A_0^T n + O(\\varepsilon^3),$$
while the reprojection error's minimum subject to (4.4) is, to the same order, the minimum of the problem
linearized at $\\tilde x_0$, i.e. (4.15) with $A_0^T x = \\varepsilon A_0^T n$:
$\\varepsilon^2 n^T A_0 G_0^{{-1}} A_0^T n$.  For $m = 2$ SymPy performs the whole expansion (generic $E$,
$\\tilde x_0$ put on the constraint by solving for $E_{{33}}$, the linearized minimum from its KKT system)
and finds the ratio of the leading terms to be exactly **{FACTOR}**.

The reason: (4.15) holds at the exact $\\tilde x$, where $\\tilde x^T E\\cdot\\tilde X = 0$ and so
$(E\\cdot\\tilde X)^T x = (E\\cdot\\tilde X)^T \\Delta x$; in (4.18) $\\tilde x$ is replaced by $x$ and
$(E\\cdot X)^T x = 2c$, twice the value.  The minimizer over the motion is unchanged (a constant factor);
the value of $F_n$ is 4 times the (first-order) reprojection error, so $F_n/4$ is the quantity to compare
with a $\\chi^2$ of $n(2m-3)$ degrees of freedom scaled by the noise variance.

Ipopt confirmation ($F_n / \\min F$ over three seeded scenes of 8 points at the true motion; the deviation from 4
shrinks linearly with the noise, as the $O(\\varepsilon^3)$ remainder predicts):

| m | motions | noise (px) | mean ratio | max abs(ratio/4 - 1) |
|---|---|---|---|---|
{rows}
"""
    errata = (
        Erratum(
            "4.16-4.18",
            "F_n (4.18) is presented as the reprojection error (4.16) with x~ replaced by x",
            "F_n = 4 min_{x~} F(G, x~) + O(noise^3): (4.18) is four times the first-order reprojection error",
            "At the exact x~, (E.X~)^T x = (E.X~)^T Delta x; replacing x~ by x gives (E.X)^T x = 2c, which "
            "doubles b and multiplies the quadratic form by 4. The minimizer is unchanged.",
            "nec_casadi.objective.functions.normalized_epipolar_4_18 and normalized_epipolar_4_17 keep the paper's "
            "scale (the factor 2 in the numerator of 4.17); divide by 4 for a reprojection error.",
        ),
    )
    return Section("fn_vs_reprojection", "F_n versus the reprojection error", text, checks, errata)
