"""The notes of an estimate: what the selection did, outliers, nearly singular Grammians,
cheirality, and the names of flat Hessian directions in motion terms.

Each function returns the lines that go into ``MotionEstimate.notes`` (or a name);
none changes a result.  References: paper eq. 4.14, 4.18, Comment 1, Section 5.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.objective.constraints import ConstraintSelection
from nec_casadi.objective.losses import term_outliers
from nec_casadi.objective.visibility import group_by_visibility, union_pairs
from nec_casadi.solvers.initialization import front_counts
from nec_casadi.solvers.robust import NEAR_SINGULAR_RCOND


def name_direction(v: np.ndarray, m: int, P: np.ndarray) -> str:
    """Describe a tangent direction in motion terms (rotation i, translation direction, scale)."""
    from nec_casadi.solvers.manifold import sphere_basis

    parts = []
    rot = v[: 3 * (m - 1)].reshape(m - 1, 3)
    X = sphere_basis(P) @ v[3 * (m - 1):]
    Xs = X.reshape(m - 1, 3)
    Ps = P.reshape(m - 1, 3)
    weights = [(f"rotation {i + 1}", float(np.linalg.norm(rot[i]))) for i in range(m - 1)]
    for i in range(m - 1):
        pn = np.linalg.norm(Ps[i])
        along = float(Xs[i] @ Ps[i] / pn) if pn > 0 else 0.0
        perp = float(np.linalg.norm(Xs[i] - along * Ps[i] / max(pn, 1e-300)))
        weights.append((f"translation {i + 1} direction", perp))
        weights.append((f"translation {i + 1} length", abs(along)))
    tot = sum(w**2 for _, w in weights)
    for name, w in sorted(weights, key=lambda t: -t[1]):
        if w**2 >= 0.2 * tot:
            parts.append(name)
    if m >= 3 and any("length" in p for p in parts):
        return "relative scale between translations (" + ", ".join(parts) + ")"
    return ", ".join(parts)


def selection_notes(sel: ConstraintSelection, visible: np.ndarray | None) -> list[str]:
    """What the constraint selection did: gaps, degenerate configuration, points left out."""
    notes = []
    if visible is not None:
        groups, _ = group_by_visibility(visible)
        notes.append(f"missing observations: {len(groups)} visibility patterns, view pairs used "
                     f"{[(j + 1, k + 1) for j, k in union_pairs(groups)]}")
    if sel.unseen:
        notes.append(f"{len(sel.unseen)} track(s) seen in fewer than 2 views left out")
    if sel.degenerate_configuration:
        notes.append(
            "degenerate configuration: the Grammian is singular for most points (rectilinear-like "
            "motion); a reduced independent constraint set is used per point"
        )
    if sel.unobservable:
        notes.append(f"{len(sel.unobservable)} point(s) with singular Grammian left out of F_n")
    return notes


OUTLIER_FRACTION = 0.05  # more terms than this beyond the chi-square 0.999 quantile: many outliers


def outlier_notes(terms: np.ndarray, dof: np.ndarray, loss: str) -> list[str]:
    """A note naming the robust pass when many per-track terms are chi-square outliers."""
    out = term_outliers(terms, dof)
    used = int(np.sum(dof > 0))
    if not used or out.sum() <= OUTLIER_FRACTION * used:
        return []
    return [f"{int(out.sum())} of {used} tracks have terms beyond the chi-square 0.999 quantile at the "
            f"robust noise level (loss {loss}): many outliers; use estimate_motion(..., robust=True) "
            "(nec solve --robust) to reject them"]


def grammian_notes(res, sel: ConstraintSelection) -> list[str]:
    """A hint when Newton did not converge and many Grammians (4.14) are nearly singular.

    Near-rectilinear real sequences give many points whose G is nearly singular
    but above the default selection threshold; their terms make steep, curved
    valleys in which the trust region stalls (docs/real_images.md, plain F_n on the
    10 house views).  Reducing their constraint sets (Comment 1) at 1e-4 fixes it.
    """
    if res.converged or sel.threshold >= NEAR_SINGULAR_RCOND:
        return []
    rc = np.asarray(sel.rcond, float)
    near = int(np.sum(np.isfinite(rc) & (rc < NEAR_SINGULAR_RCOND) & (rc >= sel.threshold)))
    if near < max(1, 0.2 * rc.size):
        return []
    return [f"{near} of {rc.size} points have a nearly singular Grammian (4.14) (reciprocal condition "
            f"below {NEAR_SINGULAR_RCOND:g} at the start, geometry close to rectilinear) and Newton did not "
            f"converge ({res.status}): retry with grammian_threshold={NEAR_SINGULAR_RCOND:g} "
            f"(nec solve --grammian-threshold {NEAR_SINGULAR_RCOND:g}, as nec run does)"]


FRONT_FRACTION_NOTE = 0.8  # a pair with fewer of its points in front of both cameras: a spurious minimum


def cheirality_notes(motion: Motion, x: np.ndarray, visible: np.ndarray, counts: tuple | None = None) -> list[str]:
    """A note for each pair where most triangulated points lie behind a camera (a spurious minimum).

    ``counts``: (in front, seen) per pair of ``motion`` when already known (front_counts)."""
    out = []
    front, seen = front_counts(motion, x, visible) if counts is None else counts
    for j in np.nonzero(seen)[0]:
        frac = float(front[j] / seen[j])
        if frac < FRONT_FRACTION_NOTE:
            out.append(f"pair {j + 1}-{j + 2}: only {100 * frac:.0f}% of the points are in front of both "
                       "cameras: a spurious minimum (try another initialization)")
    return out
