"""The result of an estimate: :class:`MotionEstimate`, and how a Newton result becomes one.

:func:`finalize_estimate` is the last step of :func:`nec_casadi.solvers.estimate.estimate_motion`:
the sign of the stacked translation by cheirality (:func:`orient_by_cheirality`; F_n and the
corrected objective are invariant under P -> -P), the flat directions of the Hessian, the
degeneracy verdict (nec_casadi.diagnostics.degeneracy), the notes and the errors against the truth.

References: paper eq. 5.2 (the sign of P), Section 5 (the Hessian at the minimum), Section 6.1 (errors).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.distinct_tracks import distinct_note
from nec_casadi.diagnostics.notes import (
    cheirality_notes,
    grammian_notes,
    name_direction,
    outlier_notes,
)
from nec_casadi.geometry import motion_errors
from nec_casadi.objective.constraints import ConstraintSelection
from nec_casadi.solvers.initialization import signed_front_counts
from nec_casadi.solvers.newton import DEFAULT_OPTIONS, NewtonOptions, NewtonResult
from nec_casadi.solvers.reselection import hessian_eigen
from nec_casadi.status import Status


@dataclass(frozen=True)
class MotionEstimate:
    """Result of :func:`estimate_motion`.  ``status`` is the solver's named stop."""

    motion: Motion
    initial: Motion
    objective: float
    iterations: int
    status: str
    converged: bool
    gradient_norm: float
    hessian: np.ndarray
    hessian_eigenvalues: np.ndarray
    selection: ConstraintSelection
    degenerate: bool
    degenerate_directions: tuple[str, ...]
    metric: str
    loss: str
    terms: np.ndarray
    errors: dict | None = None
    notes: tuple[str, ...] = ()
    rejected_tracks: tuple[int, ...] = ()  # tracks left out by the robust pass (input indices)
    null_rtol: float = 1e-7  # the flat-direction rule of the solve (NewtonOptions.degenerate_rtol)
    estimator: str = "fn"  # the estimator that ran: "fn" (4.18) or "corrected" ((4.3)-(4.4))

    @cached_property
    def uncertainty(self):
        """Predicted spread, nec_casadi.diagnostics.uncertainty.Uncertainty (computed on first use)."""
        from nec_casadi.diagnostics.uncertainty import motion_uncertainty

        return motion_uncertainty(self.hessian, self.objective, self.selection.mask, self.motion,
                                  self.converged, self.loss, self.metric, self.null_rtol, self.notes,
                                  self.degenerate_directions or None)

    def to_json(self) -> dict:
        out = {
            "rotations": self.motion.rotations.tolist(),
            "translations": self.motion.translations.tolist(),
            "objective": self.objective,
            "iterations": self.iterations,
            "status": self.status,
            "converged": self.converged,
            "gradient_norm": self.gradient_norm,
            "hessian_eigenvalues": self.hessian_eigenvalues.tolist(),
            "degenerate": self.degenerate,
            "degenerate_directions": list(self.degenerate_directions),
            "metric": self.metric,
            "loss": self.loss,
            "estimator": self.estimator,
            "points_used": int(np.sum(self.selection.mask.sum(axis=1) > 0)),
            "unobservable_points": list(self.selection.unobservable),
            "reduced_constraint_points": len(self.selection.reduced),
            "noise_flagged_points_kept": list(self.selection.noise_kept),
            "degenerate_configuration": self.selection.degenerate_configuration,
            "initial": self.initial.to_json(),
            "notes": list(self.notes),
            "rejected_tracks": list(self.rejected_tracks),
        }
        if self.errors is not None:
            out["errors"] = self.errors
        out["uncertainty"] = self.uncertainty.to_json()
        return out



def finalize_estimate(res: NewtonResult, cost, tracks: Tracks, x: np.ndarray, initial: Motion,
                      sel: ConstraintSelection, metric: str, loss: str, notes: list,
                      options: NewtonOptions | None, solver=None, terms: np.ndarray | None = None,
                      D: np.ndarray | None = None, backend: str = "python", estimator: str = "fn",
                      outliers: bool = False, linear_start: bool = False) -> MotionEstimate:
    """Sign by cheirality, flat Hessian directions, errors against the truth: the result.

    ``solver``: start -> NewtonResult, the estimate's own iteration for the second-start
    check of :func:`nec_casadi.diagnostics.degeneracy.assess_estimate` (None: Python Newton on ``cost``);
    ``D``: the noise metric of ``metric`` when already computed; ``backend``: that of the
    estimate, for the diagnostics' kernels (assess_estimate); ``estimator``: the one that ran (the
    result's field); ``outliers``: the result's notes end with :func:`outlier_notes` of its terms;
    ``linear_start``: the estimate's chain started at the 8-point initialization (no start was given).
    """
    from nec_casadi.diagnostics.degeneracy import assess_estimate

    vis = tracks.visible  # once: a property that recomputes
    front, behind, seen = signed_front_counts(res.motion, x, vis)  # both signs, one triangulation
    motion, flipped = orient_by_cheirality(res.motion, x, vis, (front, behind))
    if flipped:
        front, behind = behind, front
    if flipped:
        notes.append("stacked translation reversed after the solve: F_n(R, -P) = F_n(R, P), "
                     "the sign is fixed by positive depths")
    from nec_casadi.diagnostics.uncertainty import reverse_translation

    eigen = hessian_eigen(res)  # once: the flat directions and the verdict's covariance
    if flipped:  # S H S with S = diag(I, -I): the same eigenvalues, eigenvectors S Q
        s = np.where(np.arange(res.hessian.shape[0]) < 3 * (tracks.m - 1), 1.0, -1.0)
        eigen = (eigen[0], s[:, None] * eigen[1])
        res = replace(res, motion=motion, hessian=reverse_translation(res.hessian, tracks.m), eigen=eigen)
    else:
        res = replace(res, motion=motion)
    notes.extend(cheirality_notes(motion, x, vis, (front, seen)))
    notes.extend(grammian_notes(res, sel))
    lam, Q = eigen
    top = max(abs(lam[-1]), 1e-300)
    opt = options or DEFAULT_OPTIONS
    flat = [i for i in range(lam.size) if lam[i] <= opt.degenerate_rtol * top]
    directions = tuple(name_direction(Q[:, i], tracks.m, motion.stacked_translation) for i in flat)
    verdict = assess_estimate(res, cost, tracks, x, sel.mask, metric, motion, options, solver,
                              (front, seen), noise_metric(tracks.K, tracks.m, metric) if D is None else D,
                              vis, backend, (lam, Q))  # issue 14
    notes.extend(verdict.notes)
    directions = tuple(dict.fromkeys(directions + verdict.directions))  # each named once (several flat vectors can share a name)
    converged = Status(res.status).converged
    repeated, unobservable = (repeated_tracks_note(tracks, x, res.value, sel.mask, metric, loss, linear_start)
                              if converged else (None, False))
    if repeated:
        notes.append(repeated)
    if unobservable:
        directions += (REPEATED_TRACKS,)
    degenerate = bool(flat) or verdict.degenerate or unobservable
    status = Status.CONVERGED_DEGENERATE if degenerate and converged else Status(res.status)
    terms = cost.terms(motion) if terms is None else terms
    if outliers:
        notes.extend(outlier_notes(terms, sel.mask.sum(axis=1), loss))
    errors = None
    if tracks.truth is not None:
        errors = motion_errors(motion.rotations, motion.translations, tracks.truth.rotations,
                               tracks.truth.translations)
    return MotionEstimate(
        motion=motion, initial=initial, objective=res.value, iterations=res.iterations,
        status=str(status), converged=status.converged, gradient_norm=res.gradient_norm,
        hessian=res.hessian, hessian_eigenvalues=lam, selection=sel,
        degenerate=degenerate or sel.degenerate_configuration,
        degenerate_directions=directions,
        metric=metric, loss=loss, terms=terms, errors=errors, notes=tuple(notes),
        null_rtol=opt.degenerate_rtol, estimator=estimator,
    )


REPEATED_TRACKS = "the whole motion (too few distinct tracks)"  # the degenerate direction of repeated_tracks_note


def repeated_tracks_note(tracks: Tracks, x: np.ndarray, objective: float, mask: np.ndarray, metric: str,
                         loss: str, linear_start: bool = False) -> tuple[str | None, bool]:
    """:func:`nec_casadi.diagnostics.distinct_tracks.distinct_note` of a converged estimate (the caller's
    condition: away from a minimum the value does not estimate the noise; nor does a robust loss's, so the
    trivial loss only), in the metric's units: pixels, or calibrated coordinates."""
    if loss != "trivial":
        return None, False
    pixel = metric == "pixel" and tracks.K is not None
    points = tracks.points if pixel else x[..., :2]
    return distinct_note(points, objective, int(np.count_nonzero(mask)),  # the mask's entries are 0 or 1
                         "px" if pixel else "calibrated", linear_start)


def orient_by_cheirality(motion: Motion, x: np.ndarray, visible: np.ndarray,
                         counts: tuple | None = None) -> tuple[Motion, bool]:
    """Reverse the stacked translation when that puts decisively more points in front of the cameras.

    F_n is invariant under P -> -P (paper eq. 5.2 with lambda = -1), so the sign is
    not determined by the objective; it is by cheirality, as in the 8-point initialization.
    Only a reversal that more than doubles the count of points in front is taken: at a
    spurious minimum both signs put about half the points in front, and flipping there
    is arbitrary (cheirality_notes reports such minima).  ``counts``: (in front with +P, with -P)
    per pair when already known (:func:`nec_casadi.solvers.initialization.signed_front_counts`).
    """
    front, behind = signed_front_counts(motion, x, visible)[:2] if counts is None else counts
    pos, neg = int(front.sum()), int(behind.sum())
    if neg > 2 * pos:  # decisively behind the cameras: the other sign of P
        return Motion(motion.rotations, -motion.translations), True
    return motion, False
