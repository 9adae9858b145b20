"""Correlation matching of corners (Section 7.1.2), vectorized with numpy.

Each corner gets its (2w+1) x (2w+1) window (w = 7), zero-mean and unit-norm,
so the normalized cross-correlation of all corner pairs is one matrix product.
A corner of image 2 is a candidate for a corner of image 1 when it lies in the
(2s+1) x (2s+1) search area (s = 100) and scores above 0.8; the best candidate
is chosen in each direction and only mutual best matches are kept.  The same
routine with an extra admissibility mask (within rho px of the epipolar lines)
is the re-matching of Section 7.1.4.

References: paper Section 7.1.2, 7.1.4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MatchOptions:
    window: int = 7  # w: the window is (2w+1) x (2w+1) = 15 x 15
    search: int = 100  # s: the search area is (2s+1) x (2s+1) = 201 x 201
    threshold: float = 0.8


@dataclass(frozen=True)
class Matches:
    """Index pairs into the two corner lists, with their correlation scores."""

    i1: np.ndarray
    i2: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return int(self.i1.size)

    def subset(self, keep: np.ndarray) -> Matches:
        return Matches(self.i1[keep], self.i2[keep], self.score[keep])


def descriptors(img: np.ndarray, corners: np.ndarray, w: int = 7) -> np.ndarray:
    """Zero-mean unit-norm windows (N, (2w+1)^2) around the corners (nearest pixel).

    Windows reaching outside the image are padded by edge replication.
    """
    pad = np.pad(img.astype(np.float64), w + 1, mode="edge")
    c = np.rint(corners).astype(int) + w + 1
    off = np.arange(-w, w + 1)
    rows = c[:, 1][:, None, None] + off[None, :, None]
    cols = c[:, 0][:, None, None] + off[None, None, :]
    P = pad[rows, cols].reshape(len(corners), -1)
    P = P - P.mean(axis=1, keepdims=True)
    nrm = np.linalg.norm(P, axis=1, keepdims=True)
    return P / np.where(nrm > 1e-9, nrm, np.inf)


def correlation(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """Normalized cross-correlation of every window pair, (N1, N2)."""
    return d1 @ d2.T


def search_area(p1: np.ndarray, p2: np.ndarray, s: int) -> np.ndarray:
    """(N1, N2) mask: corner 2 within the (2s+1) x (2s+1) area around corner 1."""
    du = np.abs(p1[:, None, 0] - p2[None, :, 0])
    dv = np.abs(p1[:, None, 1] - p2[None, :, 1])
    return (du <= s) & (dv <= s)


def mutual_best(score: np.ndarray, admissible: np.ndarray, threshold: float) -> Matches:
    """Matches that are each other's best admissible candidate with score > threshold."""
    S = np.where(admissible & (score > threshold), score, -np.inf)
    if S.size == 0:
        return Matches(np.zeros(0, int), np.zeros(0, int), np.zeros(0))
    best12 = np.argmax(S, axis=1)
    best21 = np.argmax(S, axis=0)
    i1 = np.arange(S.shape[0])
    ok = np.isfinite(S[i1, best12]) & (best21[best12] == i1)
    return Matches(i1[ok], best12[ok], S[i1[ok], best12[ok]])


def correlation_matches(d1, p1, d2, p2, opt: MatchOptions = MatchOptions(), admissible=None) -> Matches:
    """Section 7.1.2 (and 7.1.4 with ``admissible``): mutual best NCC matches."""
    mask = search_area(p1, p2, opt.search)
    if admissible is not None:
        mask &= admissible
    return mutual_best(correlation(d1, d2), mask, opt.threshold)
