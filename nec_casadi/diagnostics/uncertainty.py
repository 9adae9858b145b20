"""The uncertainty of a motion estimate: noise level, covariance and per-pair angular spread.

At a minimum of F_n with trivial loss, F_n is four times the first-order reprojection
error (derivations/out/errata.md), so F_n / 4 is a sum of squared whitened residuals
with N - d degrees of freedom: N the number of independent constraints used (the
entries of the selection mask), d = 6m - 7 the dimension of the motion manifold.
Hence sigma^2 = (F_n / 4) / (N - d) and, to first order, Cov = 8 sigma^2 H^-1 with H
the Hessian of F_n in the tangent basis of :mod:`nec_casadi.solvers.manifold`
(omega_1..omega_{m-1} for the rotations, the sphere basis V of (5.6)-(5.7) for the
stacked translation).  The numbers are those of
:func:`nec_casadi.diagnostics.observability.sensitivity_report` (one implementation,
used by ``nec compare`` too); this module decides when they mean something.

They do not when Newton did not converge, when the Hessian has flat directions (the
inverse does not exist: those directions are not determined at all), when there is
no redundancy (N <= d) or when a robust loss was minimized (F_n is then no sum of
squares and its value does not estimate sigma).

References: paper Sections 1 and 5 (eq. 5.5-5.7), eq. 4.18, Comment 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.diagnostics.observability import sensitivity_report


def basis_name(m: int) -> str:
    """The name of the tangent coordinates of the covariance."""
    return f"omega_1..omega_{m - 1}, sphere basis (5.6)-(5.7)"


@dataclass(frozen=True)
class Uncertainty:
    """Predicted spread of an estimate; ``meaningful`` False (with ``reason``) when it is not."""

    status: str  # ok | not_converged | flat_directions | no_redundancy | robust_loss | suspect_minimum | not_observable
    meaningful: bool
    reason: str | None
    sigma: float  # noise std in the units of the metric
    units: str  # "px" (pixel metric) or "calibrated" (the paper's D)
    dof: int  # N - (6m - 7)
    constraints: int  # N
    covariance: np.ndarray  # (6m-7, 6m-7) in the basis named by ``basis``
    basis: str
    rotation_deg: np.ndarray  # (m-1,) sqrt of the trace of each 3x3 rotation block, degrees
    translation_deg: np.ndarray  # (m-1,) angular std of each translation direction, degrees
    relative_scale: np.ndarray  # (m-2,) std of log(|p_{i+1}| / |p_i|)

    @property
    def sigma_px(self) -> float | None:
        """sigma in pixels (pixel metric only)."""
        return self.sigma if self.units == "px" else None

    def to_json(self) -> dict:
        def num(v):
            a = np.asarray(v, float).ravel()
            out = a.tolist()  # Python floats in one call; None where not finite
            if not np.all(np.isfinite(a)):
                out = [None if not f else x for x, f in zip(out, np.isfinite(a).tolist())]
            return out

        cov = self.covariance
        return {
            "status": self.status,
            "meaningful": self.meaningful,
            "reason": self.reason,
            "sigma_px": _finite(self.sigma_px),
            "sigma": _finite(self.sigma),
            "sigma_units": self.units,
            "dof": self.dof,
            "constraints": self.constraints,
            "covariance": [num(r) for r in cov],
            "basis": self.basis,
            "formula": "Cov = 8 sigma^2 H^-1, sigma^2 = (F_n / 4) / (constraints - (6m - 7))",
            "rotation_deg": num(self.rotation_deg),
            "translation_deg": num(self.translation_deg),
            "relative_scale": num(self.relative_scale),
        }


def _finite(v: float | None) -> float | None:
    return float(v) if v is not None and np.isfinite(v) else None


SUSPECT = "suspect minimum"  # the prefix of the notes of nec_casadi.diagnostics.{consistency,degeneracy}


def motion_uncertainty(hessian: np.ndarray, objective: float, mask: np.ndarray, motion: Motion,
                       converged: bool = True, loss: str = "trivial", metric: str = "pixel",
                       null_rtol: float = 1e-7, notes: tuple[str, ...] = (),
                       unobservable: tuple[str, ...] | None = None) -> Uncertainty:
    """Uncertainty at an F_n minimum from its Hessian (tangent basis), value and constraint mask.

    ``notes``: the estimate's; a "suspect minimum" note (a wrong local minimum, or constraints
    in conflict) makes it not meaningful: the covariance is that of a minimum the data do not
    support, its errors are not covered (templeRing 13-16-19: 5.0 / 0.5 deg predicted,
    12.9 / 22.8 deg wrong).  ``unobservable``: the estimate's degenerate directions when it was found
    degenerate (a translation a pure rotation explains within the noise, too few distinct tracks), or None
    (a degenerate configuration alone, rectilinear-like motion with its reduced constraints, is observable): the curvature of such a minimum is the noise's, not the data's (points at 1e5 focal
    lengths: 2-3 deg of translation std predicted, 73-96 deg wrong), so it is not meaningful either.

    References: paper Sections 1 and 5; eq. 4.18 and its erratum (F_n = 4 x reprojection).
    """
    N = int(np.count_nonzero(np.asarray(mask) > 0))
    rep = sensitivity_report(hessian, objective, N, motion, null_rtol)
    status, reason = "ok", None
    if not converged:
        status, reason = "not_converged", "Newton did not converge: the Hessian is not that of a minimum"
    elif rep.near_null:
        status = "flat_directions"
        reason = ("the Hessian has flat directions, not determined by the data: " + "; ".join(rep.near_null)
                  + " (the covariance is the pseudo-inverse, infinite along them)")
    elif rep.dof <= 0:
        status = "no_redundancy"
        reason = f"{N} constraints for {6 * motion.views - 7} unknowns: no residual to estimate the noise"
    elif loss != "trivial":
        status = "robust_loss"
        reason = f"the {loss} loss was minimized: F_n is no sum of squares and does not estimate sigma"
    elif any(n.startswith(SUSPECT) for n in notes):
        status = "suspect_minimum"
        reason = ("the estimate may be a wrong local minimum (see its notes): the covariance of that minimum "
                  "does not bound its error")
    elif unobservable is not None:
        status = "not_observable"
        reason = ("the estimate is degenerate (" + "; ".join(unobservable)
                  + "): the curvature there is the noise's, its covariance does not bound the error")
    units = "px" if metric == "pixel" else "calibrated"
    return Uncertainty(status, status == "ok", reason, rep.sigma, units, rep.dof, N, rep.covariance,
                       basis_name(motion.views), rep.rotation_deg, rep.translation_deg, rep.scale)


def reverse_translation(hessian: np.ndarray, m: int) -> np.ndarray:
    """The Hessian at (R, -P) from the one at (R, P): S H S with S = diag(I, -I).

    F_n(R, -P) = F_n(R, P), and sphere_basis(-P) = sphere_basis(P), so moving along
    V c from -P is moving along -V c from P: the rotation-translation blocks change sign.
    References: paper eq. 5.2, 5.7.
    """
    s = np.ones(hessian.shape[0])
    s[3 * (m - 1):] = -1.0
    return hessian * np.outer(s, s)
