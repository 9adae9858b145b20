"""Images -> tracks -> motion -> structure, the whole of Section 7.

Tracking (Section 7.1), motion by the multi-view normalized epipolar
constraint (4.18) through the robust pass of ``estimate_motion(..., robust=True)``
(nec_casadi.solvers.robust), and the structure by linear least squares
triangulation (Experiment 1).

References: paper Section 7.1-7.4, eq. 4.18, 6.1 (error measures).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.geometry import triangulate_euclidean
from nec_casadi.objective.losses import chi2_quantile, term_outliers  # noqa: F401 (re-exported)
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.robust import NEAR_SINGULAR_RCOND

GRAMMIAN_THRESHOLD = NEAR_SINGULAR_RCOND  # real data: reduce the constraint set of points this close to singular G


def solve(tracks: Tracks, loss: str = "trivial", reject: bool = True, initial: Motion | None = None,
          grammian_threshold: float = GRAMMIAN_THRESHOLD, estimator: str = "corrected"):
    """Robust two-stage estimate; returns (estimate, kept track mask).

    ``reject``: ``estimate_motion(..., robust=True)`` (:mod:`nec_casadi.solvers.robust`:
    Cauchy start, chi-square rejection of tracks by their F_n terms, final estimate
    with ``loss`` on the kept tracks, the tenfold Grammian retry); else one estimate
    with ``loss`` on every track.  Both at the real-data Grammian rule
    ``grammian_threshold`` (1e-4).  ``estimator``: as estimate_motion's.  References: paper eq. 4.18, Comment 1.
    """
    est = estimate_motion(tracks, initial, loss=loss, grammian_threshold=grammian_threshold, robust=reject,
                          estimator=estimator)
    keep = np.ones(tracks.n, bool)
    keep[list(est.rejected_tracks)] = False
    return est, keep


def triangulate(x: np.ndarray, motion: Motion) -> np.ndarray:
    """Linear least-squares points (n, 3) in frame 0 from calibrated x (n, m, 3), NaN = unseen.

    Each view that sees a point gives x_k x (R_k0 X + p_k0) = 0 (two rows); the
    homogeneous solution is the smallest right singular vector.  References:
    paper Section 7.2 (linear least squares, its reference [22]).
    """
    return triangulate_euclidean(x, *motion.camera_poses())


def error_tables(errors: dict) -> str:
    """Tables in the format of the paper's Tables 7.1/7.3 and 7.2/7.4 (Markdown)."""
    lines = ["Motion estimate errors in degrees", "", "| Frames | Rotation Errors | Translation Errors |",
             "|---|---|---|"]
    for i, (r, t) in enumerate(zip(errors["rotation_deg"], errors["translation_deg"])):
        lines.append(f"| {i + 1}-{i + 2} | {r:.2f} deg | {t:.2f} deg |")
    if errors.get("scale_error"):
        lines += ["", "Scale estimate error", "", "| Translations | Scale Error |", "|---|---|"]
        for i, s in enumerate(errors["scale_error"]):
            lines.append(f"| {i + 1}-{i + 2} | {100 * s:.2f}% |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Reconstruction:
    points: np.ndarray  # (n, 3) in frame 0, unit stacked translation
    centres: np.ndarray  # (m, 3) camera centres in frame 0
    rotations: np.ndarray  # (m, 3, 3) R_k0
    status: str


def reconstruct(tracks: Tracks, motion: Motion) -> Reconstruction:
    """Structure by triangulation, with the camera centres c_k = -R_k0^T p_k0."""
    if tracks.m != motion.views:
        raise InputError("tracks and motion disagree on the number of views")
    X = triangulate(tracks.calibrated(), motion)
    Rs, ps = motion.camera_poses()
    centres = -np.einsum("kji,kj->ki", Rs, ps)
    depth_ok = np.isfinite(X[:, 2]) & (X[:, 2] > 0)
    status = "ok" if depth_ok.mean() > 0.9 else "many_points_behind_camera"
    return Reconstruction(X, centres, Rs, status)


def write_ply(path, points: np.ndarray, centres: np.ndarray | None = None) -> None:
    """ASCII PLY of the finite points (white) and the camera centres (red), written atomically."""
    from pathlib import Path

    pts = points[np.all(np.isfinite(points), axis=1)]
    rows = [(p, (255, 255, 255)) for p in pts]
    if centres is not None:
        rows += [(c, (255, 0, 0)) for c in centres]
    head = ["ply", "format ascii 1.0", f"element vertex {len(rows)}", "property float x",
            "property float y", "property float z", "property uchar red", "property uchar green",
            "property uchar blue", "end_header"]
    body = [f"{p[0]:.6g} {p[1]:.6g} {p[2]:.6g} {c[0]} {c[1]} {c[2]}" for p, c in rows]
    from nec_casadi.report.output import write_text_atomic

    write_text_atomic(Path(path), "\n".join(head + body) + "\n")


def _atomic_savefig(fig, path) -> None:
    from pathlib import Path

    from nec_casadi.report.output import write_text_atomic

    fmt = Path(path).suffix.lstrip(".") or "png"
    write_text_atomic(Path(path), writer=lambda tmp: fig.savefig(tmp, dpi=90, format=fmt))


def plot_correspondences(images, tracks: Tracks, path) -> None:
    """Each image with its tracked points and their displacement to the next image (as Fig. 7.3/7.4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = len(images)
    cols = min(m, 4)
    rows = (m + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for j, img in enumerate(images):
        ax = axes.ravel()[j]
        ax.imshow(img, cmap="gray", vmin=0, vmax=255)
        p = tracks.points[:, j]
        ax.plot(p[:, 0], p[:, 1], "+", color="yellow", ms=5, mew=1)
        if j + 1 < m:
            q = tracks.points[:, j + 1]
            ax.plot(np.c_[p[:, 0], q[:, 0]].T, np.c_[p[:, 1], q[:, 1]].T, "-", color="red", lw=0.8)
        ax.set_title(f"image {j + 1}: {int(np.isfinite(p[:, 0]).sum())} points", fontsize=9)
    fig.tight_layout()
    _atomic_savefig(fig, path)
    plt.close(fig)


def plot_reconstruction(rec: Reconstruction, path) -> None:
    """The triangulated points and the cameras (centres and optical axes), two views."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    X = rec.points[np.all(np.isfinite(rec.points), axis=1)]
    if len(X):
        lo, hi = np.percentile(X, 2, axis=0), np.percentile(X, 98, axis=0)
        X = X[np.all((X >= lo - (hi - lo)) & (X <= hi + (hi - lo)), axis=1)]
    fig = plt.figure(figsize=(10, 4.5))
    span = float(np.ptp(np.r_[X, rec.centres], axis=0).max()) if len(X) else 1.0
    allp = np.r_[X, rec.centres]
    box = np.maximum(np.ptp(allp, axis=0), 1e-3 * span)
    for i, (elev, azim) in enumerate([(-80, -90), (-15, -60)]):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.scatter(X[:, 0], X[:, 1], X[:, 2], s=3, c=X[:, 2], cmap="viridis")
        for k, (c, R) in enumerate(zip(rec.centres, rec.rotations)):
            axis = R.T @ np.array([0, 0, 1.0]) * 0.15 * span
            ax.plot([c[0], c[0] + axis[0]], [c[1], c[1] + axis[1]], [c[2], c[2] + axis[2]], "r-")
            ax.scatter([c[0]], [c[1]], [c[2]], color="red", s=15)
            ax.text(c[0], c[1], c[2], f" {k + 1}", fontsize=8)
        ax.set_box_aspect(box)
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    fig.suptitle("reconstruction (frame of camera 1, unit stacked translation)", fontsize=9)
    _atomic_savefig(fig, path)
    plt.close(fig)
