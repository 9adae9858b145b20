"""The constraint set of (4.4) and its per-point reduction.

For m views the epipolar constraints between consecutive images and the
next-but-one, ordered as the multipliers in (4.8):
(1,2), (1,3), (2,3), (2,4), (3,4), ..., (m-2,m), (m-1,m): 2m-3 constraints.

Where a point's observability Grammian G (4.14) is singular (a point on the
line through camera centres, or every point under rectilinear motion, see
derivations/out/errata.md), a *reduced independent constraint set* is used for
that point: a 0/1 mask over the constraints, chosen greedily (consecutive pairs
first, then next-but-one pairs) so that the masked G stays invertible.

References: paper eq. 4.4, 4.8, 4.14, Comment 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def constraint_pairs(m: int) -> list[tuple[int, int]]:
    """0-based view pairs (j, k) of (4.4) in the order of (4.8)."""
    out = []
    for j in range(m - 1):
        out.append((j, j + 1))
        if j + 2 < m:
            out.append((j, j + 2))
    return out


def grammians(x: np.ndarray, E: list[np.ndarray], D: np.ndarray, pairs) -> tuple[np.ndarray, np.ndarray]:
    """Per-point b = (E.X)^T x and G = (E.X)^T D (E.X) for all points, numpy.

    x: (n, m, 3) calibrated points; E: list of E_jk per pair; D: (m, 3, 3).
    Returns b (n, L) and G (n, L, L).  References: paper eq. 4.10-4.14.
    """
    n, m, _ = x.shape
    L = len(pairs)
    A = np.zeros((n, m, 3, L))
    for l, (j, k) in enumerate(pairs):
        A[:, j, :, l] += x[:, k] @ E[l].T
        A[:, k, :, l] += x[:, j] @ E[l]
    b = np.einsum("ija,ijal->il", x, A)
    G = np.einsum("ijal,jab,ijbk->ilk", A, D, A)
    return b, G


def column_scales(x: np.ndarray, E: list[np.ndarray], D: np.ndarray, pairs) -> np.ndarray:
    """Reference size of each diagonal entry of G: |E_l|^2 |x_j|^2 |x_k|^2 (tr D_j + tr D_k) / 2.

    A column of E.X whose G entry is negligible against it vanishes (a point at an
    epipole: E x = 0), which the diagonal scaling of :func:`reciprocal_condition` would hide.
    """
    nx = np.sum(x**2, axis=2)  # (n, m)
    out = np.zeros((x.shape[0], len(pairs)))
    for l, (j, k) in enumerate(pairs):
        trD = 0.5 * (np.trace(D[j]) + np.trace(D[k]))
        out[:, l] = np.sum(E[l] ** 2) * nx[:, j] * nx[:, k] * trD
    return out


def reciprocal_condition(G: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """lambda_min / lambda_max of the diagonally scaled G, per point.

    0 if a column vanishes: absolutely, or below 1e-14 of its reference size ``ref``.
    """
    diag = np.clip(np.einsum("ill->il", G), 0.0, None)
    d = np.sqrt(diag)
    tiny = d <= 1e-300
    if ref is not None:
        tiny |= diag <= 1e-14 * ref
    dd = np.where(tiny, 1.0, d)
    C = G / dd[:, :, None] / dd[:, None, :]
    ev = np.linalg.eigvalsh(C)
    rc = np.clip(ev[:, 0], 0.0, None) / np.maximum(ev[:, -1], 1e-300)
    rc[np.any(tiny, axis=1)] = 0.0
    return rc


@dataclass(frozen=True)
class ConstraintSelection:
    """Which constraints each point uses, and why."""

    mask: np.ndarray  # (n, L) of 0.0 / 1.0
    rcond: np.ndarray  # (n,) reciprocal condition of the full G
    threshold: float
    unobservable: tuple[int, ...]  # points left out entirely
    reduced: tuple[int, ...]  # points using a reduced constraint set
    degenerate_configuration: bool  # most points singular: rectilinear-like motion


def select_constraints(
    x: np.ndarray, E: list[np.ndarray], D: np.ndarray, pairs, threshold: float = 1e-9,
    visible: np.ndarray | None = None,
) -> ConstraintSelection:
    """Choose per-point constraint masks at a motion (usually the initial one).

    A point whose full Grammian has reciprocal condition below ``threshold`` is
    singular.  When fewer than half the points are singular, the singular ones
    are left out (they carry no information on the motion, Comment 1).  When at
    least half are, the configuration is degenerate (rectilinear-like) and each
    point keeps a greedy maximal independent subset of its constraints.
    References: paper eq. 4.14, Comment 1.
    """
    n = x.shape[0]
    L = len(pairs)
    mask = np.ones((n, L))
    if visible is not None:
        for l, (j, k) in enumerate(pairs):
            mask[:, l] = (visible[:, j] & visible[:, k]).astype(float)
        x = np.where(np.isfinite(x), x, 0.0)
    b, G = grammians(x, E, D, pairs)
    ref = column_scales(x, E, D, pairs)
    full = np.all(mask == 1.0, axis=1)
    rc = np.zeros(n)
    if np.any(full):  # one batched eigvalsh for the points seen in every view
        rc[full] = reciprocal_condition(G[full], ref[full])
    for i in np.nonzero(~full)[0]:
        rc[i] = _masked_rcond(G[i], mask[i], ref[i])
    singular = rc < threshold
    degenerate = bool(n > 0 and np.mean(singular) >= 0.5)
    unobs, reduced = [], []
    order = [l for l, (j, k) in enumerate(pairs) if k == j + 1] + [
        l for l, (j, k) in enumerate(pairs) if k == j + 2
    ]
    for i in np.nonzero(singular)[0]:
        if not degenerate:
            mask[i] = 0.0
            unobs.append(int(i))
            continue
        keep = np.zeros(L)
        for l in order:
            if mask[i, l] == 0.0:
                continue
            trial = keep.copy()
            trial[l] = 1.0
            if _masked_rcond(G[i], trial, ref[i]) >= threshold:
                keep = trial
        if keep.sum() == 0:
            unobs.append(int(i))
        else:
            reduced.append(int(i))
        mask[i] = keep
    return ConstraintSelection(mask, rc, threshold, tuple(unobs), tuple(reduced), degenerate)


def _masked_rcond(G: np.ndarray, w: np.ndarray, ref: np.ndarray) -> float:
    idx = np.nonzero(w)[0]
    if idx.size == 0:
        return 0.0
    return float(reciprocal_condition(G[np.ix_(idx, idx)][None], ref[idx][None])[0])
