"""Motion estimation by the multi-view normalized epipolar constraint.

tracks (complete, or null where unseen) -> initialization (8-point, scales) ->
constraint selection (Grammian) -> F_n -> Riemannian Newton -> diagnostics.  The
one entry point of the library; ``robust=True`` adds the two-stage pass of
:mod:`nec_casadi.solvers.robust`.

References: paper eq. 4.18, Section 5, Section 6.1.
"""

from __future__ import annotations

import numbers
from dataclasses import replace

import numpy as np

from nec_casadi.backends.blas_threads import blas_thread_limit, single_threaded_blas
from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.motion import Motion, check_rotations
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.notes import (
    selection_notes,
)
from nec_casadi.errors import InputError
from nec_casadi.geometry import essential
from nec_casadi.objective.constraints import constraint_pairs, select
from nec_casadi.objective.losses import Loss, make_loss, robust_scale
from nec_casadi.solvers.corrected import (
    check_estimator,
    corrected_notes,
    keep_noise_flagged,
    noise_kept_notes,
    python_reason,
    refine_corrected,
)
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.estimate_result import (
    MotionEstimate,
    finalize_estimate,
)
from nec_casadi.solvers.initialization import (
    MIN_POINTS,
    check_baseline,
    decompose_essential,
    eight_point_essential,
    linear_initialization,
    relative_scale,
)
from nec_casadi.solvers.newton import (
    DEFAULT_OPTIONS,
    NewtonOptions,
    NewtonResult,
    riemannian_newton,
)
from nec_casadi.solvers.reselection import coarse_rtol, hessian_eigen, predicted_minimum, settled
from nec_casadi.solvers.robust import MIN_GRAMMIAN_THRESHOLD, robust_estimate
from nec_casadi.status import Status


def essentials_of(motion: Motion) -> list[np.ndarray]:
    """E_jk for the constraint pairs of (4.4), by (4.2) on the composed motions."""
    return [essential(*motion.pair(j, k)) for j, k in constraint_pairs(motion.views)]


def initial_motion(x: np.ndarray, visible: np.ndarray, backend: str = "python") -> Motion:
    """The one initialization: 8-point per consecutive pair, relative scales by triangulation.

    ``backend``: that of the estimate ("c": the generated C mirror of the complete-track path,
    :func:`nec_casadi.backends.generated_initialization.initialize_c`; the Python where it defers).

    Complete tracks: :func:`nec_casadi.solvers.initialization.linear_initialization`.
    With gaps, each pair uses the points both views see and each scale the points
    three consecutive views see (a scale with fewer than 3 such points is set to 1).
    References: paper Section 6.1, 7.1.7.
    """
    n, m, _ = x.shape
    if np.all(visible):
        if backend == "c":
            from nec_casadi.backends.generated_initialization import initialize_c

            motion = initialize_c(x)  # None where the Python raises or decides: it runs then
            if motion is not None:
                return motion
        return linear_initialization(x)
    Rs, ps = [], []
    for j in range(m - 1):
        both = visible[:, j] & visible[:, j + 1]
        if both.sum() < MIN_POINTS:
            raise InputError(
                f"views {j + 1} and {j + 2} share {int(both.sum())} tracks; the 8-point "
                f"initialization needs at least {MIN_POINTS}"
            )
        a, b = x[both, j], x[both, j + 1]
        check_baseline(a, b, f"{j + 1}-{j + 2}")  # first: a pure rotation leaves the 8-point without rank 8
        R, p = decompose_essential(eight_point_essential(a, b), a, b)
        Rs.append(R)
        ps.append(p)
    scales = [1.0]
    for j in range(m - 2):
        tri = visible[:, j] & visible[:, j + 1] & visible[:, j + 2]
        s = 1.0
        if tri.sum() >= 3:
            s = relative_scale(x[tri, j], x[tri, j + 1], x[tri, j + 2], Rs[j], ps[j], Rs[j + 1], ps[j + 1])
        scales.append(scales[-1] * s)
    return Motion(np.array(Rs), np.array([ps[j] * scales[j] for j in range(m - 1)])).normalized()


def estimate_motion(
    tracks: Tracks,
    initial: Motion | None = None,
    metric: str = "auto",
    loss: str = "trivial",
    loss_scale: float | str | None = None,
    options: NewtonOptions | None = None,
    backend: str = "python",
    grammian_threshold: float | None = None,
    reduce: bool = True,
    robust: bool = False,
    estimator: str = "corrected",
) -> MotionEstimate:
    """Estimate the m-1 consecutive motions of ``tracks`` by minimizing F_n (4.18).

    Complete tracks and tracks with gaps (null where unseen) go through the same
    steps: initialization (:func:`initial_motion`), the one constraint selection
    (:func:`nec_casadi.objective.constraints.select`), the one cost
    (:class:`nec_casadi.backends.casadi_vm.NormalizedEpipolarCost`, or the generated C
    with ``backend="c"``) and Riemannian Newton.  ``robust``: the two-stage pass of
    :mod:`nec_casadi.solvers.robust` (Cauchy start, chi-square rejection of tracks by
    their terms, final estimate with ``loss`` on the kept tracks).  ``grammian_threshold``:
    the Grammian rule of the selection, default 1e-9 (1e-4 with ``robust``: real tracks).
    ``loss_scale`` of a robust loss: a number, None (the one rule
    :func:`nec_casadi.objective.losses.robust_scale` on the terms at the plain F_n minimum,
    where the robust solve then starts) or "start" (the rule on the terms at the start).
    ``estimator``: "corrected" (the default: the constrained optimum (4.3)-(4.4) with the
    corrected points eliminated exactly, :mod:`nec_casadi.solvers.corrected`, any visibility
    and loss; in C with ``backend="c"`` for the trivial loss, tracks with gaps included (a point with gaps that
    must take the KKT path runs the Python, with a note; docs/codegen.md "Tracks with gaps and the C backend");
    docs/optimality.md) or "fn" (the paper's F_n (4.18)).  With ``robust`` the
    Cauchy stage uses F_n and the final stage the estimator.
    References: paper eq. 4.16-4.18, Section 5, Section 6.1.
    """
    if backend not in ("python", "c"):
        raise InputError(f"unknown backend {backend!r} (use python or c)")
    check_arguments(tracks, initial, options, grammian_threshold)
    for name, flag in (("reduce", reduce), ("robust", robust)):
        if not isinstance(flag, (bool, np.bool_)):
            raise InputError(f"{name} must be True or False, got {flag!r}")
    if tracks.m < 2:
        raise InputError("fewer than 2 views")
    if isinstance(loss_scale, str) and loss_scale != "start":
        raise InputError(f"loss scale must be a number, None or 'start', got {loss_scale!r}")
    make_loss(loss, None if isinstance(loss_scale, str) else loss_scale)  # validate before any work
    check_estimator(estimator)
    blas_thread_limit()  # validate NEC_BLAS_THREADS on every path
    if backend == "c" and tracks.m == 2 and loss == "trivial" and not robust:  # the whole estimate in one C call
        from nec_casadi.backends.generated_estimate import estimate_two_view_c

        threshold = DEFAULT_GRAMMIAN_THRESHOLD if grammian_threshold is None else grammian_threshold
        fast = estimate_two_view_c(tracks, initial, metric, options, threshold, reduce, estimator)  # no BLAS
        if fast is not None:  # None: out of its scope or not the clean case (a defer code): the Python runs
            return fast
    return _estimate_limited(tracks, initial, metric, loss, loss_scale, options, backend, grammian_threshold, reduce,
                             robust, estimator, linear_start=initial is None)


def check_arguments(tracks, initial, options, grammian_threshold) -> None:
    """The types and ranges of estimate_motion's arguments that no later step checks (InputError naming
    the argument): ``tracks`` a Tracks; ``initial`` None or a Motion whose rotations are rotations and
    whose translations are finite (a non-rotation start was iterated to non-rotations reported
    converged); ``options`` None or NewtonOptions; ``grammian_threshold`` None or in [0, 1), as
    ``nec solve --grammian-threshold``.  References: paper Section 2 (R in SO(3)), eq. 4.14."""
    if not isinstance(tracks, Tracks):
        raise InputError(f"tracks must be a Tracks (nec_casadi.Tracks, load_tracks), got {type(tracks).__name__}")
    if initial is not None:
        if not isinstance(initial, Motion):
            raise InputError(f"initial must be a Motion or None, got {type(initial).__name__}")
        check_rotations(initial.rotations, "initial")
        if not np.all(np.isfinite(initial.translations)):
            raise InputError("initial: the translations must be finite")
    if options is not None and not isinstance(options, NewtonOptions):
        raise InputError(f"options must be NewtonOptions or None, got {type(options).__name__}")
    t = grammian_threshold
    if t is not None and (isinstance(t, bool) or not isinstance(t, numbers.Real) or not 0 <= t < 1):
        raise InputError(f"grammian_threshold must be a number in [0, 1) (the reciprocal condition of the "
                         f"Grammian (4.14)), got {t!r}")


@single_threaded_blas
def _estimate_limited(tracks: Tracks, initial: Motion | None, metric: str, loss: str, loss_scale,
                      options: NewtonOptions | None, backend: str, grammian_threshold: float | None,
                      reduce: bool, robust: bool, estimator: str, linear_start: bool = False) -> MotionEstimate:
    """The steps of :func:`estimate_motion` (validated arguments) with the BLAS limited (blas_threads);
    ``linear_start``: no start was given (every stage's chain began at the 8-point initialization)."""
    if robust:
        def single(tr, start, stage_loss, stage_scale, threshold, stage_estimator):
            return _estimate_once(tr, start, metric, stage_loss, stage_scale, options, backend, threshold, reduce,
                                  stage_estimator or estimator, linear_start=linear_start)

        return robust_estimate(single, tracks, initial, loss, loss_scale, grammian_threshold)
    return _estimate_once(tracks, initial, metric, loss, loss_scale, options, backend, grammian_threshold, reduce,
                          estimator, outliers=True, linear_start=linear_start)


def _estimate_once(tracks: Tracks, initial: Motion | None, metric: str, loss: str, loss_scale,
                   options: NewtonOptions | None, backend: str, grammian_threshold: float | None,
                   reduce: bool, estimator: str = "corrected", outliers: bool = False,
                   linear_start: bool = False) -> MotionEstimate:
    """One estimate: initialization, selection, loss scale, Newton (the steps of estimate_motion);
    ``outliers``: with the note of many chi-square outliers among the terms (outlier_notes);
    ``linear_start``: for finalize_estimate's repeated-tracks note."""
    from nec_casadi.diagnostics.observability import reselect

    grammian_threshold = DEFAULT_GRAMMIAN_THRESHOLD if grammian_threshold is None else grammian_threshold
    x, vis = tracks.calibrated(), tracks.visible
    visible = None if np.all(vis) else vis
    if initial is None:
        initial = initial_motion(x, vis, backend)
    elif initial.views != tracks.m:
        raise InputError(f"initial motion has {initial.views} views, tracks have {tracks.m}")
    initial = initial.normalized()
    D = noise_metric(tracks.K, tracks.m, metric)
    used_metric = "pixel" if (metric == "auto" and tracks.K is not None) or metric == "pixel" else "calibrated"
    masks = (lambda s: keep_noise_flagged(s, visible)) if estimator == "corrected" else None  # its own masks
    sel = select(x, D, initial, grammian_threshold, reduce, visible, backend=backend)
    sel = masks(sel) if masks else sel
    notes = selection_notes(sel, visible)
    dof = sel.mask.sum(axis=1)
    start = initial
    if loss != "trivial" and (loss_scale is None or loss_scale == "start"):
        # the one scale rule on the terms at the plain F_n minimum (the start is often too
        # poor), from which the robust solve starts; "start": on the terms at the start
        plain = make_cost(x, D, sel.mask, visible, backend=backend)
        if loss_scale is None:
            start = riemannian_newton(plain, initial, options).motion
        loss_scale = robust_scale(plain.terms(start), dof)
        notes.append(f"robust {loss} loss, scale {loss_scale:.4g} (9 median(L) x the per-dof level of the "
                     f"terms at the {'start' if start is initial else 'plain F_n minimum'})")
    rho = make_loss(loss, None if isinstance(loss_scale, str) else loss_scale)
    def solve(mask, begin: Motion, stage: NewtonOptions | None, again: bool = False):
        if estimator == "corrected":  # the constrained optimum (4.3)-(4.4) without 3D points
            # a re-solve (again) starts at a corrected result: the corrected Newton from there (no F_n stage)
            return refine_corrected(x, D, mask, begin, stage, visible, rho, backend=backend,
                                    newton_start="given" if again else None)
        cost = make_cost(x, D, mask, visible, rho, backend=backend)
        if backend == "c":  # the whole iteration in C: the same steps as newton.riemannian_newton
            return _solve_c(x, D, mask, visible, begin, stage, rho), cost
        return riemannian_newton(cost, begin, stage), cost

    # the selection rule at the start, then once at the estimate: the first solve stops within
    # RESELECT_STD std of its minimum (finishing it when that stop is not in the quadratic region),
    # the rule is applied at the predicted minimum, the second solve ends on the final masks
    opt = options or DEFAULT_OPTIONS
    # one constraint per point (m = 2): the corrected estimator keeps its noise-flagged points, so its masks
    # move only with an exact rank loss (a point at the epipole), and a coarse first solve would only add a
    # solve: the first solve is the whole one (the rule is still applied at its predicted minimum)
    coarse = opt.decrement_rtol if masks is not None and sel.mask.shape[1] == 1 else coarse_rtol(sel.mask, tracks.m)
    res, cost = solve(sel.mask, start, replace(opt, decrement_rtol=max(opt.decrement_rtol, coarse)))
    iterations, finished = res.iterations, coarse <= opt.decrement_rtol
    eigen = hessian_eigen(res) if Status(res.status).converged else None
    if eigen is not None and not settled(res, eigen):
        res, cost = solve(sel.mask, res.motion, options, again=True)
        iterations, finished, eigen = iterations + res.iterations, True, None
    if Status(res.status).converged:
        eigen = hessian_eigen(res) if eigen is None else eigen  # one decomposition: the prediction and the covariance
        # a finished solve is at its minimum to the decrement tolerance: the rule applies there
        guess = res if finished else predicted_minimum(res, eigen)
        again = reselect(x, D, guess, sel, grammian_threshold, reduce, visible, backend, masks, eigen)
        moved = again is not None and again[1] is not None  # the masks changed: re-solve on them
        if again is not None:
            notes.extend([again[1]] if moved else [])
            sel = again[0]
        if moved or not finished:
            res, cost = solve(sel.mask, guess.motion, options, again=True)
            iterations += res.iterations
    res = res if res.iterations == iterations else replace(res, iterations=iterations)  # both solves counted
    solver = None  # the solver of the second-start check: riemannian_newton on cost, or the C iteration
    terms = None  # the result's terms when already computed
    if estimator == "corrected":
        proj = cost.project(res.motion)  # note, terms (invariant under P -> -P); C: the solve's own
        terms = proj.terms
        notes.extend(corrected_notes(proj) + noise_kept_notes(sel))
        if backend == "c" and isinstance(cost, ConstrainedReducedCost):
            notes.append(f"estimator 'corrected' ran in Python: {python_reason(visible, rho)}")
    elif backend == "c":
        final_mask = sel.mask

        def solver(s: Motion) -> NewtonResult:
            return _solve_c(x, D, final_mask, visible, s, options, rho)
    return finalize_estimate(res, cost, tracks, x, initial, sel, used_metric, loss, notes, options, solver, terms, D,
                             backend, estimator, outliers, linear_start)


DEFAULT_GRAMMIAN_THRESHOLD = MIN_GRAMMIAN_THRESHOLD  # the Grammian rule without robust


def make_cost(x, D, mask, visible=None, loss: Loss | str = "trivial", loss_scale: float | None = None,
              backend: str = "python"):
    """The one F_n cost of a backend, ``Cost(x, D, mask, visible, loss, loss_scale)``.

    ``backend``: "python" (the CasADi VM) or "c" (the generated C, compiled on first use).
    References: paper eq. 4.18.
    """
    rho = make_loss(loss, loss_scale)
    if backend == "python":
        return NormalizedEpipolarCost(x, D, mask, visible, loss=rho)
    from nec_casadi.backends import generated_c

    if backend != "c":
        raise InputError(f"unknown backend {backend!r} (use python or c)")
    return generated_c.CNormalizedEpipolarCost(x, D, mask, visible, loss=rho.name, loss_scale=rho.scale)


def _solve_c(x, D, mask, visible, initial: Motion, options, rho: Loss) -> NewtonResult:
    """The whole Newton iteration in C (one call, the one C entry of any visibility)."""
    from nec_casadi.backends import generated_c

    return generated_c.solve_c(x, D, mask, initial, options, rho.name, rho.scale, visible=visible)  # a Status
