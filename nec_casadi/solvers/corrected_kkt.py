"""The KKT path of the corrected cost: a point's constrained optimum by the correction (4.16) iterated.

:func:`project_points`: at a fixed motion, iterate the correction xbar <- x~(xbar) (4.16)
to its fixed point, the exact constrained optimum (4.3)-(4.4) of every point.
:class:`LinearizedCost`: sum_i t_i(xbar_i; motion) for fixed linearization points xbar,
with the exact Riemannian gradient and Hessian (the structured chain rule of
objective/corrected.py).  :class:`Block`: the points of one visibility pattern, with
their KKT system (objective/corrected.py constrained_kkt_4_5) and their chart data
(solvers/corrected_chart.py).  Used by solvers/corrected_cost.py ConstrainedReducedCost.

References: paper eq. 4.3-4.4, 4.16-4.18, 5.10-5.15.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.backends.casadi_vm import EvaluatedCost, Evaluation, motion_arrays
from nec_casadi.comparisons.constrained import Measurements
from nec_casadi.data.motion import Motion
from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.objective.corrected import (
    constrained_kkt_4_5,
    corrected_points_4_16,
    normalized_epipolar_corrected_4_18,
    normalized_epipolar_corrected_4_18_pieces,
)
from nec_casadi.objective.functions import curvature_5_15, motion_jets_5_10
from nec_casadi.objective.visibility import (
    group_by_visibility,
    pair_curvature_5_15,
    pair_jets_4_2,
    union_pairs,
)
from nec_casadi.solvers.corrected_chart import ChartData
from nec_casadi.solvers.manifold import MotionManifold


@dataclass(frozen=True)
class Projection:
    """Fixed point of the correction at one motion.  ``points``: (3m, n) column per point."""

    points: np.ndarray
    terms: np.ndarray  # t_i at the fixed point (4 x squared correction)
    iterations: int
    converged: bool
    stuck: int = 0  # points whose iteration did not settle (kept at the triangulated start)
    chart: int = 0  # points evaluated in the chart of their 3D point (solvers/corrected_chart.py)


class Columns:
    """Some columns (points) of a PointData, for project_points on the KKT-path points only."""

    def __init__(self, data, which: np.ndarray):
        self.n, self.m, self.D, self.Dflat = which.size, data.m, data.D, data.Dflat
        self.X = np.ascontiguousarray(data.X[:, which])
        self.mask = np.ascontiguousarray(data.mask[:, which])


class PointData:
    """Column-major data arrays shared by the costs (x, D, mask as the F_n cost)."""

    def __init__(self, x, D, mask):
        self.n, self.m = x.shape[0], x.shape[1]
        self.manifold = MotionManifold(self.m)
        self.X = np.ascontiguousarray(np.where(np.isfinite(x), x, 0.0).reshape(self.n, -1).T)
        self.Dflat = np.concatenate([Dj.T.reshape(-1) for Dj in D])
        self.D = np.asarray(D, float)
        self.mask = np.ascontiguousarray(np.asarray(mask, float).T)
        self.jets = motion_jets_5_10(self.m)
        self.curv = curvature_5_15(self.m)


def _passes(data: PointData, e, xbar: np.ndarray, max_iterations: int, rtol: float):
    """The passes xbar <- x~(xbar) (4.16) from ``xbar`` (modified): (xbar, t, done, first, passes, last t).

    ``passes``: per point, the pass at which it settled (max_iterations when not).
    """
    step = corrected_points_4_16(data.m).map(data.n, "serial")
    first, t, tn = None, np.zeros(data.n), np.zeros(data.n)
    done, passes = np.zeros(data.n, bool), np.full(data.n, max_iterations)
    for it in range(1, max_iterations + 1):
        xt, tn = step(data.X, xbar, data.Dflat, e, data.mask)
        xt, tn = np.array(xt), np.array(tn).ravel()
        first = tn if first is None else first
        moved = np.max(np.abs(xt - xbar), axis=0) if xt.size else np.zeros(data.n)
        now = ~done & (moved <= rtol)
        t[now], passes[now] = tn[now], it
        done |= now
        xbar[:, ~done] = xt[:, ~done]
        if done.all():
            break
    return xbar, t, done, first, passes, tn


def project_points(data: PointData, e, start: np.ndarray | None = None, max_iterations: int = 12,
                   rtol: float = 1e-10) -> Projection:
    """Iterate xbar <- x - D A(xbar) G(xbar)^-1 bt / 2 from ``start`` (default x) at motion e.

    A point is done once no coordinate moves by more than rtol (calibrated units); its
    term is t at that xbar (error second order in the move: t is stationary there).  A
    point not done after ``max_iterations`` (a nearly singular Grammian, where the fixed
    point is not isolated and the iteration wanders by round-off) keeps ``start``: the
    projection of its optimally triangulated point, feasible and smooth in the motion.
    References: paper eq. 4.16 (re-linearized), 4.3-4.4.
    """
    xbar, t, done, first, passes, tn = _passes(data, e, (data.X if start is None else start).copy(),
                                               max_iterations, rtol)
    if done.all():
        return Projection(xbar, t, int(passes.max(initial=0)), True)
    stuck = ~done
    if start is not None:
        xbar[:, stuck] = start[:, stuck]
        t[stuck] = first[stuck]
    else:
        t[stuck] = tn[stuck]
    lost = stuck & ~np.isfinite(t)  # G singular even at the start: the feasible start's own distance
    t[lost] = 4.0 * squared_distance(data, xbar[:, lost], lost)
    return Projection(xbar, t, max_iterations, False, int(stuck.sum()))


@dataclass(frozen=True)
class MeasuredStart:
    """The passes of (4.16) from the measured points (xbar = x) of one block.

    ``ok`` (block-local): the points that settled at a strict local minimum of (4.3)-(4.4)
    (:func:`second_order_ok`); the others take the triangulated start.  ``passes``: per point.
    """

    points: np.ndarray
    terms: np.ndarray
    ok: np.ndarray
    passes: np.ndarray


def measured_points(data: PointData, e, max_iterations: int = 12, rtol: float = 1e-10) -> MeasuredStart:
    """The correction (4.16) iterated from xbar = x (Kanatani's iterated Sampson correction at m = 2).

    No 3D point: a point is accepted when its passes settle (as project_points) with G positive
    definite and :func:`second_order_ok` holds at its fixed point.  References: paper eq. 4.16, 4.3-4.4.
    """
    xbar, t, done, _, passes, _ = _passes(data, e, data.X.copy(), max_iterations, rtol)
    ok = done & np.isfinite(t)
    if ok.any():
        idx = np.nonzero(ok)[0]
        ok[idx] = second_order_ok(data, e, xbar[:, idx], idx)
    return MeasuredStart(xbar, t, ok, passes)


def second_order_ok(data: PointData, e, xbar: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Whether the augmented Lagrangian Hessian of each point at its fixed point xbar is positive definite.

    Kuu = blockdiag(2 D_j2^-1) + sum_l w_l lambda_l (E_l2 at (u_j, u_k)), lambda = G^-1 bt at xbar,
    augmented by g_a c_a c_a^T for the constraints with w_a = 1 (c_a = column a of Kul,
    g_a = mean diag(Kuu) / |c_a|^2: nec_corrected_kkt.h's augment).  The augmented KKT matrix is
    congruent to K, so a positive definite Kuu' means K has one negative eigenvalue per kept
    constraint: the reduced Hessian on the constraints' tangent space is positive definite, a strict
    local minimum (not a saddle of the up to six stationary points of the two-view problem).
    Sufficient, not necessary (a too small g_a rejects a minimum: it then takes the triangulated
    start).  The C's nec_i_measured_check is the same test (Cholesky).  References: paper eq. 4.3-4.4, 4.10.
    """
    m, k = data.m, which.size
    L = 2 * m - 3
    pairs = constraint_pairs(m)
    x, w = data.X[:, which], data.mask[:, which]
    Es = [np.asarray(e[9 * l: 9 * l + 9], float).reshape(3, 3).T for l in range(L)]
    xb = xbar.reshape(m, 3, k)
    aj = np.stack([w[l] * (Es[l] @ xb[j]) for l, (j, _) in enumerate(pairs)])  # (L, 3, k)
    ak = np.stack([w[l] * (Es[l].T @ xb[kk]) for l, (_, kk) in enumerate(pairs)])
    z = (2.0 * x - xbar).reshape(m, 3, k)
    bt = np.stack([np.einsum("ak,ak->k", z[j], aj[l]) + np.einsum("ak,ak->k", z[kk], ak[l])
                   for l, (j, kk) in enumerate(pairs)]).T  # (k, L)
    G = np.zeros((k, L, L))
    for l, (j, kk) in enumerate(pairs):
        G[:, l, l] += 1.0 - w[l]
        for q, (jq, kq) in enumerate(pairs):
            for vl, al in ((j, aj[l]), (kk, ak[l])):
                for vq, aq in ((jq, aj[q]), (kq, ak[q])):
                    if vl == vq:
                        G[:, l, q] += np.einsum("ak,ab,bk->k", al, data.D[vl], aq)
    lam = np.linalg.solve(G, bt[:, :, None])[:, :, 0]
    NU = 2 * m
    Kuu = np.zeros((k, NU, NU))
    Kul = np.zeros((k, NU, L))
    for j in range(m):
        Kuu[:, 2 * j: 2 * j + 2, 2 * j: 2 * j + 2] = 2.0 * np.linalg.inv(data.D[j][:2, :2])
    for l, (j, kk) in enumerate(pairs):
        blk = (w[l] * lam[:, l])[:, None, None] * Es[l][None, :2, :2]
        Kuu[:, 2 * j: 2 * j + 2, 2 * kk: 2 * kk + 2] += blk
        Kuu[:, 2 * kk: 2 * kk + 2, 2 * j: 2 * j + 2] += blk.transpose(0, 2, 1)
        Kul[:, 2 * j: 2 * j + 2, l] = aj[l][:2].T
        Kul[:, 2 * kk: 2 * kk + 2, l] = ak[l][:2].T
    sc = np.trace(Kuu, axis1=1, axis2=2) / NU
    for l in range(L):
        c = Kul[:, :, l]
        cc = np.einsum("ka,ka->k", c, c)
        g = np.where((w[l] == 1.0) & (cc > 0.0), sc / np.where(cc > 0.0, cc, 1.0), 0.0)
        Kuu += g[:, None, None] * np.einsum("ka,kb->kab", c, c)
    return np.linalg.eigvalsh((Kuu + Kuu.transpose(0, 2, 1)) / 2)[:, 0] > 0.0


def squared_distance(data: PointData, xt: np.ndarray, which: np.ndarray) -> np.ndarray:
    """|x~ - x|^2_D per point (the objective of (4.3)) for the points ``which``; xt (3m, k)."""
    out = np.zeros(xt.shape[1])
    for j in range(data.m):
        r = xt[3 * j: 3 * j + 2] - data.X[3 * j: 3 * j + 2][:, which]
        out += np.einsum("ak,ab,bk->k", r, np.linalg.inv(data.D[j][:2, :2]), r)
    return out


def metric_measurements(x: np.ndarray, D: np.ndarray) -> Measurements:
    """Measurements in the units of the metric D: y = C x with C^T C the inverse of D's 2x2 block.

    For the pixel metric D_j = diag(K2^-1 K2^-T, 0) this is K up to a rotation of the
    image plane; |C (x~ - x)|^2 = (x~ - x)^T D^+ (x~ - x), the objective of (4.3).
    """
    m = x.shape[1]
    C = np.repeat(np.eye(3)[None], m, axis=0)
    for j in range(m):
        C[j, :2, :2] = np.linalg.cholesky(np.linalg.inv(D[j][:2, :2])).T
    vis = np.isfinite(x).all(axis=2)
    xx = np.where(vis[:, :, None], x, 0.0)
    y = np.einsum("jab,ijb->ija", C, xx)[:, :, :2]
    return Measurements(xx, np.where(vis[:, :, None], y, np.nan), C, vis, np.asarray(D, float), "metric")


class LinearizedCost(PointData, EvaluatedCost):
    """sum_i t_i(xbar_i; R, P) for fixed xbar (3m, n): value, exact gradient and Hessian."""

    def __init__(self, x, D, mask, xbar: np.ndarray | None = None):
        super().__init__(x, D, mask)
        self.xbar = self.X if xbar is None else np.ascontiguousarray(xbar)
        self._value = normalized_epipolar_corrected_4_18(self.m).map(self.n, "serial")
        self._pieces = normalized_epipolar_corrected_4_18_pieces(self.m).map(
            f"nec_corrected_pieces{self.n}", "serial", self.n, [2, 3, 4], []
        )

    def terms(self, point: Motion) -> np.ndarray:
        R, P, V = motion_arrays(point)
        e, _ = self.jets(R, P, V)
        return np.array(self._value(self.X, self.xbar, self.Dflat, e, self.mask)).ravel()

    def value(self, point: Motion) -> float:
        return float(np.sum(self.terms(point)))

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, Riemannian gradient and exact Hessian (basis coordinates, paper eq. 5.10)."""
        R, P, V = motion_arrays(point)
        e, Je = self.jets(R, P, V)
        return self.evaluate_at(R, P, V, e, Je)

    def evaluate_at(self, R, P, V, e, Je) -> Evaluation:
        t, dFde, W, S, Y = self._pieces(self.X, self.xbar, self.Dflat, e, Je, self.mask)
        t = np.array(t).ravel()
        s = np.array(dFde).sum(axis=1)
        g = np.array(Je).T @ s
        H = self._contract(np.array(W), np.array(S), np.array(Y)) + np.array(self.curv(R, P, V, s))
        return Evaluation(float(t.sum()), g, (H + H.T) / 2, t)

    def _contract(self, W, S, Y) -> np.ndarray:
        """sum_i 2 W_i^T G_i^-1 W_i - 2 Y_i^T D Y_i (mapped outputs side by side per point)."""
        d, n, m = self.manifold.dim, self.n, self.m
        L = W.shape[0]
        H = 2.0 * np.einsum("lnd,lne->de", W.reshape(L, n, d), S.reshape(L, n, d), optimize=True)
        Yn = Y.reshape(m, 3, n, d)
        for j in range(m):
            DY = np.einsum("ab,bnd->and", self.D[j], Yn[j])
            H -= 2.0 * np.einsum("and,ane->de", Yn[j], DY, optimize=True)
        return H


class Block(PointData):
    """The points of one visibility pattern over their r visible views (r = m: complete tracks).

    ``rows``: the rows of the cost's stacked essentials e for this pattern's pairs.
    """

    def __init__(self, index, x, D, mask, views, rows, d: int):
        super().__init__(x, D, mask)
        self.index, self.views, self.rows, self.d = index, tuple(views), rows, d
        self._kkt_maps: dict[int, object] = {}
        # the chart's candidates: every constraint of the point's pattern kept
        self.eligible = np.nonzero(np.all(self.mask == 1.0, axis=0))[0]
        W = np.stack([np.linalg.inv(Dj[:2, :2]) for Dj in self.D])
        self.chart = ChartData(self.X.T.reshape(self.n, self.m, 3)[:, :, :2], W)

    def kkt(self, count: int):
        """constrained_kkt_4_5 mapped over ``count`` points (the KKT-path points of the block)."""
        if count not in self._kkt_maps:
            self._kkt_maps[count] = constrained_kkt_4_5(self.m, self.d).map(
                f"nec_kkt{count}", "serial", count, [2, 3, 4], [])
        return self._kkt_maps[count]


def visibility_blocks(x, D, mask, visible, m: int):
    """The blocks of the points and the stacked pairs: all points in one block when complete.

    Returns (blocks, pairs, jets, curvature): e, de/ddelta of the pairs and their (5.15).
    """
    d = 6 * m - 7
    if visible is None or np.all(visible):
        pairs = tuple(constraint_pairs(m))
        rows = np.arange(9 * len(pairs))
        block = Block(np.arange(x.shape[0]), x, D, mask, range(m), rows, d)
        return [block], pairs, motion_jets_5_10(m), curvature_5_15(m)
    groups, _ = group_by_visibility(visible, mask)
    pairs = union_pairs(groups)
    where = {p: i for i, p in enumerate(pairs)}
    blocks = []
    for g in groups:
        rows = np.concatenate([9 * where[p] + np.arange(9) for p in g.pairs])
        blocks.append(Block(g.index, x[g.index][:, list(g.views)], D[list(g.views)], g.mask, g.views, rows, d))
    return blocks, pairs, pair_jets_4_2(m, pairs), pair_curvature_5_15(m, pairs)


def point_rows(views) -> np.ndarray:
    """Rows of the (3m, n) point arrays for the given views."""
    return np.concatenate([3 * v + np.arange(3) for v in views])
