"""The corrected normalized epipolar cost on the motion manifold (CasADi VM).

:class:`LinearizedCost`: sum_i t_i(xbar_i; motion) for fixed linearization points
xbar, with the exact Riemannian gradient and Hessian (the structured chain rule of
objective/corrected.py).  :func:`project_points`: at a fixed motion, iterate the
correction xbar <- x~(xbar) (4.16) to its fixed point, the exact constrained optimum
(4.3)-(4.4) of every point.  :class:`ConstrainedReducedCost`: the reduced objective
f(motion) = sum_i t_i(xbar_i*(motion); motion) = 4 min_{x~ on (4.4)} sum |x~ - x|^2_D,
with its exact gradient (envelope: the xbar-derivative of t vanishes at the fixed
point, derivations/corrected.py) and its exact Hessian (sensitivity of each point's KKT
system, objective/corrected.py constrained_kkt_4_5; ``exact_hessian=False`` gives the
fixed-xbar Hessian instead, with which the trust region creeps).

References: paper eq. 4.3-4.4, 4.16-4.18, 5.10-5.15.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.backends.casadi_vm import Evaluation, motion_arrays
from nec_casadi.comparisons.bundle import triangulate
from nec_casadi.comparisons.constrained import Measurements
from nec_casadi.data.motion import Motion
from nec_casadi.objective.corrected import (
    constrained_kkt_4_5,
    corrected_points_4_16,
    normalized_epipolar_corrected_4_18,
    normalized_epipolar_corrected_4_18_pieces,
)
from nec_casadi.objective.functions import curvature_5_15, motion_jets_5_10
from nec_casadi.solvers.manifold import MotionManifold


@dataclass(frozen=True)
class Projection:
    """Fixed point of the correction at one motion.  ``points``: (3m, n) column per point."""

    points: np.ndarray
    terms: np.ndarray  # t_i at the fixed point (4 x squared correction)
    iterations: int
    converged: bool
    stuck: int = 0  # points whose iteration did not settle (kept at the triangulated start)


class _Data:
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


def project_points(data: _Data, e, start: np.ndarray | None = None, max_iterations: int = 12,
                   rtol: float = 1e-10) -> Projection:
    """Iterate xbar <- x - D A(xbar) G(xbar)^-1 bt / 2 from ``start`` (default x) at motion e.

    A point is done once no coordinate moves by more than rtol (calibrated units); its
    term is t at that xbar (error second order in the move: t is stationary there).  A
    point not done after ``max_iterations`` (a nearly singular Grammian, where the fixed
    point is not isolated and the iteration wanders by round-off) keeps ``start``: the
    projection of its optimally triangulated point, feasible and smooth in the motion.
    References: paper eq. 4.16 (re-linearized), 4.3-4.4.
    """
    step = corrected_points_4_16(data.m).map(data.n, "serial")
    xbar = (data.X if start is None else start).copy()
    first, t = None, np.zeros(data.n)
    done = np.zeros(data.n, bool)
    for it in range(1, max_iterations + 1):
        xt, tn = step(data.X, xbar, data.Dflat, e, data.mask)
        xt, tn = np.array(xt), np.array(tn).ravel()
        first = tn if first is None else first
        moved = np.max(np.abs(xt - xbar), axis=0) if xt.size else np.zeros(data.n)
        now = ~done & (moved <= rtol)
        t[now] = tn[now]
        done |= now
        live = ~done
        xbar[:, live] = xt[:, live]
        if done.all():
            return Projection(xbar, t, it, True)
    stuck = ~done
    if start is not None:
        xbar[:, stuck] = start[:, stuck]
        t[stuck] = first[stuck]
    else:
        t[stuck] = tn[stuck]
    return Projection(xbar, t, max_iterations, False, int(stuck.sum()))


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


class LinearizedCost(_Data):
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

    def gradient(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).gradient

    def hessian(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).hessian


class ConstrainedReducedCost(LinearizedCost):
    """f(motion) = sum_i t_i(xbar_i*(motion)): (4.3)-(4.4) with x~ eliminated exactly.

    Every evaluation projects the points at the motion (from the measured x), so the value
    is a function of the motion alone and a trust-region method on it decreases the exact
    constrained objective.  ``last`` holds the projection of the latest evaluation.
    References: paper eq. 4.3-4.4, 4.16.
    """

    def __init__(self, x, D, mask, exact_hessian: bool = True):
        super().__init__(x, D, mask)
        self.exact_hessian = exact_hessian
        self._kkt = constrained_kkt_4_5(self.m).map(f"nec_kkt{self.n}", "serial", self.n, [2, 3, 4], [])
        self.last: Projection | None = None
        self.meas = metric_measurements(x, D)
        self.Kinv = np.linalg.inv(self.meas.Kmeas)

    def start_points(self, point: Motion) -> np.ndarray:
        """Projections of the points optimally triangulated at the motion (3m, n): feasible."""
        y = triangulate(self.meas, point).projections
        h = np.concatenate([y, np.ones(y.shape[:2] + (1,))], axis=2)
        xt = np.einsum("jab,ijb->ija", self.Kinv, h)
        return np.ascontiguousarray(np.where(np.isfinite(xt), xt, self.X.T.reshape(xt.shape)).reshape(self.n, -1).T)

    def project_at(self, point: Motion, e) -> Projection:
        return project_points(self, e, self.start_points(point))

    def project(self, point: Motion) -> Projection:
        R, P, V = motion_arrays(point)
        e, _ = self.jets(R, P, V)
        return self.project_at(point, e)

    def terms(self, point: Motion) -> np.ndarray:
        return self.project(point).terms

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, exact gradient (envelope) and exact Hessian (KKT sensitivity) of f."""
        R, P, V = motion_arrays(point)
        e, Je = self.jets(R, P, V)
        proj = self.project_at(point, e)
        self.last, self.xbar = proj, proj.points
        if not self.exact_hessian:
            return self.evaluate_at(R, P, V, e, Je)
        K, B, le = (np.array(v) for v in self._kkt(self.X, proj.points, self.Dflat, e, Je, self.mask))
        n, d, s = self.n, self.manifold.dim, K.shape[0]
        Kn = K.reshape(s, n, s).transpose(1, 0, 2)
        Bn = B.reshape(s, n, d).transpose(1, 0, 2)
        H = -4.0 * np.einsum("nsd,nse->de", Bn, np.linalg.solve(Kn, Bn), optimize=True)
        s4 = 4.0 * le.sum(axis=1)
        H += np.array(self.curv(R, P, V, s4))
        return Evaluation(float(proj.terms.sum()), np.array(Je).T @ s4, (H + H.T) / 2, proj.terms)

    def constrained_objective(self, point: Motion) -> float:
        """min_{x~ on (4.4)} sum |x~ - x|^2_D at the motion (units of the metric squared)."""
        return float(np.sum(self.terms(point))) / 4.0
