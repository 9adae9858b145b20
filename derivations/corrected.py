"""The re-linearized ("corrected") normalized epipolar constraint and its fixed point.

F_n (4.18) linearizes the constraints c(x~) = 0 of (4.4) at the measured points x.
Linearized at points xbar instead, c(xbar) + dc(xbar)(x~ - xbar) = 0 with dc = A^T,
A = E.Xbar (4.10), the problem min |x~ - x|^2_D is solved exactly as in (4.12)-(4.15):

    r = c(xbar) + A^T (x - xbar),  bt = 2 r = A^T (2x - xbar),  G = A^T D A,
    x~ = x - D A G^-1 r,  |x~ - x|^2 = r^T G^-1 r,  t = bt^T G^-1 bt = 4 r^T G^-1 r.

At xbar = x, bt = (E.X)^T x and t is the term of (4.18).  What is exact: the constraint
is bilinear, c(x~) = c(xbar) + A^T (x~ - xbar) + (x~_j - xbar_j)^T E (x~_k - xbar_k); the
linearization drops only the last term, which vanishes at x~ = xbar.  A fixed point
xbar = x~(xbar) is therefore feasible and satisfies (4.12) with X~ = Xbar: it is the
exact constrained optimum (a KKT point) of the point at that motion, and there
t / 4 = |x~ - x|^2.  At a fixed point dt/dxbar = 0 (the terms from dG cancel those from
dbt), so the reduced objective f(motion) = sum_i t_i(xbar_i*(motion); motion) has the
gradient of t at fixed xbar (envelope theorem): a fixed point with the motion optimal is
a stationary point of (4.3)-(4.4).  Its Hessian is not the fixed-xbar Hessian (xbar* moves
with the motion); the library uses the exact one from the KKT sensitivity.

References: paper eq. 4.4-4.18.
"""

from __future__ import annotations

import sympy as sp
from nec_casadi.derivations.common import (
    Erratum,
    ExactRNG,
    Section,
    bound_text,
    check,
    image_point,
    is_zero,
    mat3,
    vec3,
)
from nec_casadi.derivations.multiview import big_D, grammian, pairs, pseudo_array, stack


def _generic(m: int):
    x = [image_point(f"x{j}") for j in range(1, m + 1)]
    xb = [image_point(f"xb{j}") for j in range(1, m + 1)]
    E = {pq: mat3(f"E{pq[0]}{pq[1]}_") for pq in pairs(m)}
    return x, xb, E


def _c(E, v, m) -> sp.Matrix:
    return sp.Matrix([(v[j - 1].T * E[(j, k)] * v[k - 1])[0] for j, k in pairs(m)])


def _identities(m: int) -> dict:
    x, xb, E = _generic(m)
    A = pseudo_array(E, xb, m)
    X, XB = stack(x), stack(xb)
    c = _c(E, xb, m)
    # dc/dx~ at xbar is A^T (free 3-vectors, so the third coordinates are differentiated too)
    v = [vec3(f"v{j}_") for j in range(1, m + 1)]
    ok_dc = is_zero(_c(E, v, m).jacobian(stack(v)) - pseudo_array(E, v, m).T)
    # 2 r = A^T (2x - xbar)
    r = c + A.T * (X - XB)
    ok_bt = is_zero(2 * r - A.T * (2 * X - XB)) and is_zero(2 * A.T * X - A.T * (2 * X - XB) - 2 * c)
    # at xbar = x: bt = (E.X)^T x, the b of (4.18)
    at_x = {s: v for a, b in zip(xb, x) for s, v in zip(a, b)}
    ok_418 = is_zero((A.T * (2 * X - XB)).subs(at_x) - pseudo_array(E, x, m).T * X)
    # exact remainder of the bilinear constraint
    xt = [image_point(f"xt{j}") for j in range(1, m + 1)]
    XT = stack(xt)
    rem = sp.Matrix([((xt[j - 1] - xb[j - 1]).T * E[(j, k)] * (xt[k - 1] - xb[k - 1]))[0] for j, k in pairs(m)])
    ok_rem = is_zero(_c(E, xt, m) - (c + A.T * (XT - XB)) - rem)
    # the correction x~ = x - D A alpha / 2 meets the linearized constraint iff G alpha = bt
    alpha = sp.Matrix(sp.symbols(f"alpha1:{2 * m - 2}"))
    D = big_D(m)
    xcorr = X - D * A * alpha / 2
    G = grammian(A, D)
    ok_lin = is_zero((c + A.T * (xcorr - XB)) - (A.T * (2 * X - XB) - G * alpha) / 2)
    return {"dc": ok_dc, "bt": ok_bt, "4.18": ok_418, "rem": ok_rem, "lin": ok_lin}


def _m2_value() -> bool:
    """m = 2: |x~ - x|^2 of the correction is r^2 / G, a quarter of t = bt^2 / G."""
    x, xb, E = _generic(2)
    A = pseudo_array(E, xb, 2)
    X, XB = stack(x), stack(xb)
    D = big_D(2)
    G = grammian(A, D)[0]
    r = (_c(E, xb, 2) + A.T * (X - XB))[0]
    dx = -D * A * r / G
    return is_zero((dx.T * dx)[0] - r**2 / G) and is_zero(A.T * dx + sp.Matrix([r]))


def _two_view_passes() -> tuple[bool, bool]:
    """m = 2, the measured start: the pass at xbar = x is the Sampson correction (x~ = x - c(x) D A / G,
    t = 4 c(x)^2 / G, the F_n term), and the pass at any xbar is Kanatani's iterated correction
    x~ = x - D A (c(xbar) + A^T (x - xbar)) / G with A = E.Xbar (ConstrainedReducedCost(start="measured"))."""
    x, xb, E = _generic(2)
    X, XB, D = stack(x), stack(xb), big_D(2)
    A0, A = pseudo_array(E, x, 2), pseudo_array(E, xb, 2)
    G0, G = grammian(A0, D)[0], grammian(A, D)[0]
    c0, c = _c(E, x, 2)[0], _c(E, xb, 2)[0]
    bt0, bt = (A0.T * X)[0], (A.T * (2 * X - XB))[0]
    sampson = is_zero(X - D * A0 * bt0 / G0 / 2 - (X - c0 * D * A0 / G0)) and sp.expand(bt0**2 / G0 - 4 * c0**2 / G0) == 0
    kanatani = is_zero(D * A * bt / G / 2 - D * A * (c + (A.T * (X - XB))[0]) / G)
    return sampson, kanatani


def _envelope(m: int, seed: int) -> tuple[bool, bool]:
    """Exact rationals: xbar feasible, x = xbar + D A mu / 2; then xbar is the fixed point and
    the in-plane gradient of t(xbar') at xbar' = xbar (x fixed) is exactly zero."""
    rng = ExactRNG(seed)
    xb0 = [sp.Matrix([rng.rational(), rng.rational(), 1]) for _ in range(m)]
    E = {}
    for j, k in pairs(m):
        M = sp.Matrix(3, 3, [rng.rational() for _ in range(9)])
        M[2, 2] = 0
        M[2, 2] = -(xb0[j - 1].T * M * xb0[k - 1])[0]  # coefficient of E[2, 2] is 1 on z = 1
        E[(j, k)] = M
    D = big_D(m)
    A0 = pseudo_array(E, xb0, m)
    mu = rng.vector(2 * m - 3)
    X = stack(xb0) + D * A0 * mu / 2
    sym = [image_point(f"v{j}") for j in range(1, m + 1)]
    A = pseudo_array(E, sym, m)
    bt = A.T * (2 * X - stack(sym))
    G = grammian(A, D)
    at = {s: v for a, b in zip(sym, xb0) for s, v in zip(a, b)}
    alpha = G.subs(at).LUsolve(bt.subs(at))
    fixed = is_zero(X - D * A0 * alpha / 2 - stack(xb0))
    t = (bt.T * G.adjugate() * bt)[0] / G.det()
    free = [s for v in sym for s in v[:2]]
    grad = [sp.diff(t, s).subs(at) for s in free]
    return fixed, all(sp.simplify(g) == 0 for g in grad)


def _kkt_blocks(m: int) -> dict:
    """The KKT blocks of one point written out (as nec_corrected_kkt.h assembles them) against SymPy's
    derivatives of l(u, lambda; E) = sum_j du_j^T W_j du_j + sum_l lambda_l x~_j^T E_l x~_k.

    Kuu = blockdiag(2 W_j) + lambda_l E_l[:2, :2] at (u_j, u_k); Kul = (E_l x~_k)_2 at u_j,
    (E_l^T x~_j)_2 at u_k; d(g_u)/dE_l: lambda_l x~_k[c] at entry (a, c) for row (u_j, a),
    lambda_l x~_j[c] at entry (c, a) for row (u_k, a); d(g_lambda_l)/dE_l = x~_j x~_k^T;
    dl/dE_l = lambda_l x~_j x~_k^T (unit weights w; the C scales each constraint by w_l).
    """
    us = [sp.Matrix(sp.symbols(f"u{j}_1:3", real=True)) for j in range(m)]
    xs = [sp.Matrix(sp.symbols(f"x{j}_1:3", real=True)) for j in range(m)]
    Ws = [sp.Matrix(2, 2, [*sp.symbols(f"W{j}_a W{j}_b", real=True), sp.Symbol(f"W{j}_b", real=True),
                           sp.Symbol(f"W{j}_c", real=True)]) for j in range(m)]
    prs = [(j - 1, k - 1) for j, k in pairs(m)]
    E = {pq: mat3(f"F{pq[0]}{pq[1]}_") for pq in prs}
    lam = sp.Matrix(sp.symbols(f"lam1:{len(prs) + 1}", real=True))
    xt = [sp.Matrix.vstack(u, sp.Matrix([1])) for u in us]
    ell = sum(((us[j] - xs[j]).T * Ws[j] * (us[j] - xs[j]))[0] for j in range(m))
    ell += sum(lam[l] * (xt[j].T * E[(j, k)] * xt[k])[0] for l, (j, k) in enumerate(prs))
    u = sp.Matrix.vstack(*us)
    y = sp.Matrix.vstack(u, lam)
    evec = sp.Matrix.vstack(*[E[pq].reshape(9, 1) for pq in prs])  # row-major entries (a, c) -> 3a + c
    gy = sp.Matrix([sp.diff(ell, v) for v in y])
    K = gy.jacobian(y)
    Bhat = gy.jacobian(evec)
    le = sp.Matrix([sp.diff(ell, v) for v in evec])
    nu, L = 2 * m, len(prs)
    Kc, Bc, lc = sp.zeros(nu + L, nu + L), sp.zeros(nu + L, 9 * L), sp.zeros(9 * L, 1)
    for j in range(m):
        Kc[2 * j: 2 * j + 2, 2 * j: 2 * j + 2] = 2 * Ws[j]
    for l, (j, k) in enumerate(prs):
        El = E[(j, k)]
        for a in range(2):
            for b in range(2):
                Kc[2 * j + a, 2 * k + b] += lam[l] * El[a, b]
                Kc[2 * k + b, 2 * j + a] += lam[l] * El[a, b]
            Kc[2 * j + a, nu + l] = Kc[nu + l, 2 * j + a] = (El * xt[k])[a]
            Kc[2 * k + a, nu + l] = Kc[nu + l, 2 * k + a] = (El.T * xt[j])[a]
            for c in range(3):
                Bc[2 * j + a, 9 * l + 3 * a + c] += lam[l] * xt[k][c]
                Bc[2 * k + a, 9 * l + 3 * c + a] += lam[l] * xt[j][c]
        for a in range(3):
            for c in range(3):
                Bc[nu + l, 9 * l + 3 * a + c] = xt[j][a] * xt[k][c]
                lc[9 * l + 3 * a + c] = lam[l] * xt[j][a] * xt[k][c]
    return {"K": is_zero(K - Kc), "B": is_zero(Bhat - Bc), "l_e": is_zero(le - lc)}


def _schur(seed: int, weights) -> bool:
    """Exact rationals: B^T K^-1 B = Bu^T Kuu^-1 Bu - Y^T N^-1 Y over the constraints with w != 0,
    N = Kul^T Kuu^-1 Kul - diag(1 - w), Y = B_lambda - Kul^T Kuu^-1 Bu (the Schur complement on the
    u-block); a constraint with w = 0 (zero column of Kul, zero row of B_lambda, K entry 1) drops out.
    Augmented (the C's form): with Gamma = diag(g_a) on the constraints with w_a = 1 (K entry 0),
    Kuu' = Kuu + Kul Gamma Kul^T, Bu' = Bu + Kul Gamma B_lambda: B^T K^-1 B = B'^T K'^-1 B' -
    B_lambda^T Gamma B_lambda (K' X = B' has the solution of K X = B, as Kul^T X_u = B_lambda)."""
    rng = ExactRNG(seed)
    nu, L, d = 4, len(weights), 3
    Mq = sp.Matrix(nu, nu, [rng.rational() for _ in range(nu * nu)])
    Kuu = Mq.T * Mq + sp.eye(nu)
    Kul = sp.Matrix(nu, L, [rng.rational() if weights[c] != 0 else 0 for _ in range(nu) for c in range(L)])
    Bu = sp.Matrix(nu, d, [rng.rational() for _ in range(nu * d)])
    Bl = sp.Matrix(L, d, [rng.rational() if weights[r] != 0 else 0 for r in range(L) for _ in range(d)])
    K = sp.Matrix.vstack(sp.Matrix.hstack(Kuu, Kul), sp.Matrix.hstack(Kul.T, sp.diag(*[1 - w for w in weights])))
    B = sp.Matrix.vstack(Bu, Bl)
    full = B.T * K.LUsolve(B)
    act = [c for c in range(L) if weights[c] != 0]
    Ka, Ba = Kul[:, act], Bl[act, :]
    N = Ka.T * Kuu.LUsolve(Ka) - sp.diag(*[1 - weights[c] for c in act])
    Y = Ba - Ka.T * Kuu.LUsolve(Bu)
    schur = is_zero(full - (Bu.T * Kuu.LUsolve(Bu) - Y.T * N.LUsolve(Y)))
    # augmented: Kuu' = Kuu + sum g_a c_a c_a^T, Bu' = Bu + sum g_a c_a Bl_a over w_a = 1 (c_a = column a of Kul)
    G = sp.diag(*[rng.rational(0.5, 2) if weights[c] == 1 else 0 for c in range(L)])
    Kq = sp.Matrix.vstack(sp.Matrix.hstack(Kuu + Kul * G * Kul.T, Kul), K[nu:, :])
    Bq = sp.Matrix.vstack(Bu + Kul * G * Bl, Bl)
    augmented = is_zero(full - (Bq.T * Kq.LUsolve(Bq) - Bl.T * G * Bl))
    return schur and augmented


def _library(seed: int = 0) -> dict:
    """The estimator against Ipopt on (4.3)-(4.4), and the two gradient paths, m = 3."""
    import numpy as np

    from nec_casadi.comparisons.bundle import triangulate
    from nec_casadi.comparisons.constrained import measurements, solve_constrained
    from nec_casadi.data.scenes import SceneSpec, simulate
    from nec_casadi.data.tracks import noise_metric
    from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
    from nec_casadi.solvers.corrected_kkt import LinearizedCost
    from nec_casadi.solvers.estimate import estimate_motion

    tr = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, seed=seed))
    est = estimate_motion(tr, estimator="corrected")
    meas = measurements(tr)
    con = solve_constrained(meas, est.initial, triangulate(meas, est.initial).projections, est.selection.mask)
    rel = abs(est.objective / 4 - con.objective) / con.objective
    cost = ConstrainedReducedCost(tr.calibrated(), noise_metric(tr.K, tr.m), est.selection.mask)
    pt = tr.truth.normalized()
    g_kkt = cost.evaluate(pt).gradient
    g_lin = LinearizedCost(tr.calibrated(), noise_metric(tr.K, tr.m), est.selection.mask,
                           cost.last.points).evaluate(pt).gradient
    grel = float(np.abs(g_kkt - g_lin).max() / np.abs(g_lin).max())
    return {"objective": rel, "gradient": grel, "converged": bool(est.converged and con.converged)}


def derive() -> Section:
    ids = {m: _identities(m) for m in (2, 3)}
    env = {m: _envelope(m, 7 + m) for m in (2, 3)}
    lib = _library()
    ms = "m = 2 and m = 3, generic E_jk"
    checks = (
        check("4.4/4.13", f"the Jacobian of the constraints c(x~) = (x~_j^T E_jk x~_k) at xbar is (E.Xbar)^T ({ms})",
              all(v["dc"] for v in ids.values())),
        check("4.16", f"linearized at xbar, 2 (c(xbar) + dc(xbar)(x - xbar)) = (E.Xbar)^T (2x - xbar) = "
              f"2 (E.Xbar)^T x - 2 c(xbar) ({ms})",
              all(v["bt"] for v in ids.values())),
        check("4.18", f"at xbar = x, bt = (E.X)^T x: the corrected term is the F_n term (4.18) ({ms})",
              all(v["4.18"] for v in ids.values())),
        check("4.4", f"c(x~) = c(xbar) + (E.Xbar)^T (x~ - xbar) + (x~_j - xbar_j)^T E_jk (x~_k - xbar_k) exactly: "
              f"the linearization drops only a term that vanishes at x~ = xbar ({ms})",
              all(v["rem"] for v in ids.values())),
        check("4.12-4.14", f"x~ = x - D (E.Xbar) alpha / 2 satisfies the linearized constraints iff G alpha = bt "
              f"({ms})", all(v["lin"] for v in ids.values())),
        check("4.15", "m = 2: the correction's squared length is r^2 / G = t / 4", _m2_value()),
        check("4.16", "m = 2: the pass from the measured points (xbar = x) is the Sampson correction "
              "x~ = x - c(x) D A / G with t = 4 c(x)^2 / G (the F_n term), and the pass at any xbar is Kanatani's "
              "iterated optimal correction x~ = x - D A (c(xbar) + A^T (x - xbar)) / G, A = E.Xbar: the measured "
              "start iterates it to the same fixed point (docs/optimality.md, 'The two-view start')",
              all(_two_view_passes())),
        check("4.12", "exact rationals (m = 2, 3): for x = xbar + D A(xbar) mu / 2 with xbar feasible, xbar is the "
              "fixed point of the correction (multipliers alpha = mu)", all(v[0] for v in env.values())),
        check("envelope", "exact rationals (m = 2, 3): at the fixed point the gradient of t in the image-plane "
              "coordinates of xbar is zero (the dG terms cancel the dbt terms), so the motion gradient of the "
              "reduced objective is that at fixed xbar", all(v[1] for v in env.values())),
        check("4.3-4.4", "library, m = 3, 20 points, 1 px: estimate_motion(estimator='corrected') / 4 equals the Ipopt "
              f"optimum of (4.3)-(4.4), relative difference {bound_text(lib['objective'], 1e-9)}",
              lib["objective"] < 1e-9 and lib["converged"], "symbolic+numeric"),
        check("envelope", "library, m = 3: the gradient of the reduced objective by the KKT multipliers equals the "
              f"fixed-xbar gradient (two code paths), relative difference {bound_text(lib['gradient'], 1e-8)}",
              lib["gradient"] < 1e-8, "symbolic+numeric"),
    )
    kkt = {m: _kkt_blocks(m) for m in (2, 3)}
    checks += (
        check("4.5-4.7", "the KKT blocks of one point as the C assembles them (nec_corrected_kkt.h): K = d2l/dy2 with "
              "Kuu = blockdiag(2 W_j) + lambda_l E_l[:2,:2] at (u_j, u_k), Kul = the image-plane rows of E.X~, "
              "B = d2l/dy dE and l_e = dl/dE = lambda_l x~_j x~_k^T, against SymPy's derivatives (m = 2, 3)",
              all(all(v.values()) for v in kkt.values())),
        check("Schur", "exact rationals: B^T K^-1 B = Bu^T Kuu^-1 Bu - Y^T N^-1 Y with N = Kul^T Kuu^-1 Kul - "
              "diag(1 - w), Y = B_lambda - Kul^T Kuu^-1 Bu over the constraints with w != 0 (the C's Schur "
              "complement on the u-block; w in {1, 1, 0} and fractional w); augmented: with Gamma = diag(g) on "
              "the w = 1 constraints, Kuu' = Kuu + Kul Gamma Kul^T, Bu' = Bu + Kul Gamma B_lambda, "
              "B^T K^-1 B = B'^T K'^-1 B' - B_lambda^T Gamma B_lambda",
              _schur(3, (1, 1, 0)) and _schur(4, (1, sp.Rational(1, 3), 1))),
    )
    text = __doc__.split("\n\n", 1)[1].split("References:")[0].strip()
    errata = (
        Erratum(
            "4.16-4.18 (iteration)",
            "after (4.17): 'we need to iterate between the camera motion G and triangulated structure x~'; "
            "(4.16) keeps b = (E.X~)^T x",
            "with x~ exactly on the constraints (triangulated) (4.16) is exact; with first-order corrected points "
            "xbar (not on the constraints) the consistent linearization uses bt = (E.Xbar)^T (2x - xbar) "
            "(= 2 (E.Xbar)^T x - 2 c(xbar)): 2 x (4.16)'s b is off by 2 c(xbar)",
            "A^T xbar = 2 c(xbar) for the bilinear constraints, so (E.Xbar)^T x = c(xbar) + [c(xbar) + A^T (x - xbar)]; "
            "the bracket is the linearized constraint residual.  So t = bt^T G^-1 bt equals (4.16) at xbar = x "
            "(that is (4.18)) and 4 x (4.16) at feasible xbar: (4.16) with X~ replaced by a non-feasible xbar (one "
            "correction step) is neither; t is the linearized minimum at every xbar and has the same fixed point.",
            "nec_casadi.objective.corrected (normalized_epipolar_corrected_4_18, corrected_points_4_16); "
            "estimate_motion(estimator='corrected') projects exactly (fixed point) at every motion.",
        ),
    )
    return Section("corrected", "Re-linearized F_n: the corrected estimator and its fixed point", text, checks, errata)
