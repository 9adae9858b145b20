"""Missing observations: the rule of (4.4) applied to the sub-sequence of visible views.

A point seen in views v_1 < ... < v_r (r >= 2) uses the pairs (v_a, v_{a+1}) and
(v_a, v_{a+2}) of its visible views: 2r - 3 constraints.  They are independent
(rank of G = 2r - 3) and their gradients span those of *all* r(r-1)/2 pairwise
epipolar constraints among the visible views (same rank), checked exactly on a
rational generic scene for several visibility patterns.

References: paper eq. 4.4, 4.14, Proposition 3.2, Section 3 (Figure 3.2).
"""

from __future__ import annotations

import itertools

import sympy as sp
from nec_casadi.derivations.common import Section, check, hat
from nec_casadi.derivations.grammian_rank import AXIS, ROT
from nec_casadi.derivations.multiview import big_D

PATTERNS = ((1, 3, 4), (1, 2, 4, 5), (2, 5), (1, 3, 5), (1, 2, 3, 4, 5), (2, 3, 5))


def _scene():
    steps = ["XY", "YZ", "ZX", "XZ"]
    m = 5
    Rk, pk = {1: sp.eye(3)}, {1: sp.zeros(3, 1)}
    for i, s in enumerate(steps, start=1):
        Rk[i + 1], pk[i + 1] = ROT[s[1]] * Rk[i], ROT[s[1]] * pk[i] + 100 * AXIS[s[0]]
    q = sp.Matrix([sp.Rational(37, 3), sp.Rational(-21, 2), 250])
    xs = {j: (Rk[j] * q + pk[j]) / (Rk[j] * q + pk[j])[2] for j in range(1, m + 1)}

    def E(j, k):
        Rkj = Rk[k] * Rk[j].T
        return Rkj.T * hat(pk[k] - Rkj * pk[j])

    return xs, E


def _rank(pairs_, views, xs, E) -> int:
    idx = {v: a for a, v in enumerate(views)}
    r = len(views)
    cols = []
    for j, k in pairs_:
        col = sp.zeros(3 * r, 1)
        col[3 * idx[j]: 3 * idx[j] + 3, 0] = E(j, k) * xs[k]
        col[3 * idx[k]: 3 * idx[k] + 3, 0] = E(j, k).T * xs[j]
        cols.append(col)
    A = sp.Matrix.hstack(*cols)
    return int((A.T * big_D(r) * A).rank())


def sub_sequence_pairs(views) -> list[tuple[int, int]]:
    r = len(views)
    return [(views[a], views[b]) for a in range(r) for b in (a + 1, a + 2) if b < r]


def derive() -> Section:
    xs, E = _scene()
    results = {}
    for views in PATTERNS:
        chosen = sub_sequence_pairs(views)
        every = list(itertools.combinations(views, 2))
        results[views] = (len(chosen), _rank(chosen, views, xs, E), _rank(every, views, xs, E))
    ok = all(n == 2 * len(v) - 3 and rc == n and ra == n for v, (n, rc, ra) in results.items())
    value = {"-".join(map(str, v)): {"constraints": n, "rank_chosen": rc, "rank_all_pairs": ra}
             for v, (n, rc, ra) in sorted(results.items())}
    checks = (
        check("4.4", "missing views: (4.4) on the sub-sequence of visible views gives 2r - 3 independent "
              "constraints whose span contains every pairwise epipolar constraint among the r visible views "
              "(exact ranks, generic 5-view scene, 6 visibility patterns)", ok, "symbolic+numeric", value),
    )
    rows = "\n".join(f"| {', '.join(map(str, v))} | {n} | {rc} | {ra} |" for v, (n, rc, ra) in results.items())
    text = f"""\
A point seen only in views $v_1 < \\dots < v_r$ ($r \\ge 2$) is an $r$-view problem in its own right: its relative
motions $g_{{v_b v_a}}$ are compositions of the consecutive motions and its essential matrices are
$E_{{v_a v_b}} = R_{{v_b v_a}}^T \\hat p_{{v_b v_a}}$ (4.2).  The argument for (4.4) applies verbatim to this
sub-sequence.  *Sufficient:* the constraint $(v_1, v_2)$ says that the first two rays meet, at the point $q$.
Inductively, if the rays of $v_a$ and $v_{{a+1}}$ meet at $q$, the constraints $(v_a, v_{{a+2}})$ and
$(v_{{a+1}}, v_{{a+2}})$ make the ray of $v_{{a+2}}$ coplanar with both; unless the centre of $v_{{a+2}}$ lies in the
plane through the centres of $v_a$, $v_{{a+1}}$ and $q$ (not the generic case, Figure 3.2), a ray meeting both
lines passes through $q$.  So all rays meet in one point and every multilinear constraint holds
(Proposition 3.2).  *Minimal:* the $r$ images have $2r$ degrees of freedom and the
consistent tuples (images of one 3D point) form a 3-dimensional family, so at most $2r - 3$ constraints are
independent; the chosen set has exactly $2r - 3$, so for generic geometry it is independent, i.e. $G$ is
invertible.  Using pairs of the *full* sequence instead would lose constraints: a point seen in views 1, 3, 4
keeps only (1, 3) and (3, 4) of the full list and misses (1, 4).

Exact check (rational generic 5-view scene; rank of the Grammian of the chosen pairs and of all pairs):

| visible views | 2r-3 | rank, chosen pairs | rank, all pairs |
|---|---|---|---|
{rows}
"""
    return Section("missing_views", "Missing observations", text, checks)
