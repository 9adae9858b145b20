"""Motion estimation by the multi-view normalized epipolar constraint.

tracks -> initialization (8-point, scales) -> constraint selection (Grammian)
-> F_n -> Riemannian Newton -> diagnostics.  The one entry point of the library.

References: paper eq. 4.18, Section 5, Section 6.1.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.errors import InputError
from nec_casadi.geometry import essential, motion_errors
from nec_casadi.objective.constraints import (
    ConstraintSelection,
    constraint_pairs,
    select_constraints,
)
from nec_casadi.solvers.corrected import check_estimator, corrected_notes, refine_corrected
from nec_casadi.solvers.initialization import linear_initialization, triangulate_depths
from nec_casadi.solvers.newton import NewtonOptions, NewtonResult, riemannian_newton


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
            "points_used": int(np.sum(self.selection.mask.sum(axis=1) > 0)),
            "unobservable_points": list(self.selection.unobservable),
            "reduced_constraint_points": len(self.selection.reduced),
            "degenerate_configuration": self.selection.degenerate_configuration,
            "initial": self.initial.to_json(),
            "notes": list(self.notes),
        }
        if self.errors is not None:
            out["errors"] = self.errors
        return out


def essentials_of(motion: Motion) -> list[np.ndarray]:
    """E_jk for the constraint pairs of (4.4), by (4.2) on the composed motions."""
    return [essential(*motion.pair(j, k)) for j, k in constraint_pairs(motion.views)]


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


def estimate_motion(
    tracks: Tracks,
    initial: Motion | None = None,
    metric: str = "auto",
    loss: str = "trivial",
    loss_scale: float | None = None,
    options: NewtonOptions | None = None,
    backend: str = "python",
    grammian_threshold: float = 1e-9,
    estimator: str = "fn",
) -> MotionEstimate:
    """Estimate the m-1 consecutive motions of ``tracks`` by minimizing F_n (4.18).

    ``estimator="corrected"`` minimizes the constrained objective (4.3)-(4.4) with the
    corrected points eliminated exactly instead (nec_casadi.solvers.corrected).
    """
    if tracks.m < 2:
        raise InputError("fewer than 2 views")
    check_estimator(estimator, loss, bool(np.all(tracks.visible)))
    if not np.all(tracks.visible):
        from nec_casadi.solvers.partial import estimate_motion_partial

        return estimate_motion_partial(tracks, initial, metric, loss, loss_scale, options,
                                       grammian_threshold, backend=backend)
    full = tracks.complete()
    x_all = tracks.calibrated()
    notes = []
    if initial is None:
        initial = linear_initialization(full.calibrated())
    elif initial.views != tracks.m:
        raise InputError(f"initial motion has {initial.views} views, tracks have {tracks.m}")
    initial = initial.normalized()
    D = noise_metric(tracks.K, tracks.m, metric)
    used_metric = "pixel" if (metric == "auto" and tracks.K is not None) or metric == "pixel" else "calibrated"
    sel = select_constraints(
        x_all, essentials_of(initial), D, constraint_pairs(tracks.m), grammian_threshold, tracks.visible
    )
    if sel.degenerate_configuration:
        notes.append(
            "degenerate configuration: the Grammian is singular for most points (rectilinear-like "
            "motion); a reduced independent constraint set is used per point"
        )
    if sel.unobservable:
        notes.append(f"{len(sel.unobservable)} point(s) with singular Grammian left out of F_n")
    start = initial
    if loss != "trivial" and loss_scale is None:
        # scale from the residuals at the plain F_n optimum (the start is often too poor)
        plain = _make_cost(x_all, D, sel.mask, "trivial", 1.0, backend)
        start = riemannian_newton(plain, initial, options).motion
        loss_scale = _robust_scale(plain.terms(start), sel.mask)
        notes.append(f"robust {loss} loss, scale {loss_scale:.4g} (9 x the inlier level of one term)")
    cost = _make_cost(x_all, D, sel.mask, loss, loss_scale or 1.0, backend)
    if estimator == "corrected":  # the constrained optimum (4.3)-(4.4) without 3D points
        res, cost = refine_corrected(x_all, D, sel.mask, start, options)
        notes.extend(corrected_notes(cost, res.motion))
    elif backend == "c":  # the whole iteration in C: the same steps as newton.riemannian_newton
        from nec_casadi.backends.generated_c import solve_c

        res: NewtonResult = solve_c(x_all, D, sel.mask, start, options, loss, loss_scale or 1.0)
    else:
        res = riemannian_newton(cost, start, options)
    return finalize_estimate(res, cost, tracks, x_all, initial, sel, used_metric, loss, notes, options)


def finalize_estimate(res: NewtonResult, cost, tracks: Tracks, x: np.ndarray, initial: Motion,
                      sel: ConstraintSelection, metric: str, loss: str, notes: list,
                      options: NewtonOptions | None) -> MotionEstimate:
    """Sign by cheirality, flat Hessian directions, errors against the truth: the result."""
    motion, flipped = orient_by_cheirality(res.motion, x, tracks.visible)
    if flipped:
        notes.append("stacked translation reversed after the solve: F_n(R, -P) = F_n(R, P), "
                     "the sign is fixed by positive depths")
    res = replace(res, motion=motion)
    notes.extend(cheirality_notes(motion, x, tracks.visible))
    notes.extend(grammian_notes(res, sel))
    lam, Q = np.linalg.eigh(res.hessian)
    top = max(abs(lam[-1]), 1e-300)
    opt = options or NewtonOptions()
    flat = [i for i in range(lam.size) if lam[i] <= opt.degenerate_rtol * top]
    directions = tuple(name_direction(Q[:, i], tracks.m, motion.stacked_translation) for i in flat)
    status = "converged_degenerate" if flat and res.converged else res.status
    errors = None
    if tracks.truth is not None:
        errors = motion_errors(motion.rotations, motion.translations, tracks.truth.rotations,
                               tracks.truth.translations)
    return MotionEstimate(
        motion=motion, initial=initial, objective=res.value, iterations=res.iterations,
        status=status, converged=res.converged, gradient_norm=res.gradient_norm,
        hessian=res.hessian, hessian_eigenvalues=lam, selection=sel,
        degenerate=bool(flat) or sel.degenerate_configuration, degenerate_directions=directions,
        metric=metric, loss=loss, terms=cost.terms(motion), errors=errors, notes=tuple(notes),
    )


NEAR_SINGULAR_RCOND = 1e-4  # the real-data rule of nec run (docs/real_images.md)


def grammian_notes(res: NewtonResult, sel: ConstraintSelection) -> list[str]:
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


def orient_by_cheirality(motion: Motion, x: np.ndarray, visible: np.ndarray) -> tuple[Motion, bool]:
    """Reverse the stacked translation when that puts decisively more points in front of the cameras.

    F_n is invariant under P -> -P (paper eq. 5.2 with lambda = -1), so the sign is
    not determined by the objective; it is by cheirality, as in the 8-point initialization.
    Only a reversal that more than doubles the count of points in front is taken: at a
    spurious minimum both signs put about half the points in front, and flipping there
    is arbitrary (cheirality_notes reports such minima).
    """
    def positive(sign: float) -> int:
        count = 0
        for j in range(motion.views - 1):
            ok = visible[:, j] & visible[:, j + 1]
            if not np.any(ok):
                continue
            l1, l2 = triangulate_depths(x[ok, j], x[ok, j + 1], motion.rotations[j], sign * motion.translations[j])
            count += int(np.sum((l1 > 0) & (l2 > 0)))
        return count

    pos, neg = positive(1.0), positive(-1.0)
    if neg > 2 * pos:  # decisively behind the cameras: the other sign of P
        return Motion(motion.rotations, -motion.translations), True
    return motion, False


def cheirality_notes(motion: Motion, x: np.ndarray, visible: np.ndarray) -> list[str]:
    """A note for each pair where most triangulated points lie behind a camera (a spurious minimum)."""
    out = []
    for j in range(motion.views - 1):
        ok = visible[:, j] & visible[:, j + 1]
        if np.sum(ok) == 0:
            continue
        l1, l2 = triangulate_depths(x[ok, j], x[ok, j + 1], motion.rotations[j], motion.translations[j])
        frac = float(np.mean((l1 > 0) & (l2 > 0)))
        if frac < 0.8:
            out.append(f"pair {j + 1}-{j + 2}: only {100 * frac:.0f}% of the points are in front of both "
                       "cameras: a spurious minimum (try another initialization)")
    return out


def _robust_scale(terms: np.ndarray, mask: np.ndarray) -> float:
    """Loss scale c = 9 s^2 with s^2 the per-dof inlier level of one term.

    An inlier term is t = 4 sum of L whitened squared residuals (F_n is four times the
    first-order reprojection error, derivations/out/errata.md), median about 4 s^2 (L - 2/3);
    c = 9 s^2 (3 sigma) per degree of freedom of a term.
    """
    L = mask.sum(axis=1)
    used = L > 0
    if not np.any(used):
        return 1.0
    per_dof = np.median(terms[used] / (4.0 * np.maximum(L[used] - 2.0 / 3.0, 1.0 / 3.0)))
    return max(9.0 * 4.0 * float(per_dof) * float(np.median(L[used])), 1e-300)


def _make_cost(x, D, mask, loss, loss_scale, backend):
    if backend == "python":
        return NormalizedEpipolarCost(x, D, mask, loss, loss_scale)
    if backend == "c":
        from nec_casadi.backends.generated_c import CNormalizedEpipolarCost

        return CNormalizedEpipolarCost(x, D, mask, loss, loss_scale)
    raise InputError(f"unknown backend {backend!r} (use python or c)")
