"""Evaluations on the shared real data (docs/real_images.md quotes this output).

The tables from the images use the paper's Harris + correlation front end
(``features="harris"``); the other front ends are compared by
:mod:`nec_casadi.studies.feature_front_ends`.

    python -m nec_casadi.studies.real_images            # everything (a few minutes)
    python -m nec_casadi.studies.real_images --only gt  # one part: gt, matching, images, temple, calib, time

Prints Markdown tables in the format of the paper's Tables 7.1-7.4: per pair of
consecutive frames the rotation and translation errors (degrees) and per pair
of consecutive translations the relative scale error, against the ground truth.

References: paper Section 6.1 (error measures), Section 7 (Tables 7.1-7.4).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

import numpy as np

from nec_casadi.data.datasets import data_dir, truth_for_images, vgg_image_paths, vgg_model_house
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import NecError
from nec_casadi.images.tracking import TrackOptions, track_images
from nec_casadi.pipeline import GRAMMIAN_THRESHOLD, solve
from nec_casadi.solvers.estimate import estimate_motion


def _row(label: str, est, extra: str = "") -> str:
    e = est.errors
    rot = " ".join(f"{v:.2f}" for v in e["rotation_deg"])
    tra = " ".join(f"{v:.2f}" for v in e["translation_deg"])
    sc = " ".join(f"{100 * v:.1f}%" for v in e["scale_error"]) or "-"
    return f"| {label} | {extra} | {est.status} | {rot} | {tra} | {sc} |"


HEAD = ("| sequence | tracks | status | rotation error per pair (deg) | translation error per pair (deg) "
        "| scale error per pair |\n|---|---|---|---|---|---|")


def gt_tables() -> list[str]:
    """VGG Model House from its ground-truth corners and n-view tracks."""
    out = ["### VGG Model House, ground-truth corners and tracks", "", HEAD]
    for views in [(0, 1, 2), (0, 2, 4, 6), tuple(range(10))]:
        tr = vgg_model_house(views=views)
        obs = int(tr.visible.sum())
        name = "-".join(str(v) for v in views) if len(views) < 10 else "0-9 (all 10)"
        if len(views) == 10:  # the default Grammian rule of estimate_motion (1e-9)
            plain = estimate_motion(tr)
            out.append(_row(f"{name}, default estimator, Grammian rule 1e-9", plain, f"{tr.n} ({obs} obs.)"))
        plain = estimate_motion(tr, grammian_threshold=GRAMMIAN_THRESHOLD)
        out.append(_row(f"{name}, default estimator, Grammian rule {GRAMMIAN_THRESHOLD:g}", plain, f"{tr.n} ({obs} obs.)"))
        robust, kept = solve(tr)
        out.append(_row(f"{name}, robust pipeline", robust, f"{int(kept.sum())} kept"))
    return out


def _tracked(paths, truth_src, keep=None, min_views=None):
    sel = paths if keep is None else [paths[k] for k in keep]
    mot, _ = truth_for_images(truth_src, sel)
    _, K = truth_for_images(truth_src, paths)
    t0 = time.perf_counter()
    res = track_images(paths, K, opt=TrackOptions(features="harris"), keep_views=keep, min_views=min_views)
    tr = Tracks(res.tracks.points, res.tracks.K, mot)
    est, kept = solve(tr)
    return res, est, kept, time.perf_counter() - t0


def image_tables() -> list[str]:
    """VGG Model House from the images through the Section 7.1 tracker."""
    root = data_dir() / "vgg_model_house"
    truth = root / "3D"
    out = ["### VGG Model House, from the images (nec track)", "", HEAD]
    cases = [("0-1-2", list(range(3)), None, None),
             ("0-2-4-6 (matched directly)", [0, 2, 4, 6], None, None),
             ("0-2-4-6 (tracked through 0..6)", list(range(7)), [0, 2, 4, 6], None),
             ("0-2-4-6 (through 0..6, runs of >= 3 images)", list(range(7)), [0, 2, 4, 6], 3),
             ("0-9, tracks of >= 3 views", list(range(10)), None, 3)]
    for name, views, keep, mv in cases:
        res, est, kept, secs = _tracked(vgg_image_paths(root, views), truth, keep, mv)
        s = res.summary
        out.append(_row(name, est, f"{int(kept.sum())} of {s['tracks']}, epi {s['mean_epipolar_distance_px']:.2f} px"))
    return out


def temple_tables() -> list[str]:
    """Middlebury templeRing from the images: view triples of different baselines."""
    root = data_dir() / "middlebury_templeRing"
    par = root / "templeR_par.txt"
    out = ["### Middlebury templeRing, from the images (nec track)", "", HEAD]
    cases = [("1-2-3", 1, 1, None), ("1-3-5, matched directly", 1, -2, None),
             ("1-4-7, matched directly", 1, -3, None), ("1-3-5, complete tracks", 1, 2, None),
             ("1-3-5, runs of >= 3 images", 1, 2, 3), ("13-16-19, complete tracks", 13, 3, None),
             ("13-16-19, runs of >= 4 images", 13, 3, 4), ("1-4-7, runs of >= 4 images", 1, 3, 4)]
    from nec_casadi.geometry import rotation_error_deg

    for name, first, step, mv in cases:
        direct = step < 0  # negative step: only the three views, matched directly
        step = abs(step)
        paths = [root / f"templeR{v:04d}.png" for v in range(first, first + 2 * step + 1, step if direct else 1)]
        keep = [0, 1, 2] if direct else [0, step, 2 * step]
        gt, _ = truth_for_images(par, [paths[k] for k in keep])
        name += " (GT rotations " + ", ".join(f"{rotation_error_deg(R, np.eye(3)):.1f}" for R in gt.rotations) + " deg)"
        try:
            res, est, kept, secs = _tracked(paths, par, keep if step > 1 and not direct else None, mv)
        except NecError as exc:
            out.append(f"| {name} | - | failed: {exc} | | | |")
            continue
        s = res.summary
        out.append(_row(name, est, f"{int(kept.sum())} of {s['tracks']}, epi {s['mean_epipolar_distance_px']:.2f} px"))
    return out


def _correct(F, u1, u2, tol=2.0) -> np.ndarray:
    """Matches within tol px (rms of the two distances (7.3)) of the ground-truth epipolar lines."""
    from nec_casadi.images.robust_epipolar import epipolar_distances

    d2, d1 = epipolar_distances(F, u1, u2)
    return np.sqrt((d2**2 + d1**2) / 2) < tol


def matching_table() -> list[str]:
    """Correct-match fractions against the ground truth, per stage, for pairs matched directly.

    A match is counted correct when it lies within 2 px of the ground-truth
    epipolar lines (a wrong match slid along its line counts as correct: an upper
    bound).  Both LMedS hypothesis rules ("essential": every 8-point solution
    projected to an essential matrix before scoring, the earlier rule; "linear":
    the default) with the unreliable-pair check disabled.
    """
    from nec_casadi.geometry import hat, rotation_error_deg
    from nec_casadi.images.features import harris_corners, read_gray
    from nec_casadi.images.matching import correlation_matches, descriptors
    from nec_casadi.images.robust_epipolar import lmeds_epipolar, pixel_F
    house, temple = data_dir() / "vgg_model_house", data_dir() / "middlebury_templeRing"
    pairs = [(f"house {j}-{k}", vgg_image_paths(house, (j, k)), house / "3D") for j, k in
             [(0, 1), (0, 2), (2, 4), (4, 6), (0, 3)]]
    pairs += [(f"templeRing {j}-{k}", [temple / f"templeR{j:04d}.png", temple / f"templeR{k:04d}.png"],
               temple / "templeR_par.txt") for j, k in [(1, 2), (1, 3), (3, 5), (1, 4), (4, 7)]]
    out = ["### Correct matches against the ground truth, pairs matched directly", "",
           "| pair (GT rotation) | correlation matches | LMedS rule | LMedS sigma px | LMedS inliers "
           "(correct) | after re-matching (correct) |", "|---|---|---|---|---|---|"]
    for name, paths, src in pairs:
        mot, K = truth_for_images(src, paths)
        R, p = mot.rotations[0], mot.translations[0]
        F = pixel_F(hat(p) @ R, K[0], K[1])
        imgs = [read_gray(q) for q in paths]
        c = [harris_corners(im) for im in imgs]
        d = [descriptors(im, cc) for im, cc in zip(imgs, c)]
        m0 = correlation_matches(d[0], c[0], d[1], c[1])
        ok0 = _correct(F, c[0][m0.i1], c[1][m0.i2])
        label = f"{name} ({rotation_error_deg(R, np.eye(3)):.1f} deg)"
        for rule in ("essential", "linear"):
            fit = lmeds_epipolar(c[0][m0.i1], c[1][m0.i2], K[0], K[1], hypotheses=rule)
            try:
                res = track_images(paths, K, opt=TrackOptions(features="harris", hypotheses=rule,
                                                              max_sigma=np.inf))
                mt = res.pair_matches[0]
                ok1 = _correct(F, res.corners[0][mt.i1], res.corners[1][mt.i2])
                rem = f"{len(mt)} ({100 * ok1.mean():.0f}%)"
            except NecError as exc:
                rem = f"failed: {exc}"
            out.append(f"| {label} | {len(m0)} ({100 * ok0.mean():.0f}% correct) | {rule} | {fit.sigma:.2f} | "
                       f"{int(fit.inliers.sum())} ({100 * ok0[fit.inliers].mean():.0f}%) | {rem} |")
            label = ""
    return out


def calib_table() -> list[str]:
    from nec_casadi.images.calibration import calibrate, read_opencv_intrinsics

    d = data_dir() / "opencv_chessboard_9x6"
    cal = calibrate(sorted(d.glob("left*.jpg")))
    Kr, _ = read_opencv_intrinsics(d / "left_intrinsics.yml")
    rel = [100 * (cal.K[i, j] / Kr[i, j] - 1) for i, j in [(0, 0), (1, 1), (0, 2), (1, 2)]]
    return ["### Calibration (13 left*.jpg) against left_intrinsics.yml", "",
            "| | fx | fy | cx | cy | k1 | rms px |", "|---|---|---|---|---|---|---|",
            f"| nec calibrate | {cal.K[0, 0]:.2f} | {cal.K[1, 1]:.2f} | {cal.K[0, 2]:.2f} | {cal.K[1, 2]:.2f} "
            f"| {cal.dist[0]:.4f} | {cal.rms_px:.3f} |",
            f"| OpenCV reference | {Kr[0, 0]:.2f} | {Kr[1, 1]:.2f} | {Kr[0, 2]:.2f} | {Kr[1, 2]:.2f} | - | 0.393 |",
            "| difference | " + " | ".join(f"{v:+.3f}%" for v in rel) + " | | |"]


def time_table() -> list[str]:
    """Wall and CPU time of the whole ``nec run`` on four 640x480 images (a fresh process)."""
    root = data_dir() / "middlebury_templeRing"
    imgs = [str(root / f"templeR{v:04d}.png") for v in range(1, 5)]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "nec_casadi", "run", *imgs, "--truth", str(root / "templeR_par.txt"),
               "--out", tmp]
        import resource

        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    status = "ok" if r.returncode == 0 else f"failed: {r.stderr.strip()}"
    return ["### Time of `nec run` on templeR0001-0004 (640x480), one fresh process", "",
            f"wall {wall:.2f} s, CPU {cpu:.2f} s ({status})"]


PARTS = {"calib": calib_table, "gt": gt_tables, "matching": matching_table, "images": image_tables,
         "temple": temple_tables, "time": time_table}


def run_parts(parts: dict, description: str, argv=None) -> int:
    """The command line of a study: ``--only PART`` (repeatable) prints those tables, else all."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--only", choices=sorted(parts), action="append")
    args = p.parse_args(argv)
    if not data_dir().is_dir():
        print(f"shared data not found at {data_dir()} (set NEC_DATA_DIR)", file=sys.stderr)
        return 2
    for name in args.only or list(parts):
        for line in parts[name]():  # lists, or generators that yield rows as they are measured
            print(line, flush=True)
        print()
    return 0


def main(argv=None) -> int:
    return run_parts(PARTS, __doc__.splitlines()[0], argv)


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    sys.exit(main())
