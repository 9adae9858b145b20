"""Observability (Grammian) and sensitivity (Hessian, covariance) diagnostics.

Grammian (Comment 1).  For each point G = (E.X)^T D (E.X) (4.14); its columns
are the gradients of the point's epipolar constraints with respect to its image
coordinates, in the noise metric.  Each column is divided by |E_l|_F (so the
numbers do not depend on the scale of P, and a vanishing gradient is not hidden
the way a diagonal scaling would hide it).  A point whose scaled G has
lambda_min / lambda_max below ``threshold`` is *unobservable*: its images sit at
the epipoles of some pair (the point lies on the line through those camera
centres), the constraint of that pair has no gradient, and the point carries no
information on the motion.  When the median point is below the looser
``configuration_threshold`` the whole configuration is degenerate (camera
centres nearly collinear, rectilinear motion) and no per-point list is given.
Measured medians of lambda_min/lambda_max (docs/constrained.md): generic Table
6.1 motions 2e-2..3e-1, XY-XY (baselines 22 deg apart) 2.5e-3, rectilinear XX-XX / ZZ-ZZ / XX-XX-XX with 1-3 px
noise 2e-6..3e-5 (0 without noise), VGG house views 0-2 (baselines 10 deg
apart) 2.7e-5: the Grammian alone cannot tell "nearly collinear" from
"collinear plus noise", so the baseline angles are reported beside it.

Sensitivity (Sections 1, 5).  With c the epipolar residuals of one point and
z = G^-1/2 c its whitened residuals, z ~ N(0, sigma^2 I) to first order and
F_n = 4 sum |z|^2 = 4 S (F_n is four times the first-order reprojection error;
b = (E.X)^T x = 2c).  The maximum-likelihood motion minimizes S; Gauss-Newton
gives H_S = 2 J^T J and Cov = sigma^2 (J^T J)^-1 = 2 sigma^2 H_S^-1.  Since
H_Fn = 4 H_S, Cov = 8 sigma^2 H_Fn^-1, with sigma^2 = (F_n / 4) / (N - d),
N the number of constraints used and d = 6m-7 the dimension of the manifold.
Tangent coordinates are those of (5.6)-(5.7), so a rotation error is |omega_i|
and a translation direction error is the component of dp_i normal to p_i over
|p_i|.  Validated by tests/test_diagnostics.py and benchmarks/bench_covariance.py.

References: paper eq. 4.14, Comment 1, Comment 5, Sections 1 and 5 (eq. 5.5-5.10).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.diagnostics.notes import name_direction
from nec_casadi.geometry import essential
from nec_casadi.objective.constraints import constraint_pairs, grammians, select
from nec_casadi.objective.epipolar_noise import (
    NOISE_K,
    essential_derivatives,
    gradient_noise,
    gradient_snr,
    motion_gradient_noise,
    noise_level,
    residual_levels,
)
from nec_casadi.solvers.manifold import sphere_basis
from nec_casadi.status import Status

UNOBSERVABLE_WHY = (
    "these points' Grammian G (4.14) is singular or nearly so, so they carry no information about "
    "the motion through F_n and are left out of it (or use a reduced constraint set).  Two "
    "geometric causes (see 'reasons'): the point lies on the line through two camera centres (its "
    "images are the epipoles, the constraint of that pair has no gradient: Comment 1), or it lies "
    "in the plane of three camera centres, where the three pairwise epipolar constraints become "
    "dependent (the case Proposition 3.2 excludes; the reason all points are singular under "
    "rectilinear motion)"
)
DEGENERATE_WHY = (
    "the Grammian is nearly singular for most points: the camera centres are (nearly) collinear "
    "(rectilinear motion), so every point is near the line through them and the pairwise "
    "constraints (4.4) are dependent; the relative scale is then poorly determined (Comment 5)"
)


@dataclass(frozen=True)
class GrammianReport:
    """Per-point Grammian spectra and the points that carry no information."""

    eigenvalues: np.ndarray  # (n, L) of the scaled G, ascending
    condition: np.ndarray  # (n,) lambda_max / lambda_min (inf if singular)
    det: np.ndarray  # (n,) det of the unscaled G
    unobservable: tuple[int, ...]
    threshold: float
    configuration_threshold: float
    degenerate_configuration: bool
    median_inverse_condition: float
    baseline_angles_deg: tuple[float, ...]  # angle between consecutive baselines (0: collinear)
    status: str
    reasons: tuple = ()  # per unobservable point: nearest centre line / centre plane and its angle
    snr: np.ndarray | None = None  # (n,) min_l G_ll / (sigma^2 u_l) (the noise rule; inf when off)
    sigma: float = float("nan")  # noise level of the rule, units of the metric D
    noise_k: float = 0.0

    def to_json(self) -> dict:
        inv = 1.0 / self.condition
        out = {
            "status": self.status,
            "threshold": self.threshold,
            "criterion": "lambda_min/lambda_max of G with columns scaled by 1/|E_l|_F below threshold, or "
            "a constraint gradient within noise_k standard deviations of its own noise: "
            "G_ll / (sigma^2 u_l + epipole uncertainty) below noise_k^2, u_l = 2 tr(D_j E_l D_k E_l^T)",
            "noise_k": self.noise_k,
            "sigma": float(self.sigma) if np.isfinite(self.sigma) else None,
            "configuration_threshold": self.configuration_threshold,
            "degenerate_configuration": self.degenerate_configuration,
            "median_inverse_condition": self.median_inverse_condition,
            "baseline_angles_deg": list(self.baseline_angles_deg),
            "unobservable_points": list(self.unobservable),
            "per_point": {
                "eigenvalues": self.eigenvalues.tolist(),
                "inverse_condition": inv.tolist(),
                "det": self.det.tolist(),
                "gradient_snr": [float(v) if np.isfinite(v) else None
                                            for v in (self.snr if self.snr is not None else inv * np.inf)],
            },
        }
        if self.degenerate_configuration:
            out["explanation"] = DEGENERATE_WHY
            out["points_nearly_singular"] = int(np.sum(inv < self.threshold))
        elif self.unobservable:
            out["explanation"] = UNOBSERVABLE_WHY
            out["reasons"] = list(self.reasons)
        return out


def _point_pairs(m: int, visible: np.ndarray | None, n: int):
    """View pairs and, per point, which of them it uses: (4.4) on its visible views.

    Complete tracks: the 2m-3 pairs of (4.4).  Missing views: the union over the
    visibility patterns, as the core's partial F_n (nec_casadi.objective.visibility).
    """
    if visible is None or np.all(visible):
        pairs = list(constraint_pairs(m))
        return pairs, np.ones((n, len(pairs)), bool)
    from nec_casadi.objective.visibility import visible_pairs

    own = [set(visible_pairs(tuple(int(v) for v in np.nonzero(row)[0]))) if row.sum() >= 2 else set()
           for row in np.asarray(visible, bool)]
    pairs = sorted(set().union(*own))
    seen = np.array([[p in o for p in pairs] for o in own], bool).reshape(n, len(pairs))
    return pairs, seen


def grammian_report(
    x: np.ndarray, D: np.ndarray, motion: Motion, visible: np.ndarray | None = None,
    threshold: float = 1e-6, configuration_threshold: float = 1e-4, points: np.ndarray | None = None,
    noise_k: float = NOISE_K, sigma: float | None = None, covariance: np.ndarray | None = None,
) -> GrammianReport:
    """Grammian diagnostics of calibrated points x (n, m, 3) at ``motion``.

    ``points``: optional 3D points (n, 3, frame 1) triangulated at ``motion``; with
    them each unobservable point gets its geometric reason (:func:`point_reason`).
    A point is flagged by the selection's rule (nec_casadi.objective.constraints):
    reciprocal condition below ``threshold``, or (``noise_k`` > 0) a constraint gradient
    within noise_k standard deviations of its noise, sigma estimated at ``motion`` unless given,
    the epipoles' uncertainty included with ``covariance`` (of ``motion``, e.g. 8 sigma^2 H^-1).

    References: paper eq. 4.14, Comment 1.
    """
    m = x.shape[1]
    pairs, seen = _point_pairs(m, visible, x.shape[0])
    E = [essential(*motion.pair(j, k)) for j, k in pairs]
    xx = np.where(np.isfinite(x), x, 0.0)
    b, G = grammians(xx, E, D, pairs)
    s = np.array([1.0 / max(np.linalg.norm(El), 1e-300) for El in E])
    u = gradient_noise(E, D, pairs)
    ev = np.full(G.shape[:2], np.nan)
    inv = np.zeros(G.shape[0])
    det = np.zeros(G.shape[0])
    levels = np.full(G.shape[0], np.nan)
    for i in range(G.shape[0]):
        idx = np.nonzero(seen[i])[0]
        if idx.size == 0:
            continue
        Gi = G[i][np.ix_(idx, idx)] * np.outer(s[idx], s[idx])
        lam = np.linalg.eigvalsh(Gi)
        ev[i, : idx.size] = lam
        inv[i] = max(lam[0], 0.0) / lam[-1] if lam[-1] > 0 else 0.0
        det[i] = np.linalg.det(G[i][np.ix_(idx, idx)])
        levels[i] = residual_levels(b[i, idx][None], G[i][np.ix_(idx, idx)][None], inv[i:i + 1])[0]
    sigma2 = (noise_level(levels) if sigma is None else float(sigma) ** 2) if noise_k > 0 else float("nan")
    snr = np.full(G.shape[0], np.inf)
    if noise_k > 0:
        noise = sigma2 * np.tile(u, (G.shape[0], 1)) + (0.0 if covariance is None else motion_gradient_noise(
            xx, essential_derivatives(motion, pairs), D, pairs, covariance))
        for i in range(G.shape[0]):
            idx = np.nonzero(seen[i])[0]
            if idx.size:
                snr[i] = float(np.min(gradient_snr(G[i][np.ix_(idx, idx)][None], noise[i, idx])))
    noisy = snr < noise_k**2
    if np.sum(noisy) >= 0.5 * max(noisy.size, 1):  # the whole configuration (pure rotation): not points
        noisy[:] = False
    med = float(np.median(inv)) if inv.size else 0.0
    degenerate = med < configuration_threshold
    flagged = tuple(int(i) for i in np.nonzero((inv < threshold) | noisy)[0])
    unobs = () if degenerate else flagged
    if degenerate:
        status = "degenerate_configuration"
    else:
        status = "unobservable_points" if unobs else "observable"
    with np.errstate(divide="ignore"):
        cond = np.where(inv > 0, 1.0 / np.where(inv > 0, inv, 1.0), np.inf)
    reasons = tuple(point_reason(points[i], motion, i) for i in unobs) if points is not None else ()
    sig = float(np.sqrt(sigma2)) if np.isfinite(sigma2) else float("nan")
    return GrammianReport(ev, cond, det, unobs, threshold, configuration_threshold, degenerate, med,
                          baseline_angles(motion), status, reasons, snr, sig, noise_k)


def reselect(x, D, res, sel, threshold: float, reduce: bool,
             visible, backend: str = "python", masks=None, eigen=None) -> tuple | None:
    """The selection rule again at a converged estimate: (selection, note) when its masks differ.

    The noise rule needs the epipoles of the estimate and their uncertainty (8 sigma^2 H^-1),
    not those of the start (issue 13 item 2): a point at an epipole of the true motion is
    seen there only when the motion is close.  ``backend``: that of the selection (select);
    ``masks``: the estimator's own map of a selection to its masks (solvers.corrected
    keep_noise_flagged), applied before comparing; with it, unchanged masks whose
    ``noise_kept`` moved give (selection, None): the flags at the estimate, nothing to re-solve;
    ``eigen``: that of ``res.hessian`` when known (solvers.reselection.hessian_eigen).
    References: paper Comment 1; nec_casadi.objective.constraints.
    """
    if not Status(res.status).converged:
        return None
    cov = motion_covariance(res.hessian, res.value, int(np.count_nonzero(sel.mask)), res.motion.views,
                            eigen=eigen)[0]
    again = select(x, D, res.motion, threshold, reduce, visible, covariance=cov if np.all(np.isfinite(cov)) else None,
                   backend=backend)
    again = masks(again) if masks else again
    changed = int(np.sum(np.any(again.mask != sel.mask, axis=1)))
    if not changed:  # the estimator's masks stand; the flags of its own map may have moved
        return (again, None) if masks and again.noise_kept != sel.noise_kept else None
    return again, (f"constraint selection re-applied at the estimate: {changed} point(s) changed "
                   f"({len(again.reduced)} reduced, {len(again.unobservable)} left out); re-solved from there")


LINE_TOL_DEG = 0.1  # 0.4 px at f = 250 px


def camera_centres(motion: Motion) -> np.ndarray:
    """Camera centres in frame 1, (m, 3)."""
    C = [np.zeros(3)]
    for j in range(1, motion.views):
        R, p = motion.pair(0, j)
        C.append(-R.T @ p)
    return np.array(C)


def point_reason(X: np.ndarray, motion: Motion, index: int) -> dict:
    """Nearest centre line (pair j, k) and centre plane (j, j+1, j+2) to point X, in angle (deg).

    A point on a line is in every plane through it, so the line (the more specific
    reason) is named when it is within LINE_TOL_DEG or not more than ten times
    farther than the plane.  Both angles are returned.  Views 1-based.
    """
    C = camera_centres(motion)
    m = motion.views
    line, plane = ([], float("inf")), ([], float("inf"))
    v0 = X
    for j in range(m - 1):
        for k in range(j + 1, min(j + 3, m)):
            d, v = C[k] - C[j], v0 - C[j]
            a = float(np.degrees(np.arctan2(np.linalg.norm(np.cross(d, v)), abs(d @ v))))
            if a < line[1]:
                line = ([j + 1, k + 1], a)
    for j in range(m - 2):
        nrm = np.cross(C[j + 1] - C[j], C[j + 2] - C[j])
        v = v0 - C[j]
        if np.linalg.norm(nrm) == 0 or np.linalg.norm(v) == 0:
            continue
        a = float(np.degrees(np.arcsin(min(1.0, abs(v @ nrm) / np.linalg.norm(nrm) / np.linalg.norm(v)))))
        if a < plane[1]:
            plane = ([j + 1, j + 2, j + 3], a)
    use_line = line[1] <= max(10.0 * plane[1], LINE_TOL_DEG)
    kind = "line through camera centres" if use_line else "plane of camera centres"
    views, angle = line if use_line else plane
    return {"point": index, "kind": kind, "views": views, "angle_deg": angle,
            "line_angle_deg": line[1], "plane_angle_deg": plane[1]}


def baseline_angles(motion: Motion) -> tuple[float, ...]:
    """Angle (deg) between consecutive baselines C_{j+1} - C_j and C_{j+2} - C_{j+1}, frame 1.

    0 deg for three collinear camera centres (rectilinear motion).
    """
    C = camera_centres(motion)
    out = []
    for j in range(motion.views - 2):
        a, b = C[j + 1] - C[j], C[j + 2] - C[j + 1]
        out.append(float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b))))
    return tuple(out)


@dataclass(frozen=True)
class SensitivityReport:
    """Hessian spectrum at the optimum and the predicted spread of the motion."""

    eigenvalues: np.ndarray
    near_null: tuple[str, ...]  # motion-term names of near-null directions
    weakest: str  # motion-term name of the lowest-curvature direction
    sigma: float  # noise std estimated from the residual (metric units)
    dof: int  # N - d
    covariance: np.ndarray  # (d, d) in tangent coordinates (pseudo-inverse if near-null)
    rotation_deg: np.ndarray  # (m-1,) predicted RMS rotation error
    translation_deg: np.ndarray  # (m-1,) predicted RMS translation direction error
    scale: np.ndarray  # (m-2,) predicted std of the relative scale error
    status: str

    def to_json(self) -> dict:
        return {
            "status": self.status,
            "hessian_eigenvalues": self.eigenvalues.tolist(),
            "condition": float(self.eigenvalues[-1] / self.eigenvalues[0]) if self.eigenvalues[0] > 0 else None,
            "near_null_directions": list(self.near_null),
            "weakest_direction": self.weakest,
            "sigma": self.sigma,
            "dof": self.dof,
            "covariance_formula": "Cov = 8 sigma^2 H^-1 (F_n = 4 x first-order reprojection error), "
            "sigma^2 = F_n / 4 / (constraints - (6m-7))",
            "std": {
                "rotation_deg": self.rotation_deg.tolist(),
                "translation_deg": self.translation_deg.tolist(),
                "relative_scale": self.scale.tolist(),
            },
        }


def noise_sigma(objective: float, constraints: int, m: int) -> tuple[float, int]:
    """sigma from F_n: sigma^2 = (F_n / 4) / (N - (6m - 7)).  References: derivation in the module docstring."""
    dof = int(constraints) - (6 * m - 7)
    if dof <= 0:
        return float("nan"), dof
    return float(np.sqrt(max(objective, 0.0) / 4.0 / dof)), dof


def motion_std(cov: np.ndarray, motion: Motion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted RMS rotation angle (deg), translation direction angle (deg) and relative-scale std.

    All pairs at once: the RMS angle sqrt(tr Cov_omega_i), the translation direction angle
    sqrt(tr(B_i) - u_i^T B_i u_i) / |p_i| (= tr(Pi B_i Pi), Pi = I - u_i u_i^T, B_i the block of
    Cov_dP = V Cov_c V^T) and the relative-scale std sqrt(a^T Cov_dP a), a = d log(|p_{i+1}| / |p_i|)
    = w_{i+1} - w_i, w_i = u_i / |p_i| in block i: with Y = V^T [w_0 ... w_{m-2}] (block-diagonal),
    q = Y^T Cov_c Y holds every w_i^T Cov_dP w_j (tests/diagnostics/test_observability.py checks
    it against the per-pair formulas).  References: paper Sections 1 and 5 (covariance 8 sigma^2 H^-1).
    """
    m = motion.views
    k = 3 * (m - 1)  # the rotations' coordinates come first
    rot = np.degrees(np.sqrt(np.diagonal(cov)[:k].reshape(m - 1, 3).sum(axis=1)))
    P = motion.stacked_translation
    V = sphere_basis(P)
    C = cov[k:, k:]
    trace = ((V @ C) * V).sum(axis=1).reshape(m - 1, 3).sum(axis=1)  # tr B_i
    ps = P.reshape(m - 1, 3)
    pn2 = (ps * ps).sum(axis=1)
    pn = np.sqrt(pn2)
    W = np.zeros((k, m - 1))
    W[np.arange(k), np.repeat(np.arange(m - 1), 3)] = (ps / pn2[:, None]).ravel()  # w_i = u_i / |p_i|
    Y = V.T @ W
    q = Y.T @ C @ Y
    d = np.diagonal(q)
    tra = np.degrees(np.sqrt(np.maximum(trace - d * pn2, 0.0)) / pn)  # u^T B u = |p|^2 w^T B w
    scale = np.sqrt(np.maximum(d[1:] + d[:-1] - np.diagonal(q, 1) - np.diagonal(q, -1), 0.0))
    return rot, tra, scale


def motion_covariance(hessian: np.ndarray, objective: float, constraints: int, m: int, null_rtol: float = 1e-6,
                      eigen: tuple[np.ndarray, np.ndarray] | None = None):
    """Cov = 8 sigma^2 H^-1 at an F_n optimum (pseudo-inverse: the near-null directions, eigenvalues
    at most ``null_rtol`` times the largest, left out), with what it is made of.

    Returns (cov, eigenvalues, eigenvectors, near-null flags, sigma, dof) of the symmetrized Hessian;
    ``eigen``: its eigendecomposition when already computed (solvers.reselection.hessian_eigen).
    References: paper Sections 1 and 5; the derivation in the module docstring.
    """
    lam, Q = np.linalg.eigh((hessian + hessian.T) / 2) if eigen is None else eigen
    top = max(abs(lam[-1]), 1e-300)
    null = lam <= null_rtol * top
    sigma, dof = noise_sigma(objective, constraints, m)
    good = ~null
    cov = 8.0 * sigma**2 * ((Q[:, good] / lam[good]) @ Q[:, good].T)
    return cov, lam, Q, null, sigma, dof


def sensitivity_report(
    hessian: np.ndarray, objective: float, constraints: int, motion: Motion, null_rtol: float = 1e-6,
) -> SensitivityReport:
    """Spectrum, near-null directions and covariance 8 sigma^2 H^-1 at an F_n optimum.

    ``constraints``: number of epipolar constraints used (the sum of the masks).
    References: paper Sections 1 and 5, Comment 5.
    """
    m = motion.views
    cov, lam, Q, null, sigma, dof = motion_covariance(hessian, objective, constraints, m, null_rtol)
    names = tuple(name_direction(Q[:, i], m, motion.stacked_translation) for i in np.nonzero(null)[0])
    rot, tra, sc = motion_std(cov, motion)
    if not np.isfinite(sigma):
        status = "no_redundancy"
    elif np.any(null):
        status = "near_null_directions"
    else:
        status = "ok"
    weakest = name_direction(Q[:, 0], m, motion.stacked_translation)
    return SensitivityReport(lam, names, weakest, sigma, dof, cov, rot, tra, sc, status)
