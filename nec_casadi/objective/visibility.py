"""F_n with missing observations: each point uses the views that see it.

A point seen in views v_0 < v_1 < ... < v_{r-1} (r >= 2) contributes the
normalized epipolar term (4.18) of the sub-sequence of its visible views, with
the constraint set (4.4) applied to that sub-sequence: consecutive *visible*
views (v_a, v_{a+1}) and the next-but-one (v_a, v_{a+2}), 2r-3 constraints.
The essential matrix of any pair j < k is composed exactly from the
consecutive motions, E_jk = R_kj^T hat(p_kj) with R_kj = R_{k-1}...R_j and
p_kj = R_{k-1} p_{k-1,j} + p_{k-1} (4.2); for k = j+2 this equals (5.14).

Points are grouped by visibility pattern; one per-point kernel per sub-sequence
length r (the structured exact Hessian of :mod:`nec_casadi.objective.functions`, with the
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

from dataclasses import dataclass, replace
from functools import cache

import casadi as ca
import numpy as np

from nec_casadi.backends.casadi_vm import Evaluation, motion_arrays, robust_loss
from nec_casadi.data.motion import Motion
from nec_casadi.objective.constraints import constraint_pairs, grammians, reciprocal_condition
from nec_casadi.objective.functions import (
    _geodesic_point,
    _hat,
    _motion_symbols,
    normalized_epipolar_4_18,
    normalized_epipolar_4_18_derivatives,
)
from nec_casadi.solvers.manifold import MotionManifold


@dataclass(frozen=True)
class PatternGroup:
    """Points sharing one visibility pattern; ``pairs`` are global view pairs of (4.4)."""

    views: tuple[int, ...]
    index: np.ndarray  # (n_g,) point indices
    pairs: tuple[tuple[int, int], ...]
    mask: np.ndarray  # (n_g, 2r-3)
    rcond: np.ndarray | None = None  # (n_g,) reciprocal condition of the full G (select_partial)


def visible_pairs(views) -> tuple[tuple[int, int], ...]:
    """(4.4) on the sub-sequence of visible views, in global view numbers."""
    return tuple((views[a], views[b]) for a, b in constraint_pairs(len(views)))


def group_by_visibility(visible: np.ndarray) -> tuple[list[PatternGroup], np.ndarray]:
    """Groups of points by visibility pattern, and the indices of points seen < 2 times."""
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
        groups.append(PatternGroup(views, idx, visible_pairs(views), np.ones((idx.size, 2 * len(views) - 3))))
    return groups, dropped


def _composed_essentials(Rs, ps, pairs):
    """E_jk = R_kj^T hat(p_kj) for arbitrary j < k by composition.  References: paper eq. 4.2."""
    out = []
    for j, k in pairs:
        R, p = Rs[j], ps[j]
        for i in range(j + 1, k):
            R, p = Rs[i] @ R, Rs[i] @ p + ps[i]
        out.append(R.T @ _hat(p))
    return out


@cache
def pair_jets_4_2(m: int, pairs: tuple[tuple[int, int], ...]) -> ca.Function:
    """(R, P, V) -> e (entries of E_jk for ``pairs``, column-major), de/ddelta.  Eq. 4.2, 5.10."""
    R, P, V, delta = _motion_symbols(m)
    Rs, ps = _geodesic_point(R, P, V, delta, m)
    e = ca.vertcat(*[ca.vec(E) for E in _composed_essentials(Rs, ps, pairs)])
    zero = ca.DM.zeros(6 * m - 7)
    e0 = ca.substitute(e, delta, zero)
    Je0 = ca.substitute(ca.jacobian(e, delta), delta, zero)
    return ca.Function(f"pair_jets_4_2_m{m}_L{len(pairs)}", [R, P, V], [e0, Je0], ["R", "P", "V"], ["e", "Je"])


@cache
def pair_curvature_5_15(m: int, pairs: tuple[tuple[int, int], ...]) -> ca.Function:
    """Hessian of s^T e(delta) at delta = 0 for composed E_jk.  References: paper eq. 5.15."""
    R, P, V, delta = _motion_symbols(m)
    s = ca.SX.sym("s", 9 * len(pairs))
    Rs, ps = _geodesic_point(R, P, V, delta, m)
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


class PartialNormalizedEpipolarCost:
    """F_n = sum_i rho(t_i), t_i over the views point i is seen in.

    x: (n, m, 3) calibrated points (NaN where unseen); D: (m, 3, 3); groups from
    :func:`group_by_visibility` (masks possibly reduced by :func:`select_partial`).
    Same interface as :class:`nec_casadi.backends.casadi_vm.NormalizedEpipolarCost`.
    """

    def __init__(self, x, D, groups: list[PatternGroup], loss: str = "trivial", loss_scale: float = 1.0):
        self.n, self.m = x.shape[0], x.shape[1]
        self.manifold = MotionManifold(self.m)
        self.loss, self.loss_scale = loss, float(loss_scale)
        d = 6 * self.m - 7
        self.pairs = tuple(sorted({p for g in groups for p in g.pairs}))
        where = {p: i for i, p in enumerate(self.pairs)}
        self._jets = pair_jets_4_2(self.m, self.pairs)
        self._curv = pair_curvature_5_15(self.m, self.pairs)
        self._groups = []
        for g in groups:
            r, ng = len(g.views), g.index.size
            X = np.ascontiguousarray(x[g.index][:, list(g.views)].reshape(ng, -1).T)
            Df = np.concatenate([D[v].T.reshape(-1) for v in g.views])
            rows = np.concatenate([9 * where[p] + np.arange(9) for p in g.pairs])
            val = normalized_epipolar_4_18_sub(r).map(ng, "serial")
            der = normalized_epipolar_4_18_sub_derivatives(r, d).map(
                f"nec_sub_map{ng}", "serial", ng, [1, 2, 3], [2])
            self._groups.append((g, X, Df, rows, np.ascontiguousarray(g.mask.T), val, der))

    def terms(self, point: Motion) -> np.ndarray:
        R, P, V = motion_arrays(point)
        e = np.array(self._jets(R, P, V)[0]).ravel()
        t = np.zeros(self.n)
        for g, X, Df, rows, W, val, _ in self._groups:
            t[g.index] = np.array(val(X, Df, e[rows], W)).ravel()
        return t

    def value(self, point: Motion) -> float:
        return float(np.sum(robust_loss(self.terms(point), self.loss, self.loss_scale)[0]))

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, Riemannian gradient and exact Hessian (5.10) in basis coordinates."""
        R, P, V = motion_arrays(point)
        e, Je = self._jets(R, P, V)
        e, Je = np.array(e).ravel(), np.array(Je)
        d = Je.shape[1]
        s, H, t = np.zeros(e.size), np.zeros((d, d)), np.zeros(self.n)
        total = 0.0
        for g, X, Df, rows, W, val, der in self._groups:
            tg = np.array(val(X, Df, e[rows], W)).ravel()
            t[g.index] = tg
            rho, d1, d2 = robust_loss(tg, self.loss, self.loss_scale)
            total += float(rho.sum())
            Jg = Je[rows]
            _, dF, H1 = der(X, Df, e[rows], Jg, W, d1[None, :])
            dF = np.array(dF)
            s[rows] += dF.sum(axis=1)
            H += np.array(H1)
            if self.loss != "trivial":
                gi = Jg.T @ (dF / np.where(d1 > 0, d1, 1.0)[None, :])
                H += (gi * d2[None, :]) @ gi.T
        H += np.array(self._curv(R, P, V, s))
        return Evaluation(total, Je.T @ s, (H + H.T) / 2, t)

    def gradient(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).gradient

    def hessian(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).hessian


def select_partial(x, D, groups: list[PatternGroup], motion: Motion, threshold: float = 1e-9,
                   reduce: bool = True):
    """Per-group Grammian selection (Comment 1) at ``motion``: reduced masks and dropped points.

    A point whose Grammian has reciprocal condition below ``threshold`` keeps a
    greedy independent subset of its constraints (consecutive visible pairs
    first) when ``reduce``, else it is left out.  Returns (groups with masks,
    unobservable point indices, reduced point indices, degenerate_configuration).
    References: paper eq. 4.14, Comment 1.
    """
    from nec_casadi.geometry import essential

    out, unobs, reduced, n_sing, n_all = [], [], [], 0, 0
    for g in groups:
        r = len(g.views)
        xs = x[g.index][:, list(g.views)]
        E = [essential(*motion.pair(j, k)) for j, k in g.pairs]
        _, G = grammians(xs, E, D[list(g.views)], constraint_pairs(r))
        rc = reciprocal_condition(G)
        mask = np.ones((g.index.size, 2 * r - 3))
        order = [l for l, (a, b) in enumerate(constraint_pairs(r)) if b == a + 1]
        order += [l for l, (a, b) in enumerate(constraint_pairs(r)) if b == a + 2]
        for i in np.nonzero(rc < threshold)[0]:
            keep = np.zeros(2 * r - 3)
            if reduce:
                for l in order:
                    trial = keep.copy()
                    trial[l] = 1.0
                    idx = np.nonzero(trial)[0]
                    if reciprocal_condition(G[i][np.ix_(idx, idx)][None])[0] >= threshold:
                        keep = trial
            mask[i] = keep
            (reduced if keep.any() else unobs).append(int(g.index[i]))
        out.append(replace(g, mask=mask, rcond=rc))
        n_sing += int(np.sum(rc < threshold))
        n_all += g.index.size
    return out, tuple(sorted(unobs)), tuple(sorted(reduced)), bool(n_all and n_sing >= 0.5 * n_all)
