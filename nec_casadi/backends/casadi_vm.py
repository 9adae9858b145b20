"""F_n on the motion manifold: value, Riemannian gradient and exact Hessian.

Evaluates the CasADi Functions of :mod:`nec_casadi.objective.functions` (the CasADi
virtual machine backend), mapping the per-point kernel over the points.  One cost for
every visibility: complete tracks (the pattern with all views) take the fast path of
the m-view kernel mapped over them; points with gaps are grouped by visibility
pattern and each group maps the kernel of its visible sub-sequence
(:mod:`nec_casadi.objective.visibility`).

References: paper eq. 4.18, 5.10-5.12; the Riemannian Newton step of Section 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.objective.cost_inputs import check_cost_inputs, check_point
from nec_casadi.objective.functions import (
    curvature_5_15,
    motion_jets_5_10,
    normalized_epipolar_4_18,
    normalized_epipolar_4_18_pieces,
)
from nec_casadi.objective.losses import Loss, make_loss
from nec_casadi.objective.visibility import (
    group_by_visibility,
    normalized_epipolar_4_18_sub,
    normalized_epipolar_4_18_sub_derivatives,
    pair_curvature_5_15,
    pair_jets_4_2,
    union_pairs,
)
from nec_casadi.solvers.manifold import MotionManifold, sphere_basis


@dataclass(frozen=True)
class Evaluation:
    """F_n, its Riemannian gradient and Hessian in basis coordinates, and the per-point terms."""

    value: float
    gradient: np.ndarray  # (d,)
    hessian: np.ndarray  # (d, d)
    terms: np.ndarray  # per-point t_i (unweighted)


class EvaluatedCost:
    """The pymanopt-style accessors that every cost shares (F_n and the corrected estimator, both backends):
    its gradient and Hessian are those of its one ``evaluate(point)`` (an :class:`Evaluation`)."""

    def evaluate(self, point: Motion) -> Evaluation:
        raise NotImplementedError

    def gradient(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).gradient

    def hessian(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).hessian


def motion_arrays(point: Motion):
    """R = [R_1 ... R_{m-1}] (3 x 3(m-1)), P and the basis V of (5.7)."""
    R = np.hstack(list(point.rotations))
    P = point.stacked_translation
    return R, P, sphere_basis(P)


class NormalizedEpipolarCost(EvaluatedCost):
    """F_n(R, P) = sum_i rho(t_i) for fixed data, masks, visibility and metric.

    x: (n, m, 3) calibrated points (any value where unseen); D: (m, 3, 3) metric blocks;
    mask: (n, 2m-3) constraint weights, for a point seen in views v_0 < ... < v_{r-1}
    the first 2r-3 over ``visible_pairs(views)``; visible: (n, m) bool or None (every
    view sees every point).  ``loss``: 'trivial' (the paper's F_n), 'huber' or
    'cauchy' (or a :class:`nec_casadi.objective.losses.Loss`) on t_i with scale
    ``loss_scale`` (in the units of t, px^2 with the pixel metric; None: 1, or the Loss's own).
    References: paper eq. 4.18, 5.10-5.12.
    """

    def __init__(self, x, D, mask, visible=None, loss: str | Loss = "trivial", loss_scale: float | None = None):
        x, D, mask = check_cost_inputs(x, D, mask, visible)
        self.n, self.m = x.shape[0], x.shape[1]
        self.manifold = MotionManifold(self.m)
        self.rho = make_loss(loss, loss_scale)
        self.loss, self.loss_scale = self.rho.name, self.rho.scale
        self.D = D
        x = np.where(np.isfinite(x), x, 0.0)
        if visible is None or np.all(visible):
            full, groups = np.arange(self.n), []
        else:
            groups, _ = group_by_visibility(visible, mask)
            whole = [g for g in groups if len(g.views) == self.m]
            groups = [g for g in groups if len(g.views) < self.m]
            full = whole[0].index if whole else np.zeros(0, int)
        self.full = full
        self._complete = _CompleteBlock(x[full], self.D, mask[full]) if full.size else None
        self._gaps = _GapsBlock(x, self.D, groups, self.m) if groups else None
        self.pairs = tuple(sorted(set(self._complete.pairs if self._complete else ())
                                  | set(self._gaps.pairs if self._gaps else ())))

    def terms(self, point: Motion) -> np.ndarray:
        """The per-point terms t_i (unweighted; 0 for a point without constraints)."""
        R, P, V = motion_arrays(check_point(point, self.m))
        t = np.zeros(self.n)
        if self._complete is not None:
            t[self.full] = self._complete.terms(R, P, V)
        if self._gaps is not None:
            self._gaps.terms(R, P, V, t)
        return t

    def value(self, point: Motion) -> float:
        return float(np.sum(self.rho(self.terms(point))[0]))

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, Riemannian gradient (5.12) and exact Hessian (5.10) in basis coordinates."""
        R, P, V = motion_arrays(check_point(point, self.m))
        d = self.manifold.dim
        t, g, H = np.zeros(self.n), np.zeros(d), np.zeros((d, d))
        total = 0.0
        for block in (self._complete, self._gaps):
            if block is None:
                continue
            v, gb, Hb = block.evaluate(R, P, V, self.rho, t, self.full)
            total, g, H = total + v, g + gb, H + Hb
        return Evaluation(total, g, (H + H.T) / 2, t)


def _loss_hessian(Je, dF, d1, d2) -> np.ndarray:
    """sum_i rho''(t_i) g_i g_i^T with g_i the unweighted per-point gradients (dF = rho' dt/de)."""
    gi = Je.T @ (dF / np.where(d1 > 0, d1, 1.0)[None, :])
    return (gi * d2[None, :]) @ gi.T


class _CompleteBlock:
    """The points every view sees: the m-view kernel mapped over them (the fast path)."""

    def __init__(self, x, D, mask):
        self.n, self.m = x.shape[0], x.shape[1]
        self.D = D
        self.X = np.ascontiguousarray(x.reshape(self.n, -1).T)
        self.Dflat = np.concatenate([Dj.T.reshape(-1) for Dj in D])  # column-major blocks
        self.mask = np.ascontiguousarray(mask.T)
        self.pairs = tuple((j, k) for j in range(self.m - 1) for k in (j + 1, j + 2) if k < self.m)
        self._value = normalized_epipolar_4_18(self.m).map(self.n, "serial")
        self._pieces = normalized_epipolar_4_18_pieces(self.m).map(
            f"nec_pieces{self.n}", "serial", self.n, [1, 2, 3], []
        )
        self._jets = motion_jets_5_10(self.m)
        self._curv = curvature_5_15(self.m)

    def terms(self, R, P, V) -> np.ndarray:
        e, _ = self._jets(R, P, V)
        return np.array(self._value(self.X, self.Dflat, e, self.mask)).ravel()

    def evaluate(self, R, P, V, rho: Loss, t_out, index):
        e, Je = self._jets(R, P, V)
        t = np.array(self._value(self.X, self.Dflat, e, self.mask)).ravel()
        t_out[index] = t
        r, d1, d2 = rho(t)
        _, dFde, W, S, Y = self._pieces(self.X, self.Dflat, e, Je, self.mask)
        dFde = np.array(dFde) * d1[None, :]  # (9L, n), weighted by rho'
        Je = np.array(Je)
        s = dFde.sum(axis=1)
        H = self._contract(np.array(W), np.array(S), np.array(Y), d1) + np.array(self._curv(R, P, V, s))
        if not rho.trivial:
            H += _loss_hessian(Je, dFde, d1, d2)
        return float(r.sum()), Je.T @ s, H

    def _contract(self, W, S, Y, weight) -> np.ndarray:
        """sum_i weight_i (2 W_i^T G_i^-1 W_i - 2 Y_i^T D Y_i), one BLAS product each.

        Mapped outputs are stacked per point side by side: W, S are (L, n d), Y is (3m, n d).
        """
        n, m = self.n, self.m
        d = 6 * m - 7
        L = W.shape[0]
        Wn = W.reshape(L, n, d) * weight[None, :, None]
        Sn = S.reshape(L, n, d)
        Yn = Y.reshape(m, 3, n, d)
        H = 2.0 * np.einsum("lnd,lne->de", Wn, Sn, optimize=True)
        for j in range(m):
            DY = np.einsum("ab,bnd->and", self.D[j], Yn[j])
            H -= 2.0 * np.einsum("and,ane->de", Yn[j] * weight[None, :, None], DY, optimize=True)
        return (H + H.T) / 2


class _GapsBlock:
    """Points with gaps, by visibility pattern: each group maps its sub-sequence kernel.

    The jets e, de/ddelta of the union of the pairs used and the curvature (5.15)
    of the composed E_jk are one CasADi Function each.  References: paper eq. 4.2, 5.15.
    """

    def __init__(self, x, D, groups, m: int):
        d = 6 * m - 7
        self.pairs = union_pairs(groups)
        where = {p: i for i, p in enumerate(self.pairs)}
        self._jets = pair_jets_4_2(m, self.pairs)
        self._curv = pair_curvature_5_15(m, self.pairs)
        self._groups = []
        for g in groups:
            r, ng = len(g.views), g.index.size
            X = np.ascontiguousarray(x[g.index][:, list(g.views)].reshape(ng, -1).T)
            Df = np.concatenate([D[v].T.reshape(-1) for v in g.views])
            rows = np.concatenate([9 * where[p] + np.arange(9) for p in g.pairs])
            val = normalized_epipolar_4_18_sub(r).map(ng, "serial")
            der = normalized_epipolar_4_18_sub_derivatives(r, d).map(
                f"nec_sub_map{ng}", "serial", ng, [1, 2, 3], [2])
            self._groups.append((g.index, X, Df, rows, np.ascontiguousarray(g.mask.T), val, der))

    def terms(self, R, P, V, t_out) -> None:
        e = np.array(self._jets(R, P, V)[0]).ravel()
        for index, X, Df, rows, W, val, _ in self._groups:
            t_out[index] = np.array(val(X, Df, e[rows], W)).ravel()

    def evaluate(self, R, P, V, rho: Loss, t_out, _index=None):
        e, Je = self._jets(R, P, V)
        e, Je = np.array(e).ravel(), np.array(Je)
        d = Je.shape[1]
        s, H, total = np.zeros(e.size), np.zeros((d, d)), 0.0
        for index, X, Df, rows, W, val, der in self._groups:
            tg = np.array(val(X, Df, e[rows], W)).ravel()
            t_out[index] = tg
            r, d1, d2 = rho(tg)
            total += float(r.sum())
            Jg = Je[rows]
            _, dF, H1 = der(X, Df, e[rows], Jg, W, d1[None, :])
            dF = np.array(dF)
            s[rows] += dF.sum(axis=1)
            H += np.array(H1)
            if not rho.trivial:
                H += _loss_hessian(Jg, dF, d1, d2)
        H += np.array(self._curv(R, P, V, s))
        return total, Je.T @ s, H
