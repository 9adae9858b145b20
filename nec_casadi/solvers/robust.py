"""Robust estimation for tracks from any matcher: the two-stage pass of ``estimate_motion(robust=True)``.

Stage 1: F_n (whatever the final estimator) with the Cauchy loss from the linear initialization, its scale by the
one rule of :func:`nec_casadi.objective.losses.robust_scale` on the terms at the
start (``loss_scale="start"``: no plain solve on the tracks with outliers first).
Rejection: the tracks whose per-track term at the stage-1 motion is beyond the
chi-square(L_i) 0.999 quantile at the robust noise level
(:func:`nec_casadi.objective.losses.term_outliers`).  Stage 2: the estimator with the
requested loss and estimator on the kept tracks from the stage-1 motion, restarted from its end
point while not converged.  Real sequences are often close to rectilinear, so the
Grammian rule is 1e-4 by default here (points with a nearly singular G keep a
reduced independent constraint set); when the reduced sets leave a flat Hessian
direction (every point of an arc dropping its (j, j+2) constraint makes a relative
scale unobservable), stage 2 is redone with the rule lowered tenfold, down to 1e-9.

The result is indexed like the input tracks: rejected tracks have an empty
constraint mask and a zero term, and are listed in ``rejected_tracks``.

References: paper eq. 4.18, Comment 1, Section 7 (real images).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.objective.constraints import ConstraintSelection
from nec_casadi.objective.losses import term_outliers

NEAR_SINGULAR_RCOND = 1e-4  # the real-data Grammian rule (docs/real_images.md)
MIN_GRAMMIAN_THRESHOLD = 1e-9  # the default rule of estimate_motion: where lowering it stops
RESTARTS = 2  # stage-2 restarts from the end point while not converged

# one estimate: (tracks, initial, loss, loss_scale, grammian_threshold, estimator) -> MotionEstimate
# (estimator None: the one the caller asked for)
Single = Callable[[Tracks, "Motion | None", str, "float | str | None", float, "str | None"], object]


def robust_estimate(single: Single, tracks: Tracks, initial: Motion | None = None, loss: str = "trivial",
                    loss_scale: float | str | None = None, grammian_threshold: float | None = None,
                    restarts: int = RESTARTS):
    """The two-stage robust estimate; ``single`` is one plain estimate (estimate_motion's steps).

    Returns the stage-2 MotionEstimate over all input tracks, with ``rejected_tracks``.
    References: paper eq. 4.18, Comment 1.
    """
    threshold = NEAR_SINGULAR_RCOND if grammian_threshold is None else grammian_threshold
    first = single(tracks, initial, "cauchy", "start", threshold, "fn")  # a start: F_n is enough
    dof = first.selection.mask.sum(axis=1)
    keep = ~term_outliers(first.terms, dof)
    kept = Tracks(tracks.points[keep], tracks.K, tracks.truth)
    lowered = []
    est = _stage(single, kept, first.motion, loss, loss_scale, threshold, restarts)
    while est.degenerate_directions and est.selection.reduced and threshold > MIN_GRAMMIAN_THRESHOLD:
        # The reduced constraint sets themselves made a direction flat (on an arc every point
        # may drop its (j, j+2) constraint, and a relative scale is no longer observed): reduce
        # fewer points.  Real degeneracies stay flat down to the default rule and are reported.
        lower = max(threshold / 10.0, MIN_GRAMMIAN_THRESHOLD)
        lowered.append(f"Grammian rule lowered from {threshold:g} to {lower:g}: at {threshold:g} the reduced "
                       f"constraint sets of {len(est.selection.reduced)} points left a flat direction "
                       f"({'; '.join(est.degenerate_directions)})")
        threshold = lower
        est = _stage(single, kept, first.motion, loss, loss_scale, threshold, restarts)
    rejected = tuple(int(i) for i in np.nonzero(~keep)[0])
    notes = (f"robust pass: Cauchy start, {len(rejected)} of {tracks.n} tracks rejected by their F_n term "
             f"(chi-square 0.999), final {loss} estimate on the kept tracks",) + tuple(lowered)
    return replace(est, selection=_expand(est.selection, keep), terms=_scatter(est.terms, keep),
                   notes=est.notes + notes, rejected_tracks=rejected)


def _stage(single: Single, tracks: Tracks, initial: Motion, loss: str, loss_scale, threshold: float,
           restarts: int):
    """One estimate at a Grammian rule, restarted from its end point while not converged."""
    est = single(tracks, initial, loss, loss_scale, threshold, None)
    for _ in range(restarts):
        if est.converged:
            break
        est = single(tracks, est.motion, loss, loss_scale, threshold, None)
    return est


def _scatter(values: np.ndarray, keep: np.ndarray, fill: float = 0.0) -> np.ndarray:
    out = np.full((keep.size,) + values.shape[1:], fill, dtype=float)
    out[keep] = values
    return out


def _expand(sel: ConstraintSelection, keep: np.ndarray) -> ConstraintSelection:
    """The selection of the kept tracks re-indexed over all input tracks (rejected: no constraint)."""
    index = np.nonzero(keep)[0]

    def back(ids):
        return tuple(int(index[i]) for i in ids)

    return replace(sel, mask=_scatter(sel.mask, keep), rcond=_scatter(sel.rcond, keep),
                   unobservable=back(sel.unobservable), reduced=back(sel.reduced), unseen=back(sel.unseen))
