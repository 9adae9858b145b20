"""The noise of the epipolar gradients: what the constraint selection judges a Grammian against.

The columns of E.X (4.14) are the gradients of the constraints in x, measured with the noisy x
and the estimated motion.  Noise of covariance sigma^2 D moves gradient l by sigma^2 u_l in
squared size (:func:`gradient_noise`); a motion covariance (8 sigma^2 H^-1 at an estimate) adds
the uncertainty of the epipoles (:func:`motion_gradient_noise`, through the derivatives of the
essential matrices along the motion manifold, :func:`essential_derivatives`, and the per-pair
quadratic forms :func:`noise_forms`).  sigma is estimated from the residuals at the motion
(:func:`residual_levels`, :func:`noise_level`); :func:`gradient_snr` is each gradient's squared
size over its noise, and :func:`configuration_noise` tells a degenerate configuration (pure
rotation) from singular points.  The rule that uses them: nec_casadi.objective.constraints.select.
See derivations/noise_grammian.py.

References: paper eq. 4.2, 4.9, 4.14, 4.16, 5.6-5.9, Comment 1.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.geometry import cross3, hat_stack
from nec_casadi.objective.losses import median

NOISE_K = 3.0  # a gradient combination within 3 standard deviations of its own noise is not informative


def gradient_noise(E: list[np.ndarray], D: np.ndarray, pairs) -> np.ndarray:
    """u_l = 2 tr(D_j E_l D_k E_l^T): squared size (in D) of the noise of gradient l per unit sigma^2.

    Column l of E.X is the gradient of c_l = x_j^T E_l x_k: E_l x_k (view j) and E_l^T x_j
    (view k); noise of covariance sigma^2 D_j, sigma^2 D_k in x_j, x_k moves them by
    E|E dx_k|_{D_j}^2 + E|E^T dx_j|_{D_k}^2 = 2 sigma^2 tr(D_j E D_k E^T).
    References: paper eq. 4.9, 4.14; derivations/noise_grammian.py.
    """
    return np.array([2.0 * np.trace(D[j] @ E[l] @ D[k] @ E[l].T) for l, (j, k) in enumerate(pairs)])


def essential_derivatives(motion, pairs) -> np.ndarray:
    """dE_l / d delta_a (L, d, 3, 3) along the tangent basis of the motion manifold (5.6)-(5.7).

    ``motion`` with unit stacked translation (every start and estimate is normalized).
    Exact, at t = 0 of the geodesics (5.8)-(5.9): dR_i = R_i hat(omega_i), dP = V c, carried
    through the composition (R, p) -> (R_i R, R_i p + p_i) of ``motion.pair`` and
    E = R^T hat(p) (4.2): dE = dR^T hat(p) + R^T hat(dp).  All d directions at once.
    References: paper eq. 4.2, 5.6-5.9.
    """
    from nec_casadi.solvers.manifold import sphere_basis

    m = motion.views
    d, nr = 6 * m - 7, 3 * (m - 1)
    Rs, ps = motion.rotations, motion.translations
    P = motion.stacked_translation
    views = np.arange(m - 1)
    dR = np.zeros((m - 1, d, 3, 3))
    dR[views[:, None], 3 * views[:, None] + np.arange(3)] = Rs[:, None] @ hat_stack(np.eye(3))  # R_i hat(e_a)
    dp = np.zeros((m - 1, d, 3))
    dp[:, nr:] = sphere_basis(P).T.reshape(d - nr, m - 1, 3).transpose(1, 0, 2)
    if not {k - j for j, k in pairs} <= {1, 2}:  # longer spans (not pairs of (4.4)): composed pair by pair
        return np.array([_composed_derivative(Rs, ps, dR, dp, j, k) for j, k in pairs])
    # span 1: (R_j, p_j) itself; span 2: composed once with view j+1 (at rows m-1+j), all pairs at once
    R, p, dRc, dpc = Rs, ps, dR, dp
    if m > 2:
        Ri = Rs[1:]
        R = np.concatenate([Rs, Ri @ Rs[:-1]])
        p = np.concatenate([ps, (Ri @ ps[:-1, :, None])[..., 0] + ps[1:]])
        dRc = np.concatenate([dR, dR[1:] @ Rs[:-1, None] + Ri[:, None] @ dR[:-1]])
        dpc = np.concatenate([dp, (dR[1:] @ ps[:-1, None, :, None])[..., 0] + dp[:-1] @ np.swapaxes(Ri, 1, 2)
                              + dp[1:]])
    rows = np.array([j if k == j + 1 else m - 1 + j for j, k in pairs], dtype=int)
    R, p, dRc, dpc = R[rows], p[rows], dRc[rows], dpc[rows]
    # row r of X hat(v) is X_r x v: dE = dR^T hat(p) + R^T hat(dp) by rows, without batched 3 x 3 products
    return cross3(np.swapaxes(dRc, 2, 3), p[:, None, None, :]) + cross3(np.swapaxes(R, 1, 2)[:, None],
                                                                        dpc[:, :, None, :])


def _composed_derivative(Rs, ps, dR, dp, j: int, k: int) -> np.ndarray:
    """dE of the pair (j, k) of :func:`essential_derivatives` by composing j+1, ..., k-1 one at a time."""
    R, p, dRc, dpc = Rs[j], ps[j], dR[j], dp[j]
    for i in range(j + 1, k):
        dRc = dR[i] @ R + Rs[i] @ dRc
        dpc = dR[i] @ p + dpc @ Rs[i].T + dp[i]
        R, p = Rs[i] @ R, Rs[i] @ p + ps[i]
    return dRc.transpose(0, 2, 1) @ hat_stack(p) + R.T @ hat_stack(dpc)


def motion_gradient_noise(x: np.ndarray, dE: np.ndarray, D: np.ndarray, local_pairs, cov: np.ndarray) -> np.ndarray:
    """E|dA_l|_D^2 (n, L) from the uncertainty of the motion: dE = sum_a dE/ddelta_a ddelta_a,
    Cov(ddelta) = ``cov`` (8 sigma^2 H^-1 at an F_n minimum).

    Column l of E.X is (E x_k, E^T x_j); a motion error moves it by (dE x_k, dE^T x_j), the
    epipoles' uncertainty: E|dE x_k|_{D_j}^2 + E|dE^T x_j|_{D_k}^2 = tr(C Y^T D_j Y) + tr(C Z^T D_k Z)
    with Y_a = dE_a x_k, Z_a = dE_a^T x_j.  Both are quadratic forms in the point:
    x_k^T A_l x_k + x_j^T B_l x_j with S_l = Cov(vec dE_l) = dE_l^T C dE_l (9 x 9, per pair),
    A_l[q, s] = sum_pr D_j[p, r] S_l[pq, rs] and B_l[q, s] = sum_pr D_k[p, r] S_l[qp, sr]
    (linear time in the points).  References: paper eq. 4.14; diagnostics.uncertainty.
    """
    out = np.zeros((x.shape[0], len(local_pairs)))
    for l, (j, k) in enumerate(local_pairs):
        A, B = noise_forms(dE[l], D[j], D[k], cov)
        out[:, l] = (np.einsum("iq,qs,is->i", x[:, k], A, x[:, k])
                     + np.einsum("iq,qs,is->i", x[:, j], B, x[:, j]))
    return out


def noise_forms(dE: np.ndarray, Dj: np.ndarray, Dk: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 3 x 3 forms (A, B) of :func:`motion_gradient_noise` for one pair: dE (d, 3, 3) along the
    tangent basis, S = Cov(vec dE) = dE^T C dE, A[q, s] = sum_pr D_j[p, r] S[pq, rs],
    B[q, s] = sum_pr D_k[p, r] S[qp, sr].  Stacks of pairs too: dE (L, d, 3, 3), Dj and Dk (L, 3, 3)
    give A, B (L, 3, 3).  References: paper eq. 4.14."""
    F = dE.reshape(dE.shape[:-2] + (9,))
    S = (np.swapaxes(F, -1, -2) @ cov @ F).reshape(dE.shape[:-3] + (3, 3, 3, 3))
    return np.einsum("...pr,...pqrs->...qs", Dj, S), np.einsum("...pr,...qpsr->...qs", Dk, S)


def residual_levels(b: np.ndarray, G: np.ndarray, rc: np.ndarray) -> np.ndarray:
    """Per point the median over its constraints of c_l^2 / G_ll / 0.4549 (NaN where rc is 0).

    c = b / 2 ~ N(0, sigma^2 G) to first order (eq. 4.16), so each c_l^2 / G_ll is sigma^2
    chi^2_1 (median 0.4549) whatever the dependence between the constraints; unlike
    c^T G^-1 c this does not blow up where G is nearly singular (rectilinear motion), and
    the median over points (:func:`noise_level`) is robust to outliers.
    References: paper eq. 4.16.
    """
    out = np.full(G.shape[0], np.nan)
    diag = np.einsum("ill->il", G)
    ok = (rc > 0) & np.all(diag > 0, axis=1)
    if G.shape[1] == 0 or not np.any(ok):
        return out
    out[ok] = np.median((b[ok] / 2.0) ** 2 / diag[ok], axis=1) / 0.4549
    return out


def noise_level(levels: np.ndarray) -> float:
    """sigma^2 = the median of :func:`residual_levels` over the points (robust to outliers and
    to the nearly singular points the rule judges); NaN when no point is well conditioned."""
    v = levels[np.isfinite(levels)]
    return median(v)


def gradient_snr(G: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """G_ll / noise_l per point and constraint (n, L): each gradient's squared size over the
    expected squared size of its noise (``noise`` (L,) or (n, L): sigma^2 u of
    :func:`gradient_noise`, plus :func:`motion_gradient_noise` when the motion's covariance is known).

    References: paper eq. 4.14; derivations/noise_grammian.py.
    """
    diag = np.einsum("ill->il", G)
    noise = np.broadcast_to(noise, diag.shape)
    if G.shape[0] == 0 or not np.all(np.isfinite(noise)) or np.any(noise <= 0):
        return np.full(diag.shape, np.inf)
    return diag / noise


def configuration_noise(snrs: list[np.ndarray], noise_k: float) -> bool:
    """True when at least half the points have a gradient within noise_k standard deviations of
    its noise: a property of the whole configuration (pure rotation, a tiny baseline: every
    epipolar gradient is noise), not of points; the per-point rule is then not applied
    (nec_casadi.diagnostics.degeneracy judges it).  References: paper Comment 1, Section 7.1."""
    flags = [np.any(v < noise_k**2, axis=1) for v in snrs if v.size]
    if not flags:
        return False
    f = np.concatenate(flags)
    return bool(np.sum(f) >= 0.5 * f.size)
