"""Normalized versus constrained: four estimates of the same motion, side by side.

``normalized``        F_n (4.18) by Riemannian Newton (Section 5)
``normalized_ipopt``  F_n with unit-quaternion and |P| = 1 constraints in Ipopt
``constrained``       the original problem (4.3)-(4.4) in Ipopt (x~ and motion)
``bundle``            full bundle adjustment in Ipopt (3D points and motion)

All start from the same initialization (8-point per pair, scales by
triangulation, Section 6.1).  ``objective`` is each method's own value (F_n for
the normalized methods, the squared reprojection error for the others, in the
units^2 of the noise metric); ``reprojection_rms_px`` is computed the same way
for every method: the optimal reprojection error at the method's motion
(points triangulated at that motion by :func:`nec_casadi.comparisons.bundle.triangulate`),
RMS per observed image point.  F_n is four times the first-order reprojection
error, so objective(normalized) / objective(constrained) is about 4.

A method that did not converge keeps its status, its last iterate, objective and errors, but is left
out of ``agreement`` and of every note comparing the methods, and a note says so.  One that
failed outright (a non-finite objective, Ipopt's ``Invalid_Number_Detected``, a non-finite
start, an Ipopt error: the iterate and value mean nothing, e.g. F_n = 0.0 after a 0/0) also has
``objective``, ``reprojection_rms_px``, ``errors`` and ``*_rms`` null.

References: paper eq. 4.3-4.4, 4.18, Proposition 3.2, Comment 1, Section 5.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from nec_casadi.comparisons.bundle import solve_bundle, triangulate
from nec_casadi.comparisons.constrained import (
    NON_FINITE_START,
    IpoptOptions,
    Measurements,
    measurements,
    solve_constrained,
)
from nec_casadi.comparisons.normalized_ipopt import solve_normalized_ipopt
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.observability import (
    GrammianReport,
    SensitivityReport,
    grammian_report,
    sensitivity_report,
)
from nec_casadi.errors import InputError
from nec_casadi.geometry import motion_errors, rotation_error_deg, translation_error_deg
from nec_casadi.objective.constraints import select
from nec_casadi.solvers.estimate import check_arguments, estimate_motion
from nec_casadi.solvers.initialization import linear_initialization

METHODS = ("normalized", "corrected", "normalized_ipopt", "constrained", "bundle")
AGREE_OBJECTIVE_RTOL = 1e-4
AGREE_ROTATION_DEG = 0.002


@dataclass(frozen=True)
class MethodReport:
    """One method's estimate on the common scale (a failed one: NaN objective and RMS, no errors).

    ``message``: what the solver printed or why it failed ("" when nothing).
    """

    name: str
    motion: Motion
    objective: float
    reprojection_rms_px: float
    iterations: int
    time_s: float
    status: str
    converged: bool
    errors: dict | None = None
    extra: dict = field(default_factory=dict)
    message: str = ""

    def to_json(self) -> dict:
        """The JSON of ``methods.<name>`` (NaN becomes null in Comparison.to_json)."""
        out = {
            "rotations": self.motion.rotations.tolist(),
            "translations": self.motion.translations.tolist(),
            "objective": self.objective,
            "reprojection_rms_px": self.reprojection_rms_px,
            "iterations": self.iterations,
            "time_s": self.time_s,
            "status": self.status,
            "converged": self.converged,
            "message": self.message or None,
            **self.extra,
        }
        if self.errors is not None:
            out["errors"] = self.errors
        return out


@dataclass(frozen=True)
class Comparison:
    """All methods, their pairwise agreement and the diagnostics."""

    methods: dict
    agreement: list
    grammian: GrammianReport
    sensitivity: SensitivityReport
    units: str
    notes: tuple[str, ...]
    status: str

    def to_json(self) -> dict:
        """Strict JSON: NaN and infinities become null."""
        return _strict({
            "status": self.status,
            "units": self.units,
            "methods": {k: v.to_json() for k, v in self.methods.items()},
            "agreement": self.agreement,
            "grammian": self.grammian.to_json(),
            "sensitivity": self.sensitivity.to_json(),
            "notes": list(self.notes),
        })


def _strict(obj):
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def usable_tracks(tracks: Tracks) -> Tracks:
    """Tracks seen in at least two views (a point seen once has no depth in bundle adjustment)."""
    keep = tracks.visible.sum(axis=1) >= 2
    if keep.sum() < 8:
        raise InputError(f"fewer than 8 tracks seen in two or more views (got {int(keep.sum())})")
    return Tracks(tracks.points[keep], tracks.K, tracks.truth)


def _errors(tracks: Tracks, motion: Motion) -> dict | None:
    if tracks.truth is None:
        return None
    T = tracks.truth
    return motion_errors(motion.rotations, motion.translations, T.rotations, T.translations)


INVALID = ("Invalid_Number_Detected", NON_FINITE_START, "non_finite")  # statuses whose iterate means nothing


def failed_outright(status: str, objective: float) -> bool:
    """Whether a method's result means nothing (its objective not finite, an invalid number, an Ipopt
    error), as opposed to a result that did not converge."""
    return not np.isfinite(objective) or status in INVALID or status.startswith("ipopt_error")


def _report(name, tracks, meas, motion, objective, iterations, time_s, status, converged, message="",
            **extra) -> MethodReport:
    """A method's report; one that failed outright (:func:`failed_outright`) has a NaN objective and RMS
    (null in the JSON), no errors and its ``*_rms`` extras NaN, and is not converged."""
    objective = float(objective)
    if failed_outright(status, objective):
        if converged:  # a stop rule met at a non-finite objective
            status, message = "non_finite_objective", message or f"objective {objective} is not finite"
        extra = {k: (float("nan") if k.endswith("_rms") else v) for k, v in extra.items()}
        return MethodReport(name, motion, float("nan"), float("nan"), int(iterations), float(time_s), status,
                            False, None, extra, message)
    rms = triangulate(meas, motion).rms
    return MethodReport(name, motion, objective, rms, int(iterations), float(time_s), status, bool(converged),
                        _errors(tracks, motion), extra, message)


def succeeded(methods: dict) -> dict:
    """The methods that converged to a finite objective (those the comparisons use)."""
    return {k: v for k, v in methods.items() if v.converged and np.isfinite(v.objective)}


def agreement(methods: dict) -> list:
    """Pairwise max rotation and translation angle (deg) between the motions of the methods that succeeded."""
    out = []
    methods = succeeded(methods)
    names = list(methods)
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            A, B = methods[names[a]].motion, methods[names[b]].motion
            rot = [rotation_error_deg(Ra, Rb) for Ra, Rb in zip(A.rotations, B.rotations)]
            tra = [translation_error_deg(pa, pb) for pa, pb in zip(A.translations, B.translations)]
            out.append({"methods": [names[a], names[b]], "rotation_deg": max(rot),
                        "translation_deg": max(tra), "per_pair": {"rotation_deg": rot, "translation_deg": tra}})
    return out


def inconsistent_corrections(meas: Measurements, corrected: np.ndarray, motion: Motion, tol: float = 1e-6):
    """Points whose optimal x~ of (4.3)-(4.4) is not the projection of any 3D point.

    (4.4) is sufficient for generic points (Proposition 3.2) but not for a point in
    the plane of three consecutive camera centres: there x~ can slide along the
    coinciding epipolar lines.  Returns the indices where the triangulated
    reprojection error exceeds the constrained one by more than ``tol`` relative.
    """
    st = triangulate(meas, motion)
    r_c = np.nansum((corrected - meas.y) ** 2, axis=(1, 2))
    r_t = np.nansum((st.projections - meas.y) ** 2, axis=(1, 2))
    scale = max(float(np.sum(r_t)) / max(meas.n, 1), 1e-300)
    return tuple(int(i) for i in np.nonzero(r_t - r_c > tol * scale + 1e-9 * r_t)[0])


def _check(options, methods) -> None:
    """``options`` None or IpoptOptions and ``methods`` a subset of METHODS (InputError naming the bad one)."""
    if options is not None and not isinstance(options, IpoptOptions):
        raise InputError(f"options must be IpoptOptions or None, got {type(options).__name__}")
    if isinstance(methods, str) or not all(isinstance(k, str) for k in methods):
        raise InputError(f"methods must be a tuple of method names ({', '.join(METHODS)}), got {methods!r}")
    bad = [k for k in methods if k not in METHODS]
    if bad:
        raise InputError(f"unknown method(s) {', '.join(bad)} (use {', '.join(METHODS)})")


def start_mask(tracks: Tracks, metric: str, initial: Motion, threshold: float) -> np.ndarray:
    """The masks the selection rule gives at ``initial``: those of the Riemannian Newton's first solve
    (solvers.estimate), in the layout of the Ipopt problems (one column per view pair)."""
    vis = tracks.visible
    visible = None if np.all(vis) else vis
    sel = select(tracks.calibrated(), noise_metric(tracks.K, tracks.m, metric), initial, threshold, True, visible)
    if visible is None:
        return sel.mask
    from nec_casadi.objective.visibility import mask_by_pair

    return mask_by_pair(sel.mask, vis)[1]


def compare_methods(
    tracks: Tracks, metric: str = "auto", options: IpoptOptions | None = None,
    initial: Motion | None = None, methods: tuple[str, ...] = METHODS,
) -> Comparison:
    """Run the methods from one initialization and collect the diagnostics.

    Bad arguments raise InputError; a method that fails is reported (its status, a note), never
    compared.  References: paper eq. 4.3-4.4, 4.18, Section 5.
    """
    check_arguments(tracks, initial, None, None)
    _check(options, methods)
    tracks = usable_tracks(tracks)
    meas = measurements(tracks, metric)
    if initial is None:
        initial = linear_initialization(tracks.complete().calibrated())
    elif initial.views != tracks.m:
        raise InputError(f"initial motion has {initial.views} views, tracks have {tracks.m}")
    initial = initial.normalized()
    t0 = time.perf_counter()
    est = estimate_motion(tracks, initial=initial, metric=metric, estimator="fn")  # "normalized": F_n (4.18)
    t_newton = time.perf_counter() - t0
    mask = est.selection.mask  # the contract layout; the Ipopt problems take one column per view pair
    if not np.all(tracks.visible):
        from nec_casadi.objective.visibility import mask_by_pair

        mask = mask_by_pair(mask, tracks.visible)[1]
    notes = list(est.notes)
    out = {}
    out["normalized"] = _report("normalized", tracks, meas, est.motion, est.objective, est.iterations,
                                t_newton, est.status, est.converged,
                                first_order_rms=float(np.sqrt(est.objective / 4 / meas.observations)))
    if "corrected" in methods:  # (4.3)-(4.4) by the corrected estimator: objective in constrained units
        t1 = time.perf_counter()
        cor = estimate_motion(tracks, initial=initial, metric=metric, estimator="corrected")
        out["corrected"] = _report("corrected", tracks, meas, cor.motion, cor.objective / 4, cor.iterations,
                                   time.perf_counter() - t1, cor.status, cor.converged,
                                   corrected_rms=float(np.sqrt(cor.objective / 4 / meas.observations)))
    if "normalized_ipopt" in methods:  # the masks of the Newton solve: those at the start, then the final ones
        first = start_mask(tracks, metric, initial, est.selection.threshold)
        r = solve_normalized_ipopt(meas, initial, mask, options, start_mask=first)
        out["normalized_ipopt"] = _report("normalized_ipopt", tracks, meas, r.motion, r.objective,
                                          r.iterations, r.time_s, r.status, r.converged, r.message,
                                          stages=r.stages)
    start = triangulate(meas, initial)
    if "bundle" in methods:
        b = solve_bundle(meas, initial, start.points, options)
        out["bundle"] = _report("bundle", tracks, meas, b.motion, b.objective, b.iterations, b.time_s,
                                b.status, b.converged, b.message)
    con = None
    if "constrained" in methods:
        t1 = time.perf_counter()
        bundle = out.get("bundle")
        con, restart = _constrained(meas, initial, start, mask, options, est.motion,
                                    bundle if bundle is not None and bundle.converged else None)
        dt = time.perf_counter() - t1
        extra = {"corrected_rms": float(np.sqrt(con.objective / meas.observations)), "start": restart["start"]}
        if restart.get("note"):
            notes.append(restart["note"])
        out["constrained"] = _report("constrained", tracks, meas, con.motion, con.objective, con.iterations,
                                     dt, con.status, con.converged, con.message, **extra)
    out = {k: out[k] for k in METHODS if k in out}
    agree = agreement(out)
    notes += failure_notes(out) + _consistency_notes(out, meas, con)
    sens = sensitivity_report(est.hessian, est.objective, int(mask.sum()), est.motion)
    gram = grammian_report(meas.x, meas.D, est.motion, meas.visible,
                           points=triangulate(meas, est.motion).points, covariance=sens.covariance)
    failed = [k for k, v in out.items() if not v.converged]
    status = "ok" if not failed else "not_converged: " + ", ".join(failed)
    return Comparison(out, agree, gram, sens, meas.units, tuple(notes), status)


def failure_notes(out: dict) -> list:
    """One note per method that failed or did not converge (its status and message: it is in no
    comparison), and one per method that converged but whose solver printed something."""
    notes = []
    for k, r in out.items():
        why = f"{r.status}: {r.message}" if r.message else r.status
        if not np.isfinite(r.objective):
            notes.append(f"{k} failed ({why}); its objective is null and it is left out of the comparisons")
        elif not r.converged:
            notes.append(f"{k} did not converge ({why}); it is left out of the comparisons")
        elif r.message:  # e.g. evaluations Ipopt stepped back from
            notes.append(f"{k} converged; its solver printed: {r.message}")
    return notes


def _disagree(objective: float, motion: Motion, bundle: MethodReport | None) -> bool:
    if bundle is None or not np.isfinite(objective):
        return False
    rel = abs(objective - bundle.objective) / max(abs(bundle.objective), 1e-300)
    rot = max(rotation_error_deg(Ra, Rb) for Ra, Rb in zip(motion.rotations, bundle.motion.rotations))
    return rel > AGREE_OBJECTIVE_RTOL or rot > AGREE_ROTATION_DEG


def _constrained(meas, initial, start, mask, options, normalized_motion, bundle):
    """(4.3)-(4.4) from the common start; if it disagrees with bundle adjustment, once more
    from the F_n optimum (points triangulated there), keeping the lower objective."""
    con = solve_constrained(meas, initial, start.projections, mask, options)
    info = {"start": "initialization"}
    if not (con.converged and _disagree(con.objective, con.motion, bundle)):
        return con, info
    st2 = triangulate(meas, normalized_motion)
    con2 = solve_constrained(meas, normalized_motion, st2.projections, mask, options)
    keep2 = con2.converged and con2.objective < con.objective
    info["note"] = (f"constrained from the initialization: objective {con.objective:.6g}; restarted from "
                    f"the F_n optimum: {con2.objective:.6g} ({con2.status}); kept the "
                    f"{'restart' if keep2 else 'first run'}")
    if keep2:
        info["start"] = "normalized_optimum"
        return con2, info
    return con, info


def _consistency_notes(out: dict, meas: Measurements, con) -> list:
    """Notes comparing the methods that succeeded (:func:`succeeded`)."""
    notes = []
    out = succeeded(out)
    significant = 1e-12 * meas.observations
    fn = {k: out[k].objective for k in ("normalized", "normalized_ipopt") if k in out}
    if len(fn) == 2 and abs(fn["normalized"] - fn["normalized_ipopt"]) > 1e-6 * max(min(fn.values()), significant):
        notes.append(f"Riemannian Newton and Ipopt reached different minima of F_n: {fn['normalized']:.6g} vs "
                     f"{fn['normalized_ipopt']:.6g} (F_n is not convex; same start, same constraint masks)")
    if fn and "constrained" in out and out["constrained"].objective > significant:
        best = min(fn, key=fn.get)
        ratio = fn[best] / out["constrained"].objective
        notes.append(f"F_n / constrained optimum = {ratio:.4f} (lowest F_n, from {best}; first order: 4)")
    if "constrained" in out and "bundle" in out:
        c, b = out["constrained"], out["bundle"]
        rel = abs(c.objective - b.objective) / max(abs(b.objective), 1e-300)
        rot = max(rotation_error_deg(Ra, Rb) for Ra, Rb in zip(c.motion.rotations, b.motion.rotations))
        if b.objective > significant and (rel > AGREE_OBJECTIVE_RTOL or rot > AGREE_ROTATION_DEG):
            bad = inconsistent_corrections(meas, con.corrected, con.motion)
            where = ""
            if bad:
                partial = [i for i in bad if not meas.visible[i].all()]
                where = (f"; x~ of point(s) {list(bad)} is not the projection of any 3D point: (4.4) is "
                         "not sufficient there (a point near the plane of three camera centres")
                where += (f", or a track with a missing view whose remaining pairs do not tie its views "
                          f"together: {partial})" if partial else ")")
            notes.append(f"constrained and bundle optima disagree: objective {c.objective:.6g} vs "
                         f"{b.objective:.6g} (relative {rel:.2e}), rotations {rot:.4f} deg apart{where}")
    return notes
