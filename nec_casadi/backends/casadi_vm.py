"""F_n on the motion manifold: value, Riemannian gradient and exact Hessian.

Evaluates the CasADi Functions of :mod:`nec_casadi.objective.functions` (the CasADi
virtual machine backend), mapping the per-point kernel over the points.

References: paper eq. 4.18, 5.10-5.12; the Riemannian Newton step of Section 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.objective.functions import (
    curvature_5_15,
    motion_jets_5_10,
    normalized_epipolar_4_18,
    normalized_epipolar_4_18_pieces,
)
from nec_casadi.solvers.manifold import MotionManifold


@dataclass(frozen=True)
class Evaluation:
    value: float
    gradient: np.ndarray  # (d,)
    hessian: np.ndarray  # (d, d)
    terms: np.ndarray  # per-point t_i (unweighted)


def motion_arrays(point: Motion):
    """R = [R_1 ... R_{m-1}] (3 x 3(m-1)), P and the basis V of (5.7)."""
    from nec_casadi.solvers.manifold import sphere_basis

    R = np.hstack(list(point.rotations))
    P = point.stacked_translation
    return R, P, sphere_basis(P)


def robust_loss(t: np.ndarray, loss: str, c: float):
    """rho(t), rho'(t), rho''(t) of the loss on a per-point term t (a squared residual).

    'trivial': rho = t (the paper's F_n); 'huber': t up to c, 2 sqrt(c t) - c beyond;
    'cauchy': c log(1 + t / c).
    """
    if loss == "trivial":
        return t, np.ones_like(t), np.zeros_like(t)
    if loss == "huber":
        small = t <= c
        st = np.sqrt(np.where(small, c, t))
        rho = np.where(small, t, 2 * np.sqrt(c) * st - c)
        d1 = np.where(small, 1.0, np.sqrt(c) / st)
        d2 = np.where(small, 0.0, -0.5 * np.sqrt(c) / st**3)
        return rho, d1, d2
    if loss == "cauchy":
        return c * np.log1p(t / c), 1.0 / (1.0 + t / c), -1.0 / (c * (1.0 + t / c) ** 2)
    raise ValueError(f"unknown loss {loss!r}")


class NormalizedEpipolarCost:
    """F_n(R, P) = sum_i rho(t_i) for fixed data, masks and metric.

    x: (n, m, 3) calibrated points; D: (m, 3, 3) metric blocks; mask: (n, 2m-3).
    ``loss``: 'trivial' (the paper's F_n), 'huber' or 'cauchy' applied to t_i with
    scale ``loss_scale`` (in the units of t, px^2 with the pixel metric).
    """

    def __init__(self, x, D, mask, loss: str = "trivial", loss_scale: float = 1.0):
        self.n, self.m = x.shape[0], x.shape[1]
        self.manifold = MotionManifold(self.m)
        self.X = np.ascontiguousarray(np.where(np.isfinite(x), x, 0.0).reshape(self.n, -1).T)
        self.Dflat = np.concatenate([Dj.T.reshape(-1) for Dj in D])  # column-major blocks
        self.mask = np.ascontiguousarray(np.asarray(mask, float).T)
        self.loss, self.loss_scale = loss, float(loss_scale)
        self._value = normalized_epipolar_4_18(self.m).map(self.n, "serial")
        self._pieces = normalized_epipolar_4_18_pieces(self.m).map(
            f"nec_pieces{self.n}", "serial", self.n, [1, 2, 3], []
        )
        self.D = np.asarray(D, float)
        self._jets = motion_jets_5_10(self.m)
        self._curv = curvature_5_15(self.m)

    def terms(self, point: Motion) -> np.ndarray:
        R, P, V = motion_arrays(point)
        e, _ = self._jets(R, P, V)
        return np.array(self._value(self.X, self.Dflat, e, self.mask)).ravel()

    def _rho(self, t):
        return robust_loss(t, self.loss, self.loss_scale)

    def value(self, point: Motion) -> float:
        return float(np.sum(self._rho(self.terms(point))[0]))

    def evaluate(self, point: Motion) -> Evaluation:
        """Value, Riemannian gradient (5.12) and Hessian (5.10) in basis coordinates."""
        R, P, V = motion_arrays(point)
        e, Je = self._jets(R, P, V)
        t = np.array(self._value(self.X, self.Dflat, e, self.mask)).ravel()
        rho, d1, d2 = self._rho(t)
        _, dFde, W, S, Y = self._pieces(self.X, self.Dflat, e, Je, self.mask)
        dFde = np.array(dFde) * d1[None, :]  # (9L, n), weighted by rho'
        Je = np.array(Je)
        s = dFde.sum(axis=1)
        g = Je.T @ s
        H1 = self._contract(np.array(W), np.array(S), np.array(Y), d1)
        H = H1 + np.array(self._curv(R, P, V, s))
        if self.loss != "trivial":
            gi = Je.T @ (dFde / np.where(d1 > 0, d1, 1.0)[None, :])  # unweighted per-point gradients
            H += (gi * d2[None, :]) @ gi.T
        H = (H + H.T) / 2
        return Evaluation(float(rho.sum()), g, H, t)

    def _contract(self, W, S, Y, weight) -> np.ndarray:
        """sum_i weight_i (2 W_i^T G_i^-1 W_i - 2 Y_i^T D Y_i), one BLAS product each.

        Mapped outputs are stacked per point side by side: W, S are (L, n d), Y is (3m, n d).
        """
        d, n, m = self.manifold.dim, self.n, self.m
        L = W.shape[0]
        Wn = W.reshape(L, n, d) * weight[None, :, None]
        Sn = S.reshape(L, n, d)
        Yn = Y.reshape(m, 3, n, d)
        H = 2.0 * np.einsum("lnd,lne->de", Wn, Sn, optimize=True)
        for j in range(m):
            DY = np.einsum("ab,bnd->and", self.D[j], Yn[j])
            H -= 2.0 * np.einsum("and,ane->de", Yn[j] * weight[None, :, None], DY, optimize=True)
        return (H + H.T) / 2

    # pymanopt-style accessors
    def gradient(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).gradient

    def hessian(self, point: Motion) -> np.ndarray:
        return self.evaluate(point).hessian

