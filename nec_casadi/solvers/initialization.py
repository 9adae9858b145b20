"""Initialization of Section 6.1: the linear 8-point algorithm per consecutive
pair, the four-fold (R, p) ambiguity resolved by positive depths, and the
relative scales between consecutive translations by triangulation.

References: paper Section 6.1 and 7.1.7; eq. 4.2.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import DegenerateGeometryError, InputError
from nec_casadi.geometry import dot3, project_to_so3, project_to_so3_stack
from nec_casadi.objective.losses import median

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
    l1, l2 = triangulate_depths_stack(x1[None], x2[None], R[None], np.asarray(p)[None])
    return l1[0], l2[0]


def triangulate_depths_stack(x1: np.ndarray, x2: np.ndarray, R: np.ndarray, p: np.ndarray):
    """:func:`triangulate_depths` of k pairs at once: x1, x2 (k, n, 3), R (k, 3, 3), p (k, 3);
    depths (k, n) each.  References: paper Section 6.1."""
    Rx1 = x1 @ np.swapaxes(R, 1, 2)
    a11 = dot3(Rx1, Rx1)
    a12 = -dot3(Rx1, x2)
    a22 = dot3(x2, x2)
    b1 = -(Rx1 @ p[:, :, None])[..., 0]
    b2 = (x2 @ p[:, :, None])[..., 0]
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
    the negated depths of p (exactly, in floating point).  All pairs are triangulated in one
    pass over every point; a pair counts only the points both of its views see.
    References: paper Section 6.1.
    """
    n, m = x.shape[0], x.shape[1]
    complete = bool(np.all(visible))
    ok = None if complete else np.asarray(visible[:, :-1] & visible[:, 1:]).T  # (m-1, n)
    seen = np.full(m - 1, n) if complete else ok.sum(axis=1)
    xs = np.swapaxes(x if complete else np.where(np.isfinite(x), x, 0.0), 0, 1)  # (m, n, 3); any value where unseen
    l1, l2 = triangulate_depths_stack(xs[:-1], xs[1:], motion.rotations, motion.translations)
    pos, neg = (l1 > 0) & (l2 > 0), (l1 < 0) & (l2 < 0)
    if not complete:
        pos &= ok
        neg &= ok
    return pos.sum(axis=1), neg.sum(axis=1), seen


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


BASELINE_TOL = 1e-7  # rad RMS: a pure rotation explains the pair exactly (no translation defined)


def check_baseline(x1, x2, pair_name: str, tol: float = BASELINE_TOL) -> None:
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

    x: (n, m, 3) calibrated points, complete tracks.  All m - 1 pairs in one batched pass
    (:func:`linear_pairs`: the same steps as :func:`eight_point_essential`,
    :func:`decompose_essential`, :func:`check_baseline` and :func:`relative_scale` per pair,
    the same errors in the same order).  References: paper Section 6.1.
    """
    n, m, _ = x.shape
    if n < MIN_POINTS:
        raise InputError(f"the 8-point initialization needs at least 8 tracks seen in all views (got {n})")
    Rs, ps, depths = linear_pairs(x, check_translation, depths=m > 2)
    l1, l2 = depths if m > 2 else (None, None)
    scales = [1.0]
    for j in range(m - 2):
        scales.append(scales[-1] * median_ratio(l2[j], l1[j + 1]))
    P = ps * np.array(scales)[:, None]
    return Motion(Rs, P).normalized()


def median_ratio(l_mid_a: np.ndarray, l_mid_b: np.ndarray) -> float:
    """The relative scale of :func:`relative_scale` from the middle-frame depths of its two pairs.
    References: paper Section 6.1.
    """
    ok = (l_mid_a > 0) & (l_mid_b > 0) & np.isfinite(l_mid_a) & np.isfinite(l_mid_b)
    v = l_mid_a[ok] / l_mid_b[ok]
    k = v.size
    if k < 3:
        return 1.0
    ratio = median(v)
    return ratio if np.isfinite(ratio) and ratio > 0 else 1.0


def view_normalization(x: np.ndarray) -> np.ndarray | None:
    """The normalization T (s, 3, 3) of :func:`_normalize` of each point set x[:, i] of x (n, s, 3)
    (the same sums in the same order: bitwise its T); None when a set has non-finite or identical
    points (then :func:`_normalize` raises).
    References: paper Section 6.1 (Hartley normalization of the 8-point step).
    """
    if not np.all(np.isfinite(x)):
        return None
    c = x[:, :, :2].mean(axis=0)  # (s, 2): summed over the points in order, as _normalize's mean
    d = np.swapaxes(x[:, :, :2], 0, 1) - c[:, None]  # (s, n, 2)
    # each set's distances contiguous: np.mean sums them pairwise, as _normalize's mean of one set
    spread = np.mean(np.ascontiguousarray(np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])), axis=1)
    if not np.all(spread > 1e-12 * (1.0 + np.max(np.abs(c), axis=1))):
        return None
    s = np.sqrt(2) / spread
    T = np.zeros((x.shape[1], 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = s
    T[:, 0, 2], T[:, 1, 2], T[:, 2, 2] = -s * c[:, 0], -s * c[:, 1], 1.0
    return T


def essential_stack(x1: np.ndarray, x2: np.ndarray, T: tuple | None = None):
    """:func:`eight_point_essential` and :func:`decompose_essential` of k point-set pairs at once
    (x1, x2 (k, n, 3)): (R (k, 3, 3), p (k, 3), rank (k,) bool: the design has rank 8), or None when
    a set has non-finite or identical points.  One batched QR, SVD and triangulation per step.
    ``T``: the normalizations (Ta, Tb) of the sets when known (:func:`view_normalization`).
    References: paper Section 6.1.
    """
    k = x1.shape[0]
    if T is None:
        T = view_normalization(np.swapaxes(np.concatenate([x1, x2]), 0, 1))
        if T is None:
            return None
        T = (T[:k], T[k:])
    Ta, Tb = T
    s, Vt = design_svd_stack(x2 @ np.swapaxes(Tb, 1, 2), x1 @ np.swapaxes(Ta, 1, 2))
    F = Vt[:, -1].reshape(-1, 3, 3)
    U, _, Vt = np.linalg.svd(np.swapaxes(Tb, 1, 2) @ F @ Ta)
    R, p = decompose_essential_stack((U * np.array([1.0, 1.0, 0.0])) @ Vt, x1, x2)
    return R, p, s[:, 7] > RANK_RTOL * s[:, 0]


def linear_pairs(x: np.ndarray, check_translation: bool = True, depths: bool = True):
    """(R (m-1, 3, 3), p (m-1, 3), depths (l1, l2) (m-1, n) at (R, p), None unless ``depths``) of
    every consecutive pair.

    The 8-point estimate, its decomposition by positive depths and the baseline check of each
    pair, all pairs batched (:func:`essential_stack`); the rules and the errors (first failing
    pair first) are those of the per-pair functions, which run instead when a view has non-finite
    or identical points (their errors name it).  References: paper Section 6.1.
    """
    xs = np.swapaxes(x, 0, 1)  # (m, n, 3)
    T = view_normalization(x)  # each view once
    if T is None:
        return _per_pair(x, check_translation)
    fit = essential_stack(xs[:-1], xs[1:], (T[:-1], T[1:]))
    R, p, rank = fit
    rot = rotation_only_rms_stack(xs[:-1], xs[1:]) if check_translation else None
    for j in range(x.shape[1] - 1):  # a pure rotation first: it also leaves the design without rank 8
        if rot is not None and rot[j] < BASELINE_TOL:
            check_baseline(x[:, j], x[:, j + 1], f"{j + 1}-{j + 2}")  # raises
        if not rank[j]:
            eight_point_essential(x[:, j], x[:, j + 1])  # raises its rank error
    return R, p, triangulate_depths_stack(xs[:-1], xs[1:], R, p) if depths else None


def _per_pair(x: np.ndarray, check_translation: bool):
    """:func:`linear_pairs` one pair at a time (the per-pair functions raise their errors)."""
    Rs, ps = [], []
    for j in range(x.shape[1] - 1):
        if check_translation and np.all(np.isfinite(x[:, j:j + 2])):  # before the 8-point (which names
            check_baseline(x[:, j], x[:, j + 1], f"{j + 1}-{j + 2}")  # NaN): a pure rotation has no rank-8 design
        R, p = decompose_essential(eight_point_essential(x[:, j], x[:, j + 1]), x[:, j], x[:, j + 1])
        Rs.append(R)
        ps.append(p)
    Rs, ps = np.array(Rs), np.array(ps)
    xs = np.swapaxes(x, 0, 1)
    return Rs, ps, triangulate_depths_stack(xs[:-1], xs[1:], Rs, ps)


def design_svd_stack(b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`design_svd` of k pairs at once: b, a (k, n, 3); singular values (k, 9), V^T (k, 9, 9).
    References: paper Section 6.1.
    """
    k = a.shape[0]
    R = np.zeros((k, 0, 9))
    for i in range(0, a.shape[1], CHUNK):
        block = (b[:, i:i + CHUNK, :, None] * a[:, i:i + CHUNK, None, :]).reshape(k, -1, 9)
        R = np.linalg.qr(np.concatenate([R, block], axis=1), mode="r")
    if R.shape[1] < 9:
        R = np.concatenate([R, np.zeros((k, 9 - R.shape[1], 9))], axis=1)
    _, s, Vt = np.linalg.svd(R)
    return s, Vt


W_Z = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])


def decompose_essential_stack(Ehat: np.ndarray, x1: np.ndarray, x2: np.ndarray):
    """:func:`decompose_essential` of k pairs at once: Ehat (k, 3, 3), x1, x2 (k, n, 3); (R, p).
    References: paper Section 6.1, eq. 4.2.
    """
    k = Ehat.shape[0]
    U, _, Vt = np.linalg.svd(Ehat)
    U = np.where((np.linalg.det(U) < 0)[:, None, None], -U, U)
    Vt = np.where((np.linalg.det(Vt) < 0)[:, None, None], -Vt, Vt)
    cand = project_to_so3_stack(np.concatenate([U @ W_Z @ Vt, U @ W_Z.T @ Vt]))  # (2k, 3, 3)
    p = U[:, :, 2]
    l1, l2 = triangulate_depths_stack(np.concatenate([x1, x1]), np.concatenate([x2, x2]), cand,
                                      np.concatenate([p, p]))
    pos = np.sum((l1 > 0) & (l2 > 0), axis=1).reshape(2, k)
    neg = np.sum((l1 < 0) & (l2 < 0), axis=1).reshape(2, k)
    counts = np.stack([pos[0], neg[0], pos[1], neg[1]], axis=1)  # the order of decompose_essential
    best = np.argmax(counts, axis=1)  # the first of equal counts, as its strict >
    rows = np.arange(k)
    R = cand.reshape(2, k, 3, 3)[best // 2, rows]
    p = np.where((best % 2 == 1)[:, None], -p, p)
    return R, p / np.array([np.linalg.norm(q) for q in p])[:, None]  # the norm decompose_essential takes


def rotation_only_rms_stack(x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """:func:`rotation_only_rms` of k pairs at once: x1, x2 (k, n, 3); (k,) radians.
    References: paper Section 6.1.
    """
    a = x1 / np.sqrt(dot3(x1, x1))[..., None]
    b = x2 / np.sqrt(dot3(x2, x2))[..., None]
    R = project_to_so3_stack(np.swapaxes(b, 1, 2) @ a)
    c = np.clip(dot3(a @ np.swapaxes(R, 1, 2), b), -1, 1)
    return np.sqrt(np.mean(np.arccos(c) ** 2, axis=1))


def eight_point_motion(x: np.ndarray) -> Motion:
    """The 8-point estimate alone (no baseline check), for comparisons."""
    return linear_initialization(x, check_translation=False)


