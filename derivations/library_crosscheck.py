"""Cross-check: the CasADi F_n of nec_casadi against the SymPy expression of (4.18).

At seeded random exact points (rational rotations, translations, images and
metrics) the SymPy term x^T (E.X) G^-1 (E.X)^T x, built by the paper's recursion
(4.10)-(4.11) in exact arithmetic, is compared with
``nec_casadi.objective.functions.normalized_epipolar_4_18(m)`` (inputs: x stacked 3m, D
per-view 3x3 blocks column-major 9m, e = vec (column-major) of each E_l in
``constraint_pairs(m)`` order, w = ones), for m = 2, 3, 4.  Also the library's
essential matrices (``motion_jets_5_10``: 4.2 and 5.14) and the two-view closed
form ``normalized_epipolar_4_17``.

References: paper eq. 4.2, 4.10-4.11, 4.17, 4.18, 5.14.
"""

from __future__ import annotations

import numpy as np
import sympy as sp
from nec_casadi.derivations.common import ExactRNG, Section, bound_text, check, hat
from nec_casadi.derivations.multiview import big_D, fn_term, pairs
from nec_casadi.derivations.two_view import printed_4_17

TOL = 1e-12
POINTS = 5


def _exact_case(m: int, rng: ExactRNG, metric: str):
    Rs = [rng.rotation() for _ in range(m - 1)]
    ps = [rng.vector() for _ in range(m - 1)]
    Rk, pk = {1: sp.eye(3)}, {1: sp.zeros(3, 1)}
    for i in range(1, m):
        Rk[i + 1], pk[i + 1] = Rs[i - 1] * Rk[i], Rs[i - 1] * pk[i] + ps[i - 1]
    E = {}
    for j, k in pairs(m):
        Rkj = Rk[k] * Rk[j].T
        E[(j, k)] = Rkj.T * hat(pk[k] - Rkj * pk[j])  # (4.2) on the composed motion
    if metric == "paper":
        blocks = [sp.diag(1, 1, 0)] * m
    elif metric == "pixel":
        blocks = []
        for _ in range(m):
            K2 = sp.Matrix([[rng.rational(200, 400, 10), rng.rational(-5, 5, 10)], [0, rng.rational(200, 400, 10)]])
            K2i = K2.inv()
            blocks.append(sp.diag(K2i * K2i.T, 0))
    else:  # full symmetric positive definite blocks (the library's Cholesky needs G SPD)
        blocks = []
        for _ in range(m):
            B = sp.Matrix(3, 3, [rng.rational(-1, 1) for _ in range(9)])
            blocks.append(B.T * B + sp.eye(3))
    xs = [[sp.Matrix([rng.rational(), rng.rational(), 1]) for _ in range(m)] for _ in range(POINTS)]
    return Rs, ps, E, blocks, xs


def _colmajor(M: sp.Matrix) -> np.ndarray:
    return np.array(M.T.evalf(30).tolist(), dtype=float).reshape(-1)


def _compare(m: int, metric: str, seed: int) -> tuple[float, float]:
    from nec_casadi.objective.functions import motion_jets_5_10, normalized_epipolar_4_18
    from nec_casadi.solvers.manifold import sphere_basis

    rng = ExactRNG(seed)
    Rs, ps, E, blocks, xs = _exact_case(m, rng, metric)
    f = normalized_epipolar_4_18(m)
    Dflat = np.concatenate([_colmajor(B) for B in blocks])
    e = np.concatenate([_colmajor(E[pq]) for pq in pairs(m)])
    worst_f = 0.0
    for x in xs:
        exact = fn_term(E, x, m, big_D(m, blocks))
        xv = np.array([float(v) for xj in x for v in xj])
        lib = float(f(xv, Dflat, e, np.ones(2 * m - 3)))
        ex = float(sp.N(exact, 30))
        worst_f = max(worst_f, abs(lib - ex) / abs(ex))
    R = np.hstack([np.array(r.evalf(30).tolist(), dtype=float) for r in Rs])
    P = np.concatenate([np.array(p.evalf(30).tolist(), dtype=float).ravel() for p in ps])
    e_lib, _ = motion_jets_5_10(m)(R, P, sphere_basis(P / np.linalg.norm(P)))
    e_lib = np.array(e_lib).ravel()
    worst_e = float(np.max(np.abs(e_lib - e)) / np.max(np.abs(e)))
    return worst_f, worst_e


def _two_view(seed: int) -> float:
    from nec_casadi.objective.functions import normalized_epipolar_4_17

    rng = ExactRNG(seed)
    _, _, E, blocks, xs = _exact_case(2, rng, "pixel")
    f = normalized_epipolar_4_17()
    worst = 0.0
    E12 = E[(1, 2)]
    fl = lambda M: np.array(M.evalf(30).tolist(), dtype=float)  # noqa: E731
    for x1, x2 in xs:
        exact = fn_term(E, [x1, x2], 2, big_D(2, blocks))
        lib = float(f(fl(x1).ravel(), fl(x2).ravel(), fl(E12), fl(blocks[0]), fl(blocks[1])))
        worst = max(worst, abs(lib - float(sp.N(exact, 30))) / abs(float(sp.N(exact, 30))))
    # and the paper's printed (4.17) at x~ = x equals the general term (calibrated metric)
    x1, x2 = xs[0]
    ok = sp.simplify(fn_term(E, [x1, x2], 2) - printed_4_17(E12, x1, x2, x1, x2)) == 0
    return worst if ok else float("inf")


def derive() -> Section:
    res = {(m, metric): _compare(m, metric, 100 * m + i)
           for m in (2, 3, 4) for i, metric in enumerate(("paper", "pixel", "spd"))}
    tv = _two_view(7)
    fn_ok = all(v[0] < TOL for v in res.values())
    e_ok = all(v[1] < TOL for v in res.values())
    checks = (
        check("4.18", "nec_casadi.objective.functions.normalized_epipolar_4_18(m) equals the exact SymPy term of (4.18) "
              "(recursion 4.10-4.11) at seeded random points, m = 2, 3, 4, paper / pixel / full SPD metric "
              f"blocks, {POINTS} points each", fn_ok, "symbolic+numeric",
              {f"m{m}_{metric}_max_relative_difference": bound_text(v[0], TOL)
               for (m, metric), v in sorted(res.items())}),
        check("4.2/5.14", "nec_casadi.objective.functions.motion_jets_5_10(m) returns e = vec (column-major) of E_l in "
              "constraint_pairs(m) order, equal to the exact E_jk = R_kj^T hat(p_kj) of the composed motions",
              e_ok, "symbolic+numeric",
              {f"m{m}_max_relative_difference": bound_text(max(v[1] for k, v in res.items() if k[0] == m), TOL)
               for m in (2, 3, 4)}),
        check("4.17", "nec_casadi.objective.functions.normalized_epipolar_4_17 equals the exact m = 2 term (pixel metric), "
              "and the printed (4.17) at x~ = x equals the general term", tv < TOL, "symbolic+numeric",
              {"max_relative_difference": bound_text(tv, TOL)}),
    )
    text = f"""\
The library builds $E\\cdot X$ column by column (one column per constraint pair) and maps a per-point kernel
over the points; the SymPy side builds it by the paper's recursion (4.10)-(4.11) in exact rational arithmetic,
with exact rational rotations (quaternions with small integer entries) and translations composed by (4.1)-(4.2).
For $m = 2, 3, 4$ and three kinds of metric blocks (the paper's $D$, random pixel metrics
$\\mathrm{{diag}}(K_2^{{-1}}K_2^{{-T}}, 0)$ and full symmetric positive definite blocks; the metric blocks are
symmetric, so the column-major layout is exercised by the non-symmetric $E_l$ in $e$),
{POINTS} seeded points each, the relative difference of the CasADi value from the exact one is below
{TOL:.0e}.  The library's essential matrices (`motion_jets_5_10`: (4.2) for consecutive pairs, (5.14) for the
next-but-one) and its two-view form (4.17) agree to the same tolerance.
"""
    return Section("library_crosscheck", "Cross-check with the library", text, checks)
