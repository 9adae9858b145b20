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

"Singular" is judged against the noise (:func:`gradient_snr`): the
columns of E.X are the gradients of the constraints in x, measured with the
noisy x and the estimated motion.  Noise of covariance sigma^2 D moves gradient
l by sigma^2 u_l in squared size (u_l = 2 tr(D_j E_l D_k E_l^T),
:func:`gradient_noise`); a motion covariance (8 sigma^2 H^-1 at an estimate)
adds the uncertainty of the epipoles (:func:`motion_gradient_noise`).  (Both live in
:mod:`nec_casadi.objective.epipolar_noise`.)  A
constraint with G_ll below ``noise_k``^2 times that (3^2: within three standard
deviations of its own noise, :func:`gradient_snr`) is not informative: the point
is singular and that constraint is dropped.  sigma is estimated from the
residuals at the same motion (:func:`noise_level`).  The reciprocal condition
``threshold`` stays for dependent constraints (a point in the plane of three
camera centres, rectilinear motion), where reducing by the noise rule loses
accuracy (Simulation 3).  When the noise rule flags most points the
configuration is degenerate (pure rotation) and the per-point rule is not applied.
See derivations/noise_grammian.py.

References: paper eq. 4.4, 4.8, 4.14, Comment 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.objective.epipolar_noise import (
    NOISE_K,
    configuration_noise,
    essential_derivatives,
    gradient_noise,
    gradient_snr,
    motion_gradient_noise,
    noise_level,
    residual_levels,
)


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
    Returns b (n, L) and G (n, L, L).  Column l of E.X is E_l x_k in view j and E_l^T x_j
    in view k (zero elsewhere), so G_lk sums a_l,v^T D_v a_k,v over the views v the two
    constraints share (at most 4 constraints per view): linear time in m.
    References: paper eq. 4.10-4.14.
    """
    n = x.shape[0]
    L = len(pairs)
    cols: dict[int, list] = {}  # view -> [(l, a_l,v (n, 3))]
    for l, (j, k) in enumerate(pairs):
        cols.setdefault(j, []).append((l, x[:, k] @ E[l].T))
        cols.setdefault(k, []).append((l, x[:, j] @ E[l]))
    b = np.zeros((n, L))
    G = np.zeros((n, L, L))
    for v, cv in cols.items():
        for l, a in cv:
            b[:, l] += np.einsum("ia,ia->i", x[:, v], a)
            Da = a @ D[v]  # D symmetric
            for k, c in cv:
                G[:, l, k] += np.einsum("ia,ia->i", Da, c)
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
    if G.shape[0] == 0:
        return np.zeros(0)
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
    snr: np.ndarray | None = None  # (n,) min_l G_ll / (sigma^2 u_l) (inf when the noise rule is off)
    sigma: float = float("nan")  # noise level of the rule (units of the metric D)
    noise_k: float = 0.0  # the rule: singular when snr < noise_k^2 (0: absolute rule only)
    noise_kept: tuple[int, ...] = ()  # flagged by the noise rule alone, all constraints kept (solvers.corrected)


def reduce_masks(G: np.ndarray, ref: np.ndarray, threshold: float, reduce: bool = True,
                 per: np.ndarray | None = None, noise_k: float = 0.0, rc: np.ndarray | None = None):
    """The one selection rule on the Grammians G (n, L, L) of points sharing one pattern.

    A point is singular when its G, with column scales ``ref`` (:func:`column_scales`), has
    reciprocal condition below ``threshold`` (``rc``: :func:`reciprocal_condition`, computed
    when not given), or (``noise_k`` > 0) when the gradient of one of its constraints is within
    noise_k standard deviations of its own noise (``per`` (n, L): :func:`gradient_snr` with
    sigma^2 u, plus the epipoles' part, below noise_k^2; None: the noise part is off, as with
    sigma = 0, noise-free data).  It keeps a greedy maximal subset of its informative
    constraints (consecutive pairs first, then next-but-one) whose masked G stays above
    ``threshold`` when ``reduce``, else none; the greedy pass runs over all singular points
    at once (:func:`masked_rcond`).  Returns (mask (n, L), rcond (n,), snr (n,)).
    References: paper eq. 4.14, Comment 1.
    """
    n, L = G.shape[0], G.shape[1]
    r = (L + 3) // 2
    mask = np.ones((n, L))
    if rc is None:
        rc = reciprocal_condition(G, ref) if n else np.zeros(0)
    if per is None or noise_k <= 0:
        per = np.full((n, L), np.inf)
    informative = per >= noise_k**2
    snr = np.min(per, axis=1) if L else np.full(n, np.inf)
    pairs = constraint_pairs(r)
    order = [l for l, (j, k) in enumerate(pairs) if k == j + 1] + [l for l, (j, k) in enumerate(pairs) if k == j + 2]
    singular = np.nonzero((rc < threshold) | ~np.all(informative, axis=1))[0]
    if singular.size == 0:
        return mask, rc, snr
    keep = np.zeros((singular.size, L))
    Gs, refs, inf_s = G[singular], ref[singular], informative[singular]
    for l in order if reduce else ():
        rows = np.nonzero(inf_s[:, l])[0]
        if rows.size == 0:
            continue
        trial = keep[rows]
        trial[:, l] = 1.0
        ok = masked_rcond(Gs[rows], trial, refs[rows]) >= threshold
        keep[rows[ok], l] = 1.0
    mask[singular] = keep
    return mask, rc, snr


def select(x: np.ndarray, D: np.ndarray, motion, threshold: float = 1e-9, reduce: bool = True,
           visible: np.ndarray | None = None, noise_k: float = NOISE_K,
           sigma: float | None = None, covariance: np.ndarray | None = None,
           backend: str = "python") -> ConstraintSelection:
    """Per-point constraint masks at ``motion`` (usually the initial one), for any visibility.

    Each point uses (4.4) over its visible views; a singular point (Comment 1: the
    reciprocal condition below ``threshold``, or its weakest gradient combination within
    ``noise_k`` standard deviations of its noise, sigma estimated at ``motion`` unless
    given; with ``covariance`` (of ``motion``, tangent basis) the noise of the gradients
    includes the epipoles' uncertainty, :func:`motion_gradient_noise`) keeps a reduced
    independent set (:func:`reduce_masks`).
    ``degenerate_configuration`` when at least half the points are singular
    (rectilinear-like motion).  ``backend="c"``: the same rule run by the generated C
    (``nec_select_noise``, its mirror; tests/objective/test_constraints_fast.py compares them).
    References: paper eq. 4.4, 4.14, Comment 1.
    """
    from nec_casadi.geometry import essential

    n, m, _ = x.shape
    x = np.where(np.isfinite(x), x, 0.0)
    group = None
    if visible is None or np.all(visible):  # one pattern: every view
        visible, counts, patterns = None, np.full(n, m), [(np.arange(n), list(range(m)))]
    else:
        vis = np.asarray(visible, bool)
        counts = vis.sum(axis=1)
        pats, group = np.unique(vis, axis=0, return_inverse=True)
        group = np.asarray(group).ravel()
        patterns = [(np.nonzero(group == g)[0], [int(v) for v in np.nonzero(pat)[0]]) for g, pat in enumerate(pats)]
    with_cov = covariance is not None and noise_k > 0
    if backend == "c":  # the same rule in C (nec_select_noise; the epipoles' forms too, nec_noise_forms)
        from nec_casadi.backends.generated_c import select_noise_c

        sigma2 = float("nan") if sigma is None else float(sigma) ** 2
        mask, rc, snr, sigma2, noise_k = select_noise_c(x, D, motion, threshold, reduce, visible, group,
                                                        len(patterns), noise_k, sigma2,
                                                        covariance if with_cov else None)
        return _selection(mask, rc, threshold, counts, snr, sigma2, noise_k)
    union = sorted({p for _, views in patterns if len(views) >= 2 for p in visible_pairs(views)})
    dEs = essential_derivatives(motion, union) if with_cov and union else None
    mask, rc, snr = np.zeros((n, 2 * m - 3)), np.zeros(n), np.full(n, np.inf)
    slot = {p: i for i, p in enumerate(union)}
    Es = [essential(*motion.pair(j, k)) for j, k in union]
    groups, levels = [], np.full(n, np.nan)
    for idx, views in patterns:
        if len(views) < 2:
            continue
        at = [slot[p] for p in visible_pairs(views)]
        E = [Es[i] for i in at]
        sub_pairs = constraint_pairs(len(views))
        xs, Ds = (x, D) if len(idx) == n else (x[idx][:, views], D[views])
        bb, G = grammians(xs, E, Ds, sub_pairs)
        ref = column_scales(xs, E, Ds, sub_pairs)
        grc = reciprocal_condition(G, ref)
        if noise_k > 0 and sigma is None:
            levels[idx] = residual_levels(bb, G, grc)
        extra = motion_gradient_noise(xs, dEs[at], Ds, sub_pairs, covariance) if with_cov else 0.0
        groups.append((idx, len(at), G, ref, grc, gradient_noise(E, Ds, sub_pairs), extra))
    sigma2 = (noise_level(levels) if sigma is None else float(sigma) ** 2) if noise_k > 0 else float("nan")
    pers = [gradient_snr(G, sigma2 * u + extra) if noise_k > 0 else None for _, _, G, _, _, u, extra in groups]
    if noise_k > 0 and configuration_noise(pers, noise_k):
        noise_k = 0.0
    for (idx, L, G, ref, grc, _, _), per in zip(groups, pers):
        gm, grc, gsnr = reduce_masks(G, ref, threshold, reduce, per, noise_k, grc)
        mask[idx, :L] = gm
        rc[idx] = grc
        snr[idx] = gsnr
    return _selection(mask, rc, threshold, counts, snr, sigma2, noise_k)


def select_constraints(
    x: np.ndarray, E: list[np.ndarray], D: np.ndarray, pairs, threshold: float = 1e-9, reduce: bool = True,
    noise_k: float = NOISE_K, sigma: float | None = None,
) -> ConstraintSelection:
    """:func:`select` for complete tracks with the essential matrices E of ``pairs`` given.

    The same rule (:func:`reduce_masks`); ``pairs`` are the pairs of (4.4) of the m views.
    References: paper eq. 4.14, Comment 1.
    """
    x = np.where(np.isfinite(x), x, 0.0)
    b, G = grammians(x, E, D, pairs)
    ref = column_scales(x, E, D, pairs)
    rc = reciprocal_condition(G, ref)
    sigma2, per = float("nan"), None
    if noise_k > 0:
        sigma2 = noise_level(residual_levels(b, G, rc)) if sigma is None else sigma**2
        per = gradient_snr(G, sigma2 * gradient_noise(E, D, pairs))
        if configuration_noise([per], noise_k):
            noise_k = 0.0
    mask, rc, snr = reduce_masks(G, ref, threshold, reduce, per, noise_k, rc)
    return _selection(mask, rc, threshold, np.full(x.shape[0], x.shape[1]), snr, sigma2, noise_k)


def _selection(mask, rc, threshold, counts, snr, sigma2, noise_k) -> ConstraintSelection:
    seen = counts >= 2
    singular = seen & ((rc < threshold) | (snr < noise_k**2))
    nseen, nsing = int(np.count_nonzero(seen)), int(np.count_nonzero(singular))
    unobs = reduced = ()
    if nsing:
        used = mask.sum(axis=1) > 0
        unobs = tuple(np.flatnonzero(singular & ~used).tolist())
        reduced = tuple(np.flatnonzero(singular & used).tolist())
    degenerate = bool(nseen and nsing >= 0.5 * nseen)
    unseen = tuple(np.flatnonzero(~seen).tolist()) if nseen < seen.size else ()
    sigma = float(np.sqrt(sigma2)) if np.isfinite(sigma2) else float("nan")
    return ConstraintSelection(mask, rc, threshold, unobs, reduced, degenerate, unseen, snr, sigma, noise_k)


def masked_rcond(G: np.ndarray, w: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """:func:`reciprocal_condition` of each G (p, L, L) restricted to the constraints w (p, L) != 0.

    The dropped rows and columns are replaced by those of the identity: the scaled G has a
    unit diagonal, so its extreme eigenvalues bracket 1 and the added unit eigenvalues change
    neither; all the points in one batched eigvalsh.  0 where nothing is kept.
    """
    on = w != 0
    diag = np.clip(np.einsum("ill->il", G), 0.0, None)
    d = np.sqrt(diag)
    tiny = on & ((d <= 1e-300) | (diag <= 1e-14 * ref))
    dd = np.where(on & ~tiny, d, 1.0)
    both = on[:, :, None] & on[:, None, :]
    C = np.where(both, G / dd[:, :, None] / dd[:, None, :], np.eye(G.shape[1]))
    ev = np.linalg.eigvalsh(C)
    rc = np.clip(ev[:, 0], 0.0, None) / np.maximum(ev[:, -1], 1e-300)
    rc[np.any(tiny, axis=1) | ~np.any(on, axis=1)] = 0.0
    return rc
