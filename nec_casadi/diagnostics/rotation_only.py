"""The pure-rotation fit of a consecutive pair, batched: whitened transfer residuals and Gauss-Newton.

For the observability test of :mod:`nec_casadi.diagnostics.degeneracy`: per consecutive pair the
best pure rotation x_{j+1} ~ R x_j (Procrustes on the bearings, then Gauss-Newton on the whitened
transfer residuals r = x_{j+1} - pi(R x_j), covariance D_{j+1} + J D_j J^T, J = d pi(R x) / dx)
and its residual S_R = sum r^T (D_{j+1} + J D_j J^T)^-1 r.  All pairs of equal point counts in
one pass per step (:func:`rotation_only_residuals`), each with its own stop rules; one pair alone
by :func:`rotation_only_residual`.  The generated C mirror (the same steps, S_R equal to
rounding): codegen/templates/nec_rotation_only.c through
:func:`nec_casadi.backends.generated_rotation_only.rotation_only_residuals_c`.

References: paper eq. 4.9 (D), Section 6.1 (T/R ratio, pure rotation).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.diagnostics.two_view import gauss_newton_steps
from nec_casadi.geometry import dot3, project_to_so3, project_to_so3_stack, so3_exp, so3_exp_stack

CACHE_ELEMENTS = 8192  # transfer_batch works on at most about this many (pair, rotation, point) triples at once


def isotropic(D1: np.ndarray, D2: np.ndarray) -> bool:
    """Whether the metrics (k, 2, 2) of :func:`transfer_block` are isotropic (D1) and diagonal (D2)."""
    return not (np.any(D1[:, 0, 1]) or np.any(D2[:, 0, 1])) and np.array_equal(D1[:, 0, 0], D1[:, 1, 1])


def transfer_batch(Rs: np.ndarray, aT: np.ndarray, bT: np.ndarray, D1: np.ndarray, D2: np.ndarray,
                   iso: bool | None = None):
    """:func:`transfer_block` in blocks of points small enough for the cache (about 1.6x faster at
    9 pairs x 4 rotations x 1000 points than one pass over the whole stack).  ``iso``:
    :func:`isotropic` of (D1, D2) when known.
    References: paper eq. 4.9 (D).
    """
    k, q = Rs.shape[:2]
    n = aT.shape[2]
    iso = isotropic(D1, D2) if iso is None else iso
    blocks = -(-n // max(64, CACHE_ELEMENTS // max(k * q, 1)))
    if blocks <= 1:
        return transfer_block(Rs, aT, bT, D1, D2, iso)
    step = -(-n // blocks)  # blocks of equal size
    parts = [transfer_block(Rs, aT[:, :, i:i + step], bT[:, :, i:i + step], D1, D2, iso) for i in range(0, n, step)]
    return np.concatenate([z for z, _ in parts], axis=3), np.any([h for _, h in parts], axis=0)


def transfer_block(Rs: np.ndarray, aT: np.ndarray, bT: np.ndarray, D1: np.ndarray, D2: np.ndarray,
                   iso: bool = False):
    """Whitened residuals z (k, q, 2, n) of b ~ pi(R a) for each rotation R of k stacks of q
    (Rs (k, q, 3, 3); aT (k, 3, n) and bT (k, 2, n) the points a and the image coordinates of b,
    by coordinate; D1, D2 (k, 2, 2) the pairs' noise metrics), and behind (k, q): a point falls
    behind the camera (depth at most 1e-12 |R a| = 1e-12 |a|).  ``iso``: D1 isotropic and D2
    diagonal (:func:`isotropic`), the sums then without the zero terms.

    2 x 2 algebra written out element-wise on contiguous coordinate rows (linear time, no batched
    tiny matmuls), all the rotations of all the pairs in one pass: C = D2 + J D1 J^T (J = d pi(R x)
    / dx), z = L^T r with W = C^-1 = L L^T (Cholesky), in closed form: l22 = 1 / sqrt(c22),
    (l11, l21) = (c22, -c12) / sqrt(c22 det C).
    References: paper eq. 4.9 (D), Section 6.1.
    """
    y = Rs @ aT[:, None]  # (k, q, 3, n): R a, by coordinate
    y0, y1, w = y[:, :, 0], y[:, :, 1], y[:, :, 2]
    length = np.sqrt(aT[:, 0] * aT[:, 0] + aT[:, 1] * aT[:, 1] + aT[:, 2] * aT[:, 2])  # |a| = |R a|
    behind = np.any(w <= 1e-12 * length[:, None], axis=2)
    iw = 1.0 / w
    u0, u1 = y0 * iw, y1 * iw
    r0, r1 = bT[:, None, 0] - u0, bT[:, None, 1] - u1
    d11, d12, d22 = (D1[:, i, j, None, None] for i, j in ((0, 0), (0, 1), (1, 1)))
    e11, e12, e22 = (D2[:, i, j, None, None] for i, j in ((0, 0), (0, 1), (1, 1)))
    jac = transfer_jacobian(np.moveaxis(Rs, (2, 3), (0, 1))[..., None], u0, u1, iw)  # R[i, j]: (k, q, 1)
    c11, c12, c22 = transfer_covariance(jac, (d11, d12, d22), (e11, e12, e22), iso)
    s22 = np.sqrt(np.maximum(c22, 1e-300))
    scale = s22 * np.sqrt(np.maximum(c11 * c22 - c12 * c12, 1e-300))
    z = np.empty(y0.shape[:2] + (2,) + y0.shape[2:])
    np.divide(c22 * r0 - c12 * r1, scale, out=z[:, :, 0])
    np.divide(r1, s22, out=z[:, :, 1])
    return z, behind


def transfer_jacobian(R: np.ndarray, u0: np.ndarray, u1: np.ndarray, iw: np.ndarray):
    """The entries (j11, j12, j21, j22) of J = d pi(R a) / d(a's image coordinates) at the transferred
    points (u0, u1) = pi(R a), iw = 1 / (R a)_3, element-wise (``R[i, j]`` broadcast against u0: R of shape
    (3, 3) or (3, 3, ...) with the stack's axes after the entry's).
    The one 2 x 2 transfer algebra of the pure-rotation fit and of its null (rotation_null.pair_geometry).
    References: paper Section 6.1 (pure rotation).
    """
    return ((R[0, 0] - u0 * R[2, 0]) * iw, (R[0, 1] - u0 * R[2, 1]) * iw,
            (R[1, 0] - u1 * R[2, 0]) * iw, (R[1, 1] - u1 * R[2, 1]) * iw)


def transfer_covariance(jac, d, e, iso: bool = False):
    """(c11, c12, c22) of the transfer covariance C = D2 + J D1 J^T, element-wise: ``jac`` of
    :func:`transfer_jacobian`, ``d`` = (d11, d12, d22) of D1 and ``e`` of D2; ``iso``: D1 isotropic and
    D2 diagonal (:func:`isotropic`), the sums then without the zero terms.  References: paper eq. 4.9 (D).
    """
    j11, j12, j21, j22 = jac
    d11, d12, d22 = d
    e11, e12, e22 = e
    if iso:  # isotropic D1, diagonal D2 (square pixels)
        return (e11 + d11 * (j11 * j11 + j12 * j12), d11 * (j11 * j21 + j12 * j22),
                e22 + d11 * (j21 * j21 + j22 * j22))
    return (e11 + j11 * (d11 * j11 + d12 * j12) + j12 * (d12 * j11 + d22 * j12),
            e12 + j11 * (d11 * j21 + d12 * j22) + j12 * (d12 * j21 + d22 * j22),
            e22 + j21 * (d11 * j21 + d12 * j22) + j22 * (d12 * j21 + d22 * j22))


FD_STEP = 1e-7  # forward-difference step of the rotation-only Gauss-Newton (radians)


PROBES = np.stack([np.eye(3)] + [so3_exp(FD_STEP * np.eye(3)[k]) for k in range(3)])  # I, exp(h e_k)


def _with_probes(R: np.ndarray) -> np.ndarray:
    """Each R of a stack (k, 3, 3) and its three forward-difference probes exp(h e_k) R: (k, 4, 3, 3)."""
    return PROBES[None] @ R[:, None]


def procrustes_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation R best aligning the bearings of a (n, 3) to those of b: b ~ R a (Procrustes), the start
    of the pure-rotation fit.  References: paper Section 6.1."""
    na = a / np.sqrt(dot3(a, a))[:, None]
    nb = b / np.sqrt(dot3(b, b))[:, None]
    return project_to_so3(nb.T @ na)


STOP_MARGIN = 100.0  # stop once S_R exceeds stop_above by this many times the last decrease


def rotation_only_residual(a: np.ndarray, b: np.ndarray, D1: np.ndarray, D2: np.ndarray,
                           steps: int = 5, stop_above: float | None = None) -> float:
    """S_R: the whitened squared transfer residual of the best pure rotation (inf if none fits).

    Gauss-Newton on the rotation with a forward-difference Jacobian; each candidate is
    evaluated together with its three probes (one vectorized pass per step).  The
    iteration converges linearly (each decrease about 1e-2 of the previous one), so once
    S_R - ``stop_above`` exceeds STOP_MARGIN times the last decrease, the remaining steps
    cannot bring S_R down to ``stop_above``: the test's verdict is settled and the loop stops
    (S_R then exceeds its converged value by about 1e-4 relative).  The one-pair loop of
    :func:`rotation_only_residuals` (which it runs for a single pair: its bookkeeping costs more
    than one pair's arithmetic), with the same transfer residuals.
    References: paper Section 6.1 (T/R ratio), eq. 4.9.
    """
    aT, bT = np.ascontiguousarray(a.T)[None], np.ascontiguousarray(b[:, :2].T)[None]
    D1, D2 = D1[None], D2[None]
    iso = isotropic(D1, D2)
    R = procrustes_rotation(a, b)
    z, behind = transfer_block(_with_probes(R[None]), aT, bT, D1, D2, iso)
    if behind[0, 0]:
        return float("inf")
    r, probes, probes_behind = z[0, 0], z[0, 1:], behind[0, 1:]
    best = float(np.sum(r**2))
    for it in range(steps):
        if probes_behind.any():
            return best
        J = ((probes - r) / FD_STEP).reshape(3, -1)
        Rn = so3_exp(np.linalg.lstsq(J.T, -r.ravel(), rcond=None)[0]) @ R
        more = it + 1 < steps  # the candidate's probes are needed only if it is accepted and steps again
        zn, bn = transfer_block((_with_probes(Rn[None]) if more else Rn[None, None]), aT, bT, D1, D2, iso)
        value = float(np.sum(zn[0, 0] ** 2))
        if bn[0, 0] or value >= best:
            break
        decrease = best - value
        R, r, best = Rn, zn[0, 0], value
        if more:
            probes, probes_behind = zn[0, 1:], bn[0, 1:]
        if stop_above is not None and best - stop_above > STOP_MARGIN * decrease:
            break
    return best


def rotation_only_residuals(a: np.ndarray, b: np.ndarray, D1: np.ndarray, D2: np.ndarray, steps: int = 5,
                            stop_above: np.ndarray | None = None) -> np.ndarray:
    """:func:`rotation_only_residual` of k pairs with equal point counts at once: a, b (k, n, 3),
    D1, D2 (k, 2, 2), ``stop_above`` (k,) or None; S_R (k,).

    One Gauss-Newton over all pairs: the pairs' candidates and probes in one transfer pass per
    step, one batched least-squares solve (:func:`nec_casadi.diagnostics.two_view.gauss_newton_steps`);
    each pair keeps its own stop rules (a probe behind the camera, no decrease, the verdict settled),
    and stops alone.
    References: paper Section 6.1 (T/R ratio), eq. 4.9.
    """
    k, n = a.shape[:2]
    if k == 1:
        return np.array([rotation_only_residual(a[0], b[0], D1[0], D2[0], steps,
                                                None if stop_above is None else float(stop_above[0]))])
    aT = np.ascontiguousarray(np.swapaxes(a, 1, 2))
    bT = np.ascontiguousarray(np.swapaxes(b[:, :, :2], 1, 2))
    iso = isotropic(D1, D2)
    na = a / np.sqrt(dot3(a, a))[..., None]
    nb = b / np.sqrt(dot3(b, b))[..., None]
    R = project_to_so3_stack(np.swapaxes(nb, 1, 2) @ na)
    z, behind = transfer_batch(_with_probes(R), aT, bT, D1, D2, iso)
    r, probes, probes_behind = z[:, 0], z[:, 1:], behind[:, 1:]
    best = np.where(behind[:, 0], np.inf, np.sum(r.reshape(k, -1) ** 2, axis=1))
    active = ~behind[:, 0]
    for it in range(steps):
        active &= ~np.any(probes_behind, axis=1)
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break

        def take(v, idx=idx):  # the running pairs' rows (no copy while every pair runs)
            return v if idx.size == k else v[idx]

        J = ((take(probes) - take(r)[:, None]) / FD_STEP).reshape(idx.size, 3, 2 * n)
        Rn = so3_exp_stack(gauss_newton_steps(J, take(r).reshape(idx.size, -1))) @ take(R)
        # the candidates' probes are needed only for those accepted that step again: in the same pass
        # when the stack is small (one pass costs more than its points), else in a second pass for them
        joint = it + 1 < steps and 4 * idx.size * n <= CACHE_ELEMENTS
        zn, bn = transfer_batch(_with_probes(Rn) if joint else Rn[:, None], take(aT), take(bT), take(D1), take(D2),
                                iso)
        value = np.sum(zn[:, 0].reshape(idx.size, -1) ** 2, axis=1)
        ok = ~bn[:, 0] & (value < best[idx])
        active[idx[~ok]] = False
        acc = idx[ok]
        decrease = best[acc] - value[ok]
        R[acc], r[acc], best[acc] = Rn[ok], zn[ok, 0], value[ok]
        if stop_above is not None:
            active[acc[best[acc] - stop_above[acc] > STOP_MARGIN * decrease]] = False
        go = acc[active[acc]]
        if joint:
            pos = np.searchsorted(idx, go)
            probes[go], probes_behind[go] = zn[pos, 1:], bn[pos, 1:]
        elif it + 1 < steps and go.size:
            zp, bp = transfer_batch(PROBES[None, 1:] @ R[go, None], aT[go], bT[go], D1[go], D2[go], iso)
            probes[go], probes_behind[go] = zp, bp
    return best
