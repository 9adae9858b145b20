"""Feature tracking through m images, the pipeline of Section 7.1.1-7.1.5.

Per image: features (the paper's Harris corners (7.1.1), or SIFT / ORB
keypoints: :mod:`nec_casadi.images.descriptors`), undistorted when the
calibration has a distortion model.  Per consecutive pair: matching (the
paper's correlation (7.1.2), or descriptors with the ratio test and a mutual
check), LMedS epipolar geometry (7.1.3), re-matching by the same matcher within
rho px of the epipolar lines (7.1.4).  Tracks are chains of pair matches through all frames; a chain that
agrees with each consecutive pair can still be slid along an epipolar line in
the next-but-one view, so each (j, j+2) pair of the chained tracks gets its own
LMedS fit and the tracks outside its inliers are rejected.  The mean distance
of the matches to their epipolar lines (7.1.5) is reported.  A consecutive pair
whose LMedS fit has a robust noise level above ``max_sigma`` px (beyond the 50%
breakdown point the median residual is that of wrong matches: measured 8-76 px
on such pairs, at most 1.8 px on pairs LMedS gets right) is an error naming the
pair, not a silently wrong geometry.

References: paper Section 7.1.1-7.1.5, eq. 7.1-7.3.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.images.descriptors import (
    DEFAULT_FEATURES,
    DescriptorOptions,
    Features,
    Matcher,
    make_matcher,
)
from nec_casadi.images.features import HarrisOptions, read_gray
from nec_casadi.images.matching import Matches, MatchOptions
from nec_casadi.images.robust_epipolar import (
    MAX_SIGMA,
    MSAC_AGREEMENT_DEG,
    MSAC_THRESHOLD_PX,
    EpipolarFit,
    epipolar_distances,
    lmeds_epipolar,
    msac_epipolar,
    rotation_disagreement_deg,
)

ROBUST = ("auto", "lmeds", "msac")


@dataclass(frozen=True)
class TrackOptions:
    harris: HarrisOptions = field(default_factory=HarrisOptions)
    match: MatchOptions = field(default_factory=MatchOptions)
    subsets: int = 1000  # S of (7.2)
    rho: float = 2.0  # re-matching band around the epipolar lines (px), 7.1.4
    skip_check: bool = True  # reject tracks by the (j, j+2) epipolar fit
    seed: int = 0
    hypotheses: str | None = None  # LMedS hypotheses (robust_epipolar); None: the front end's default
    max_sigma: float = MAX_SIGMA  # px: a pair whose LMedS fit is noisier is unreliable
    features: str = DEFAULT_FEATURES  # harris (the paper's correlation), sift or orb
    descriptor: DescriptorOptions = field(default_factory=DescriptorOptions)
    robust: str = "auto"  # lmeds; msac; auto: lmeds, and msac for descriptors where lmeds is unreliable

    def __post_init__(self) -> None:
        if self.robust not in ROBUST:
            raise InputError(f"robust fit must be one of {', '.join(ROBUST)}, got {self.robust!r}")

    def matcher(self) -> Matcher:
        return make_matcher(self.features, self.harris, self.match, self.descriptor)

    def lmeds_hypotheses(self) -> str:
        """The LMedS hypotheses: as given, else "linear" for harris and "five_point" for descriptors.

        Descriptor matches concentrate on the dominant plane of a scene (house 0-2:
        67% of the SIFT matches on one homography, 41% of the correlation matches);
        8-point hypotheses of coplanar subsets then fit the plane and can win the
        LMedS with a wrong geometry, while the calibrated 5-point problem is not
        degenerate on a plane (docs/real_images.md, "Feature front ends").
        """
        if self.hypotheses is not None:
            return self.hypotheses
        return "linear" if self.features == "harris" else "five_point"


@dataclass(frozen=True)
class TrackingResult:
    tracks: Tracks
    corners: tuple[np.ndarray, ...]  # undistorted feature positions per image
    pair_matches: tuple[Matches, ...]  # final matches per consecutive pair
    summary: dict
    status: str


def undistort(points: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Pixel positions of the distortion-free camera with the same K."""
    if dist is None or not np.any(np.asarray(dist)):
        return points.copy()
    pts = np.asarray(points, np.float64).reshape(-1, 1, 2)
    out = cv2.undistortPoints(pts, K, np.asarray(dist, np.float64), P=K)
    return out.reshape(-1, 2)


def load_images(paths) -> list[np.ndarray]:
    """Grey images, all of one size; InputError naming the first image that differs."""
    imgs = [read_gray(p) for p in paths]
    for p, im in zip(paths, imgs):
        if im.shape != imgs[0].shape:
            raise InputError(
                f"image {p} is {im.shape[1]}x{im.shape[0]}, but {paths[0]} is {imgs[0].shape[1]}x{imgs[0].shape[0]}"
            )
    return imgs


def _front_end(opt: TrackOptions) -> str:
    """How the matches of ``opt`` are made, for messages."""
    if opt.features == "harris":
        w = 2 * opt.match.window + 1
        return f"{w}x{w} correlation"
    return f"{opt.features.upper()} matching"


def _robust_fit(u1, u2, K1, K2, opt: TrackOptions, seed: int, pair: str) -> EpipolarFit:
    """LMedS (7.2); MSAC on 5-point hypotheses with ``robust="msac"``, or with "auto" when a
    descriptor front end's LMedS fit is above ``max_sigma`` (fewer than half the matches right)."""
    if opt.robust == "lmeds" or (opt.robust == "auto" and opt.features == "harris"):
        return lmeds_epipolar(u1, u2, K1, K2, opt.subsets, seed, pair, hypotheses=opt.lmeds_hypotheses())
    if opt.robust == "auto":
        fit = lmeds_epipolar(u1, u2, K1, K2, opt.subsets, seed, pair, hypotheses=opt.lmeds_hypotheses())
        if fit.sigma <= opt.max_sigma:
            return fit
    return _agreed_msac(u1, u2, K1, K2, opt, seed, pair)


def _agreed_msac(u1, u2, K1, K2, opt: TrackOptions, seed: int, pair: str) -> EpipolarFit:
    """MSAC from two seeds; InputError when their rotations differ (the matches do not fix the motion)."""
    fit = msac_epipolar(u1, u2, K1, K2, opt.subsets, seed, pair)
    other = msac_epipolar(u1, u2, K1, K2, opt.subsets, seed + 7919, pair)
    gap = rotation_disagreement_deg(fit, other, u1, u2, K1, K2)
    if not gap <= MSAC_AGREEMENT_DEG:
        raise InputError(
            f"ambiguous epipolar geometry between {pair}: two MSAC fits of the {len(u1)} matches "
            f"({int(fit.inliers.sum())} and {int(other.inliers.sum())} inliers within "
            f"{MSAC_THRESHOLD_PX:g} px) differ by {gap:.1f} deg in rotation (limit "
            f"{MSAC_AGREEMENT_DEG:g}), so the right matches are too few to fix the motion; use views "
            f"closer together")
    return fit


def _pair(j, feats: list[Features], und, K, opt: TrackOptions, matcher: Matcher, names):
    """Initial matches, LMedS, epipolar re-matching for images j, j+1."""
    k = j + 1
    pair = f"{names[j]} and {names[k]}"
    m0 = matcher.match(feats[j], feats[k])
    fit = _robust_fit(und[j][m0.i1], und[k][m0.i2], K[j], K[k], opt, opt.seed + j, pair)
    if not fit.sigma <= opt.max_sigma:
        raise InputError(
            f"unreliable epipolar geometry between {pair}: the LMedS fit has a robust noise level of "
            f"{fit.sigma:.1f} px (limit {opt.max_sigma:g} px, --max-sigma) with {len(m0)} initial "
            f"matches, so most of them are wrong (the views are probably too far apart for "
            f"{_front_end(opt)}); use views closer together, e.g. track through intermediate images "
            f"and choose views with --keep" + ("" if opt.features != "harris" else ", or --features sift"))
    h1 = np.c_[und[j], np.ones(len(und[j]))]
    h2 = np.c_[und[k], np.ones(len(und[k]))]
    l2 = h1 @ fit.F.T  # epipolar lines in image k of every corner of j
    l1 = h2 @ fit.F  # lines in image j of every corner of k
    num = np.abs(l2 @ h2.T)
    dist2 = num / np.hypot(l2[:, 0], l2[:, 1])[:, None]
    dist1 = num / np.hypot(l1[:, 0], l1[:, 1])[None, :]
    band = (dist2 <= opt.rho) & (dist1 <= opt.rho)
    m1 = matcher.match(feats[j], feats[k], admissible=band)
    if len(m1) < 8:
        raise InputError(f"too few matches near the epipolar lines between {pair}: {len(m1)}")
    return m0, fit, m1


def track_images(paths, K, dist=None, opt: TrackOptions = TrackOptions(), keep_views=None,
                 min_views: int | None = None) -> TrackingResult:
    """Tracks in undistorted pixels with K; complete tracks unless ``min_views`` is given.

    ``min_views``: keep tracks seen in at least that many consecutive images
    (null elsewhere), for the missing-observation solver.
    ``keep_views``: indices of the images to output (default all).  Tracking
    through the intermediate images of a sequence and keeping every other one
    gives wider baselines than matching the wide pairs directly (correlation
    windows do not survive large rotations).  K is one 3x3 or one per image.
    """
    paths = [Path(p) for p in paths]
    if len(paths) < 2:
        raise InputError("tracking needs at least 2 images")
    m = len(paths)
    K = np.asarray(K, float)
    K = np.repeat(K[None], m, axis=0) if K.shape == (3, 3) else K
    if K.shape != (m, 3, 3):
        raise InputError(f"K must be 3x3 or one 3x3 per image ({m})")
    names = [p.name for p in paths]
    imgs = load_images(paths)
    matcher = opt.matcher()
    feats = [matcher.detect(im, str(p)) for im, p in zip(imgs, paths)]
    raw = [f.points for f in feats]
    und = [undistort(c, K[j], dist) for j, c in enumerate(raw)]
    pairs = [_pair(j, feats, und, K, opt, matcher, names) for j in range(m - 1)]
    need = m if min_views is None else int(min_views)
    if not 2 <= need <= m:
        raise InputError(f"--min-views must be between 2 and {m}")
    chain = _chain([p[2] for p in pairs], [len(c) for c in raw], need)
    if chain.shape[0] == 0:
        raise InputError(f"no corner could be tracked through {need} consecutive images of {m}")
    rejected = np.zeros(chain.shape[0], bool)
    if opt.skip_check and m >= 3:
        for j in range(m - 2):
            both = (chain[:, j] >= 0) & (chain[:, j + 2] >= 0)
            if both.sum() < 12:
                continue
            u1, u2 = und[j][chain[both, j]], und[j + 2][chain[both, j + 2]]
            fit = _robust_fit(u1, u2, K[j], K[j + 2], opt, opt.seed + 100 + j, f"{names[j]} and {names[j + 2]}")
            rejected[np.nonzero(both)[0][~fit.inliers]] = True
    keep = chain[~rejected]
    pts = np.full((keep.shape[0], m, 2), np.nan)
    for j in range(m):
        seen = keep[:, j] >= 0
        pts[seen, j] = und[j][keep[seen, j]]
    mean_d = _mean_epipolar_distance(pts, [p[1] for p in pairs])
    sel = list(range(m)) if keep_views is None else [int(v) for v in keep_views]
    if len(sel) < 2 or any(not 0 <= v < m for v in sel) or sel != sorted(set(sel)):
        raise InputError(f"views to keep must be at least 2 increasing indices in 0..{m - 1}")
    summary = {
        "images": names,
        "image_size": [int(imgs[0].shape[1]), int(imgs[0].shape[0])],
        "features": opt.features,
        "lmeds_hypotheses": opt.lmeds_hypotheses(),
        "robust": opt.robust,
        "corners": [int(len(c)) for c in raw],
        "initial_matches": [len(p[0]) for p in pairs],
        "lmeds_inliers": [int(p[1].inliers.sum()) for p in pairs],
        "matches": [len(p[2]) for p in pairs],
        "lmeds_sigma_px": [round(float(p[1].sigma), 3) for p in pairs],
        "chained_tracks": int(chain.shape[0]),
        "rejected_next_but_one": int(rejected.sum()),
        "tracks": int(keep.shape[0]),
        "mean_epipolar_distance_px": mean_d,
        "undistorted": bool(dist is not None and np.any(np.asarray(dist))),
        "views_kept": [names[v] for v in sel],
    }
    out = pts[:, sel]
    out = out[np.sum(np.isfinite(out[:, :, 0]), axis=1) >= (len(sel) if min_views is None else 2)]
    summary["tracks"] = int(out.shape[0])
    summary["observations"] = int(np.isfinite(out[:, :, 0]).sum())
    status = "ok" if out.shape[0] >= 8 else "too_few_tracks"
    return TrackingResult(Tracks(out, K[sel]), tuple(und), tuple(p[2] for p in pairs), summary, status)


def _chain(matches: list[Matches], sizes: list[int], min_views: int) -> np.ndarray:
    """Tracks (N, m) of corner indices, -1 where absent: maximal runs of consecutive matches.

    With mutual best matches each corner has at most one successor and one
    predecessor, so the runs are disjoint.  Runs shorter than ``min_views`` are dropped.
    """
    m = len(sizes)
    nxt = []
    has_prev = [np.zeros(n, bool) for n in sizes]
    for j, mt in enumerate(matches):
        f = np.full(sizes[j], -1)
        f[mt.i1] = mt.i2
        nxt.append(f)
        has_prev[j + 1][mt.i2] = True
    rows = []
    for j in range(m - 1):
        start = np.nonzero(~has_prev[j] & (nxt[j] >= 0))[0]
        tr = np.full((start.size, m), -1)
        tr[:, j] = start
        live, cur = np.arange(start.size), start
        for k in range(j, m - 1):
            step = nxt[k][cur]
            live, cur = live[step >= 0], step[step >= 0]
            if cur.size == 0:
                break
            tr[live, k + 1] = cur
        rows.append(tr)
    chain = np.concatenate(rows) if rows else np.zeros((0, m), int)
    return chain[np.sum(chain >= 0, axis=1) >= min_views]


def _mean_epipolar_distance(pts: np.ndarray, fits: list[EpipolarFit]) -> float:
    """Average distance (7.3) of the tracked points to their epipolar lines over the pairs (px)."""
    if pts.shape[0] == 0:
        return float("nan")
    ds = []
    for j, fit in enumerate(fits):
        both = np.isfinite(pts[:, j, 0]) & np.isfinite(pts[:, j + 1, 0])
        d2, d1 = epipolar_distances(fit.F, pts[both, j], pts[both, j + 1])
        ds.append(np.r_[d2, d1])
    return float(np.mean(np.concatenate(ds)))
