"""Least-median-of-squares epipolar geometry (Section 7.1.3).

Over S random subsets of 8 correspondences (one batched 8-point solve, the
linear algorithm of :mod:`nec_casadi.solvers.initialization` vectorized over the
subsets), the subset minimizing the median over all matches of
d^2(x2, E x1) + d^2(x1, E^T x2), with d the point-to-line distance (7.3) in
pixels, is kept.  (The paper prints max in (7.2); a least *median* of squares
estimator takes the median, as in its reference [11].)  Inliers are the matches
within 2.5 robust standard deviations; E is then re-estimated on them by the
two-view normalized epipolar constraint (4.17) and the inliers recomputed (at
most three rounds).

Hypotheses.  The paper scores each subset by the motion its own (optimal)
algorithm finds on it.  The default here scores the linear 8-point solution
itself (``hypotheses="linear"``, an exact fit of the 8 points, as an LMedS on
the fundamental matrix does) and projects only the winner to the essential
manifold.  Projecting every minimal solution (``hypotheses="essential"``, the
earlier behaviour) is a poor surrogate for the per-subset motion: the linear
solution of 8 noisy points has singular values far from (s, s, 0), and its
projection no longer fits the subset.  Measured on all-correct subsets of the
house 0-2 matches: median over subsets of the LMedS score 980 px^2 projected,
29 px^2 linear (ground truth 0.7 px^2), so with 38% wrong matches the
projected winner was a wrong, plane-dominated geometry (see docs/real_images.md).

Failure detection.  The LMedS breakdown point is 50%; beyond it the median
residual is that of the wrong matches.  ``sigma`` (the robust noise level of the
final fit, px) is returned and the caller rejects a pair whose sigma exceeds a
limit (:data:`MAX_SIGMA`).

Low inlier fractions (:func:`msac_epipolar`).  Where fewer than half of the
matches are right (ASIFT on templeRing 5-6: about 35%), the least median is
that of wrong matches.  MSAC (Torr and Zisserman 2000) scores the same 5-point
hypotheses by sum min(e, t^2), e = (d^2(x2, E x1) + d^2(x1, E^T x2)) / 2, with
the fixed threshold t = 2 px on the rms distance (:data:`MSAC_THRESHOLD_PX`:
about 4 sigma of the noise that LMedS measures on the SIFT pairs it fits,
0.2-0.6 px, and the bound used for a correct match in docs/real_images.md), and
draws subsets until 1 - (1 - w^5)^S >= 0.999 for the best inlier fraction w
(at most :data:`MSAC_MAX_SUBSETS`).  The same 8-point and F_n refinement
follows, with inliers within t.  Where few matches are right, many motions
can fit about as many of them (ASIFT on templeRing 5-6: hypotheses 38-40 deg
from the truth score 2.91-2.95 px^2 per match, the ground truth 2.91); the
tracker therefore runs MSAC from two seeds and reports the pair as ambiguous
when their rotations differ by more than :data:`MSAC_AGREEMENT_DEG`.

References: paper eq. 7.2, 7.3, Section 7.1.3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.errors import DegenerateGeometryError, InputError

MIN_MATCHES = 12
HYPOTHESES = ("linear", "essential", "five_point")
MAX_SIGMA = 3.0  # px: a fit with a larger robust noise level is reported as unreliable
MSAC_THRESHOLD_PX = 2.0  # rms epipolar distance of an MSAC inlier (module notes)
MSAC_MAX_SUBSETS = 20000
MSAC_CONFIDENCE = 0.999
MSAC_AGREEMENT_DEG = 1.0  # two MSAC runs (different seeds) must agree this well in rotation


@dataclass(frozen=True)
class EpipolarFit:
    """E with x2^T E x1 = 0 (calibrated), the pixel F, inlier mask and distances (px)."""

    E: np.ndarray
    F: np.ndarray
    inliers: np.ndarray
    distance: np.ndarray  # sqrt of the symmetric squared distance / 2, per match (px)
    median_sq: float
    sigma: float
    status: str


def pixel_F(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """F = K2^-T E K1^-1, so that u2^T F u1 = 0 for pixel points."""
    return np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)


def epipolar_distances(F: np.ndarray, u1: np.ndarray, u2: np.ndarray):
    """d(u2, F u1) and d(u1, F^T u2) of (7.3), for F (..., 3, 3) and points (n, 2); px."""
    h1 = np.c_[u1, np.ones(len(u1))]
    h2 = np.c_[u2, np.ones(len(u2))]
    l2 = np.einsum("...ij,nj->...ni", F, h1)  # lines in image 2
    l1 = np.einsum("...ji,nj->...ni", F, h2)  # lines in image 1
    c = np.sum(l2 * h2, axis=-1)
    d2 = np.abs(c) / np.maximum(np.hypot(l2[..., 0], l2[..., 1]), 1e-300)
    d1 = np.abs(c) / np.maximum(np.hypot(l1[..., 0], l1[..., 1]), 1e-300)
    return d2, d1


def _batched_eight_point(a: np.ndarray, b: np.ndarray, T1: np.ndarray, T2: np.ndarray,
                         project: bool = True) -> np.ndarray:
    """Matrices (S, 3, 3) with x2^T E x1 = 0 from (S, 8, 3) Hartley-normalized points.

    The linear solution is mapped back to calibrated coordinates and, with
    ``project``, projected to the essential manifold (singular values 1, 1, 0).
    """
    A = np.einsum("sni,snj->snij", b, a).reshape(a.shape[0], a.shape[1], 9)
    _, _, Vt = np.linalg.svd(A)
    E = T2.T @ Vt[:, -1].reshape(-1, 3, 3) @ T1
    return project_essential(E) if project else E


def five_point_hypotheses(x1: np.ndarray, x2: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Every essential matrix (H, 3, 3) of the minimal 5-point problems of the subsets ``idx`` (S, 5).

    OpenCV's 5-point solver (Nister) through ``cv2.findEssentialMat``, which returns
    all (up to 10) solutions of a minimal sample stacked; a subset it cannot solve
    (collinear or repeated points) contributes nothing.  Unlike the 8-point
    solution, the calibrated 5-point problem is not degenerate when the points lie
    on a plane.
    """
    import cv2

    out = []
    for s in idx:
        try:
            E, _ = cv2.findEssentialMat(x1[s, :2] / x1[s, 2:], x2[s, :2] / x2[s, 2:], np.eye(3),
                                        method=cv2.RANSAC, prob=0.999, threshold=1e-3)
        except cv2.error:
            continue
        if E is not None and E.shape[0] % 3 == 0 and E.shape[1] == 3:
            out.append(E.reshape(-1, 3, 3))
    if not out:
        return np.zeros((1, 3, 3))
    return np.concatenate(out)


def project_essential(E: np.ndarray) -> np.ndarray:
    """Nearest essential matrix (Frobenius) of unit singular values, for (..., 3, 3)."""
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def _normalizer(x: np.ndarray) -> np.ndarray:
    c = x[:, :2].mean(axis=0)
    s = np.sqrt(2) / max(np.mean(np.linalg.norm(x[:, :2] - c, axis=1)), 1e-300)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def lmeds_epipolar(u1, u2, K1, K2, subsets: int = 1000, seed: int = 0, name: str = "images",
                   refine: bool = True, hypotheses: str = "linear") -> EpipolarFit:
    """LMedS fit of the epipolar geometry of pixel matches u1 <-> u2 (undistorted px).

    ``hypotheses``: "linear" scores the 8-point solutions as they are and
    projects the winner to an essential matrix; "essential" projects every
    hypothesis before scoring; "five_point" scores every solution of the
    minimal 5-point problem of each subset (see the module notes).
    """
    n = len(u1)
    if n < MIN_MATCHES:
        raise InputError(f"too few matches for LMedS between {name}: {n} (need at least {MIN_MATCHES})")
    if hypotheses not in HYPOTHESES:
        raise InputError(f"LMedS hypotheses must be one of {', '.join(HYPOTHESES)}, got {hypotheses!r}")
    x1 = np.c_[u1, np.ones(n)] @ np.linalg.inv(K1).T
    x2 = np.c_[u2, np.ones(n)] @ np.linalg.inv(K2).T
    T1, T2 = _normalizer(x1), _normalizer(x2)
    a, b = x1 @ T1.T, x2 @ T2.T
    rng = np.random.default_rng(seed)
    if hypotheses == "five_point":
        E = five_point_hypotheses(x1, x2, np.argsort(rng.random((subsets, n)), axis=1)[:, :5])
    else:
        idx = np.argsort(rng.random((subsets, n)), axis=1)[:, :8]
        E = _batched_eight_point(a[idx], b[idx], T1, T2, project=hypotheses == "essential")
    F = np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)
    d2, d1 = epipolar_distances(F, u1, u2)
    med = np.median(d2**2 + d1**2, axis=1)
    best = int(np.argmin(med))
    med_best = float(med[best])
    sigma = 1.4826 * (1 + 5.0 / max(n - 8, 1)) * np.sqrt(med_best)
    inl = d2[best] ** 2 + d1[best] ** 2 <= (2.5 * max(sigma, 1e-3)) ** 2
    return _reweight(E[best], inl, x1, x2, u1, u2, K1, K2, med_best, float(sigma), refine, None, name)


def _reweight(E0, inl, x1, x2, u1, u2, K1, K2, score, sigma, refine, threshold, name: str = "images") -> EpipolarFit:
    """8-point on the inliers of hypothesis E0, then up to 3 rounds of F_n refinement.

    Inliers within 2.5 robust sigma (``threshold`` None, LMedS) or within
    ``threshold`` px rms (MSAC; sigma is then that of the inliers).
    """
    E_best = project_essential(E0)
    status = "ok"
    if inl.sum() >= 8:
        # the least-squares 8-point on all inliers (Rousseeuw's reweighting step):
        # its projection is a far better start than that of the minimal solution
        from nec_casadi.solvers.initialization import (
            BASELINE_TOL,
            eight_point_essential,
            rotation_only_rms,
        )

        rot = rotation_only_rms(x1[inl], x2[inl])  # first: a pure rotation has no rank-8 design
        if rot < BASELINE_TOL:
            raise DegenerateGeometryError(
                f"no translation between {name} (pure rotation, zero baseline or the same image twice: a rotation "
                f"alone explains the matches to {rot:.1e} rad RMS)")
        E_best = eight_point_essential(x1[inl], x2[inl])
    for _ in range(3 if refine else 0):
        if inl.sum() < 8:
            break
        E_ref = refine_essential(x1[inl], x2[inl], E_best, K1, K2)
        if E_ref is None:
            status = "refinement_failed"
            break
        E_best = E_ref
        d2, d1 = epipolar_distances(pixel_F(E_best, K1, K2), u1, u2)
        if threshold is None:
            sigma = 1.4826 * np.sqrt(np.median(d2**2 + d1**2))
            new = _inliers(E_best, u1, u2, K1, K2, sigma)
        else:
            new = (d2**2 + d1**2) / 2 <= threshold**2
            sigma = _inlier_sigma(d2, d1, new)
        if np.array_equal(new, inl):
            break
        inl = new
    Fp = pixel_F(E_best, K1, K2)
    d2, d1 = epipolar_distances(Fp, u1, u2)
    if inl.sum() < MIN_MATCHES:
        status = "too_few_inliers"
    return EpipolarFit(E_best, Fp, inl, np.sqrt((d2**2 + d1**2) / 2), score, float(sigma), status)


def _inlier_sigma(d2, d1, inl) -> float:
    """The LMedS noise level measured on the inliers only (px), inf without inliers."""
    return float(1.4826 * np.sqrt(np.median(d2[inl] ** 2 + d1[inl] ** 2))) if inl.any() else float("inf")


def msac_epipolar(u1, u2, K1, K2, subsets: int = 1000, seed: int = 0, name: str = "images",
                  refine: bool = True, threshold: float = MSAC_THRESHOLD_PX) -> EpipolarFit:
    """MSAC fit of the epipolar geometry on 5-point hypotheses, for inlier fractions below 50%.

    At least ``subsets`` subsets, more until the best inlier fraction w gives
    1 - (1 - w^5)^S >= :data:`MSAC_CONFIDENCE` (at most :data:`MSAC_MAX_SUBSETS`).
    ``median_sq`` of the result is the MSAC score per match (px^2), ``sigma`` the
    noise level of the inliers.
    """
    n = len(u1)
    if n < MIN_MATCHES:
        raise InputError(f"too few matches for MSAC between {name}: {n} (need at least {MIN_MATCHES})")
    x1 = np.c_[u1, np.ones(n)] @ np.linalg.inv(K1).T
    x2 = np.c_[u2, np.ones(n)] @ np.linalg.inv(K2).T
    rng = np.random.default_rng(seed)
    best_cost, best_E, drawn, need = np.inf, None, 0, subsets
    while drawn < min(need, MSAC_MAX_SUBSETS):
        batch = min(subsets, MSAC_MAX_SUBSETS - drawn)
        E = five_point_hypotheses(x1, x2, np.argsort(rng.random((batch, n)), axis=1)[:, :5])
        drawn += batch
        d2, d1 = epipolar_distances(np.linalg.inv(K2).T @ E @ np.linalg.inv(K1), u1, u2)
        e = (d2**2 + d1**2) / 2
        cost = np.minimum(e, threshold**2).sum(axis=1)
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            best_cost, best_E = float(cost[k]), E[k]
            w = float(np.mean(e[k] <= threshold**2))
            need = required_subsets(w, 5, MSAC_CONFIDENCE)
    d2, d1 = epipolar_distances(pixel_F(best_E, K1, K2), u1, u2)
    inl = (d2**2 + d1**2) / 2 <= threshold**2
    return _reweight(best_E, inl, x1, x2, u1, u2, K1, K2, best_cost / n, _inlier_sigma(d2, d1, inl),
                     refine, threshold, name)


def rotation_disagreement_deg(a: EpipolarFit, b: EpipolarFit, u1, u2, K1, K2) -> float:
    """Angle (deg) between the rotations of two fits of the same matches (each on its inliers)."""
    from nec_casadi.geometry import rotation_error_deg
    from nec_casadi.solvers.initialization import decompose_essential

    x1 = np.c_[u1, np.ones(len(u1))] @ np.linalg.inv(K1).T
    x2 = np.c_[u2, np.ones(len(u2))] @ np.linalg.inv(K2).T
    Ra, _ = decompose_essential(a.E, x1[a.inliers], x2[a.inliers])
    Rb, _ = decompose_essential(b.E, x1[b.inliers], x2[b.inliers])
    return float(rotation_error_deg(Ra, Rb))


def required_subsets(w: float, size: int, confidence: float) -> float:
    """Subsets of ``size`` needed to draw one all-inlier subset with ``confidence`` at inlier fraction w."""
    p = w**size
    if p <= 0:
        return float("inf")
    if p >= 1:
        return 1.0
    return float(np.log(1 - confidence) / np.log1p(-p))


def refine_essential(x1, x2, E, K1, K2) -> np.ndarray | None:
    """E re-estimated on the inliers by the two-view normalized epipolar constraint (4.17).

    Started at the LMedS motion, with a Cauchy loss on the per-point terms so that
    the few outliers left among the inliers do not pull it; None when the solver
    does not converge.
    References: paper eq. 4.17, Section 7.1.3 (the paper runs its own algorithm per subset).
    """
    from nec_casadi.data.motion import Motion
    from nec_casadi.data.tracks import Tracks
    from nec_casadi.errors import NecError
    from nec_casadi.geometry import hat
    from nec_casadi.solvers.estimate import estimate_motion
    from nec_casadi.solvers.initialization import decompose_essential

    R, p = decompose_essential(E, x1, x2)
    u = np.stack([x1 @ K1.T, x2 @ K2.T], axis=1)[:, :, :2]
    try:
        est = estimate_motion(Tracks(u, np.array([K1, K2])), initial=Motion(R[None], p[None]), loss="cauchy",
                              estimator="fn")
    except NecError:
        return None
    if not est.converged:
        return None
    return hat(est.motion.translations[0]) @ est.motion.rotations[0]


def _inliers(E, u1, u2, K1, K2, sigma) -> np.ndarray:
    d2, d1 = epipolar_distances(pixel_F(E, K1, K2), u1, u2)
    return d2**2 + d1**2 <= (2.5 * max(sigma, 1e-3)) ** 2
