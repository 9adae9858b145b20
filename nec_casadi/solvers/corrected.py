"""The corrected estimator: the constrained optimum (4.3)-(4.4) with the corrected points eliminated.

F_n linearizes the constraints (4.4) at the measured points; the corrected estimator
re-linearizes them at the corrected points until they are the exact constrained
optimum.  It minimizes the reduced objective

    f(R, P) = sum_i t_i(xbar_i*(R, P); R, P) = 4 min_{x~ on (4.4)} sum_i |x~_i - x_i|^2_D

by the trust-region Riemannian Newton method of solvers/newton.py: every evaluation
projects the points onto the constraints at the motion (the correction (4.16) iterated
to its fixed point), the gradient is exact (envelope theorem, derivations/corrected.py),
the Hessian is exact (the sensitivity of each point's KKT system, objective/corrected.py
constrained_kkt_4_5; the Hessian at fixed xbar alone makes the trust region creep).  A point
with every constraint kept is evaluated, by default, in the chart of its 3D point (3 unknowns
instead of the KKT system's 4r-3, the same term and derivatives: objective/chart.py,
solvers/corrected_chart.py, derivations/chart.py).  A step is accepted only when the
exact constrained objective decreases, so the passes cannot oscillate; the fixed point
is a stationary point of (4.3)-(4.4).

References: paper eq. 4.3-4.4, 4.16-4.18, Section 5.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.motion import Motion
from nec_casadi.errors import InputError
from nec_casadi.objective.constraints import ConstraintSelection
from nec_casadi.objective.losses import Loss, make_loss
from nec_casadi.solvers.corrected_cost import (
    FN_STAGE_RTOL,
    ConstrainedReducedCost,
    default_newton_start,
)
from nec_casadi.solvers.newton import (
    DEFAULT_OPTIONS,
    NewtonOptions,
    NewtonResult,
    riemannian_newton,
)
from nec_casadi.status import Status

ESTIMATORS = ("corrected", "fn")  # the first is the default


def check_estimator(estimator: str) -> None:
    """One-line InputError for an unknown estimator."""
    if estimator not in ESTIMATORS:
        raise InputError(f"unknown estimator {estimator!r} (use {', '.join(ESTIMATORS)})")


def c_supports(visible: np.ndarray | None, rho: Loss, path: str = "chart", newton_start: str = "given") -> bool:
    """Whether the generated C has the corrected estimator for these tracks, this loss and path: the trivial
    loss; tracks with gaps of more than two views on the chart path without the F_n stage (a point with gaps that then must take the
    KKT path is found only during the solve: :class:`~nec_casadi.backends.generated_corrected.GapsUnsupported`).
    References: docs/codegen.md, "Tracks with gaps and the C backend"."""
    complete = visible is None or bool(np.all(visible))
    return rho.trivial and (complete or (path == "chart" and newton_start != "fn" and np.shape(visible)[1] > 2))


def python_reason(visible: np.ndarray | None, rho: Loss) -> str:
    """Why the corrected estimator of a ``backend="c"`` estimate ran in Python (its note)."""
    if not rho.trivial:
        return "its generated C has the trivial loss only"
    # complete tracks with the trivial loss always run in C (c_supports): here the tracks have gaps
    return ("its generated C takes tracks with gaps on the chart path only (more than two views, no F_n stage) "
            "and not a point with gaps that must take the KKT path (a constraint dropped, or a failed chart check)")


def keep_noise_flagged(sel: ConstraintSelection, visible: np.ndarray | None) -> ConstraintSelection:
    """The corrected estimator's masks: a point the noise rule alone reduces keeps every constraint.

    The noise rule (nec_casadi.objective.constraints.select) drops a constraint whose gradient
    in x is within noise_k standard deviations of its noise: there the first-order elimination
    of F_n (4.16) breaks down.  The corrected estimator eliminates x~ exactly (the chart of the
    point's 3D point, or the fixed point of (4.16) and its KKT system) and never linearizes at
    x, so such a point loses nothing by keeping its constraints, and dropping them discards
    information bundle adjustment uses (docs/optimality.md, "The noise rule and the corrected
    estimator").  Points whose full Grammian fails the dependence threshold (rectilinear motion,
    a trifocal plane) keep the reduced set.  ``noise_kept`` lists the points so kept (they are
    no longer in ``reduced`` / ``unobservable``).  References: paper eq. 4.4, 4.14, Comment 1.
    """
    seen = np.full(sel.mask.shape[0], sel.mask.shape[1]) if visible is None else (
        2 * np.asarray(visible, bool).sum(axis=1) - 3)
    noisy = (seen >= 1) & (sel.rcond >= sel.threshold)
    if sel.snr is not None and sel.noise_k > 0:
        noisy &= sel.snr < sel.noise_k**2
    else:
        noisy &= False
    if not noisy.any():
        return sel
    mask = sel.mask.copy()
    mask[noisy] = np.arange(mask.shape[1])[None, :] < seen[noisy][:, None]
    kept = np.flatnonzero(noisy)
    drop = set(kept.tolist())
    return replace(sel, mask=mask, reduced=tuple(i for i in sel.reduced if i not in drop),
                   unobservable=tuple(i for i in sel.unobservable if i not in drop), noise_kept=tuple(kept.tolist()))


def noise_kept_notes(sel: ConstraintSelection) -> list[str]:
    """What :func:`keep_noise_flagged` did, as a note."""
    if not sel.noise_kept:
        return []
    return [f"{len(sel.noise_kept)} point(s) have an epipolar gradient within {sel.noise_k:g} standard deviations "
            "of its noise (near an epipole; F_n would reduce their constraints): the corrected estimator keeps "
            "them all, it eliminates the corrected points exactly"]


def refine_corrected(x: np.ndarray, D: np.ndarray, mask: np.ndarray, start: Motion | NewtonResult,
                     options: NewtonOptions | None = None, visible: np.ndarray | None = None,
                     loss: Loss | str = "trivial", loss_scale: float | None = None, backend: str = "python",
                     path: str = "chart", correction_start: str | None = None,
                     newton_start: str | None = None) -> tuple[NewtonResult, object]:
    """Minimize the reduced constrained objective f = sum_i rho(t_i) from ``start``.

    x: (n, m, 3) calibrated points, D: (m, 3, 3) metric blocks, mask: (n, 2m-3) the F_n
    constraint selection, visible: (n, m) or None (complete tracks), loss: as the F_n
    cost's.  ``start``: a motion (estimate_motion passes the 8-point
    initialization: with the exact Hessian, 3-7 iterations at m = 6-8) or an F_n result
    (its minimum is the start; iterations and history then count both stages).
    ``backend``: "python" (ConstrainedReducedCost, the CasADi VM) or "c" (the whole
    iteration in the generated C, nec_corrected.c: the same steps; the cost returned is
    the C one, :class:`nec_casadi.backends.generated_corrected.CCorrectedCost`, where :func:`c_supports`; a
    point with gaps that must take the KKT path makes the C give up and the Python cost solve instead).
    ``path``: how each point's term and derivatives are evaluated, "chart" (the default:
    a point with every constraint kept by its 3D point's chart, solvers/corrected_chart.py;
    the others by their KKT system) or "kkt" (every point by its KKT system; docs/optimality.md).
    ``correction_start``: where each point's passes of (4.16) start (the costs' ``start``), "triangulated" or "measured" (xbar = x, no 3D
    point; a point that does not settle at a strict local minimum there takes the path above); None
    (default): "measured" at m = 2, "triangulated" otherwise (corrected_cost.default_start;
    docs/optimality.md, "The two-view start").
    ``newton_start``: "fn" (F_n's Newton (4.18) from ``start`` on the same mask and loss first, then the corrected
    Newton from its minimum; iterations and history count both stages; in C one call, NEC_START_FN) or "given"
    (the corrected Newton from ``start``); None (default): "given" when ``start`` is an F_n result, else
    corrected_cost.default_newton_start(m) ("fn" at m = 2: 1 corrected iteration instead of 2-3, the same
    minimum; docs/optimality.md, "The F_n stage").
    Returns the Newton result on f and the cost (``last`` holds the corrected points; the C cost's
    ``project(result.motion)`` is the C solve's own projection there, not evaluated again).
    References: paper eq. 4.3-4.4, 4.16.
    """
    first = start if isinstance(start, Motion) else start.motion
    rho = make_loss(loss, loss_scale)
    if backend not in ("python", "c"):
        raise InputError(f"unknown backend {backend!r} (use python or c)")
    stage = "given" if newton_start is None and not isinstance(start, Motion) else newton_start
    stage = default_newton_start(np.shape(x)[1] if np.ndim(x) == 3 else 0, stage)  # a bad x: the costs' error
    res = None
    if backend == "c" and c_supports(visible, rho, path, stage):
        from nec_casadi.backends.generated_corrected import (
            CCorrectedCost,
            GapsUnsupported,
            solve_c_corrected_projected,
        )

        try:
            cost = CCorrectedCost(x, D, mask, visible=visible, path=path, start=correction_start)
            res, proj = solve_c_corrected_projected(x, D, mask, first, options, visible=visible, path=path,
                                                    start=correction_start, newton_start=stage)  # F_n stage in C
        except GapsUnsupported:  # a point with gaps off the chart: the whole solve in Python
            res = None
        else:
            cost.keep(res.motion, proj)  # cost.project(res.motion) returns it: no evaluation after the solve
            res = replace(res, status=Status(res.status))
    if res is None:
        cost = ConstrainedReducedCost(x, D, mask, visible=visible, loss=rho, path=path, start=correction_start)
        res = fn_stage_newton(cost, NormalizedEpipolarCost(x, D, mask, visible, loss=rho), first,
                              options) if stage == "fn" else riemannian_newton(cost, first, options)
    if isinstance(start, Motion):
        return res, cost
    return replace(res, iterations=start.iterations + res.iterations,
                   history=tuple(start.history) + tuple(res.history)), cost


class FirstHessian:
    """A cost whose first evaluation carries ``hessian`` (F_n's at its minimum, the same point) instead of its
    own: the model of the corrected Newton's first step after the F_n stage (nec_corrected_newton.c
    evaluates that point without the Hessian).  ``first``: the point of that evaluation.
    References: paper eq. 4.18, 5.10."""

    def __init__(self, cost, hessian: np.ndarray):
        self.cost, self.hessian, self.first = cost, hessian, None
        self.manifold = cost.manifold
        if hasattr(cost, "model_hessian"):
            self.model_hessian = cost.model_hessian

    def evaluate(self, point: Motion):
        ev = self.cost.evaluate(point)
        if self.first is None and np.all(np.isfinite(self.hessian)):
            self.first = point
            return replace(ev, hessian=np.array(self.hessian, float))
        return ev


def fn_stage_newton(cost, fn_cost, start: Motion, options: NewtonOptions | None) -> NewtonResult:
    """The F_n stage (newton_start="fn"): F_n's Newton (4.18) on ``fn_cost`` (the same mask and loss) from ``start`` (the
    decrement tolerance at least FN_STAGE_RTOL), then the corrected Newton on ``cost`` from its minimum, its first
    step on F_n's Hessian there (:class:`FirstHessian`; a result at that point gets the exact Hessian); iterations
    and history of both stages.  nec_corrected_newton.c with NEC_START_FN takes the same steps.
    References: paper eq. 4.3-4.4, 4.18; Section 5."""
    opt = options or DEFAULT_OPTIONS
    fn = riemannian_newton(fn_cost, start, replace(opt, decrement_rtol=max(opt.decrement_rtol, FN_STAGE_RTOL)))
    model = FirstHessian(cost, fn.hessian)
    res = riemannian_newton(model, fn.motion, options)
    at = model.first
    if at is not None and np.array_equal(res.motion.rotations, at.rotations) and np.array_equal(
            res.motion.translations, at.translations):  # no step accepted: its Hessian is F_n's
        ev = cost.evaluate(res.motion)
        res = replace(res, value=ev.value, gradient=ev.gradient, hessian=ev.hessian, eigen=None)
    return replace(res, iterations=fn.iterations + res.iterations, history=tuple(fn.history) + tuple(res.history))


def corrected_notes(proj) -> list[str]:
    """A note when the projection onto (4.4) at the result (``cost.project(motion)``) did not
    converge for some point."""
    if proj.converged:
        return []
    return [f"corrected estimator: for {proj.stuck} point(s) the correction (4.16) did not settle in "
            f"{proj.iterations} iterations at the result (nearly singular Grammian); they keep their "
            "optimally triangulated projection"]
