"""The peers: OpenCV, PoseLib and COLMAP (pycolmap), called as a user would.

Every peer gets the same points.  To serve per-view K with skew (the VGG Model
House) to libraries whose pinhole model has none, the points are given as
``f * x`` with x = K^-1 [u, v, 1] (calibrated, paper Section 2) and f the mean
focal length, with a camera [[f, 0, 0], [0, f, 0], [0, 0, 1]].  For the
simulated scenes (K = diag(f, f, 1) plus a principal point) this is exactly the
pixel data, so pixel thresholds keep their meaning.

Two-view methods run per consecutive pair; the relative scales between
consecutive translations come from triangulation, as for our initialization
(paper Section 6.1).  Refinement methods start from the shared initialization.

References: paper Section 6.1 (initialization, scales by triangulation),
eq. 4.17 (the two-view normalized constraint = Sampson error, PoseLib's
refinement objective).
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.solvers.initialization import relative_scale
from nec_casadi.studies.bench.cases import Trial


def _pair_points(trial: Trial, j: int) -> tuple[np.ndarray, np.ndarray]:
    f = trial.focal
    return f * trial.x[:, j, :2], f * trial.x[:, j + 1, :2]


def chain(trial: Trial, Rs: list, ts: list) -> Motion:
    """Per-pair (R, t) with unit t -> a motion with scales by triangulation, unit stacked norm."""
    ts = [np.asarray(t, float).reshape(3) / max(np.linalg.norm(t), 1e-300) for t in ts]
    Rs = [np.asarray(R, float).reshape(3, 3) for R in Rs]
    scales = [1.0]
    x = trial.x
    for j in range(len(Rs) - 1):
        s = relative_scale(x[:, j], x[:, j + 1], x[:, j + 2], Rs[j], ts[j], Rs[j + 1], ts[j + 1])
        scales.append(scales[-1] * s)
    return Motion(np.array(Rs), np.array([t * s for t, s in zip(ts, scales)])).normalized()


# --------------------------------------------------------------------------- OpenCV
def opencv_available() -> str | None:
    try:
        import cv2  # noqa: F401
    except ImportError as exc:
        return f"opencv-python not installed ({exc})"
    return None


def opencv_5pt(trial: Trial, method: str = "ransac") -> tuple[Motion, str]:
    """cv2.findEssentialMat (5-point, RANSAC or LMedS, 1 px) + cv2.recoverPose per pair."""
    import cv2

    flag = cv2.RANSAC if method == "ransac" else cv2.LMEDS
    K = np.diag([trial.focal, trial.focal, 1.0])
    Rs, ts = [], []
    cv2.setRNGSeed(trial.seed)
    for j in range(trial.tracks.m - 1):
        a, b = _pair_points(trial, j)
        E, mask = cv2.findEssentialMat(a, b, K, method=flag, prob=0.999, threshold=1.0)
        if E is None or E.shape[0] < 3:
            raise RuntimeError(f"pair {j + 1}-{j + 2}: findEssentialMat found no model")
        _, R, t, _ = cv2.recoverPose(E[:3], a, b, K, mask=mask)
        Rs.append(R)
        ts.append(t)
    return chain(trial, Rs, ts), "ok"


# --------------------------------------------------------------------------- PoseLib
def poselib_available() -> str | None:
    try:
        import poselib  # noqa: F401
    except ImportError as exc:
        return f"poselib not installed: pip install poselib ({exc})"
    return None


def _poselib_camera(trial: Trial):
    import poselib

    f = trial.focal
    return poselib.Camera("PINHOLE", [f, f, 0.0, 0.0], 0, 0)


def poselib_pose(R: np.ndarray, t: np.ndarray):
    import poselib

    pose = poselib.CameraPose()
    pose.R = np.asarray(R, float)
    pose.t = np.asarray(t, float) / max(np.linalg.norm(t), 1e-300)
    return pose


TRIVIAL_OPTIONS = {"loss_type": "TRIVIAL", "max_iterations": 100, "gradient_tol": 1e-14,
                   "step_tol": 1e-14}


def poselib_prepare(trial: Trial, initial: Motion | None = None, options: dict | None = None) -> tuple:
    """PoseLib's inputs per pair: the pixel points, the start's pose, the camera and the options."""
    init = initial or trial.initial
    pairs = [(*_pair_points(trial, j), poselib_pose(init.rotations[j], init.translations[j]))
             for j in range(trial.tracks.m - 1)]
    return pairs, _poselib_camera(trial), dict(TRIVIAL_OPTIONS if options is None else options)


def poselib_refine_prepared(prepared: tuple) -> tuple[list, list, str]:
    """poselib.refine_relative_pose of each pair of :func:`poselib_prepare` (the library's calls alone):
    (rotations, unit translations, status)."""
    import poselib

    pairs, cam, opts = prepared
    Rs, ts, status = [], [], "ok"
    for a, b, start in pairs:
        pose, info = poselib.refine_relative_pose(a, b, start, cam, cam, opts)
        if info.get("iterations", 0) >= opts.get("max_iterations", 100):
            status = "max_iterations"
        Rs.append(pose.R)
        ts.append(pose.t)
    return Rs, ts, status


def poselib_trivial_whole(trial: Trial) -> tuple[list, list, str]:
    """PoseLib as a user calls it from the tracks: its inputs built, then its refinement of each pair."""
    return poselib_refine_prepared(poselib_prepare(trial))


def poselib_finish(trial: Trial, refined: tuple) -> tuple[Motion, str]:
    """The per-pair poses as one motion (:func:`chain`: scales by triangulation), for scoring."""
    Rs, ts, status = refined
    return chain(trial, Rs, ts), status


def poselib_refine(trial: Trial, initial: Motion | None = None,
                   options: dict | None = None) -> tuple[Motion, str]:
    """poselib.refine_relative_pose per pair from the shared start, TRIVIAL loss (Sampson, 4.17)."""
    return poselib_finish(trial, poselib_refine_prepared(poselib_prepare(trial, initial, options)))


def poselib_estimate(trial: Trial) -> tuple[Motion, str]:
    """poselib.estimate_relative_pose with its defaults (5-point LO-RANSAC, 1 px, Cauchy refinement)."""
    import poselib

    cam = _poselib_camera(trial)
    Rs, ts = [], []
    for j in range(trial.tracks.m - 1):
        a, b = _pair_points(trial, j)
        pose, _ = poselib.estimate_relative_pose(a, b, cam, cam, {"seed": trial.seed}, {})
        Rs.append(pose.R)
        ts.append(pose.t)
    return chain(trial, Rs, ts), "ok"


# --------------------------------------------------------------------------- pycolmap
def pycolmap_available() -> str | None:
    try:
        import pycolmap  # noqa: F401
    except ImportError as exc:
        return f"pycolmap not installed: pip install pycolmap ({exc})"
    return None


def _pycolmap_camera(trial: Trial, camera_id: int = 1):
    import pycolmap

    f = trial.focal
    return pycolmap.Camera(model="PINHOLE", width=1, height=1, params=[f, f, 0.0, 0.0],
                           camera_id=camera_id)


def pycolmap_two_view(trial: Trial) -> tuple[Motion, str]:
    """pycolmap.estimate_calibrated_two_view_geometry per pair (LO-RANSAC E, Sampson refinement)."""
    import pycolmap

    cam = _pycolmap_camera(trial)
    opts = pycolmap.TwoViewGeometryOptions()
    opts.compute_relative_pose = True
    opts.ransac.random_seed = trial.seed
    n = trial.tracks.n
    matches = np.stack([np.arange(n), np.arange(n)], axis=1).astype(np.uint32)
    Rs, ts, status = [], [], "ok"
    calibrated = int(pycolmap.TwoViewGeometryConfiguration.CALIBRATED)
    for j in range(trial.tracks.m - 1):
        a, b = _pair_points(trial, j)
        g = pycolmap.estimate_calibrated_two_view_geometry(cam, a, cam, b, matches, opts)
        pose, cfg = g.cam2_from_cam1, int(g.config)
        if pose is None or np.linalg.norm(pose.translation) == 0.0:
            raise RuntimeError(f"pair {j + 1}-{j + 2}: no relative pose (configuration "
                               f"{pycolmap.TwoViewGeometryConfiguration(cfg).name})")
        if cfg != calibrated:
            status = f"config_{pycolmap.TwoViewGeometryConfiguration(cfg).name}"
        Rs.append(pose.rotation.matrix())
        ts.append(pose.translation)
    return chain(trial, Rs, ts), status


def pycolmap_ba_prepare(trial: Trial, initial: Motion | None = None):
    """Bundle adjustment's input: a pycolmap.Reconstruction of the shared start (every view's pose,
    the points linearly triangulated, one PINHOLE camera)."""
    import pycolmap

    from nec_casadi.studies.bench.metrics import triangulate_dlt

    init = initial or trial.initial
    Rs, ts = init.camera_poses()
    X = triangulate_dlt(trial.x, Rs, ts)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(_pycolmap_camera(trial))
    f = trial.focal
    for j in range(trial.tracks.m):
        img = pycolmap.Image(name=f"view{j}", keypoints=f * trial.x[:, j, :2], camera_id=1,
                             image_id=j + 1)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(Rs[j]), ts[j]))
    for i in range(trial.tracks.n):
        track = pycolmap.Track([pycolmap.TrackElement(j + 1, i) for j in range(trial.tracks.m)])
        rec.add_point3D(X[i], track)
    return rec


def pycolmap_ba_solve(rec):
    """pycolmap.bundle_adjustment of the reconstruction in place (Ceres, trivial loss, one thread,
    intrinsics fixed): the library's call alone."""
    import pycolmap

    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = False
    opts.refine_principal_point = False
    opts.refine_extra_params = False
    opts.print_summary = False
    opts.ceres.solver_options.num_threads = 1
    with _quiet_stderr():
        pycolmap.bundle_adjustment(rec, opts)
    return rec


def pycolmap_ba_whole(trial: Trial):
    """Bundle adjustment as a user calls it from the tracks: triangulation, the reconstruction, the solve."""
    return pycolmap_ba_solve(pycolmap_ba_prepare(trial))


def pycolmap_ba_finish(trial: Trial, rec) -> tuple[Motion, str]:
    """The consecutive motions of the adjusted reconstruction."""
    poses = []
    for j in range(trial.tracks.m):
        M = rec.image(j + 1).cam_from_world().matrix()
        poses.append((M[:, :3], M[:, 3]))
    rot, tra = [], []
    for (Ra, ta), (Rb, tb) in zip(poses[:-1], poses[1:]):
        R = Rb @ Ra.T
        rot.append(R)
        tra.append(tb - R @ ta)
    return Motion(np.array(rot), np.array(tra)).normalized(), "ok"


def pycolmap_bundle(trial: Trial, initial: Motion | None = None) -> tuple[Motion, str]:
    """pycolmap.bundle_adjustment over all views (Ceres, trivial loss, one thread) from the
    shared start with linearly triangulated points; intrinsics fixed."""
    return pycolmap_ba_finish(trial, pycolmap_ba_solve(pycolmap_ba_prepare(trial, initial)))


@contextlib.contextmanager
def _quiet_stderr():
    """Hide COLMAP's unconditional glog lines (written to fd 2) during one call."""
    sys.stderr.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)
