"""The corrected normalized epipolar cost on the motion manifold (CasADi VM).

:class:`ConstrainedReducedCost`: the reduced objective
f(motion) = sum_i t_i(xbar_i*(motion); motion) = 4 min_{x~ on (4.4)} sum |x~ - x|^2_D,
with its exact gradient (envelope: the xbar-derivative of t vanishes at the fixed
point, derivations/corrected.py) and its exact Hessian: a fully constrained point in the
chart of its 3D point (solvers/corrected_chart.py), the others by the sensitivity of their
KKT system (solvers/corrected_kkt.py, objective/corrected.py constrained_kkt_4_5;
``exact_hessian=False`` gives the fixed-xbar Hessian instead, with which the trust region
creeps); and the Gauss-Newton model of that Hessian (:meth:`~ConstrainedReducedCost.model_hessian`).

References: paper eq. 4.3-4.4, 4.16-4.18, 5.10-5.15.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.backends.casadi_vm import EvaluatedCost, Evaluation, motion_arrays
from nec_casadi.comparisons.bundle import triangulate
from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError
from nec_casadi.objective.chart import camera_poses_curvature, camera_poses_jets
from nec_casadi.objective.losses import Loss, make_loss
from nec_casadi.solvers.corrected_chart import block_cameras, chart_motion_derivatives, split_points
from nec_casadi.solvers.corrected_kkt import (
    Block,
    Columns,
    LinearizedCost,
    Projection,
    measured_points,
    metric_measurements,
    point_rows,
    project_points,
    visibility_blocks,
)
from nec_casadi.solvers.manifold import MotionManifold

PATHS = ("chart", "kkt")
STARTS = ("triangulated", "measured")  # where the passes of (4.16) start; "measured": xbar = x, then fallback


def default_start(m: int, start: str | None = None) -> str:
    """The start of the passes of (4.16): ``start`` if given, else "measured" at m = 2 (the same minima as
    the triangulated start, twice as fast: docs/optimality.md, "The two-view start"), else "triangulated".
    One-line InputError for an unknown start."""
    start = ("measured" if m == 2 else "triangulated") if start is None else start
    if start not in STARTS:
        raise InputError(f"unknown corrected-cost start {start!r} (use {', '.join(STARTS)})")
    return start


NEWTON_STARTS = ("fn", "given")  # where the corrected Newton starts: F_n's minimum from the given start, or the start
FN_STAGE_RTOL = 1e-8  # the F_n stage's decrement tolerance (at least; NEC_FN_STAGE_RTOL of nec_corrected_newton.c)


def default_newton_start(m: int, newton_start: str | None = None) -> str:
    """Where the corrected Newton starts: ``newton_start`` if given, else "fn" at m = 2 (F_n's Newton (4.18) from
    the given start first, then the corrected Newton from F_n's minimum: 1 corrected iteration instead of 2-3, the
    same minimum; docs/optimality.md, "The F_n stage"), else "given" (at m >= 6 F_n has other basins).  One-line
    InputError for an unknown value.  References: paper eq. 4.18; Section 5."""
    newton_start = ("fn" if m == 2 else "given") if newton_start is None else newton_start
    if newton_start not in NEWTON_STARTS:
        raise InputError(f"unknown corrected Newton start {newton_start!r} (use {', '.join(NEWTON_STARTS)})")
    return newton_start


class CorrectedCost(EvaluatedCost):
    """What both backends of the corrected estimator share: the accessors of :class:`EvaluatedCost` and the
    constrained objective (4.3) from the terms t_i = 4 min |x~_i - x_i|^2_D.  References: paper eq. 4.3-4.4."""

    def terms(self, point: Motion) -> np.ndarray:
        raise NotImplementedError

    def constrained_objective(self, point: Motion) -> float:
        """min_{x~ on (4.4)} sum |x~ - x|^2_D at the motion (units of the metric squared)."""
        return float(np.sum(self.terms(point))) / 4.0


class ConstrainedReducedCost(CorrectedCost):
    """f(motion) = sum_i rho(t_i(xbar_i*(motion))): (4.3)-(4.4) with x~ eliminated exactly.

    The cost contract of the F_n cost, ``Cost(x, D, mask, visible=None, loss=, loss_scale=)``:
    a point seen in views v_0 < ... < v_{r-1} uses (4.4) on that sub-sequence (as F_n,
    nec_casadi.objective.visibility), with the composed E_jk of the pairs that skip views.
    Every evaluation projects the points at the motion (from the measured x), so the value
    is a function of the motion alone and a trust-region method on it decreases the exact
    constrained objective (the loss ``rho`` on each point's term: a robust reprojection
    error without 3D points).  ``last`` holds the projection of the latest evaluation.
    ``path``: "chart" (default) evaluates every point whose constraints are all kept in the
    chart of its 3D point (solvers/corrected_chart.py: 3 unknowns, no fixed-point passes)
    and the others by their KKT system; "kkt" uses the KKT system for every point.  The
    fixed-xbar Hessian (``exact_hessian=False``) always uses the KKT path's projection.
    ``start``: "triangulated" (the default at m > 2) starts the passes of (4.16) of a KKT-path point at the
    projections of its optimally triangulated point; "measured" first iterates them from xbar = x
    for every point (no 3D point; Kanatani's iterated Sampson correction at m = 2) and keeps a point
    there when it settles at a strict local minimum (corrected_kkt.measured_points); the others take
    the path above (the default at m = 2: :func:`default_start`; docs/optimality.md, "The two-view start").
    References: paper eq. 4.3-4.4, 4.16.
    """

    def __init__(self, x, D, mask, exact_hessian: bool = True, visible=None,
                 loss: str | Loss = "trivial", loss_scale: float | None = None, path: str = "chart",
                 start: str | None = None):
        if path not in PATHS:
            raise InputError(f"unknown corrected-cost path {path!r} (use {', '.join(PATHS)})")
        x, mask, D = np.asarray(x, float), np.asarray(mask, float), np.asarray(D, float)
        self.n, self.m = x.shape[0], x.shape[1]
        self.start = default_start(self.m, start)
        self.manifold = MotionManifold(self.m)
        self.rho = make_loss(loss, loss_scale)
        self.loss, self.loss_scale = self.rho.name, self.rho.scale
        self.exact_hessian = exact_hessian
        self.path = path if exact_hessian else "kkt"
        vis = np.isfinite(x).all(axis=2) if visible is None else np.asarray(visible, bool)
        self.visible = None if np.all(vis) else vis
        if not exact_hessian and self.visible is not None:
            raise InputError("the fixed-xbar Hessian (exact_hessian=False) needs complete tracks")
        x = np.where(vis[:, :, None], x, np.nan)
        self.blocks, self.pairs, self.jets, self.curv = visibility_blocks(x, D, mask, self.visible, self.m)
        self.cam_jets, self.cam_curv = camera_poses_jets(self.m), camera_poses_curvature(self.m)
        self.X = np.zeros((3 * self.m, self.n))
        for b in self.blocks:
            self.X[point_rows(b.views), b.index[:, None]] = b.X.T
        self.meas = metric_measurements(x, D)
        self.Kinv = np.linalg.inv(self.meas.Kmeas)
        self.last: Projection | None = None
        self._state: tuple = (None,)  # (motion, charts, Ja, rho', the KKT points' Hessian) of the last evaluate
        self._linearized = LinearizedCost(x, D, mask) if not exact_hessian else None

    def start_points(self, point: Motion, structure=None) -> np.ndarray:
        """Projections of the points optimally triangulated at the motion (3m, n): feasible."""
        y = (triangulate(self.meas, point) if structure is None else structure).projections
        h = np.concatenate([y, np.ones(y.shape[:2] + (1,))], axis=2)
        xt = np.einsum("jab,ijb->ija", self.Kinv, h)
        return np.ascontiguousarray(np.where(np.isfinite(xt), xt, self.X.T.reshape(xt.shape)).reshape(self.n, -1).T)

    def project_at(self, point: Motion, e) -> Projection:
        """Every point's constrained optimum at the motion: chart points, then the fixed point
        of the correction (4.16) for the others."""
        return self._project(point, e)[0]

    def _cameras(self, point: Motion) -> np.ndarray:
        return np.array(self.cam_jets(*motion_arrays(point))[0]).ravel()

    def _project(self, point: Motion, e, a: np.ndarray | None = None):
        structure = None  # the triangulated points, built when a point needs them
        start = None  # the KKT path's triangulated starts, built when a block has such points
        if self.path == "chart" and a is None:
            a = self._cameras(point)
        e = np.array(e).ravel()
        pts, t = self.X.copy(), np.zeros(self.n)
        its, stuck, chart, charts, kkts, meas = 0, 0, 0, [], [], []
        for b in self.blocks:
            rows = point_rows(b.views)
            rest, kkt = np.arange(b.n), np.zeros(0, int)
            if self.start == "measured":
                ms = measured_points(b, e[b.rows])
                kkt, rest = np.nonzero(ms.ok)[0], np.nonzero(~ms.ok)[0]
                pts[rows[:, None], b.index[kkt][None, :]] = ms.points[:, kkt]
                t[b.index[kkt]] = ms.terms[kkt]
                its = max(its, int(ms.passes[kkt].max(initial=0)))
            meas.append(kkt)
            ch = None
            if rest.size:
                structure = triangulate(self.meas, point) if structure is None else structure
                ch, tri = (split_points(b.chart, np.intersect1d(b.eligible, rest), structure.points[b.index],
                                        block_cameras(b.views, a)) if self.path == "chart" else (None, rest))
                tri = np.intersect1d(tri, rest)
                if ch is not None:
                    pts[rows[:, None], b.index[ch.index][None, :]] = ch.points
                    t[b.index[ch.index]] = ch.terms
                    its, chart = max(its, ch.steps), chart + ch.index.size
                if tri.size:
                    start = self.start_points(point, structure) if start is None else start
                    data = b if tri.size == b.n else Columns(b, tri)
                    pb = project_points(data, e[b.rows], np.ascontiguousarray(start[rows][:, b.index[tri]]))
                    pts[rows[:, None], b.index[tri][None, :]] = pb.points
                    t[b.index[tri]] = pb.terms
                    its, stuck = max(its, pb.iterations), stuck + pb.stuck
                kkt = np.union1d(kkt, tri)
            charts.append(ch)
            kkts.append(kkt)
        return Projection(pts, t, its, stuck == 0, stuck, chart), charts, kkts, meas

    def project(self, point: Motion) -> Projection:
        R, P, V = motion_arrays(point)
        e, _ = self.jets(R, P, V)
        return self.project_at(point, e)

    def terms(self, point: Motion) -> np.ndarray:
        """Per-point terms t_i = 4 |x~_i - x_i|^2_D at the constrained optimum (unweighted)."""
        return self.project(point).terms

    def value(self, point: Motion) -> float:
        return float(np.sum(self.rho(self.terms(point))[0]))

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, exact gradient (envelope) and exact Hessian (KKT sensitivity or chart) of f."""
        R, P, V = motion_arrays(point)
        e, Je = self.jets(R, P, V)
        a, Ja = (np.array(v) for v in self.cam_jets(R, P, V)) if self.path == "chart" else (None, None)
        a = None if a is None else a.ravel()
        proj, charts, kkts, meas = self._project(point, e, a)
        self.last = proj
        if not self.exact_hessian:
            self._linearized.xbar = proj.points
            return self._linearized.evaluate_at(R, P, V, e, Je)
        e, Je = np.array(e).ravel(), np.array(Je)
        d = self.manifold.dim
        H, s4 = np.zeros((d, d)), np.zeros(e.size)
        sa = None if a is None else np.zeros(a.size)
        r, d1, d2 = self.rho(proj.terms)
        H_kkt = np.zeros((d, d))  # of the KKT-path points from the triangulated start
        H_meas = np.zeros((d, d))  # of those from the measured start
        for b, kkt, ms in zip(self.blocks, kkts, meas):
            for part, Hp in ((kkt, H_kkt),) if ms.size == 0 else ((ms, H_meas), (np.setdiff1d(kkt, ms), H_kkt)):
                if part.size:
                    Hb, sb = self._kkt_part(b, part, proj, e, Je, d1, d2)
                    Hp += Hb
                    s4[b.rows] += sb
        H += H_kkt + H_meas
        self._state = (point, charts, Ja, d1, H_kkt, (meas, proj, e, Je))  # what model_hessian needs
        for b, ch in zip(self.blocks, charts):
            if ch is not None:
                gi = b.index[ch.index]
                s_b, H_b = chart_motion_derivatives(ch, b.views, d1[gi], None if self.rho.trivial else d2[gi], Ja)
                sa += s_b
                H += H_b
        if any(kkt.size for kkt in kkts):  # the essentials' curvature of the KKT-path points (zero without them)
            H += np.array(self.curv(R, P, V, s4))
        g = Je.T @ s4
        if sa is not None and proj.chart:
            H += np.array(self.cam_curv(R, P, V, sa))
            g = g + Ja.T @ sa
        return Evaluation(float(r.sum()), g, (H + H.T) / 2, proj.terms)

    def model_hessian(self, point: Motion) -> np.ndarray | None:
        """The Gauss-Newton model of the Hessian at ``point``: the chart points' positive semi-definite
        part (solvers/corrected_chart.py, rho' weights), the same model of the measured-start points
        (by their KKT system, :meth:`_kkt_part` gauss_newton) plus the other KKT-path points' exact part, without
        the cameras' and the essentials' curvature (first order in the residuals).  The Newton step uses
        it where the exact Hessian is indefinite (solvers/newton.py).  None on the KKT path alone
        (its reduced Hessian has no such split).  References: paper eq. 4.3-4.4, Section 5.
        """
        if self.path != "chart" or not self.exact_hessian:
            return None
        if self._state[0] is not point:
            self.evaluate(point)
        _, charts, Ja, d1, Hm, (meas, proj, e, Je) = self._state
        Hm = Hm.copy()
        for b, ms in zip(self.blocks, meas):  # measured-start points: the chart's model, by their KKT system
            if ms.size:
                Hm += self._kkt_part(b, ms, proj, e, Je, d1, None, gauss_newton=True)[0]
        for b, ch in zip(self.blocks, charts):
            if ch is not None:
                Hm += chart_motion_derivatives(ch, b.views, d1[b.index[ch.index]], None, Ja, b.chart.W)[1]
        return (Hm + Hm.T) / 2

    def _kkt_part(self, b: Block, kkt: np.ndarray, proj: Projection, e, Je, d1, d2, gauss_newton: bool = False):
        """Hessian and d t / d e (weighted by rho') of the block's KKT-path points ``kkt``.

        ``gauss_newton``: the sensitivity with the multipliers' second-order terms dropped (Kuu =
        blockdiag(2 D_j2^-1), B_u = 0): 4 B_lambda^T N^-1 B_lambda, the Gauss-Newton model of the
        reprojection error with the point eliminated (what the chart's model is for a point with
        every constraint kept; the C's point_hessian with gn set)."""
        d = self.manifold.dim
        rows = point_rows(b.views)
        idx = b.index[kkt]
        xt = np.ascontiguousarray(proj.points[rows][:, idx])
        X, mask = (b.X, b.mask) if kkt.size == b.n else (b.X[:, kkt], b.mask[:, kkt])
        K, B, le = (np.array(v) for v in b.kkt(kkt.size)(X, xt, b.Dflat, e[b.rows], Je[b.rows], mask))
        n, sz = kkt.size, K.shape[0]
        Kn = K.reshape(sz, n, sz).transpose(1, 0, 2)
        Bn = B.reshape(sz, n, d).transpose(1, 0, 2)
        if gauss_newton:
            nu = 2 * b.m
            Kn, Bn = Kn.copy(), Bn.copy()
            Kn[:, :nu, :nu] = 0.0
            for j in range(b.m):
                Kn[:, 2 * j: 2 * j + 2, 2 * j: 2 * j + 2] = 2.0 * np.linalg.inv(b.D[j][:2, :2])
            Bn[:, :nu] = 0.0
        # a point whose KKT system is not finite (G singular at its start, the projection
        # stuck) keeps its term but adds no derivative: counted in the stuck note
        ok = np.isfinite(Kn).all(axis=(1, 2)) & np.isfinite(Bn).all(axis=(1, 2)) & np.isfinite(le).all(axis=0)
        w = np.where(ok, d1[idx], 0.0)
        if not ok.all():
            Kn, Bn, le = Kn.copy(), Bn.copy(), np.where(ok[None, :], le, 0.0)
            Kn[~ok], Bn[~ok] = np.eye(sz), 0.0
        H = -4.0 * np.einsum("nsd,nse->de", Bn * w[:, None, None], np.linalg.solve(Kn, Bn), optimize=True)
        s_b = 4.0 * le  # (9 L_b, n): d t_i / d e
        if not self.rho.trivial and d2 is not None:
            gi = Je[b.rows].T @ s_b
            H += (gi * np.where(ok, d2[idx], 0.0)[None, :]) @ gi.T
        return H, s_b @ w
