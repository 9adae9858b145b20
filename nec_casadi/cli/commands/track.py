"""``nec track IMAGES... (--calib FILE | --K fx,fy,cx,cy) --out tracks.json``: Section 7.1 tracking.

``--features harris|sift|orb|asift`` chooses the front end (the paper's Harris +
correlation, or OpenCV descriptors with the ratio test and a mutual check;
asift is affine-simulated SIFT for large viewpoint changes);
``--calib`` reads the JSON of ``nec calibrate`` or OpenCV's YAML / XML.

References: paper Section 7.1.1-7.1.5.
"""

from __future__ import annotations

import argparse

import numpy as np

from nec_casadi.cli.arg_types import float_in, seed
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.images.calibration import parse_K
from nec_casadi.images.calibration_files import load_camera
from nec_casadi.images.descriptors import DEFAULT_FEATURES, FEATURES, DescriptorOptions
from nec_casadi.images.features import HarrisOptions
from nec_casadi.images.matching import MatchOptions
from nec_casadi.images.robust_epipolar import HYPOTHESES, MAX_SIGMA
from nec_casadi.images.tracking import ROBUST, TrackOptions, track_images
from nec_casadi.report.output import write_json_atomic


def add_tracking_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by ``nec track`` and ``nec run``."""
    p.add_argument("images", nargs="+", help="images of one sequence, in order (same size)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--calib", help="calibration file: the JSON of nec calibrate (K, one or one per image, "
                   "and dist) or OpenCV's YAML/XML (*.yml, *.yaml, *.xml: camera_matrix, "
                   "distortion_coefficients)")
    g.add_argument("--K", help="fx,fy,cx,cy (no distortion)")
    p.add_argument("--truth", help="ground truth: a Middlebury _par.txt, a VGG 3D folder, or a motion "
                   "JSON; also gives K when --calib/--K are absent")
    p.add_argument("--keep", help="indices (0-based) of the images to keep, e.g. 0,2,4,6: tracks are "
                   "followed through all images, the others only serve the tracking")
    p.add_argument("--min-views", type=int, default=None,
                   help="keep tracks seen in at least this many consecutive images (null elsewhere; "
                   "default: only tracks through all images)")
    p.add_argument("--features", choices=FEATURES, default=DEFAULT_FEATURES,
                   help=f"feature front end: harris (the paper's Harris corners + 15x15 correlation), sift, "
                   f"orb or asift (OpenCV descriptors, ratio test, mutual check; asift: affine-simulated "
                   f"SIFT, slower, for wide baselines) (default {DEFAULT_FEATURES})")
    p.add_argument("--ratio", type=float, default=DescriptorOptions.ratio,
                   help=f"sift/orb/asift: Lowe's ratio test, best distance below this times the second best "
                   f"(default {DescriptorOptions.ratio:g})")
    p.add_argument("--max-features", type=int, default=DescriptorOptions.max_features,
                   help=f"sift/orb: keypoints per image (asift: per simulated view) (default {DescriptorOptions.max_features})")
    p.add_argument("--harris-k", type=float_in(0, 0.25), default=0.04,
                   help="Harris k of (7.1), in (0, 0.25] (default 0.04; from 0.25 on the response is nowhere positive)")
    p.add_argument("--window", type=int, default=7, help="correlation half-window w (default 7: 15x15)")
    p.add_argument("--search", type=int, default=100, help="search half-size s (default 100: 201x201)")
    p.add_argument("--threshold", type=float_in(0, 1), default=0.8,
                   help="correlation threshold, in (0, 1] (default 0.8)")
    p.add_argument("--subsets", type=int, default=1000, help="LMedS random subsets S (default 1000)")
    p.add_argument("--rho", type=float, default=2.0, help="epipolar re-matching band (px, default 2)")
    p.add_argument("--lmeds-hypotheses", default=None,
                   help="LMedS scores the linear 8-point solution of each subset ('linear'), its projection "
                   "to an essential matrix ('essential', the earlier behaviour) or every solution of the "
                   "minimal 5-point problem ('five_point') (default: linear for harris, five_point for "
                   "sift and orb)")
    p.add_argument("--max-sigma", type=float, default=MAX_SIGMA,
                   help=f"reject a pair whose LMedS fit has a robust noise level above this (px, default "
                   f"{MAX_SIGMA:g}; 'inf' disables the check)")
    p.add_argument("--epipolar-fit", choices=ROBUST, default="auto",
                   help="robust two-view fit: lmeds (7.2), msac (5-point hypotheses, 2 px threshold, for "
                   "fewer than half right matches; two seeds must agree), auto (lmeds; msac for sift/orb/"
                   "asift pairs above --max-sigma) (default auto)")
    p.add_argument("--no-skip-check", action="store_true",
                   help="do not reject tracks by the (j, j+2) epipolar fit")
    p.add_argument("--seed", type=seed, default=0, help="random seed of the robust fit (a non-negative integer)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_tracking_arguments(p)
    p.add_argument("--out", required=True, help="tracks JSON to write (pixels, with the K used)")
    p.add_argument("--json", action="store_true", help="print a summary JSON on stdout")


def parse_keep(text: str | None, images: int | None = None):
    """The --keep indices: at least 2 increasing indices in 0..images-1 (None without --keep)."""
    if text is None:
        return None
    try:
        keep = [int(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--keep must be comma-separated image indices, got {text!r}") from None
    if images is not None and (len(keep) < 2 or keep != sorted(set(keep)) or not 0 <= keep[0] <= keep[-1] < images):
        raise InputError(f"--keep must be at least 2 increasing image indices in 0..{images - 1} "
                         f"({images} images), got {text!r}")
    return keep


def tracking_inputs(args):
    """(K per image, dist, truth motion or None, keep) from the command line."""
    from nec_casadi.data.datasets import truth_for_images

    if len(args.images) < 2:
        raise InputError(f"tracking needs at least 2 images (got {len(args.images)})")
    keep = parse_keep(args.keep, len(args.images))
    if args.min_views is not None and not 2 <= args.min_views <= len(args.images):
        raise InputError(f"--min-views must be between 2 and {len(args.images)} (the number of images), "
                         f"got {args.min_views}")
    truth, K_truth = None, None
    if args.truth:
        sel = args.images if keep is None else [args.images[k] for k in keep]
        truth, _ = truth_for_images(args.truth, sel)
        _, K_truth = truth_for_images(args.truth, args.images) if not args.calib and not args.K else (None, None)
    dist = None
    if args.calib:
        K, dist = load_camera(args.calib)
    elif args.K:
        K = parse_K(args.K)
    elif K_truth is not None:
        K = K_truth
    else:
        raise InputError("give the camera: --calib FILE or --K fx,fy,cx,cy (or a --truth with K)")
    K = np.asarray(K, float)
    if K.ndim == 3 and K.shape[0] != len(args.images):
        raise InputError(f"the calibration has {K.shape[0]} K matrices for {len(args.images)} images")
    return K, dist, truth, keep


def options(args) -> TrackOptions:
    if args.window < 1 or args.search < 1 or args.subsets < 1 or args.rho <= 0:
        raise InputError("--window, --search, --subsets must be >= 1 and --rho > 0")
    if args.lmeds_hypotheses is not None and args.lmeds_hypotheses not in HYPOTHESES:
        raise InputError(f"--lmeds-hypotheses must be one of {', '.join(HYPOTHESES)}, got {args.lmeds_hypotheses!r}")
    if not args.max_sigma > 0:
        raise InputError(f"--max-sigma must be > 0 (px), got {args.max_sigma:g}")
    if not 0 < args.ratio <= 1 or args.max_features < 8:
        raise InputError(f"--ratio must be in (0, 1] and --max-features >= 8, got {args.ratio:g} and "
                         f"{args.max_features}")
    return TrackOptions(HarrisOptions(k=args.harris_k, border=args.window + 1),
                        MatchOptions(args.window, args.search, args.threshold),
                        args.subsets, args.rho, not args.no_skip_check, args.seed,
                        args.lmeds_hypotheses, args.max_sigma, args.features,
                        DescriptorOptions(args.ratio, args.max_features), args.epipolar_fit)


def run(args: argparse.Namespace) -> int:
    from nec_casadi.report.output import check_output_file

    check_output_file(args.out)
    K, dist, truth, keep = tracking_inputs(args)
    res = track_images(args.images, K, dist, options(args), keep, args.min_views)
    if res.tracks.n < 8:
        raise InputError(f"only {res.tracks.n} tracks (need at least 8)")
    tracks = Tracks(res.tracks.points, res.tracks.K, truth)
    write_json_atomic(args.out, tracks.to_json())
    if args.json:
        from nec_casadi.report.output import json_text

        print(json_text(res.summary))
    else:
        s = res.summary
        print(f"{s['features']} features per image: {s['corners']}")
        print(f"matches per pair: initial {s['initial_matches']}, LMedS inliers "
              f"{s['lmeds_inliers']}, epipolar re-matching {s['matches']}")
        print(f"tracks: {s['chained_tracks']} chained, {s['rejected_next_but_one']} rejected by the "
              f"(j, j+2) check, {s['tracks']} kept -> {args.out}")
        print(f"mean distance to the epipolar lines: {s['mean_epipolar_distance_px']:.3f} px")
    return 0
