"""Accuracy measures of the benchmark, the same for every method.

Errors against the truth are those of Section 6.1 (rotation angle, angle
between translation directions, relative error of consecutive scales).  The
reprojection RMS compares motions only: for each method's motion the structure
is re-triangulated optimally per point (linear DLT, then Gauss-Newton on the
pixel reprojection error with the motion held fixed), so a method that returns
its own points (bundle adjustment) and one that returns a motion only are
measured the same way.

References: paper Section 6.1 (error measures), eq. 2.7 (projection with K).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.geometry import motion_errors, triangulate_homogeneous


def triangulate_dlt(x: np.ndarray, Rs: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """Linear multi-view triangulation of calibrated points x (n, m, 3) -> (n, 3)."""
    h = triangulate_homogeneous(x, Rs, ts)
    w = np.where(np.abs(h[:, 3:4]) < 1e-300, 1e-300, h[:, 3:4])
    return h[:, :3] / w


def _project(X, Rs, ts, K):
    q = np.einsum("jab,nb->nja", Rs, X) + ts[None]  # (n,m,3)
    h = np.einsum("jab,njb->nja", K, q)
    return h[:, :, :2] / h[:, :, 2:3], q


def refine_points(uv, X, Rs, ts, K, iterations: int = 8) -> np.ndarray:
    """Gauss-Newton per point on the pixel reprojection error, motion fixed."""
    for _ in range(iterations):
        proj, q = _project(X, Rs, ts, K)
        r = (proj - uv).reshape(X.shape[0], -1)  # (n, 2m)
        # d proj / d q for h = K q: proj = (h0/h2, h1/h2)
        h = np.einsum("jab,njb->nja", K, q)
        dpdh = np.zeros(h.shape[:2] + (2, 3))
        dpdh[..., 0, 0] = 1.0 / h[..., 2]
        dpdh[..., 1, 1] = 1.0 / h[..., 2]
        dpdh[..., 0, 2] = -h[..., 0] / h[..., 2] ** 2
        dpdh[..., 1, 2] = -h[..., 1] / h[..., 2] ** 2
        J = np.einsum("njab,jbc,jcd->njad", dpdh, K, Rs).reshape(X.shape[0], -1, 3)
        JtJ = np.einsum("nka,nkb->nab", J, J) + 1e-12 * np.eye(3)
        Jtr = np.einsum("nka,nk->na", J, r)
        dX = np.linalg.solve(JtJ, -Jtr[:, :, None])[:, :, 0]
        X = X + dX
        if np.max(np.abs(dX)) < 1e-12 * max(1.0, float(np.max(np.abs(X)))):
            break
    return X


def reprojection_rms_px(uv: np.ndarray, K: np.ndarray, x: np.ndarray, motion: Motion) -> float:
    """RMS (px) over all observations of the optimally re-triangulated structure."""
    Rs, ts = motion.camera_poses()
    X = refine_points(uv, triangulate_dlt(x, Rs, ts), Rs, ts, K)
    proj, _ = _project(X, Rs, ts, K)
    d2 = np.sum((proj - uv) ** 2, axis=2)
    return float(np.sqrt(np.mean(d2)))


def accuracy(motion: Motion, truth: Motion | None) -> dict:
    """Per-pair errors of Section 6.1, or empty lists without truth."""
    if truth is None:
        return {"rotation_deg": [], "translation_deg": [], "scale_error": []}
    return motion_errors(motion.rotations, motion.translations, truth.rotations, truth.translations)


def rotation_difference_deg(a: Motion, b: Motion) -> float:
    """Largest angle (deg) between corresponding rotations of two motions."""
    from nec_casadi.geometry import rotation_error_deg

    return max(rotation_error_deg(Ra, Rb) for Ra, Rb in zip(a.rotations, b.rotations))
