"""The paper's multi-view objects in SymPy, built literally from their definitions.

E(m), X~(m) and the pseudo-array multiplication E.X~ by the recursion (4.10)-(4.11),
D by (4.9), G by (4.14) and the per-point term of (4.16)/(4.18).  This is an
implementation independent of ``nec_casadi`` (which builds E.X column by
column), used by the cross-checks.

References: paper eq. 4.8-4.11, 4.14, 4.16, 4.18.
"""

from __future__ import annotations

import sympy as sp
from nec_casadi.derivations.common import D_PAPER


def pairs(m: int) -> list[tuple[int, int]]:
    """1-based constraint pairs of (4.4) in the order of the multipliers (4.8)."""
    out = [(1, 2)]
    for k in range(3, m + 1):
        out += [(k - 2, k), (k - 1, k)]
    return out


def pseudo_array(E: dict, x: list, m: int) -> sp.Matrix:
    """E(m).X(m) by the recursion (4.10)-(4.11); E[(j, k)] 3x3, x[j-1] 3-vectors (1-based views)."""
    if m == 2:
        return sp.Matrix.vstack(E[(1, 2)] * x[1], E[(1, 2)].T * x[0])
    prev = pseudo_array(E, x, m - 1)  # 3(m-1) x (2m-5)
    z = sp.zeros(3, 1)
    Em_Xm = sp.Matrix.vstack(
        sp.Matrix.hstack(E[(m - 2, m)] * x[m - 1], z),
        sp.Matrix.hstack(z, E[(m - 1, m)] * x[m - 1]),
        sp.Matrix.hstack(E[(m - 2, m)].T * x[m - 3], E[(m - 1, m)].T * x[m - 2]),
    )  # 9 x 2: rows of views m-2, m-1, m
    left = sp.Matrix.vstack(prev, sp.zeros(3, 2 * m - 5))
    right = sp.Matrix.vstack(sp.zeros(3 * m - 9, 2), Em_Xm)
    return sp.Matrix.hstack(left, right)


def big_D(m: int, blocks: list | None = None) -> sp.Matrix:
    """D of (4.9) (or per-view blocks, the pixel metric)."""
    blocks = blocks or [D_PAPER] * m
    return sp.diag(*blocks)


def stack(x: list) -> sp.Matrix:
    return sp.Matrix.vstack(*x)


def grammian(A: sp.Matrix, D: sp.Matrix) -> sp.Matrix:
    """G = (E.X)^T D (E.X).  References: paper eq. 4.14."""
    return A.T * D * A


def fn_term(E: dict, x: list, m: int, D: sp.Matrix | None = None, xt: list | None = None) -> sp.Expr:
    """x^T (E.X~) G^-1 (E.X~)^T x (4.16); with xt = None, X~ = X (4.18)."""
    A = pseudo_array(E, xt if xt is not None else x, m)
    D = D if D is not None else big_D(m)
    b = A.T * stack(x)
    G = grammian(A, D)
    return (b.T * G.LUsolve(b))[0]
