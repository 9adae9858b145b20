"""Harris + correlation, SIFT, ORB and ASIFT front ends on the shared real data (docs/real_images.md).

    python -m nec_casadi.studies.feature_front_ends               # both tables (asift: 1-4 min a row)
    python -m nec_casadi.studies.feature_front_ends --only pairs  # or: --only sequences

Per image pair matched directly: the initial matches and the final matches
(after LMedS and epipolar re-matching) with the fraction within 2 px of the
ground-truth epipolar lines, the LMedS noise level, and the rotation and
translation errors of the two-view estimate (``nec_casadi.pipeline.solve``).
Per sequence: the tracks kept and the errors of the multi-view estimate.

References: paper Section 6.1 (error measures), Section 7.1 (tracking), Tables 7.1-7.4.
"""

from __future__ import annotations

import sys

import numpy as np

from nec_casadi.data.datasets import data_dir, truth_for_images, vgg_image_paths
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import NecError
from nec_casadi.geometry import hat, rotation_error_deg
from nec_casadi.images.descriptors import FEATURES
from nec_casadi.images.features import read_gray
from nec_casadi.images.robust_epipolar import epipolar_distances, pixel_F
from nec_casadi.images.tracking import TrackOptions, track_images
from nec_casadi.pipeline import solve
from nec_casadi.studies.real_images import run_parts

TOL_PX = 2.0  # a match is correct within this distance (rms of the two (7.3)) of the GT epipolar lines


def correct_fraction(F: np.ndarray, u1: np.ndarray, u2: np.ndarray, tol: float = TOL_PX) -> float:
    """Fraction of matches u1 <-> u2 within ``tol`` px of the epipolar lines of F (NaN if none)."""
    if len(u1) == 0:
        return float("nan")
    d2, d1 = epipolar_distances(F, u1, u2)
    return float(np.mean(np.sqrt((d2**2 + d1**2) / 2) < tol))


def _house(*views):
    root = data_dir() / "vgg_model_house"
    return f"house {'-'.join(map(str, views))}", vgg_image_paths(root, views), root / "3D"


def _temple(*views):
    root = data_dir() / "middlebury_templeRing"
    return (f"templeRing {'-'.join(map(str, views))}", [root / f"templeR{v:04d}.png" for v in views],
            root / "templeR_par.txt")


PAIRS = [_house(0, 1), _house(0, 2), _house(4, 6), _house(0, 3), _house(0, 4), _house(3, 6),
         _temple(1, 2), _temple(1, 4), _temple(13, 16), _temple(5, 6), _temple(4, 7)]


def _short(exc: Exception) -> str:
    return str(exc).split(":")[0]


def pair_row(name, paths, src, features: str) -> str:
    mot, K = truth_for_images(src, paths)
    R, p = mot.rotations[0], mot.translations[0]
    F = pixel_F(hat(p) @ R, K[0], K[1])
    opt = TrackOptions(features=features)
    matcher = opt.matcher()
    f = [matcher.detect(read_gray(q), str(q)) for q in paths]
    m0 = matcher.match(f[0], f[1])
    ok0 = correct_fraction(F, f[0].points[m0.i1], f[1].points[m0.i2])
    head = f"| {name} ({rotation_error_deg(R, np.eye(3)):.1f} deg) | {features} | {len(m0)} ({100 * ok0:.0f}%) |"
    try:
        res = track_images(paths, K, opt=opt)
    except NecError as exc:
        return f"{head} - | failed: {_short(exc)} | | |"
    mt = res.pair_matches[0]
    ok1 = correct_fraction(F, res.corners[0][mt.i1], res.corners[1][mt.i2])
    est, _ = solve(Tracks(res.tracks.points, res.tracks.K, mot))
    e = est.errors
    return (f"{head} {res.summary['lmeds_sigma_px'][0]:.2f} | {len(mt)} ({100 * ok1:.0f}%) | "
            f"{e['rotation_deg'][0]:.3f} | {e['translation_deg'][0]:.2f} |")


def pairs_table():
    """Rows of the pairs table (yielded as they are measured)."""
    yield from ["### Feature front ends on pairs matched directly", "",
                "| pair (GT rotation) | features | initial matches (correct) | LMedS sigma px | final matches "
                "(correct) | rotation error deg | translation error deg |", "|---|---|---|---|---|---|---|"]
    for name, paths, src in PAIRS:
        for features in FEATURES:
            yield pair_row(name, paths, src, features)


SEQUENCES = [(_house(0, 1, 2), None, None), (_house(0, 2, 4, 6), None, None),
             (_house(0, 3, 6, 9), None, None), (_house(*range(10)), None, 3),
             (_temple(1, 2, 3), None, None), (_temple(1, 3, 5), None, None),
             (_temple(13, 16, 19), None, None), (_temple(1, 4, 7), None, None)]


def sequence_row(name, paths, src, keep, min_views, features: str) -> str:
    mot, K = truth_for_images(src, paths if keep is None else [paths[k] for k in keep])
    _, K = truth_for_images(src, paths)
    label = name + ("" if min_views is None else f", tracks of >= {min_views} views")
    try:
        res = track_images(paths, K, opt=TrackOptions(features=features), keep_views=keep,
                           min_views=min_views)
        est, kept = solve(Tracks(res.tracks.points, res.tracks.K, mot))
    except NecError as exc:
        return f"| {label} | {features} | - | failed: {_short(exc)} | | |"
    e = est.errors
    rot = " ".join(f"{v:.2f}" for v in e["rotation_deg"])
    return (f"| {label} | {features} | {int(kept.sum())} of {res.tracks.n} | {est.status} | {rot} | "
            f"{max(e['translation_deg']):.2f} |")


def sequences_table():
    """Rows of the sequences table (yielded as they are measured)."""
    yield from ["### Feature front ends on sequences (views matched directly)", "",
                "| sequence | features | tracks kept | status | rotation error per pair (deg) "
                "| max translation error (deg) |", "|---|---|---|---|---|---|"]
    for (name, paths, src), keep, mv in SEQUENCES:
        for features in FEATURES:
            yield sequence_row(name, paths, src, keep, mv, features)


PARTS = {"pairs": pairs_table, "sequences": sequences_table}


def main(argv=None) -> int:
    return run_parts(PARTS, __doc__.splitlines()[0], argv)


if __name__ == "__main__":
    sys.exit(main())
