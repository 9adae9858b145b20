"""Feature front ends for the tracker: the paper's Harris + correlation, SIFT, ORB.

A :class:`Matcher` detects features in one image (:meth:`Matcher.detect`,
positions in raw pixels and one descriptor row each) and matches two feature
sets (:meth:`Matcher.match`), optionally restricted to an admissible mask (the
band around the epipolar lines of the re-matching step, Section 7.1.4).  The
tracker (:mod:`nec_casadi.images.tracking`) runs the same LMedS fit, re-matching,
chaining and checks whatever the matcher.

* ``harris``: Harris corners (7.1) and 15x15 normalized cross-correlation within
  a 201x201 search area, mutual best above 0.8 (Section 7.1.2), the paper's.
* ``sift`` / ``orb``: OpenCV's SIFT (``cv2.SIFT_create``, L2 distance) or ORB
  (``cv2.ORB_create``, Hamming distance) keypoints and descriptors, matched over
  the whole image with Lowe's ratio test (best distance below ``ratio`` times the
  second best, in both directions) and a mutual (cross) check.  Keypoints at the
  same position (SIFT repeats a keypoint for each orientation peak) are reduced
  to the strongest, so a position is matched at most once.
* ``asift``: affine-simulated SIFT (``cv2.AffineFeature_create`` around
  ``cv2.SIFT_create``: SIFT on the image warped by a set of tilts and
  rotations, positions mapped back), for large viewpoint changes.  The pooled
  keypoints repeat one scene point at slightly different positions (one per
  simulated view), so the ratio test takes its second-best distance among the
  keypoints more than ``distinct_px`` from the best one (else the near-copies
  of the right match reject it).

``Matches.score`` is the correlation (harris) or 1 - the distance ratio
(descriptors): higher is better in both.

References: paper Section 7.1.1, 7.1.2, 7.1.4, eq. 7.1; Lowe, IJCV 2004 (ratio test).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from nec_casadi.errors import InputError
from nec_casadi.images.features import HarrisOptions, harris_corners
from nec_casadi.images.matching import Matches, MatchOptions, correlation_matches, descriptors

FEATURES = ("harris", "sift", "orb", "asift")
DEFAULT_FEATURES = "harris"  # by measurement: docs/real_images.md, "Feature front ends"


@dataclass(frozen=True)
class DescriptorOptions:
    ratio: float = 0.8  # Lowe's ratio test: best distance < ratio * second best
    max_features: int = 4000  # keypoints per image (strongest first)
    cross_check: bool = True  # keep only mutual nearest neighbours
    asift_max_features: int = 12000  # asift: keypoints per image pooled over the simulated views
    distinct_px: float = 6.0  # asift: the second best of the ratio test is this far from the best


@dataclass(frozen=True)
class Features:
    """Feature positions (N, 2) in raw pixels (u, v) and their descriptors (N, D)."""

    points: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return int(self.points.shape[0])


class Matcher(Protocol):
    """Detection and matching of one feature front end."""

    name: str

    def detect(self, img: np.ndarray, name: str = "image") -> Features: ...

    def match(self, f1: Features, f2: Features, admissible: np.ndarray | None = None) -> Matches: ...


@dataclass(frozen=True)
class CorrelationMatcher:
    """The paper's front end: Harris corners, mutual best NCC in a search area (7.1.1-7.1.2)."""

    harris: HarrisOptions = field(default_factory=HarrisOptions)
    options: MatchOptions = field(default_factory=MatchOptions)
    name: str = "harris"

    def detect(self, img: np.ndarray, name: str = "image") -> Features:
        c = harris_corners(img, self.harris, name)
        return Features(c, descriptors(img, c, self.options.window))

    def match(self, f1: Features, f2: Features, admissible: np.ndarray | None = None) -> Matches:
        return correlation_matches(f1.descriptors, f1.points, f2.descriptors, f2.points, self.options,
                                   admissible)


@dataclass(frozen=True)
class DescriptorMatcher:
    """SIFT or ORB keypoints, ratio test and mutual check over the whole image."""

    name: str = "sift"
    options: DescriptorOptions = field(default_factory=DescriptorOptions)

    def __post_init__(self) -> None:
        if self.name not in ("sift", "orb", "asift"):
            raise InputError(f"descriptor features must be sift, orb or asift, got {self.name!r}")

    def detect(self, img: np.ndarray, name: str = "image") -> Features:
        img8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        n = self.options.max_features
        det = _detector(self.name, n)
        kp, desc = det.detectAndCompute(img8, None)
        if not kp or desc is None:
            raise InputError(f"no {self.name.upper()} keypoints found in {name}")
        pts = np.array([k.pt for k in kp], float)
        response = np.array([k.response for k in kp], float)
        keep = unique_positions(pts, response)
        if self.name == "asift":  # pooled over the simulated views: the strongest of the image
            top = np.argsort(-response[keep], kind="stable")[:self.options.asift_max_features]
            keep = np.sort(keep[top])
        return Features(pts[keep], desc[keep])

    def match(self, f1: Features, f2: Features, admissible: np.ndarray | None = None) -> Matches:
        dist = hamming_distances(f1.descriptors, f2.descriptors) if self.name == "orb" else \
            l2_distances(f1.descriptors, f2.descriptors)
        if self.name != "asift":
            return ratio_matches(dist, admissible, self.options.ratio, self.options.cross_check)
        return ratio_matches(dist, admissible, self.options.ratio, self.options.cross_check,
                             (f1.points, f2.points, self.options.distinct_px))


def _detector(name: str, n: int):
    """The OpenCV detector of ``name`` (at most ``n`` keypoints per (simulated) view)."""
    if name == "sift":
        return cv2.SIFT_create(nfeatures=n)
    if name == "orb":
        return cv2.ORB_create(nfeatures=n)
    if not hasattr(cv2, "AffineFeature_create"):
        raise InputError(f"--features asift needs OpenCV >= 4.5 (cv2.AffineFeature_create); this is {cv2.__version__}")
    return cv2.AffineFeature_create(cv2.SIFT_create(nfeatures=n))


def unique_positions(pts: np.ndarray, response: np.ndarray, tol: float = 0.5) -> np.ndarray:
    """Indices of the strongest keypoint of each position (positions within ``tol`` px on a grid)."""
    order = np.argsort(-response, kind="stable")
    key = np.rint(pts[order] / tol).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return np.sort(order[first])


def l2_distances(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Euclidean distances of every descriptor pair, (N1, N2), float32."""
    a, b = d1.astype(np.float32), d2.astype(np.float32)
    sq = np.sum(a * a, axis=1)[:, None] + np.sum(b * b, axis=1)[None, :] - 2.0 * (a @ b.T)
    return np.sqrt(np.maximum(sq, 0.0))


def hamming_distances(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Hamming distances of every pair of binary (uint8-packed) descriptors, (N1, N2), float32."""
    a = np.unpackbits(d1.astype(np.uint8), axis=1).astype(np.float32)
    b = np.unpackbits(d2.astype(np.uint8), axis=1).astype(np.float32)
    return a.sum(axis=1)[:, None] + b.sum(axis=1)[None, :] - 2.0 * (a @ b.T)


def _ratio_best(D: np.ndarray, ratio: float, cols: np.ndarray | None = None,
                distinct_px: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: the nearest column, whether it passes the ratio test, the distance ratio.

    With ``cols`` (the column positions, (N2, 2)) the second best is the nearest
    column more than ``distinct_px`` from the best column's position.
    """
    best = np.argmin(D, axis=1)
    rows = np.arange(D.shape[0])
    d1 = D[rows, best]
    if cols is not None:
        d2 = np.empty(D.shape[0], D.dtype)
        for r in range(0, D.shape[0], 512):  # in blocks of rows: (512, N2) at a time
            b = best[r:r + 512]
            far = np.sum((cols[None, :, :] - cols[b][:, None, :]) ** 2, axis=2) > distinct_px**2
            d2[r:r + 512] = np.where(far, D[r:r + 512], np.inf).min(axis=1)
    elif D.shape[1] >= 2:
        d2 = np.partition(D, 1, axis=1)[:, 1]
    else:
        d2 = np.full(D.shape[0], np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(d2 > 0, d1 / d2, 1.0)  # 0 when there is no second candidate
    ok = np.isfinite(d1) & (d1 < ratio * d2)
    return best, ok, r


def ratio_matches(dist: np.ndarray, admissible: np.ndarray | None, ratio: float,
                  cross_check: bool = True, positions: tuple | None = None) -> Matches:
    """Matches passing Lowe's ratio test among the admissible candidates, mutual when ``cross_check``.

    The ratio test is applied in both directions (image 1 to 2 and 2 to 1), so
    the result does not depend on the order of the images.  ``positions``
    (points1, points2, distinct_px): the second best is taken among the
    candidates more than distinct_px from the best one (asift).
    """
    if dist.shape[0] == 0 or dist.shape[1] == 0:
        return Matches(np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    D = dist if admissible is None else np.where(admissible, dist, np.inf)
    p1, p2, rad = positions if positions is not None else (None, None, 0.0)
    b12, ok12, r12 = _ratio_best(D, ratio, p2, rad)
    i1 = np.arange(D.shape[0])
    if cross_check:
        b21, ok21, _ = _ratio_best(D.T, ratio, p1, rad)
        ok = ok12 & ok21[b12] & (b21[b12] == i1)
    else:
        ok = ok12
    return Matches(i1[ok], b12[ok], 1.0 - r12[ok])


def make_matcher(features: str, harris: HarrisOptions | None = None, match: MatchOptions | None = None,
                 descriptor: DescriptorOptions | None = None) -> Matcher:
    """The matcher for ``features`` (one of :data:`FEATURES`); InputError naming the choices otherwise."""
    if features == "harris":
        return CorrelationMatcher(harris or HarrisOptions(), match or MatchOptions())
    if features in ("sift", "orb", "asift"):
        return DescriptorMatcher(features, descriptor or DescriptorOptions())
    raise InputError(f"--features must be one of {', '.join(FEATURES)}, got {features!r}")
