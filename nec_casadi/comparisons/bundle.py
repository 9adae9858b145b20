"""Full bundle adjustment in Ipopt (the gold standard) and triangulation.

Variables: the 3D points in frame 1, the m-1 rotations (unit quaternions) and
the stacked translation P.  Gauge: frame 1 is the identity and |P| = 1 (the
sphere of Section 5).  Objective: the squared reprojection error of every
observed image point in the units of the noise metric (pixels when K is given).

:func:`triangulate` (linear DLT, then per-point Levenberg-Marquardt on the same
reprojection error with the motion fixed) gives the structure at a motion; its
residual is the *optimal reprojection error at that motion*, used by
``nec compare`` to put every method on the same scale.

References: paper eq. 4.1, 4.3 (the reprojection error), Section 4 (optimal
triangulation), Section 5 (the sphere normalization of P).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from nec_casadi.comparisons.constrained import (
    IpoptOptions,
    Measurements,
    motion_from_vector,
    motion_start,
    motion_symbols,
    run_ipopt,
    unit_norm_constraints,
)
from nec_casadi.data.motion import Motion
from nec_casadi.geometry import triangulate_homogeneous

LAMBDA_MAX = 1e30  # the damping's cap: a step that keeps failing stays tiny (never inf * 0)


@dataclass(frozen=True)
class Structure:
    """Points triangulated at a fixed motion and their optimal reprojection error.

    A point seen in fewer than two views has no depth: its point is NaN, its projection is
    its measurement where seen (NaN elsewhere) and its residual 0 (index in ``untriangulated``).
    """

    points: np.ndarray  # (n, 3) in frame 1
    projections: np.ndarray  # (n, m, 2) in metric units
    sum_squares: float  # sum over observations of |residual|^2 (units^2)
    rms: float  # sqrt(sum_squares / observations), per image point
    status: str
    untriangulated: tuple[int, ...] = ()  # points seen in fewer than two views


@dataclass(frozen=True)
class BundleResult:
    """Bundle adjustment optimum."""

    motion: Motion
    points: np.ndarray  # (n, 3) frame 1, scale of |P| = 1
    objective: float  # sum of squared reprojection errors (units^2)
    iterations: int
    time_s: float
    status: str
    converged: bool
    message: str = ""  # IpoptRun.message


def project(meas: Measurements, Rs: np.ndarray, ps: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(n, m, 2) projections of points X (n, 3) in metric units."""
    q = np.einsum("jab,ib->ija", Rs, X) + ps[None]
    h = np.einsum("jab,ijb->ija", meas.Kmeas, q)
    z = np.where(np.abs(h[:, :, 2:3]) > 1e-300, h[:, :, 2:3], 1e-300)
    return h[:, :, :2] / z


def triangulate_linear(meas: Measurements, Rs: np.ndarray, ps: np.ndarray) -> np.ndarray:
    """DLT triangulation in calibrated coordinates, all points at once: (n, 3)."""
    X = triangulate_homogeneous(np.where(meas.visible[:, :, None], meas.x, np.nan), Rs, ps)
    w = np.where(np.abs(X[:, 3:4]) < 1e-12, np.where(X[:, 3:4] < 0, -1e-12, 1e-12), X[:, 3:4])
    return X[:, :3] / w


def _residual_jacobian(meas, Rs, ps, X):
    q = np.einsum("jab,ib->ija", Rs, X) + ps[None]
    h = np.einsum("jab,ijb->ija", meas.Kmeas, q)
    z = np.where(np.abs(h[:, :, 2]) > 1e-300, h[:, :, 2], 1e-300)
    proj = h[:, :, :2] / z[:, :, None]
    r = np.where(meas.visible[:, :, None], proj - np.nan_to_num(meas.y), 0.0)
    dh = np.einsum("jab,jbc->jac", meas.Kmeas, Rs)[None]  # d h / d X, (1, m, 3, 3)
    J = (dh[:, :, :2, :] - proj[:, :, :, None] * dh[:, :, 2:3, :]) / z[:, :, None, None]
    J = J * meas.visible[:, :, None, None]
    return r, J


def triangulate(meas: Measurements, motion: Motion, iterations: int = 30) -> Structure:
    """Optimal triangulation at a fixed motion: DLT, then Levenberg-Marquardt per point.

    Points seen in fewer than two views are not triangulated (see :class:`Structure`).
    References: paper Section 4 (optimal triangulation), eq. 4.3.
    """
    Rs, ps = motion.camera_poses()
    two = meas.visible.sum(axis=1) >= 2
    X = np.full((meas.n, 3), np.nan)
    proj = np.where(meas.visible[:, :, None], meas.y, np.nan)
    total = 0.0
    if np.any(two):
        sub = meas if np.all(two) else _points(meas, two)
        Xs, cost = _levenberg_marquardt(sub, Rs, ps, iterations)
        X[two] = Xs
        proj[two] = project(sub, Rs, ps, Xs)
        total = float(np.sum(cost))
    rms = float(np.sqrt(total / max(meas.observations, 1)))
    status = "ok" if np.isfinite(total) else "non_finite"
    return Structure(X, proj, total, rms, status, tuple(int(i) for i in np.nonzero(~two)[0]))


def _points(meas: Measurements, keep: np.ndarray) -> Measurements:
    """The measurements of the points ``keep`` (a boolean mask)."""
    return Measurements(meas.x[keep], meas.y[keep], meas.Kmeas, meas.visible[keep], meas.D, meas.metric)


def _levenberg_marquardt(meas: Measurements, Rs: np.ndarray, ps: np.ndarray, iterations: int):
    """DLT points refined by Levenberg-Marquardt, all points at once: (points (n, 3), cost (n,)).
    Every point is seen in at least two views (else J^T J has rank 2 at best and lam grows unbounded)."""
    X = triangulate_linear(meas, Rs, ps)
    r, J = _residual_jacobian(meas, Rs, ps, X)
    cost = np.sum(r**2, axis=(1, 2))
    lam = np.full(meas.n, 1e-3)
    for _ in range(iterations):
        JtJ = np.einsum("ijka,ijkb->iab", J, J)
        Jtr = np.einsum("ijka,ijk->ia", J, r)
        diag = np.einsum("iaa->ia", JtJ)
        floor = 1e-12 * diag.sum(axis=1) + 1e-300  # keeps A invertible when a point's J vanishes
        A = JtJ + lam[:, None, None] * (diag[:, :, None] * np.eye(3)) + floor[:, None, None] * np.eye(3)
        dX = -np.linalg.solve(A, Jtr[:, :, None])[:, :, 0]
        Xn = X + dX
        rn, Jn = _residual_jacobian(meas, Rs, ps, Xn)
        cn = np.sum(rn**2, axis=(1, 2))
        better = np.isfinite(cn) & (cn <= cost)
        X = np.where(better[:, None], Xn, X)
        r = np.where(better[:, None, None], rn, r)
        J = np.where(better[:, None, None, None], Jn, J)
        cost = np.where(better, cn, cost)
        lam = np.where(better, lam / 10, np.minimum(lam * 10, LAMBDA_MAX))
        if np.all(np.abs(dX) <= 1e-14 * (1 + np.abs(X))):
            break
    return X, cost


def ray_points(meas: Measurements, motion: Motion, points: np.ndarray) -> np.ndarray:
    """``points`` (n, 3) with each non-finite row replaced by the point at unit depth on its ray in
    the first view that sees it ((0, 0, 1) in frame 1 for a point seen in no view)."""
    bad = np.nonzero(~np.all(np.isfinite(points), axis=1))[0]
    if bad.size == 0:
        return points
    Rs, ps = motion.camera_poses()
    out = points.copy()
    for i in bad:
        seen = np.nonzero(meas.visible[i])[0]
        j = int(seen[0]) if seen.size else 0
        ray = meas.x[i, j] if seen.size else np.array([0.0, 0.0, 1.0])
        out[i] = Rs[j].T @ (ray - ps[j])  # q = R_j X + p_j = ray: depth 1 in view j
    return out


def solve_bundle(
    meas: Measurements, initial: Motion, points: np.ndarray, options: IpoptOptions | None = None
) -> BundleResult:
    """Bundle adjustment by Ipopt from ``initial`` and initial points (n, 3) in frame 1.

    The points are rescaled with the motion so that |P| = 1 at the start.  A start point that is
    not finite (:func:`triangulate` leaves points seen in fewer than two views NaN) starts on its
    ray at unit depth (:func:`ray_points`).  References: paper eq. 4.1, 4.3.
    """
    opt = options or IpoptOptions()
    n, m = meas.n, meas.m
    points = ray_points(meas, initial, np.asarray(points, float))
    scale = 1.0 / float(np.linalg.norm(initial.translations))
    q, P, Rs, ps = motion_symbols(m)
    X = ca.SX.sym("X", 3 * n)
    res = []
    Rj, pj = ca.SX.eye(3), ca.SX.zeros(3)
    poses = [(Rj, pj)]
    for i in range(m - 1):
        Rj, pj = Rs[i] @ Rj, Rs[i] @ pj + ps[i]
        poses.append((Rj, pj))
    for j, (Rj, pj) in enumerate(poses):
        KR, Kp = ca.mtimes(meas.Kmeas[j], Rj), ca.mtimes(meas.Kmeas[j], pj)
        for i in np.nonzero(meas.visible[:, j])[0]:
            h = KR @ X[3 * i: 3 * i + 3] + Kp
            res.append(h[0] / h[2] - meas.y[i, j, 0])
            res.append(h[1] / h[2] - meas.y[i, j, 1])
    f = ca.sumsqr(ca.vertcat(*res))
    g = unit_norm_constraints(q, P, m)
    w = ca.vertcat(q, P, X)
    x0 = np.concatenate([motion_start(initial), (np.asarray(points) * scale).reshape(-1)])
    run = run_ipopt("bundle_adjustment", {"x": w, "f": f, "g": g}, x0, g.shape[0], opt)
    nm = 7 * (m - 1)
    Pn = float(np.linalg.norm(run.x[4 * (m - 1): nm]))
    pts = run.x[nm:].reshape(n, 3) / (Pn if Pn > 0 else 1.0)
    return BundleResult(
        motion_from_vector(run.x, m), pts, run.objective, run.iterations, run.time_s,
        run.status, run.converged, run.message,
    )
