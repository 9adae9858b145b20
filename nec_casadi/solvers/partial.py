"""Motion estimation from tracks with missing observations.

tracks (null where unseen) -> 8-point per consecutive pair on the points both
views see, scales by triangulation on the points three consecutive views see
-> visibility groups and Grammian selection -> F_n over each point's visible
views (:mod:`nec_casadi.objective.visibility`) -> Riemannian Newton.

References: paper eq. 4.4, 4.18, Section 5, Section 6.1 (initialization).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.errors import InputError
from nec_casadi.objective.constraints import ConstraintSelection
from nec_casadi.objective.visibility import (
    PartialNormalizedEpipolarCost,
    group_by_visibility,
    select_partial,
)
from nec_casadi.solvers.estimate import MotionEstimate, finalize_estimate
from nec_casadi.solvers.initialization import (
    MIN_POINTS,
    check_baseline,
    decompose_essential,
    eight_point_essential,
    relative_scale,
)
from nec_casadi.solvers.newton import NewtonOptions, riemannian_newton


def partial_initialization(x: np.ndarray, visible: np.ndarray) -> Motion:
    """8-point per consecutive pair on co-visible points; relative scales from triples.

    A scale with fewer than 3 points seen in views j, j+1, j+2 is set to 1.
    References: paper Section 6.1, 7.1.7.
    """
    n, m, _ = x.shape
    Rs, ps = [], []
    for j in range(m - 1):
        both = visible[:, j] & visible[:, j + 1]
        if both.sum() < MIN_POINTS:
            raise InputError(
                f"views {j + 1} and {j + 2} share {int(both.sum())} tracks; the 8-point "
                f"initialization needs at least {MIN_POINTS}"
            )
        a, b = x[both, j], x[both, j + 1]
        R, p = decompose_essential(eight_point_essential(a, b), a, b)
        check_baseline(a, b, R, p, f"{j + 1}-{j + 2}")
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


def _scale(cost: PartialNormalizedEpipolarCost, motion: Motion) -> float:
    """(2.5 sigma)^2 with sigma^2 from the median term (as nec_casadi.solvers.estimate._robust_scale)."""
    t = cost.terms(motion)
    t = t[t > 0]
    return max(6.25 * float(np.median(t)) / 0.455, 1e-300) if t.size else 1.0


def estimate_motion_partial(
    tracks: Tracks,
    initial: Motion | None = None,
    metric: str = "auto",
    loss: str = "trivial",
    loss_scale: float | None = None,
    options: NewtonOptions | None = None,
    grammian_threshold: float = 1e-9,
    reduce: bool = True,
    backend: str = "python",
) -> MotionEstimate:
    """Estimate the m-1 motions from tracks with nulls: each point over its visible views.

    ``selection.mask`` is (n, number of view pairs used) over the pairs listed in
    the notes.  With complete tracks this is the standard F_n of
    :func:`nec_casadi.solvers.estimate.estimate_motion`.  ``backend="c"`` evaluates F_n and
    runs the whole Newton iteration in the generated C (:mod:`nec_casadi.backends.generated_c`, with ``visible``);
    the selection and the initialization are the same for both backends.
    """
    if backend not in ("python", "c"):
        raise InputError(f"unknown backend {backend!r} (use python or c)")
    m = tracks.m
    x = tracks.calibrated()
    vis = tracks.visible
    groups, dropped = group_by_visibility(vis)
    if not groups:
        raise InputError("no track is seen in two or more views")
    if initial is None:
        initial = partial_initialization(x, vis)
    elif initial.views != m:
        raise InputError(f"initial motion has {initial.views} views, tracks have {m}")
    initial = initial.normalized()
    D = noise_metric(tracks.K, m, metric)
    used_metric = "pixel" if (metric == "auto" and tracks.K is not None) or metric == "pixel" else "calibrated"
    groups, unobs, reduced, degenerate_cfg = select_partial(x, D, groups, initial, grammian_threshold, reduce)
    cost_type = PartialNormalizedEpipolarCost
    if backend == "c":
        from nec_casadi.backends.generated_c import CNormalizedEpipolarCost, mask_of_groups

        def cost_type(x, D, groups, loss="trivial", loss_scale=1.0):  # the one C cost, with visibility
            return CNormalizedEpipolarCost(x, D, mask_of_groups(groups, x.shape[0], m), vis, loss, loss_scale)
    cost = cost_type(x, D, groups)
    if loss != "trivial":
        if loss_scale is None:
            loss_scale = _scale(cost, initial)
        cost = cost_type(x, D, groups, loss, loss_scale)
    if backend == "c":  # the whole iteration in C: the same steps as newton.riemannian_newton
        from nec_casadi.backends.generated_c import mask_of_groups, solve_c

        res = solve_c(x, D, mask_of_groups(groups, x.shape[0], m), initial, options, loss, cost.loss_scale, vis)
    else:
        res = riemannian_newton(cost, initial, options)
    notes = [f"missing observations: {len(groups)} visibility patterns, view pairs used "
             f"{[(j + 1, k + 1) for j, k in cost.pairs]}"]
    if len(dropped):
        notes.append(f"{len(dropped)} track(s) seen in fewer than 2 views left out")
    if unobs:
        notes.append(f"{len(unobs)} point(s) with singular Grammian left out of F_n")
    selection = _selection(tracks.n, groups, cost.pairs, unobs, reduced, degenerate_cfg, grammian_threshold)
    return finalize_estimate(res, cost, tracks, x, initial, selection, used_metric, loss, notes, options)

def _selection(n, groups, pairs, unobs, reduced, degenerate, threshold) -> ConstraintSelection:
    where = {p: i for i, p in enumerate(pairs)}
    mask = np.zeros((n, len(pairs)))
    for g in groups:
        cols = [where[p] for p in g.pairs]
        mask[np.ix_(g.index, cols)] = g.mask
    rc = np.full(n, np.nan)
    for g in groups:
        if g.rcond is not None:
            rc[g.index] = g.rcond
    return ConstraintSelection(mask, rc, threshold, unobs, reduced, degenerate)
