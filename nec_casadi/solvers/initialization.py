"""Initialization of Section 6.1: the linear 8-point algorithm per consecutive
pair, the four-fold (R, p) ambiguity resolved by positive depths, and the
relative scales between consecutive translations by triangulation.

References: paper Section 6.1 and 7.1.7; eq. 4.2.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import DegenerateGeometryError, InputError
from nec_casadi.geometry import project_to_so3

MIN_POINTS = 8


def _normalize(x: np.ndarray):
    c = x[:, :2].mean(axis=0)
    spread = float(np.mean(np.linalg.norm(x[:, :2] - c, axis=1)))
    if not spread > 1e-12 * (1.0 + float(np.max(np.abs(c)))):
        raise DegenerateGeometryError(f"all {x.shape[0]} tracks are at the same point of an image "
                                      "(identical tracks): no motion can be estimated")
    s = np.sqrt(2) / spread
    T = np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])
    return x @ T.T, T


RANK_RTOL = 1e-12
CHUNK = 65536


def design_svd(b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values and V^T of the n x 9 design matrix A (rows kron(b_i, a_i)), in O(n) memory.

    A is never formed whole: it is reduced by QR in chunks of CHUNK rows (R of [R_prev; A_chunk]),
    then the 9 x 9 triangle R, which has the singular values and right singular vectors of A,
    is decomposed.  Same accuracy as the SVD of A (QR is backward stable); the full SVD of
    n x 9 allocated an n x n U.  References: paper Section 6.1 (the linear 8-point step).
    """
    R = np.zeros((0, 9))
    for k in range(0, a.shape[0], CHUNK):
        block = np.einsum("ni,nj->nij", b[k:k + CHUNK], a[k:k + CHUNK]).reshape(-1, 9)
        R = np.linalg.qr(np.vstack([R, block]), mode="r")
    if R.shape[0] < 9:
        R = np.vstack([R, np.zeros((9 - R.shape[0], 9))])
    _, s, Vt = np.linalg.svd(R)
    return s, Vt


def distinct_pairs(x1: np.ndarray, x2: np.ndarray) -> int:
    """Number of distinct (x1, x2) correspondences."""
    return int(np.unique(np.concatenate([x1, x2], axis=1), axis=0).shape[0])


def eight_point_essential(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Linear estimate of Ehat with x2^T Ehat x1 = 0 (Ehat = hat(p) R), projected to
    the essential manifold.  x1, x2: (n, 3) calibrated, n >= 8.
    """
    if x1.shape[0] < MIN_POINTS:
        raise InputError(f"the 8-point initialization needs at least 8 tracks (got {x1.shape[0]})")
    if not (np.all(np.isfinite(x1)) and np.all(np.isfinite(x2))):
        raise InputError("the 8-point initialization got NaN or infinite coordinates")
    a, Ta = _normalize(x1)
    b, Tb = _normalize(x2)
    s, Vt = design_svd(b, a)
    if not s[7] > RANK_RTOL * s[0]:
        raise DegenerateGeometryError(
            f"the 8-point initialization needs 8 tracks in general position: the epipolar equations "
            f"have rank below 8 ({distinct_pairs(x1, x2)} distinct tracks of {x1.shape[0]}; identical "
            "tracks, or noise-free points on a plane or a line)")
    F = Vt[-1].reshape(3, 3)
    E = Tb.T @ F @ Ta
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def triangulate_depths(x1, x2, R, p):
    """Depths (lambda1, lambda2) with lambda2 x2 = R lambda1 x1 + p, least squares per point.

    The 2 x 2 normal equations of A = [R x1, -x2], A^T A l = -A^T p, solved element-wise
    (linear time and memory).
    """
    Rx1 = x1 @ R.T
    a11 = np.sum(Rx1 * Rx1, axis=1)
    a12 = -np.sum(Rx1 * x2, axis=1)
    a22 = np.sum(x2 * x2, axis=1)
    b1 = -(Rx1 @ p)
    b2 = x2 @ p
    det = a11 * a22 - a12**2
    det = np.where(np.abs(det) < 1e-300, 1e-300, det)
    l1 = (a22 * b1 - a12 * b2) / det
    l2 = (a11 * b2 - a12 * b1) / det
    return l1, l2


def front_counts(motion, x: np.ndarray, visible: np.ndarray, sign: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Per consecutive pair: the points in front of both cameras, and the points both views see.

    ``motion``: a Motion (its translations taken times ``sign``, +1 or -1); x (n, m, 3) calibrated
    points.  Cheirality of the triangulated depths (:func:`triangulate_depths`).  References: paper Section 6.1.
    """
    front, behind, seen = signed_front_counts(motion, x, visible)
    return (front if sign > 0 else behind), seen


def signed_front_counts(motion, x: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`front_counts` for both signs of the translations from one triangulation per pair:
    (in front with +P, in front with -P, seen).  The depths are linear in p, so those of -p are
    the negated depths of p (exactly, in floating point).  References: paper Section 6.1.
    """
    front = np.zeros(motion.views - 1, int)
    behind = np.zeros(motion.views - 1, int)
    seen = np.zeros(motion.views - 1, int)
    for j in range(motion.views - 1):
        ok = visible[:, j] & visible[:, j + 1]
        seen[j] = int(np.sum(ok))
        if seen[j]:
            l1, l2 = triangulate_depths(x[ok, j], x[ok, j + 1], motion.rotations[j], motion.translations[j])
            front[j] = int(np.sum((l1 > 0) & (l2 > 0)))
            behind[j] = int(np.sum((l1 < 0) & (l2 < 0)))
    return front, behind, seen


def decompose_essential(Ehat: np.ndarray, x1: np.ndarray, x2: np.ndarray):
    """(R, p) with q2 = R q1 + p, |p| = 1, of the four choices the one with most positive depths."""
    U, _, Vt = np.linalg.svd(Ehat)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    best, best_count = None, -1
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        R = project_to_so3(R)
        # the depths are linear in p: those of -p are the negated depths of p (one triangulation)
        l1, l2 = triangulate_depths(x1, x2, R, U[:, 2])
        counts = (int(np.sum((l1 > 0) & (l2 > 0))), int(np.sum((l1 < 0) & (l2 < 0))))
        for p, count in zip((U[:, 2], -U[:, 2]), counts):
            if count > best_count:
                best, best_count = (R, p / np.linalg.norm(p)), count
    return best


def rotation_only_rms(x1: np.ndarray, x2: np.ndarray) -> float:
    """RMS angular residual (rad) of the best pure-rotation fit x2 ~ R x1 (Procrustes)."""
    a = x1 / np.linalg.norm(x1, axis=1, keepdims=True)
    b = x2 / np.linalg.norm(x2, axis=1, keepdims=True)
    R = project_to_so3(b.T @ a)
    c = np.clip(np.sum((a @ R.T) * b, axis=1), -1, 1)
    return float(np.sqrt(np.mean(np.arccos(c) ** 2)))


def check_baseline(x1, x2, R, p, pair_name: str, tol: float = 1e-7) -> None:
    """Raise when a pure rotation explains the pair's points exactly (no translation defined).

    Noise-free pure rotation, zero baseline or all points at infinity give a
    rotation-only residual at rounding level.  With noise the two cannot be told
    apart by this test (a known limit).
    """
    rot = rotation_only_rms(x1, x2)
    if rot < tol:
        raise DegenerateGeometryError(
            f"views {pair_name} show no translation (pure rotation, zero baseline or points at "
            f"infinity: a rotation alone explains the points to {rot:.1e} rad RMS)"
        )


def relative_scale(x_prev, x_mid, x_next, Ra, pa, Rb, pb) -> float:
    """|p_b| / |p_a| by triangulating each pair at unit translation (depths in the middle frame)."""
    _, l_mid_a = triangulate_depths(x_prev, x_mid, Ra, pa)
    l_mid_b, _ = triangulate_depths(x_mid, x_next, Rb, pb)
    ok = (l_mid_a > 0) & (l_mid_b > 0) & np.isfinite(l_mid_a) & np.isfinite(l_mid_b)
    if ok.sum() < 3:
        return 1.0
    ratio = np.median(l_mid_a[ok] / l_mid_b[ok])
    return float(ratio) if np.isfinite(ratio) and ratio > 0 else 1.0


def linear_initialization(x: np.ndarray, check_translation: bool = True) -> Motion:
    """8-point per consecutive pair, scales by triangulation; unit stacked translation.

    x: (n, m, 3) calibrated points, complete tracks.  References: paper Section 6.1.
    """
    n, m, _ = x.shape
    if n < MIN_POINTS:
        raise InputError(f"the 8-point initialization needs at least 8 tracks seen in all views (got {n})")
    Rs, ps = [], []
    for j in range(m - 1):
        Eh = eight_point_essential(x[:, j], x[:, j + 1])
        R, p = decompose_essential(Eh, x[:, j], x[:, j + 1])
        if check_translation:
            check_baseline(x[:, j], x[:, j + 1], R, p, f"{j + 1}-{j + 2}")
        Rs.append(R)
        ps.append(p)
    scales = [1.0]
    for j in range(m - 2):
        s = relative_scale(x[:, j], x[:, j + 1], x[:, j + 2], Rs[j], ps[j], Rs[j + 1], ps[j + 1])
        scales.append(scales[-1] * s)
    P = np.array([ps[j] * scales[j] for j in range(m - 1)])
    return Motion(np.array(Rs), P).normalized()


def eight_point_motion(x: np.ndarray) -> Motion:
    """The 8-point estimate alone (no baseline check), for comparisons."""
    return linear_initialization(x, check_translation=False)


