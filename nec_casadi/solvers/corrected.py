"""The corrected estimator: the constrained optimum (4.3)-(4.4) with the corrected points eliminated.

F_n linearizes the constraints (4.4) at the measured points; the corrected estimator
re-linearizes them at the corrected points until they are the exact constrained
optimum.  It minimizes the reduced objective

    f(R, P) = sum_i t_i(xbar_i*(R, P); R, P) = 4 min_{x~ on (4.4)} sum_i |x~_i - x_i|^2_D

by the trust-region Riemannian Newton method of solvers/newton.py: every evaluation
projects the points onto the constraints at the motion (the correction (4.16) iterated
to its fixed point), the gradient is exact (envelope theorem, derivations/corrected.py),
the Hessian is exact (the sensitivity of each point's KKT system, objective/corrected.py
constrained_kkt_4_5; the Hessian at fixed xbar alone makes the trust region creep).  A step is accepted only when the
exact constrained objective decreases, so the passes cannot oscillate; the fixed point
is a stationary point of (4.3)-(4.4).

References: paper eq. 4.3-4.4, 4.16-4.18, Section 5.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError
from nec_casadi.objective.losses import Loss
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.newton import NewtonOptions, NewtonResult, riemannian_newton

ESTIMATORS = ("corrected", "fn")  # the first is the default


def check_estimator(estimator: str) -> None:
    """One-line InputError for an unknown estimator."""
    if estimator not in ESTIMATORS:
        raise InputError(f"unknown estimator {estimator!r} (use {', '.join(ESTIMATORS)})")


def refine_corrected(x: np.ndarray, D: np.ndarray, mask: np.ndarray, start: Motion | NewtonResult,
                     options: NewtonOptions | None = None, visible: np.ndarray | None = None,
                     loss: Loss | str = "trivial", loss_scale: float | None = None,
                     ) -> tuple[NewtonResult, ConstrainedReducedCost]:
    """Minimize the reduced constrained objective f = sum_i rho(t_i) from ``start``.

    x: (n, m, 3) calibrated points, D: (m, 3, 3) metric blocks, mask: (n, 2m-3) the F_n
    constraint selection, visible: (n, m) or None (complete tracks), loss: as the F_n
    cost's.  ``start``: a motion (estimate_motion passes the 8-point
    initialization: with the exact Hessian, 3-7 iterations at m = 6-8) or an F_n result
    (its minimum is the start; iterations and history then count both stages).
    Returns the Newton result on f and the cost (``last`` holds the corrected points).
    References: paper eq. 4.3-4.4, 4.16.
    """
    cost = ConstrainedReducedCost(x, D, mask, visible=visible, loss=loss, loss_scale=loss_scale)
    if isinstance(start, Motion):
        return riemannian_newton(cost, start, options), cost
    res = riemannian_newton(cost, start.motion, options)
    return replace(res, iterations=start.iterations + res.iterations,
                   history=tuple(start.history) + tuple(res.history)), cost


def corrected_notes(cost: ConstrainedReducedCost, motion: Motion) -> list[str]:
    """A note when the projection onto (4.4) did not converge for some point at the result."""
    proj = cost.project(motion)
    if proj.converged:
        return []
    return [f"corrected estimator: for {proj.stuck} point(s) the correction (4.16) did not settle in "
            f"{proj.iterations} iterations at the result (nearly singular Grammian); they keep their "
            "optimally triangulated projection"]
