"""Whether the tracks hold enough distinct points to determine the motion once the noise is allowed for.

Identical tracks are refused before the solve (solvers/initialization.py: the 8-point start needs 8
in general position).  Tracks that differ only by the noise are no better: 4 points each tracked five
times through two views with 1 px of noise, or points so far away that they all fall within a pixel or
two, gave converged estimates 150-170 deg from the truth with a predicted rotation std of 3 deg and
nothing flagged.  k distinct points give k (2m - 3) independent constraints (4.4) for the 6m - 7
unknowns of the motion, so fewer than :func:`minimum_tracks` = ceil((6m - 7) / (2m - 3)) (5 at m = 2,
4 from m = 3 on) cannot determine it, whatever the noise.  Between that and 8 the motion is determined
but the 8-point start is not: from that start the estimate is a "suspect minimum" (4 points in 6 views:
rotation errors up to 179 deg).

Two tracks are *apart* when, in some view that sees both, a coordinate of their image points differs by
more than ``tol`` (tracks without a common view are apart: they cannot be copies).  :func:`distinct_tracks`
counts greedily (each new representative the first track apart from every earlier one), stopping at
``cap``; the first ``cap`` tracks in view 1 and the gaps of one coordinate are tried first (a generic set
is decided there, in microseconds).  Each is a lower bound of the largest pairwise-apart set, so the count
is one too: the note can only be short of the truth when the set is nearly degenerate anyway.

The tolerance is SPREAD = 6 times the noise std the estimate implies (sigma^2 = (F / 4) / (N - d), as
:mod:`nec_casadi.diagnostics.uncertainty`): a coordinate of the difference of two copies of one point has
std sqrt(2) sigma and exceeds 6 sigma with probability 2e-5.  sigma is used only at a converged estimate
(the caller's rule) with at least MIN_DOF degrees of freedom: a wrong minimum or 3 degrees of freedom
inflate it (a stalled solve gave 90 px at 5 px of noise).  No flag in 360 generic scenes (m = 2-6, n = 15-40,
1 and 5 px, backend c).

References: paper Section 6.1 (the 8-point start), eq. 4.18 (F_n = 4 x the reprojection error).
"""

from __future__ import annotations

import math

import numpy as np

SPREAD = 6.0  # tolerance in noise stds
START_TRACKS = 8  # the distinct tracks the 8-point start needs
MIN_DOF = 10  # the fewest degrees of freedom of the noise estimate that sets the tolerance


def minimum_tracks(m: int) -> int:
    """The fewest distinct points whose constraints, k (2m - 3), reach the 6m - 7 unknowns.
    References: paper eq. 4.4 (2m - 3 independent constraints per point), Section 5 (the manifold's dimension)."""
    return -(-(6 * m - 7) // (2 * m - 3))


def noise_std(objective: float, constraints: int, m: int) -> float | None:
    """sigma = sqrt((F / 4) / (N - (6m - 7))) in the metric's units; None with fewer than MIN_DOF degrees of
    freedom (then sigma is too uncertain to set a tolerance by: at 3 it is off by 2x in one trial of ten) or
    without a finite F."""
    dof = constraints - (6 * m - 7)
    if dof < MIN_DOF or not math.isfinite(objective) or objective < 0:
        return None
    return math.sqrt(objective / 4.0 / dof)


def _apart(points: np.ndarray, ref: np.ndarray, tol: float) -> np.ndarray:
    """Per track of ``points`` (k, m, 2): apart from the track ``ref`` (m, 2)."""
    d = np.abs(points - ref[None]).max(axis=2)  # (k, m), NaN where either is unseen
    common = ~np.isnan(d)
    return ~common.any(axis=1) | (np.where(common, d, 0.0) > tol).any(axis=1)


def _greedy(points: np.ndarray, tol: float, cap: int) -> int:
    left = np.ones(points.shape[0], bool)
    count = 0
    while count < cap and left.any():
        i = int(np.argmax(left))
        count += 1
        left &= _apart(points, points[i], tol)
    return count


def distinct_tracks(points: np.ndarray, tol: float, cap: int) -> int:
    """The number (at most ``cap``) of tracks of ``points`` (n, m, 2; NaN where unseen) greedily chosen
    pairwise apart by more than ``tol`` (each the first track apart from every earlier choice)."""
    points = np.asarray(points, float)
    if _leading_apart(points[:cap, 0].tolist(), tol) or _gaps(points[:, 0, 0], tol) >= cap:
        return cap
    return _greedy(points, tol, cap)


def _leading_apart(first: list, tol: float) -> bool:
    """Whether the first tracks' image points in view 1 (``first``: [u, v] each, plain floats) are pairwise
    more than ``tol`` apart in u or v (then as many tracks are pairwise apart).  In plain Python: at two
    views and n = 100 the whole check is then about 2 us of the call, where numpy's calls took 8."""
    for i, (ui, vi) in enumerate(first):
        for uj, vj in first[:i]:
            if not (abs(ui - uj) > tol or abs(vi - vj) > tol):  # NaN: not apart here
                return False
    return True


def _gaps(u: np.ndarray, tol: float) -> int:
    """Groups of one coordinate's values split where consecutive sorted values are more than ``tol`` apart
    (NaN sorts last and makes no gap): tracks of different groups are apart, so this many can be chosen
    pairwise apart (a generic set is decided by it, in a few microseconds)."""
    s = np.sort(u)
    return 1 + int(np.count_nonzero(s[1:] - s[:-1] > tol))


def distinct_note(points: np.ndarray, objective: float, constraints: int, units: str,
                  linear_start: bool = False) -> tuple[str | None, bool]:
    """(note, degenerate): a note when fewer than :func:`minimum_tracks` tracks are apart by more than SPREAD
    noise stds (degenerate: the motion is not determined), or, with ``linear_start`` (the estimate started at
    the 8-point initialization), fewer than START_TRACKS (a "suspect minimum": the start was not determined by
    the tracks, so the estimate may be a wrong local minimum; 4 points in 6 views gave 129 and 173 deg);
    (None, False) otherwise.  ``units``: of the points and the metric, "px" or "calibrated"."""
    m = points.shape[1]
    need = minimum_tracks(m)
    sigma = noise_std(objective, constraints, m)
    if sigma is None:
        return None, False
    tol = SPREAD * sigma
    k = distinct_tracks(points, tol, START_TRACKS if linear_start else need)
    counted = (f"the {points.shape[0]} tracks hold only {k} distinct point(s) beyond the noise (tracks within "
               f"{SPREAD:g} sigma = {tol:.3g} {units} of one another in every common view counted once)")
    if k < need:
        return (f"the motion is not observable: {counted}, and {m} views need {need} ({need} x {2 * m - 3} "
                f"constraints for {6 * m - 7} unknowns)"), True
    if linear_start and k < START_TRACKS:
        return (f"suspect minimum: {counted}, fewer than the {START_TRACKS} that determine the linear start; the "
                "estimate may be a wrong local minimum (give a start: --init, initial=)"), False
    return None, False
