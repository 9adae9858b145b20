"""Images -> tracks -> motion -> structure, the whole of Section 7.

Tracking (Section 7.1), motion by the multi-view normalized epipolar
constraint (4.18) from the two-view linear initialization (7.1.7), a robust
pass (Cauchy loss) whose per-track F_n terms reject the tracks beyond a
chi-square threshold, the final estimate with the requested loss on the kept
tracks, and the structure by linear least squares triangulation (Experiment 1).

References: paper Section 7.1-7.4, eq. 4.18, 6.1 (error measures).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.geometry import triangulate_homogeneous
from nec_casadi.solvers.estimate import NEAR_SINGULAR_RCOND

Z999 = 3.090  # standard normal 0.999 quantile


def chi2_quantile(k: np.ndarray, z: float) -> np.ndarray:
    """Wilson-Hilferty approximation of the chi-square quantile with k dof at normal quantile z."""
    k = np.asarray(k, float)
    return k * (1 - 2 / (9 * k) + z * np.sqrt(2 / (9 * k))) ** 3


def term_outliers(terms: np.ndarray, dof: np.ndarray, z: float = Z999) -> np.ndarray:
    """Tracks whose F_n term exceeds the chi-square(dof) threshold at a robust noise level.

    sigma^2 = median(t_i / median_chi2(dof_i)); with the pixel metric t_i is about
    sigma^2 chi2(dof_i) for inliers (dof_i = constraints used).  References: eq. 4.18.
    """
    ok = dof > 0
    if not np.any(ok):
        return np.zeros(terms.shape, bool)
    s2 = float(np.median(terms[ok] / chi2_quantile(dof[ok], 0.0)))
    return ok & (terms > chi2_quantile(np.maximum(dof, 1), z) * max(s2, 1e-300))


GRAMMIAN_THRESHOLD = NEAR_SINGULAR_RCOND  # real data: reduce the constraint set of points this close to singular G
MIN_GRAMMIAN_THRESHOLD = 1e-9  # the default rule of estimate_motion: where lowering it stops


def solve(tracks: Tracks, loss: str = "trivial", reject: bool = True, initial: Motion | None = None,
          grammian_threshold: float = GRAMMIAN_THRESHOLD, restarts: int = 2):
    """Robust two-stage estimate; returns (estimate, kept track mask).

    Stage 1: Cauchy loss from the linear initialization.  Stage 2 (``reject``):
    drop the tracks whose terms are chi-square outliers at stage 1 and minimize
    F_n with ``loss`` from the stage-1 motion.  Both go through
    :func:`nec_casadi.solvers.partial.estimate_motion_partial` (the standard F_n for
    complete tracks, each point over its visible views otherwise).  Real
    sequences are often close to rectilinear (a lateral track, an arc of a
    ring), where many Grammians are nearly singular and F_n has steep valleys
    that stall Newton; a point whose G has reciprocal condition below
    ``grammian_threshold`` at the start of a stage keeps a reduced independent
    constraint set (consecutive pairs first).  A stage-2 run that does not
    converge is restarted (``restarts`` times) from its end point.  When the
    reduced sets leave a flat Hessian direction (every point of an arc dropping
    its (j, j+2) constraint makes a relative scale unobservable), stage 2 is
    redone with the rule lowered tenfold, down to 1e-9; the notes say so.
    """
    from nec_casadi.solvers.partial import estimate_motion_partial as est_fn

    first = _stage(est_fn, tracks, initial, "cauchy" if reject else loss, grammian_threshold, restarts=0)
    keep = np.ones(tracks.n, bool)
    if not reject:
        return first, keep
    dof = first.selection.mask.sum(axis=1)
    keep = ~term_outliers(first.terms, dof)
    kept = Tracks(tracks.points[keep], tracks.K, tracks.truth)
    threshold, lowered = grammian_threshold, []
    est = _stage(est_fn, kept, first.motion, loss, threshold, restarts)
    while est.degenerate_directions and est.selection.reduced and threshold > MIN_GRAMMIAN_THRESHOLD:
        # The reduced constraint sets themselves made a direction flat (on an arc every point
        # may drop its (j, j+2) constraint, and a relative scale is no longer observed): reduce
        # fewer points.  Real degeneracies stay flat down to the default rule and are reported.
        lower = max(threshold / 10.0, MIN_GRAMMIAN_THRESHOLD)
        lowered.append(f"Grammian rule lowered from {threshold:g} to {lower:g}: at {threshold:g} the reduced "
                       f"constraint sets of {len(est.selection.reduced)} points left a flat direction "
                       f"({'; '.join(est.degenerate_directions)})")
        threshold = lower
        est = _stage(est_fn, kept, first.motion, loss, threshold, restarts)
    if lowered:
        est = replace(est, notes=est.notes + tuple(lowered))
    return est, keep


def _stage(est_fn, tracks: Tracks, initial: Motion, loss: str, threshold: float, restarts: int):
    """One estimate at a Grammian rule, restarted from its end point while not converged."""
    kw = {"grammian_threshold": threshold, "reduce": True}
    est = est_fn(tracks, initial=initial, loss=loss, **kw)
    for _ in range(restarts):
        if est.converged:
            break
        est = est_fn(tracks, initial=est.motion, loss=loss, **kw)
    return est


def triangulate(x: np.ndarray, motion: Motion) -> np.ndarray:
    """Linear least-squares points (n, 3) in frame 0 from calibrated x (n, m, 3), NaN = unseen.

    Each view that sees a point gives x_k x (R_k0 X + p_k0) = 0 (two rows); the
    homogeneous solution is the smallest right singular vector.  References:
    paper Section 7.2 (linear least squares, its reference [22]).
    """
    X = triangulate_homogeneous(x, *motion.camera_poses())
    w = np.where(np.abs(X[:, 3]) > 1e-12, X[:, 3], np.nan)
    return X[:, :3] / w[:, None]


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
