"""F_n with missing observations: each point uses the views that see it.

A point seen in views v_0 < v_1 < ... < v_{r-1} (r >= 2) contributes the
normalized epipolar term (4.18) of the sub-sequence of its visible views, with
the constraint set (4.4) applied to that sub-sequence: consecutive *visible*
views (v_a, v_{a+1}) and the next-but-one (v_a, v_{a+2}), 2r-3 constraints.
The essential matrix of any pair j < k is composed exactly from the
consecutive motions, E_jk = R_kj^T hat(p_kj) with R_kj = R_{k-1}...R_j and
p_kj = R_{k-1} p_{k-1,j} + p_{k-1} (4.2); for k = j+2 this equals (5.14).

Points are grouped by visibility pattern (the gap path of the one cost,
:class:`nec_casadi.backends.casadi_vm.NormalizedEpipolarCost`; complete tracks take
its m-view fast path); one per-point kernel per sub-sequence length r (the structured exact Hessian of :mod:`nec_casadi.objective.functions`, with the
tangent dimension d = 6m-7 of the full problem as a parameter) is mapped over
each group.  The jets e, de/ddelta of the union of the pairs used and the
curvature term (5.15) of the composed E_jk are one CasADi Function each.

Why the set stays minimal and sufficient: the visible sub-sequence is itself an
r-view problem whose motions are compositions of the consecutive ones, and the
paper's argument for (4.4) (rank of the multiple-view matrix, Section 4)
applies to it verbatim: 2r-3 constraints, independent for generic geometry,
and they imply every other bilinear constraint among the r views.

References: paper eq. 4.2, 4.4, 4.14, 4.18, 5.10, 5.14-5.15.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from nec_casadi.objective.constraints import visible_pairs
from nec_casadi.objective.functions import (
    geodesic_point,
    hat,
    motion_symbols,
    normalized_epipolar_4_18,
    normalized_epipolar_4_18_derivatives,
)


@dataclass(frozen=True)
class PatternGroup:
    """Points sharing one visibility pattern; ``pairs`` are global view pairs of (4.4)."""

    views: tuple[int, ...]
    index: np.ndarray  # (n_g,) point indices
    pairs: tuple[tuple[int, int], ...]
    mask: np.ndarray  # (n_g, 2r-3): the first 2r-3 columns of the contract mask


def group_by_visibility(visible: np.ndarray, mask: np.ndarray | None = None) -> tuple[list[PatternGroup], np.ndarray]:
    """Groups of points by visibility pattern, and the indices of points seen < 2 times.

    ``mask``: the (n, 2m-3) contract mask (first 2r-3 entries per point over
    ``visible_pairs(views)``); None = all ones.
    """
    visible = np.asarray(visible, bool)
    counts = visible.sum(axis=1)
    dropped = np.nonzero(counts < 2)[0]
    groups = []
    pats, inv = np.unique(visible, axis=0, return_inverse=True)
    inv = np.asarray(inv).ravel()
    for g, pat in enumerate(pats):
        views = tuple(int(v) for v in np.nonzero(pat)[0])
        if len(views) < 2:
            continue
        idx = np.nonzero(inv == g)[0]
        L = 2 * len(views) - 3
        gm = np.ones((idx.size, L)) if mask is None else np.asarray(mask, float)[idx, :L]
        groups.append(PatternGroup(views, idx, visible_pairs(views), gm))
    return groups, dropped


def _composed_essentials(Rs, ps, pairs):
    """E_jk = R_kj^T hat(p_kj) for arbitrary j < k by composition.  References: paper eq. 4.2."""
    out = []
    for j, k in pairs:
        R, p = Rs[j], ps[j]
        for i in range(j + 1, k):
            R, p = Rs[i] @ R, Rs[i] @ p + ps[i]
        out.append(R.T @ hat(p))
    return out


def union_pairs(groups: list[PatternGroup]) -> tuple[tuple[int, int], ...]:
    """The sorted union of the view pairs the groups use."""
    return tuple(sorted({p for g in groups for p in g.pairs}))


def mask_by_pair(mask: np.ndarray, visible: np.ndarray) -> tuple[tuple[tuple[int, int], ...], np.ndarray]:
    """The contract mask re-laid over the union of the pairs used: (pairs, (n, len(pairs)) mask).

    The layout of the Ipopt comparisons (nec_casadi.comparisons), one column per view pair.
    """
    groups, _ = group_by_visibility(visible, mask)
    pairs = union_pairs(groups)
    col = {p: i for i, p in enumerate(pairs)}
    out = np.zeros((np.asarray(visible).shape[0], len(pairs)))
    for g in groups:
        out[np.ix_(g.index, [col[p] for p in g.pairs])] = g.mask
    return pairs, out


@cache
def pair_jets_4_2(m: int, pairs: tuple[tuple[int, int], ...]) -> ca.Function:
    """(R, P, V) -> e (entries of E_jk for ``pairs``, column-major), de/ddelta.  Eq. 4.2, 5.10."""
    R, P, V, delta = motion_symbols(m)
    Rs, ps = geodesic_point(R, P, V, delta, m)
    e = ca.vertcat(*[ca.vec(E) for E in _composed_essentials(Rs, ps, pairs)])
    zero = ca.DM.zeros(6 * m - 7)
    e0 = ca.substitute(e, delta, zero)
    Je0 = ca.substitute(ca.jacobian(e, delta), delta, zero)
    return ca.Function(f"pair_jets_4_2_m{m}_L{len(pairs)}", [R, P, V], [e0, Je0], ["R", "P", "V"], ["e", "Je"])


@cache
def pair_curvature_5_15(m: int, pairs: tuple[tuple[int, int], ...]) -> ca.Function:
    """Hessian of s^T e(delta) at delta = 0 for composed E_jk.  References: paper eq. 5.15."""
    R, P, V, delta = motion_symbols(m)
    s = ca.SX.sym("s", 9 * len(pairs))
    Rs, ps = geodesic_point(R, P, V, delta, m)
    e = ca.vertcat(*[ca.vec(E) for E in _composed_essentials(Rs, ps, pairs)])
    H = ca.substitute(ca.hessian(ca.dot(s, e), delta)[0], delta, ca.DM.zeros(6 * m - 7))
    return ca.Function(f"pair_curvature_5_15_m{m}_L{len(pairs)}", [R, P, V, s], [H], ["R", "P", "V", "s"], ["H"])


@cache
def normalized_epipolar_4_18_sub(r: int) -> ca.Function:
    """One point's term b^T G^-1 b over its r visible views: (4.18) for r views.

    References: paper eq. 4.18; the Function is nec_casadi.objective.functions.normalized_epipolar_4_18(r).
    """
    return normalized_epipolar_4_18(r)


@cache
def normalized_epipolar_4_18_sub_derivatives(r: int, d: int) -> ca.Function:
    """Weighted term, gradient in e and Hessian part H1 (d x d) for r visible views.

    The structured Hessian of nec_casadi.objective.functions (derived in derivations/fn_hessian.py)
    with the tangent dimension d of the full m-view problem instead of 6r-7.
    References: paper eq. 4.18, 5.10.
    """
    return normalized_epipolar_4_18_derivatives(r, d)
