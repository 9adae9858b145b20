"""Comment 1: the observability Grammian G (4.14), its rank and rectilinear motion.

Exact rational scenes (rotations with cos = 12/13, sin = 5/13, about 22.6 deg;
rational points and noise) make every rank below exact: no tolerance is involved.

Result (see errata.md): under rectilinear motion G is singular for *every* point
on noise-free data (rank m - 1 < 2m - 3 for m >= 3).  When the line of centres is
parallel to the image planes (XX-XX, YY-YY) every block of E.X is orthogonal to
the translation direction in every view, so D (E.X) has one nonzero row per view
and rank G <= m for every point, with or without noise: G is singular for m >= 4.

References: paper eq. 4.14, Comment 1, Comment 5, Proposition 3.2.
"""

from __future__ import annotations

import mpmath
import sympy as sp
from nec_casadi.derivations.common import (
    D_PAPER,
    E3,
    Erratum,
    ExactRNG,
    Section,
    check,
    generic_rotation,
    hat,
    is_zero,
    vec3,
)
from nec_casadi.derivations.multiview import big_D, pairs, pseudo_array

C, S = sp.Rational(12, 13), sp.Rational(5, 13)
ROT = {
    "X": sp.Matrix([[1, 0, 0], [0, C, -S], [0, S, C]]),
    "Y": sp.Matrix([[C, 0, S], [0, 1, 0], [-S, 0, C]]),
    "Z": sp.Matrix([[C, -S, 0], [S, C, 0], [0, 0, 1]]),
}
AXIS = {"X": sp.Matrix([1, 0, 0]), "Y": sp.Matrix([0, 1, 0]), "Z": sp.Matrix([0, 0, 1])}
NOISE_DEN = 250 * 1000  # 1 px at f = 250 px, in steps of 1/1000 px


def exact_scene(motions: str, n: int, noise: bool, seed: int):
    """Rational images x_j^i (z = 1) and E_jk of a scene like Table 6.1 (translation 100 u.f.l.)."""
    rng = ExactRNG(seed)
    steps = motions.split("-")
    Rs = [ROT[s[1]] for s in steps]
    ps = [100 * AXIS[s[0]] for s in steps]
    m = len(steps) + 1
    Rk, pk = {0: sp.eye(3)}, {0: sp.zeros(3, 1)}
    for i in range(m - 1):  # frame i+1 from frame 0
        Rk[i + 1], pk[i + 1] = Rs[i] * Rk[i], Rs[i] * pk[i] + ps[i]
    E = {}
    for j, k in pairs(m):
        Rkj = Rk[k - 1] * Rk[j - 1].T
        pkj = pk[k - 1] - Rkj * pk[j - 1]
        E[(j, k)] = Rkj.T * hat(pkj)
    pts = []
    while len(pts) < n:
        z = rng.rational(200, 400, 1)
        q = sp.Matrix([rng.rational(-0.5, 0.5) * z, rng.rational(-0.5, 0.5) * z, z])
        qs = [Rk[j] * q + pk[j] for j in range(m)]
        if min(v[2] for v in qs) <= 10:
            continue
        xs = [v / v[2] for v in qs]
        if noise:
            xs = [x + sp.Matrix([sp.Rational(rng._r.randint(-1000, 1000), NOISE_DEN),
                                 sp.Rational(rng._r.randint(-1000, 1000), NOISE_DEN), 0]) for x in xs]
        pts.append(xs)
    return m, E, pts


def grammian_ranks(motions: str, noise: bool, n: int = 4, seed: int = 3) -> tuple[list[int], float]:
    """Exact ranks of G per point, and the smallest reciprocal condition number (mpmath, 30 digits)."""
    m, E, pts = exact_scene(motions, n, noise, seed)
    ranks, rc = [], []
    for xs in pts:
        A = pseudo_array(E, xs, m)
        G = A.T * big_D(m) * A
        ranks.append(int(G.rank()))
        mpmath.mp.dps = 30
        ev = mpmath.eigsy(mpmath.matrix(G.tolist()))[0]
        vals = sorted(float(abs(v)) for v in ev)
        rc.append(vals[0] / vals[-1])
    return ranks, min(rc)


def _line_point_singular() -> tuple[bool, bool]:
    """m = 2: a point on the line of the two centres gives E.X = 0 (generic rotation, symbolic);
    m = 3 (exact scene XY-YZ): a point on the line of centres 1, 2 gives det G = 0."""
    R, p = generic_rotation("r"), vec3("p")
    s = sp.Symbol("s")
    q = -s * R.T * p  # on the line through o1 = 0 and o2 = -R^T p (frame 1)
    x1, x2 = q, R * q + p  # homogeneous images (scale does not matter)
    E = R.T * hat(p)
    ok2 = is_zero(E * x2) and is_zero(E.T * x1)
    m, Es, _ = exact_scene("XY-YZ", 1, False, 1)
    R1 = ROT["Y"]
    q = -3 * R1.T * (100 * AXIS["X"])  # 3 o_2: on the line through o_1 = 0 and o_2
    q2 = R1 * q + 100 * AXIS["X"]
    q3 = ROT["Z"] * q2 + 100 * AXIS["Y"]
    xs = [q, q2, q3]
    G = pseudo_array(Es, xs, m).T * big_D(m) * pseudo_array(Es, xs, m)
    return ok2, sp.simplify(G.det()) == 0


def _parallel_bound() -> bool:
    """Translation along X and rotation about X: e1^T (E x) = 0 and e1^T (E^T x) = 0 for every x."""
    c, s, d = sp.symbols("c s d", real=True)
    R = sp.Matrix([[1, 0, 0], [0, c, -s], [0, s, c]])
    x = vec3("x")
    E = R.T * hat(d * AXIS["X"])
    R2, p2 = R * R, R * (d * AXIS["X"]) + d * AXIS["X"]  # composed motion (1,3): still along X
    E13 = R2.T * hat(p2)
    e1 = AXIS["X"]
    return all(is_zero((e1.T * M * x)[0]) and is_zero((e1.T * M.T * x)[0]) for M in (E, E13))


def derive() -> Section:
    A = sp.Matrix(3, 3, sp.symbols("a1:10"))  # one view's block of E.X, generic (3 constraints)
    ok_psd = is_zero(A.T * D_PAPER * A - (hat(E3) * A).T * (hat(E3) * A))
    ok_line2, ok_line3 = _line_point_singular()
    ok_bound = _parallel_bound()
    cases = [(f"{ax}{ax}-" * (m - 1))[:-1] for m in (3, 4) for ax in ("X", "Z")] + ["XY-YZ", "XY-YZ-ZX"]
    table, value = [], {}
    expected = {}
    for mot in cases:
        m = mot.count("-") + 2
        L = 2 * m - 3
        for noise in (False, True):
            ranks, rc = grammian_ranks(mot, noise)
            key = f"{mot}_{'1px' if noise else 'noise_free'}"
            value[key + "_ranks"] = sorted(set(ranks))
            table.append((mot, m, L, "1 px" if noise else "none", sorted(set(ranks)), rc))
            expected[key] = ranks
    rect = {k: v for k, v in expected.items() if not k.startswith("XY")}
    ok_noise_free = all(set(v) == {k.count("-") + 1} for k, v in rect.items() if "noise_free" in k)
    ok_xx_noisy = set(expected["XX-XX-XX_1px"]) == {4} and set(expected["XX-XX_1px"]) == {3}
    ok_zz_noisy = set(expected["ZZ-ZZ_1px"]) == {3} and set(expected["ZZ-ZZ-ZZ_1px"]) == {5}
    ok_generic = set(expected["XY-YZ_noise_free"]) == {3} and set(expected["XY-YZ-ZX_noise_free"]) == {5}
    checks = (
        check("Comment 1", "G = (hat(e3) E.X)^T (hat(e3) E.X) is positive semidefinite (D = hat(e3)^T hat(e3))",
              ok_psd),
        check("Comment 1", "a point on the line through two camera centres has det G = 0 (m = 2: E.X = 0 for "
              "a generic rotation; m = 3: exact scene)", ok_line2 and ok_line3, "symbolic+numeric"),
        check("Comment 1", "translation along X, rotation about X: every block of E.X is orthogonal to e1 for "
              "every x (noisy or not), so D (E.X) has one nonzero row per view and rank G <= m", ok_bound),
        check("Comment 1", "rectilinear motion, noise-free: rank G = m - 1 < 2m - 3 for every point "
              "(XX-XX, ZZ-ZZ, XX-XX-XX, ZZ-ZZ-ZZ; exact rational scenes)", ok_noise_free, "symbolic+numeric",
              {k: v for k, v in value.items() if "noise_free" in k and not k.startswith("XY")}),
        check("Comment 1", "rectilinear motion with 1 px noise: XX-XX-XX rank 4 < 5 (singular for every "
              "point), XX-XX rank 3 (invertible, ill-conditioned); ZZ-ZZ and ZZ-ZZ-ZZ full rank",
              ok_xx_noisy and ok_zz_noisy, "symbolic+numeric",
              {k: v for k, v in value.items() if "1px" in k and not k.startswith("XY")}),
        check("Comment 1", "generic motion (XY-YZ, XY-YZ-ZX), noise-free: G has full rank 2m - 3",
              ok_generic, "symbolic+numeric", {k: v for k, v in value.items() if k.startswith("XY")}),
    )
    rows = "\n".join(
        f"| {mot} | {m} | {L} | {nz} | {', '.join(map(str, r))} | {'0' if max(r) < L else f'{rc:.0e}'} |"
        for mot, m, L, nz, r, rc in table
    )
    text = f"""\
$G = (E\\cdot X)^T D (E\\cdot X) = (\\hat e_3 E\\cdot X)^T(\\hat e_3 E\\cdot X)$ is a Gram matrix, hence positive
semidefinite.  A point on the line through the centres $o_j, o_k$ has $E_{{jk}} x_k = 0$ and
$E_{{jk}}^T x_j = 0$ (its images are the epipoles), so the column of that pair vanishes and $\\det G = 0$.

**Rectilinear motion.** The block of $E_{{jk}}\\cdot X$ in view $j$ is $E_{{jk}} x_k$, orthogonal to the epipole
$R_{{kj}}^T p_{{kj}}$ of view $j$, and the block in view $k$ is $E_{{jk}}^T x_j$, orthogonal to $p_{{kj}}$ —
for *any* $x$, noisy or not.  When the centres are collinear all epipoles of a view coincide, so every block of
view $j$ lies in one plane $\\perp$ the line.  If the line is parallel to the image plane (XX-XX, YY-YY), that plane
contains $e_3$ and $D = \\mathrm{{diag}}(1,1,0)$ keeps one coordinate of it: $D\\,E\\cdot X$ has one nonzero row per
view and $\\operatorname{{rank}} G \\le m$.  With $2m - 3$ constraints, $G$ is singular for every point when
$m \\ge 4$, with or without noise.  Noise-free, every rectilinear motion gives rank $m - 1$: the tuples of images
consistent with collinear centres form a family of dimension $m + 1$ (a plane through the line, one ray per view),
so only $2m - (m+1) = m - 1$ constraints are independent.

Exact ranks (rational scenes, 4 points each; all points have the same rank; smallest reciprocal condition
number $\\lambda_{{min}}/\\lambda_{{max}}$ of $G$ over the points):

| motions | m | 2m-3 | noise | rank G | min rcond |
|---|---|---|---|---|---|
{rows}

**Verdict on Comment 1.** The claim that $G$ stays invertible under rectilinear motion except for points on the
line is wrong: noise-free, $G$ is singular for every point ($m \\ge 3$); with noise it is singular for every point
when $m \\ge 4$ and the translation is parallel to the image planes, and invertible but ill-conditioned otherwise
(table).  The library therefore selects a reduced independent constraint set per
point in degenerate configurations (`nec_casadi.objective.constraints.select_constraints`).
"""
    errata = (
        Erratum(
            "Comment 1",
            "the Grammian is invertible even when the optical centres lie on a straight line, except for points "
            "on the line",
            "under rectilinear motion rank G = m - 1 < 2m - 3 for every point on noise-free data; with noise, "
            "rank G <= m < 2m - 3 for every point when m >= 4 and the line of centres is parallel to the image "
            "planes (XX-XX-XX: rank 4 of 5); otherwise G is invertible but ill-conditioned",
            "Every block of E.X is orthogonal to the epipole of its view for any x; with collinear centres the "
            "epipoles of a view coincide. Exact ranks from rational scenes in derivations/grammian_rank.py.",
            "nec_casadi.objective.constraints.select_constraints keeps a reduced independent constraint set per point "
            "when most Grammians are singular, and leaves out isolated singular points.",
        ),
    )
    return Section("grammian_rank", "The observability Grammian under rectilinear motion (Comment 1)", text,
                   checks, errata)


__all__ = ["derive", "exact_scene", "grammian_ranks"]
