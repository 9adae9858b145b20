"""Rigid-motion geometry: hat map, SO(3) exp/log, sphere geodesics, essential
matrices and the error measures of Section 6.1.

References: paper eq. 2.1 (hat), 4.1-4.2 (essential matrix), 5.8-5.9
(geodesics), 5.14 (E_{j,j+2}); Section 6.1 (error measures).
"""

from __future__ import annotations

import math

import numpy as np


def hat(p: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix with hat(p) q = p x q.  References: paper eq. 2.1."""
    p = np.asarray(p, dtype=float)
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of :func:`hat` (uses the skew part of S)."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula exp(hat(w)).  References: paper eq. 5.8."""
    w = np.asarray(w, dtype=float)
    th = float(np.linalg.norm(w))
    W = hat(w)
    if th < 1e-8:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + np.sin(th) / th * W + (1.0 - np.cos(th)) / th**2 * W @ W


def dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum(a * b, axis=-1) of 3-vectors, written out: the same sum in the same order as np.sum
    over a last axis of length 3, without its slow reduction over tiny rows."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def hat_stack(w: np.ndarray) -> np.ndarray:
    """:func:`hat` of each row of w (k, 3), as (k, 3, 3).  References: paper eq. 2.1."""
    W = np.zeros(w.shape[:-1] + (3, 3))
    W[..., 0, 1], W[..., 0, 2], W[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    return W - np.swapaxes(W, -1, -2)


def norms(v: np.ndarray) -> np.ndarray:
    """np.linalg.norm of each row of v (k, d), with the same rounding as the 1-D call (its dot)."""
    return np.sqrt((v[:, None, :] @ v[:, :, None])[:, 0, 0])


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of 3-vectors (..., 3), written out (np.cross costs about 0.1 ms a call)."""
    a0, a1, a2, b0, b1, b2 = a[..., 0], a[..., 1], a[..., 2], b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def so3_exp_stack(w: np.ndarray) -> np.ndarray:
    """:func:`so3_exp` of each row of w (k, 3), as (k, 3, 3), in one pass with the same operations
    in the same order (the same floating-point result).  References: paper eq. 5.8."""
    w = np.asarray(w, dtype=float)
    th = norms(w)
    W = hat_stack(w)
    small = th < 1e-8
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ts) / ts)[:, None, None]
    b = np.where(small, 0.5, (1.0 - np.cos(ts)) / ts**2)[:, None, None]
    return np.eye(3) + a * W + (b * W) @ W


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector w with so3_exp(w) = R and |w| <= pi."""
    R = np.asarray(R, dtype=float)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = float(np.arccos(c))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * (1.0 + th**2 / 6.0) * v
    if np.pi - th < 1e-4:
        B = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(max(B[k, k], 1e-300))
        axis /= np.linalg.norm(axis)
        if v @ axis < 0:
            axis = -axis
        return th * axis
    return th / (2.0 * np.sin(th)) * v


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Closest rotation to M in the Frobenius norm."""
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


def project_to_so3_stack(M: np.ndarray) -> np.ndarray:
    """:func:`project_to_so3` of each matrix of a stack (k, 3, 3), one batched SVD.
    References: paper eq. 5.8 (SO(3)).
    """
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    neg = np.linalg.det(R) < 0
    if np.any(neg):
        U = U.copy()
        U[neg, :, -1] *= -1
        R[neg] = U[neg] @ Vt[neg]
    return R


def sphere_exp(P: np.ndarray, X: np.ndarray, t: float = 1.0) -> np.ndarray:
    """Great circle through unit P with tangent X.  References: paper eq. 5.9."""
    s = float(np.linalg.norm(X))
    if s * abs(t) < 1e-15:
        return P.copy()
    return P * np.cos(s * t) + X / s * np.sin(s * t)


def sphere_log(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Tangent X at P with sphere_exp(P, X) = Q."""
    c = float(np.clip(P @ Q, -1.0, 1.0))
    v = Q - c * P
    nv = float(np.linalg.norm(v))
    if nv < 1e-15:
        return np.zeros_like(P)
    return np.arctan2(nv, float(P @ Q)) * v / nv


def essential(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """E_jk = R_kj^T hat(p_kj), so that x_j^T E_jk x_k = 0.  References: paper eq. 4.2."""
    return R.T @ hat(p)


def compose(R1: np.ndarray, p1: np.ndarray, R2: np.ndarray, p2: np.ndarray):
    """(R2, p2) o (R1, p1): q3 = R2 (R1 q1 + p1) + p2."""
    return R2 @ R1, R2 @ p1 + p2


def essential_skip(E1: np.ndarray, R1: np.ndarray, E2: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """E_{j,j+2} = E_{j,j+1} R_{j+2,j+1}^T + R_{j+1,j}^T E_{j+1,j+2}.  References: paper eq. 5.14."""
    return E1 @ R2.T + R1.T @ E2


def triangulate_homogeneous(x: np.ndarray, Rs: np.ndarray, ps: np.ndarray) -> np.ndarray:
    """Linear multi-view triangulation (DLT), homogeneous points (n, 4) in frame 1.

    x: (n, m, 3) calibrated points, NaN where a view does not see the point; (Rs, ps):
    the poses of the views relative to view 1 (``Motion.camera_poses``).  Each seeing view
    gives two rows of x_k x (R_k X + p_k) = 0; the solution is the smallest right
    singular vector.  References: paper Section 7.2 (linear least squares).
    """
    P = np.concatenate([Rs, ps[:, :, None]], axis=2)  # (m, 3, 4)
    seen = np.all(np.isfinite(x), axis=2)[:, :, None]
    xx = np.where(seen, x, 0.0)
    r1 = xx[:, :, 0:1] * P[None, :, 2] - P[None, :, 0]  # (n, m, 4)
    r2 = xx[:, :, 1:2] * P[None, :, 2] - P[None, :, 1]
    A = np.concatenate([r1 * seen, r2 * seen], axis=1)
    return np.linalg.svd(A)[2][:, -1]


def triangulate_euclidean(x: np.ndarray, Rs: np.ndarray, ps: np.ndarray) -> np.ndarray:
    """:func:`triangulate_homogeneous` as points (n, 3) in frame 1, NaN where the DLT point is at infinity.

    References: paper Section 7.2 (linear least squares).
    """
    X = triangulate_homogeneous(x, Rs, ps)
    w = np.where(np.abs(X[:, 3]) > 1e-12, X[:, 3], np.nan)
    return X[:, :3] / w[:, None]


def rotation_error_deg(R_est: np.ndarray, R_true: np.ndarray) -> float:
    """arccos((tr(R R~^T) - 1)/2) in degrees, evaluated stably by atan2.  References: Section 6.1."""
    M = R_true @ R_est.T
    c = (np.trace(M) - 1.0) / 2.0
    s = 0.5 * np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    return float(np.degrees(np.arctan2(s, c)))


def translation_error_deg(p_est: np.ndarray, p_true: np.ndarray) -> float:
    """Angle between translation directions, degrees (atan2 form).  References: Section 6.1."""
    a, b = np.asarray(p_est, float), np.asarray(p_true, float)
    if np.linalg.norm(a) == 0 or np.linalg.norm(b) == 0:
        return float("nan")
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def relative_scales(translations: np.ndarray) -> np.ndarray:
    """|p_{i+1}| / |p_i| for consecutive translations (m-2 values)."""
    n = np.linalg.norm(np.asarray(translations), axis=1)
    return n[1:] / np.where(n[:-1] > 0, n[:-1], np.nan)


def scale_errors(t_est: np.ndarray, t_true: np.ndarray) -> np.ndarray:
    """Relative error of each consecutive scale ratio, |s_est - s_true| / s_true."""
    se, st = relative_scales(t_est), relative_scales(t_true)
    return np.abs(se - st) / st


def motion_errors(rotations, translations, true_rotations, true_translations) -> dict:
    """Per-pair errors of Section 6.1 as plain lists (JSON-ready): :func:`rotation_error_deg`,
    :func:`translation_error_deg` and :func:`scale_errors`, the same formulas per pair on Python
    floats (m - 1 pairs: a loop over tiny rows costs less than numpy's calls on them).
    References: Section 6.1 (error measures).
    """
    M = (np.asarray(true_rotations, float) @ np.swapaxes(np.asarray(rotations, float), 1, 2)).tolist()
    A, B = np.asarray(translations, float).tolist(), np.asarray(true_translations, float).tolist()
    rot, tra, na, nb = [], [], [], []
    for (m0, m1, m2), a, b in zip(M, A, B):
        v0, v1, v2 = m2[1] - m1[2], m0[2] - m2[0], m1[0] - m0[1]  # the skew part of M
        rot.append(math.degrees(math.atan2(0.5 * math.sqrt(v0 * v0 + v1 * v1 + v2 * v2),
                                           (m0[0] + m1[1] + m2[2] - 1.0) / 2.0)))
        c0, c1, c2 = a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]
        aa, bb = a[0] * a[0] + a[1] * a[1] + a[2] * a[2], b[0] * b[0] + b[1] * b[1] + b[2] * b[2]
        tra.append(math.nan if aa == 0 or bb == 0 else math.degrees(
            math.atan2(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), a[0] * b[0] + a[1] * b[1] + a[2] * b[2])))
        na.append(math.sqrt(aa))
        nb.append(math.sqrt(bb))
    sc = []
    for i in range(len(na) - 1):  # |s_est - s_true| / s_true of s = |p_{i+1}| / |p_i| (scale_errors)
        se = na[i + 1] / na[i] if na[i] > 0 else math.nan
        st = nb[i + 1] / nb[i] if nb[i] > 0 else math.nan
        sc.append(abs(se - st) / st if st != 0 else (math.nan if se != se or se == 0 else math.copysign(math.inf, se)))
    return {"rotation_deg": rot, "translation_deg": tra, "scale_error": sc}
