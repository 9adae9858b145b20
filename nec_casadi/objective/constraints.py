"""The constraint set of (4.4) and its per-point reduction.

For m views the epipolar constraints between consecutive images and the
next-but-one, ordered as the multipliers in (4.8):
(1,2), (1,3), (2,3), (2,4), (3,4), ..., (m-2,m), (m-1,m): 2m-3 constraints.

Where a point's observability Grammian G (4.14) is singular (a point on the
line through camera centres, or every point under rectilinear motion, see
derivations/out/errata.md), a *reduced independent constraint set* is used for
that point: a 0/1 mask over the constraints, chosen greedily (consecutive pairs
first, then next-but-one pairs) so that the masked G stays invertible.  This is
the one rule, for complete tracks and tracks with gaps alike (:func:`select`);
a point keeps every constraint that is independent of the others, so it is left
out only when none is (both views of a pair at an epipole).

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


def visible_pairs(views) -> tuple[tuple[int, int], ...]:
    """(4.4) on the sub-sequence of visible views ``views`` (increasing), in global view numbers.

    These are the pairs of the first 2r-3 columns of a point's constraint mask.
    References: paper eq. 4.4.
    """
    return tuple((views[a], views[b]) for a, b in constraint_pairs(len(views)))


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
    """Which constraints each point uses, and why.

    ``mask`` (n, 2m-3): for a point seen in views v_0 < ... < v_{r-1} the first 2r-3
    entries refer to ``visible_pairs(views)``, the rest are 0 (complete tracks: the
    pairs of (4.4) in the order of (4.8)).
    """

    mask: np.ndarray  # (n, 2m-3) of 0.0 / 1.0
    rcond: np.ndarray  # (n,) reciprocal condition of the point's full G (0 when seen < 2 times)
    threshold: float
    unobservable: tuple[int, ...]  # points left out entirely (singular G, no independent subset)
    reduced: tuple[int, ...]  # points using a reduced constraint set
    degenerate_configuration: bool  # most points singular: rectilinear-like motion
    unseen: tuple[int, ...] = ()  # points seen in fewer than 2 views (no constraint)


def reduce_masks(G: np.ndarray, ref: np.ndarray, threshold: float, reduce: bool = True):
    """The one selection rule on the Grammians G (n, L, L) of points sharing one pattern.

    A point whose G, with column scales ``ref`` (:func:`column_scales`), has reciprocal
    condition below ``threshold`` is singular; it keeps a greedy maximal subset of its
    constraints (consecutive pairs first, then next-but-one) whose masked G stays
    above the threshold when ``reduce``, else none.  Returns (mask (n, L), rcond (n,)).
    References: paper eq. 4.14, Comment 1.
    """
    n, L = G.shape[0], G.shape[1]
    r = (L + 3) // 2
    mask = np.ones((n, L))
    rc = reciprocal_condition(G, ref) if n else np.zeros(0)
    pairs = constraint_pairs(r)
    order = [l for l, (j, k) in enumerate(pairs) if k == j + 1] + [l for l, (j, k) in enumerate(pairs) if k == j + 2]
    for i in np.nonzero(rc < threshold)[0]:
        keep = np.zeros(L)
        for l in order if reduce else ():
            trial = keep.copy()
            trial[l] = 1.0
            if _masked_rcond(G[i], trial, ref[i]) >= threshold:
                keep = trial
        mask[i] = keep
    return mask, rc


def select(x: np.ndarray, D: np.ndarray, motion, threshold: float = 1e-9, reduce: bool = True,
           visible: np.ndarray | None = None) -> ConstraintSelection:
    """Per-point constraint masks at ``motion`` (usually the initial one), for any visibility.

    Each point uses (4.4) over its visible views; a singular point (Comment 1) keeps
    a reduced independent set (:func:`reduce_masks`).  ``degenerate_configuration``
    when at least half the points are singular (rectilinear-like motion).
    Same rule as the C ``select_c``.  References: paper eq. 4.4, 4.14, Comment 1.
    """
    from nec_casadi.geometry import essential

    n, m, _ = x.shape
    vis = np.ones((n, m), bool) if visible is None else np.asarray(visible, bool)
    x = np.where(np.isfinite(x), x, 0.0)
    mask, rc = np.zeros((n, 2 * m - 3)), np.zeros(n)
    counts = vis.sum(axis=1)
    pats, inv = np.unique(vis, axis=0, return_inverse=True)
    inv = np.asarray(inv).ravel()
    for g, pat in enumerate(pats):
        views = [int(v) for v in np.nonzero(pat)[0]]
        if len(views) < 2:
            continue
        idx = np.nonzero(inv == g)[0]
        pairs = visible_pairs(views)
        E = [essential(*motion.pair(j, k)) for j, k in pairs]
        sub_pairs = constraint_pairs(len(views))
        xs, Ds = x[idx][:, views], D[views]
        _, G = grammians(xs, E, Ds, sub_pairs)
        gm, grc = reduce_masks(G, column_scales(xs, E, Ds, sub_pairs), threshold, reduce)
        mask[np.ix_(idx, range(len(pairs)))] = gm
        rc[idx] = grc
    return _selection(mask, rc, threshold, counts)


def select_constraints(
    x: np.ndarray, E: list[np.ndarray], D: np.ndarray, pairs, threshold: float = 1e-9, reduce: bool = True,
) -> ConstraintSelection:
    """:func:`select` for complete tracks with the essential matrices E of ``pairs`` given.

    The same rule (:func:`reduce_masks`); ``pairs`` are the pairs of (4.4) of the m views.
    References: paper eq. 4.14, Comment 1.
    """
    x = np.where(np.isfinite(x), x, 0.0)
    _, G = grammians(x, E, D, pairs)
    mask, rc = reduce_masks(G, column_scales(x, E, D, pairs), threshold, reduce)
    return _selection(mask, rc, threshold, np.full(x.shape[0], x.shape[1]))


def _selection(mask, rc, threshold, counts) -> ConstraintSelection:
    seen = counts >= 2
    singular = seen & (rc < threshold)
    used = mask.sum(axis=1) > 0
    unobs = tuple(int(i) for i in np.nonzero(singular & ~used)[0])
    reduced = tuple(int(i) for i in np.nonzero(singular & used)[0])
    degenerate = bool(np.any(seen) and np.sum(singular) >= 0.5 * np.sum(seen))
    unseen = tuple(int(i) for i in np.nonzero(~seen)[0])
    return ConstraintSelection(mask, rc, threshold, unobs, reduced, degenerate, unseen)


def _masked_rcond(G: np.ndarray, w: np.ndarray, ref: np.ndarray) -> float:
    idx = np.nonzero(w)[0]
    if idx.size == 0:
        return 0.0
    return float(reciprocal_condition(G[np.ix_(idx, idx)][None], ref[idx][None])[0])
