"""The two solves around the re-selection of constraints: where the first one stops (issue 13 item 3).

estimate_motion selects the constraints at the start, solves, re-applies the selection
rule at the estimate (its epipoles and their uncertainty) and solves again on the final
masks.  The first solve need not converge: it stops once its Newton step is within
RESELECT_STD standard deviations (:func:`coarse_rtol`), provided it is in Newton's quadratic
region (:func:`settled`; else it is finished), and the rule is applied at the Newton
prediction of its minimum (:func:`predicted_minimum`).  Measured (benchmarks/bench_iterations.py,
docs/optimality.md "Iterations"): the masks and minima of the previous rule (a full first
solve), 1-4 fewer iterations.

References: paper Section 5 (Newton), Comment 1 (Grammian).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.solvers.newton import NewtonResult

RESELECT_STD = 1.0  # the first solve stops once its Newton step is below this many standard deviations
# (measured, 20 trials n = 100: 1 and 3 reach main's minima; 10 stops before the quadratic region)


def coarse_rtol(mask: np.ndarray, m: int, std: float = RESELECT_STD) -> float:
    """Decrement tolerance of the first solve: stop once the Newton step is within ``std`` standard deviations.

    With sigma^2 = (F / 4) / (N - d) (N constraints used, d = 6m-7) and Cov = 8 sigma^2 H^-1
    (nec_casadi.diagnostics.observability), the Newton step p = -H^-1 g has
    p^T Cov^-1 p = dec (N - d) / (2 F), dec = g^T H^-1 g; so dec / 2 <= std^2 F / (N - d).
    The selection rule is applied at the Newton prediction of the minimum from there
    (:func:`predicted_minimum`, error second order) and the second solve ends the iteration
    on the final masks (quadratic: 1-2 steps).
    References: paper Section 5; Comment 1.
    """
    dof = int(np.count_nonzero(mask)) - (6 * m - 7)
    return std**2 / max(dof, 1)


SETTLED_DECREASE = 0.25  # the first solve's last step lowered F by at most this fraction: near its minimum
SETTLED_STEP = 0.01  # ... and its Newton step is at most this long (radians / sphere arc)


def hessian_eigen(res: NewtonResult) -> tuple[np.ndarray, np.ndarray]:
    """The eigendecomposition of the result's symmetrized Hessian, shared by :func:`settled`,
    :func:`predicted_minimum` and the re-selection's covariance (observability.motion_covariance):
    the solver's own (``res.eigen``, the C Newton's last nec_eigh) when it has it."""
    if res.eigen is not None:
        return res.eigen
    return np.linalg.eigh((res.hessian + res.hessian.T) / 2)


def settled(res: NewtonResult, eigen: tuple[np.ndarray, np.ndarray] | None = None) -> bool:
    """Whether a coarse stop is in Newton's quadratic region: Hessian positive definite, Newton
    step at most SETTLED_STEP (the selection moves with the epipoles in absolute terms: in
    fig6.2's 5 px two-view trials 1 std is 6-9 deg and the Newton prediction is 1-4 deg off,
    enough to change the masks; at n = 100, m = 8-10 the step there is ~0.004) and the
    last accepted step (there must be one) lowered F by at most SETTLED_DECREASE of it (the std rule, relative to
    F, is then loose by at most sqrt(1.25); measured at m = 8, n = 100: last steps of 1-11%).

    Far from the minimum F is inflated, so the decrement rule of :func:`coarse_rtol` (relative
    to F) is loose there.  ``eigen``: :func:`hessian_eigen` of ``res`` when already computed.
    References: paper Section 5.
    """
    lam, Q = hessian_eigen(res) if eigen is None else eigen
    if not (lam[0] > 1e-7 * abs(lam[-1])):
        return False
    if np.linalg.norm((Q.T @ res.gradient) / lam) > SETTLED_STEP:
        return False
    before = [F for F, _, _ in res.history if F > res.value]  # F before each accepted step
    return bool(before) and before[-1] - res.value <= SETTLED_DECREASE * abs(res.value)


def predicted_minimum(res: NewtonResult, eigen: tuple[np.ndarray, np.ndarray] | None = None) -> NewtonResult:
    """``res`` moved by its Newton step -H^-1 g along the geodesic (5.8)-(5.9): where the minimum is predicted.

    The first solve stops within RESELECT_STD standard deviations of its minimum; the selection
    rule moves with the epipoles at that scale, so it is applied at the Newton prediction of the
    minimum (error second order in the step), not at the stopping point.  ``res`` unchanged when
    its Hessian is not positive definite; ``eigen`` as in :func:`settled`.
    References: paper eq. 5.8-5.10 (Newton step).
    """
    lam, Q = hessian_eigen(res) if eigen is None else eigen
    if not (lam[0] > 0 and np.all(np.isfinite(res.gradient))):
        return res
    step = -(Q @ ((Q.T @ res.gradient) / lam))
    return replace(res, motion=MotionManifold(res.motion.views).exp(res.motion, step))
