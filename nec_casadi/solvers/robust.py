"""Robust estimation for tracks from any matcher: the two-stage pass of ``estimate_motion(robust=True)``.

Start (no initial motion given; :func:`robust_start`): per consecutive pair a
least-median-of-squares epipolar fit over the tracks both views see
(:func:`nec_casadi.images.robust_epipolar.lmeds_epipolar`, inliers within 2.5 robust
sigma); on the tracks that are inliers of every pair (the consensus) the linear
initialization, then F_n with the Cauchy loss.  The linear initialization on all tracks
is a least-squares fit: a few gross outliers (a uniform random pixel, hundreds of px off)
turn it by 10 deg and more, and the Cauchy stage from there ends in a wrong minimum that
rejects good tracks and keeps outliers; the linear fit on the consensus alone can still be
a few degrees off, and the Cauchy scale measured there on all tracks too wide to discount
the outliers (measured: XX-YY-XY, 60 tracks, 3 such outliers, 7 of 8 seeds at 2-40 deg;
with the linear start on the consensus alone, 2 of 6 seeds with 6 outliers at 11-13 deg).
Stage 1: F_n (whatever the final estimator) with the Cauchy loss from that start on all
tracks, its scale by the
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
LMEDS_SUBSETS = 500  # 8-point subsets per pair of the robust start (robust_start)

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
    start_note = ()
    if initial is None:
        initial, start_note = robust_start(single, tracks, threshold)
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
             f"(chi-square 0.999), final {loss} estimate on the kept tracks",) + start_note + tuple(lowered)
    return replace(est, selection=_expand(est.selection, keep), terms=_scatter(est.terms, keep),
                   notes=est.notes + notes, rejected_tracks=rejected)


def robust_start(single: Single, tracks: Tracks, threshold: float,
                 subsets: int = LMEDS_SUBSETS) -> tuple[Motion | None, tuple[str, ...]]:
    """The start of the robust pass: the estimate on the LMedS consensus of the consecutive pairs.

    Per pair j, j+1 an LMedS fit (seeded, ``subsets`` 8-point hypotheses) over the tracks both
    views see; a track is in the consensus when it is an inlier of every pair it is in.  The
    linear initialization on the consensus, then F_n with the Cauchy loss on the consensus from
    it (the linear start alone can still be a few degrees off, and the Cauchy scale measured on
    all tracks there too wide to discount the outliers).  Returns (motion, notes); motion None
    (the linear initialization on all tracks, by the estimate itself) when every track is in
    the consensus, or when a pair has too few tracks for LMedS or the consensus too few for the
    initialization (said in the notes).
    References: paper Section 7.1.3 (LMedS), Section 6.1 (the 8-point initialization).
    """
    from nec_casadi.errors import NecError
    from nec_casadi.images.robust_epipolar import MIN_MATCHES, lmeds_epipolar
    from nec_casadi.solvers.estimate import initial_motion

    vis = tracks.visible
    K = tracks.K if tracks.K is not None else np.broadcast_to(np.eye(3), (tracks.m, 3, 3))
    consensus = np.ones(tracks.n, bool)
    for j in range(tracks.m - 1):
        both = vis[:, j] & vis[:, j + 1]
        if both.sum() < MIN_MATCHES:
            return None, (f"robust start: views {j + 1} and {j + 2} share {int(both.sum())} tracks, fewer "
                          f"than LMedS needs ({MIN_MATCHES}): the linear initialization on all tracks",)
        fit = lmeds_epipolar(tracks.points[both, j], tracks.points[both, j + 1], K[j], K[j + 1],
                             subsets=subsets, seed=j, refine=False)
        consensus[np.nonzero(both)[0][~fit.inliers]] = False
    if consensus.all():
        return None, ()
    sub = Tracks(tracks.points[consensus], tracks.K, tracks.truth)
    try:
        linear = initial_motion(sub.calibrated(), sub.visible)
    except NecError as exc:
        return None, (f"robust start: the linear initialization on the {sub.n} LMedS inliers "
                      f"failed ({exc}): the linear initialization on all tracks",)
    what = (f"robust start: the linear initialization and a Cauchy F_n estimate on the {sub.n} of {tracks.n} "
            "tracks that are LMedS inliers of every consecutive pair")
    try:
        return single(sub, linear, "cauchy", "start", threshold, "fn").motion, (what,)
    except NecError as exc:
        return linear, (f"{what} (the estimate failed: {exc}; its linear initialization)",)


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
