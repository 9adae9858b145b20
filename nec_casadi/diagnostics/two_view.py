"""The two-view F_n (4.17) of consecutive pairs, batched: residuals, Gauss-Newton scores and refinements.

The pieces of the consistency test (:mod:`nec_casadi.diagnostics.consistency`) that work on one
consecutive pair (j, j+1) alone, written for a stack of k pairs (or refinement runs) at once: the
whitened two-view residuals z = 2 c / sqrt(G) of each motion of a stack (sum z^2 is the two-view
F_n), the Gauss-Newton step on the 5-dimensional pair manifold with a forward-difference Jacobian
(the score: its predicted decrease of F), Gauss-Newton with step halving to the nearest two-view
minimum, and the pair's own 8-point motion.  Batching does not couple the pairs: each keeps its
own stop rules, and the results are those of one-pair calls (bitwise where the refinement's
forward differences would amplify any rounding change: tests/diagnostics/test_batched_pairs.py).

The generated C mirror (codegen/templates/nec_pair_scores.c, backends/generated_pair_scores.py)
computes the same bits: the forward differences amplify a rounding change by 1 / FD_STEP, so the
products of the residuals, the probes and the retraction are written out here in the C order
(:func:`mat3`, :func:`unit`, :func:`exp_rotations`; numpy's matmul may use fused multiply-adds) and
the refinement solves its least squares in the fixed arithmetic of
:mod:`nec_casadi.diagnostics.householder`.  Scores and refinements of C and numpy agree to about
1e-14 (tests/codegen/test_pair_scores_c.py).

References: paper eq. 4.17 (two views), 4.2 (E), Section 6.1 (the 8-point motion).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.diagnostics.householder import householder_steps
from nec_casadi.errors import DegenerateGeometryError
from nec_casadi.geometry import cross3, dot3, hat_stack

PAIR_DOF = 5  # a two-view motion: rotation and translation direction
STEPS = 12  # Gauss-Newton steps per pair at most
FD_STEP = 1e-7  # forward-difference step of the pair Jacobian (radians)


def pair_residuals(Rs: np.ndarray, ps: np.ndarray, a: np.ndarray, b: np.ndarray, Da: np.ndarray,
                   Db: np.ndarray) -> np.ndarray:
    """Whitened two-view residuals (k, n), z = 2 c / sqrt(G), for each motion (R, p) of a stack.

    c = a^T E b with E = R^T hat(p) (x_j^T E_jk x_k = 0, eq. 4.2), G = (E b)^T Da (E b) +
    (E^T a)^T Db (E^T a): sum z^2 is the two-view F_n (4.17).  One pair of
    :func:`pair_residuals_batch`.  References: paper eq. 4.17.
    """
    return pair_residuals_batch(Rs[None], ps[None], a[None], b[None], Da[None], Db[None])[0]


def mat3(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A @ B of (stacks of) 3x3 matrices written out, (A_r0 B_0c + A_r1 B_1c) + A_r2 B_2c: one rounding
    per product and sum in a fixed order (numpy's matmul may use fused multiply-adds and another
    order), the order of the C mirror nec_pair_scores.c."""
    return (A[..., :, 0, None] * B[..., None, 0, :] + A[..., :, 1, None] * B[..., None, 1, :]) + (
        A[..., :, 2, None] * B[..., None, 2, :])


def unit(v: np.ndarray) -> np.ndarray:
    """Each 3-vector of v (..., 3) over its length sqrt((v_0^2 + v_1^2) + v_2^2)."""
    return v / np.sqrt(dot3(v, v))[..., None]


OFF_DIAGONAL = [1, 2, 3, 5, 6, 7, 8]  # the entries of a 3x3 block (row-major) but D_00 and D_11


def pair_residuals_batch(Rs: np.ndarray, ps: np.ndarray, a: np.ndarray, b: np.ndarray, Da: np.ndarray,
                         Db: np.ndarray) -> np.ndarray:
    """:func:`pair_residuals` of k pairs with equal point counts: Rs (k, q, 3, 3), ps (k, q, 3),
    a, b (k, n, 3), Da, Db (k, 3, 3); (k, q, n).

    On coordinate rows (E b and E^T a as (k, q, 3, n)), every product and sum written out in the
    order of the C mirror (nec_pair_scores.c): the forward-difference Jacobian of
    :func:`pair_scores` amplifies any rounding difference by 1 / FD_STEP, so both compute the same
    bits.  With diagonal metrics whose third entry is 0 (noise_metric's blocks for square pixels or
    calibrated) G is summed without the zero terms (the same value).  References: paper eq. 4.17.
    """
    E = mat3(np.swapaxes(Rs, 2, 3), hat_stack(ps))[..., None]  # (k, q, 3, 3, 1)
    a0, a1, a2 = (np.ascontiguousarray(a[:, None, :, i]) for i in range(3))  # (k, 1, n)
    b0, b1, b2 = (np.ascontiguousarray(b[:, None, :, i]) for i in range(3))
    Eb = [(E[:, :, r, 0] * b0 + E[:, :, r, 1] * b1) + E[:, :, r, 2] * b2 for r in range(3)]  # (k, q, n)
    Ea = [(a0 * E[:, :, 0, c] + a1 * E[:, :, 1, c]) + a2 * E[:, :, 2, c] for c in range(3)]
    c = (a0 * Eb[0] + a1 * Eb[1]) + a2 * Eb[2]
    if not np.any(np.concatenate([Da, Db]).reshape(-1, 9)[:, OFF_DIAGONAL]):
        da0, da1, db0, db1 = (M[:, None, i, i, None] for M in (Da, Db) for i in (0, 1))
        G = ((Eb[0] * da0) * Eb[0] + (Eb[1] * da1) * Eb[1]) + ((Ea[0] * db0) * Ea[0] + (Ea[1] * db1) * Ea[1])
    else:
        Dq = [M[:, None, :, :, None] for M in (Da, Db)]  # (k, 1, 3, 3, 1)
        G = 0.0
        for V, M in zip((Eb, Ea), Dq):
            DV = [(V[0] * M[:, :, 0, j] + V[1] * M[:, :, 1, j]) + V[2] * M[:, :, 2, j] for j in range(3)]
            G = G + ((DV[0] * V[0] + DV[1] * V[1]) + DV[2] * V[2])
    return 2.0 * c / np.sqrt(np.maximum(G, 1e-300))


def pair_value(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
               p: np.ndarray) -> float:
    """The two-view F_n (4.17) of the points (a, b) at (R, p).  References: paper eq. 4.17."""
    return float(np.sum(pair_residuals(R[None], unit(p)[None], a, b, Da, Db) ** 2))


def pair_values(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
                p: np.ndarray) -> np.ndarray:
    """:func:`pair_value` of k pairs at once (R (k, 3, 3), p (k, 3)); (k,).
    References: paper eq. 4.17.
    """
    q = unit(p)
    return np.sum(pair_residuals_batch(R[:, None], q[:, None], a, b, Da, Db)[:, 0] ** 2, axis=1)


def _tangent(p: np.ndarray) -> np.ndarray:
    """An orthonormal basis (k, 3, 2) of the plane normal to each unit vector of p (k, 3)."""
    e = np.zeros_like(p)
    e[np.arange(len(p)), np.argmin(np.abs(p), axis=1)] = 1.0
    u = unit(cross3(p, e))
    return np.stack([u, cross3(p, u)], axis=2)


def _retract(R: np.ndarray, p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) (k, 3, 3), (k, 3) moved by the tangent steps d (k, 5), written out as in the C mirror."""
    T = _tangent(p)
    q = p + (T[:, :, 0] * d[:, 3, None] + T[:, :, 1] * d[:, 4, None])
    return mat3(exp_rotations(d[:, :3]), R), unit(q)


def exp_rotations(w: np.ndarray) -> np.ndarray:
    """:func:`nec_casadi.geometry.so3_exp_stack` of each row of w (k, 3) with its products written
    out (:func:`mat3`): I + a W + (b W) W, a = sin t / t, b = (1 - cos t) / t^2 (1 and 1/2 below
    t = 1e-8), t = |w|.  References: paper eq. 5.8."""
    th = np.sqrt(dot3(w, w))
    W = hat_stack(w)
    small = th < 1e-8
    ts = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ts) / ts)[:, None, None]
    b = np.where(small, 0.5, (1.0 - np.cos(ts)) / ts**2)[:, None, None]
    return (np.eye(3) + a * W) + mat3(b * W, W)


ROTATION_PROBES = exp_rotations(FD_STEP * np.eye(3))  # exp(h e_k)


def _stack(R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each (R, p) of a stack and its 5 forward-difference probes (3 rotations, 2 translation
    directions): (k, 6, 3, 3), (k, 6, 3)."""
    q = p[:, None] + FD_STEP * np.swapaxes(_tangent(p), 1, 2)  # (k, 2, 3)
    q /= np.sqrt(dot3(q, q))[:, :, None]
    Rs = np.concatenate([R[:, None], mat3(ROTATION_PROBES[None], R[:, None]), R[:, None], R[:, None]], axis=1)
    ps = np.concatenate([np.repeat(p[:, None], 4, axis=1), q], axis=1)
    return Rs, ps


def gauss_newton_steps(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The Gauss-Newton steps argmin |J_i^T d + r_i| of a stack: J (k, d, N) (transposed Jacobians),
    r (k, N); (k, d).  np.linalg.lstsq of each, batched: one thin SVD of the stack, singular
    values below lstsq's default cutoff (machine eps x max(N, d) of the largest) dropped, so a
    rank-deficient J gets lstsq's minimum-norm step (equal to lstsq's to rounding).
    References: paper eq. 4.17 (the pair manifold's Gauss-Newton).
    """
    if len(J) == 1:  # one system: lstsq itself is cheaper than the batched route
        return np.linalg.lstsq(J[0].T, -r[0], rcond=None)[0][None]
    U, sv, Vt = np.linalg.svd(np.swapaxes(J, 1, 2), full_matrices=False)  # J^T = U S V^T
    cut = np.finfo(float).eps * max(J.shape[1:]) * sv[:, :1]
    inv = np.where(sv > cut, 1.0 / np.where(sv > cut, sv, 1.0), 0.0)
    c = (np.swapaxes(U, 1, 2) @ r[:, :, None])[:, :, 0] * inv
    return -(np.swapaxes(Vt, 1, 2) @ c[:, :, None])[:, :, 0]


def _gauss_newton_step(R: np.ndarray, p: np.ndarray, a, b, Da, Db, per_pair: bool = True,
                       weight: np.ndarray | None = None):
    """For k pairs at (R, p): (F there (k,), the Gauss-Newton step (k, 5), its predicted decrease
    of F (k,): the score statistic x s^2), all pairs' residuals and probes in one pass.

    ``per_pair``: the 5-column least squares in the fixed arithmetic of
    :func:`nec_casadi.diagnostics.householder.householder_steps`, each pair on its own (the
    refinement: the forward-difference Jacobian carries the iterates' rounding times 1 / FD_STEP, so
    its steps must be those of the C mirror bit for bit); else one batched SVD solve
    (:func:`gauss_newton_steps`, the single score step: equal to lstsq's to rounding).  ``weight``
    (k, n): residual weights (0 for padding points), batched solve only.
    """
    Rs, ps = _stack(R, p)
    z = pair_residuals_batch(Rs, ps, a, b, Da, Db)  # (k, 6, n)
    if weight is not None:
        z = z * weight[:, None]
    Jt = (z[:, 1:] - z[:, :1]) / FD_STEP  # (k, 5, n), forward differences
    if not per_pair:
        step = gauss_newton_steps(Jt, z[:, 0])
        pred = (np.swapaxes(Jt, 1, 2) @ step[:, :, None])[:, :, 0]
        return np.sum(z[:, 0] ** 2, axis=1), step, np.sum(pred**2, axis=1)
    J = np.swapaxes(Jt, 1, 2)  # (k, n, 5)
    step = householder_steps(J, z[:, 0])
    return np.sum(z[:, 0] ** 2, axis=1), step, np.sum(dot5(J, step) ** 2, axis=1)


def dot5(J: np.ndarray, d: np.ndarray) -> np.ndarray:
    """J d of a stack, J (k, n, 5), d (k, 5): (((J_0 d_0 + J_1 d_1) + J_2 d_2) + J_3 d_3) + J_4 d_4,
    as nec_pair_scores.c (the predicted decrease is compared with the stop rule)."""
    out = J[:, :, 0] * d[:, None, 0]
    for i in range(1, PAIR_DOF):
        out = out + J[:, :, i] * d[:, None, i]
    return out


def pair_score(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
               p: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(F at (R, p), the Gauss-Newton predicted decrease of F there, the R and p after that step):
    the cheap score test.  One pair of :func:`pair_scores`.  References: paper eq. 4.17.
    """
    value, predicted, Rn, pn = pair_scores(a[None], b[None], Da[None], Db[None], R[None], np.asarray(p)[None])
    return float(value[0]), float(predicted[0]), Rn[0], pn[0]


def pair_scores(a, b, Da, Db, R, p, weight: np.ndarray | None = None):
    """:func:`pair_score` of k pairs at once: (values, predicted decreases, R, p after the step),
    (k,) and (k, 3, 3), (k, 3).  a, b (k, n, 3); ``weight`` (k, n) 1 for a pair's points and 0 for
    padding (pairs with fewer points, padded with copies of a point: their residuals are zeroed,
    so they add nothing to F, J or the step).  References: paper eq. 4.17."""
    p = unit(p)
    value, step, predicted = _gauss_newton_step(R, p, a, b, Da, Db, per_pair=False, weight=weight)
    return (value, predicted, *_retract(R, p, step))


def refine_pair(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray, p: np.ndarray,
                stop_below: float = 0.0) -> tuple[float, float, np.ndarray, np.ndarray, bool]:
    """(F at (R, p), F at the two-view minimum nearest to it, that minimum's R and p, converged), by
    Gauss-Newton with step halving.

    Converged: the predicted decrease fell below ``stop_below`` (F units); it also stops when
    no step decreases F or after STEPS steps.  One run of :func:`refine_pairs`.
    References: paper eq. 4.17.
    """
    out = refine_pairs(a[None], b[None], Da[None], Db[None], R[None], np.asarray(p)[None], np.array([stop_below]))
    return float(out[0][0]), float(out[1][0]), out[2][0], out[3][0], bool(out[4][0])


def refine_pairs(a, b, Da, Db, R, p, stop_below: np.ndarray):
    """:func:`refine_pair` of k runs with equal point counts at once, each with its own stop rules:
    (start values, values at the minima, R, p, converged), (k,) each and (k, 3, 3), (k, 3).

    The runs step together: one Gauss-Newton pass for the running ones, then the step halving
    (accept the first decrease, at most 10 halvings) for all of them at each trial length.
    References: paper eq. 4.17.
    """
    k = len(R)
    R, p = R.copy(), unit(p)
    start, best = np.full(k, np.nan), np.full(k, np.nan)
    converged = np.zeros(k, bool)
    active = np.ones(k, bool)
    for it in range(STEPS):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        value, step, predicted = _gauss_newton_step(R[idx], p[idx], a[idx], b[idx], Da[idx], Db[idx])
        if it == 0:
            start[idx] = value
        best[idx] = value
        done = predicted < stop_below[idx]
        converged[idx[done]] = True
        active[idx[done]] = False
        search, step = idx[~done], step[~done]
        t = 1.0
        while t > 1e-3 and search.size:  # step halving: accept the first decrease
            Rn, pn = _retract(R[search], p[search], t * step)
            lower = pair_values(a[search], b[search], Da[search], Db[search], Rn, pn) < best[search]
            R[search[lower]], p[search[lower]] = Rn[lower], pn[lower]
            search, step = search[~lower], step[~lower]
            t *= 0.5
        active[search] = False  # no step decreased F
    return start, np.minimum(best, pair_values(a, b, Da, Db, R, p)), R, p, converged


def linear_pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pair's own 8-point motion: a second start of its two-view minimum (near a wrong m-view
    minimum the pair can sit in a two-view local minimum too, or in a long valley).
    References: paper Section 6.1."""
    from nec_casadi.solvers.initialization import decompose_essential, eight_point_essential

    return decompose_essential(eight_point_essential(a, b), a, b)


def linear_pair_stack(a: np.ndarray, b: np.ndarray, fallback: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linear_pair` of k pairs at once (a, b (k, n, 3)), batched when every pair is well posed
    (:func:`nec_casadi.solvers.initialization.essential_stack`), else pair by pair; a pair without an
    8-point motion (its design without rank 8: e.g. a noise-free pure rotation, which the degeneracy
    assessment reports) takes its motion from ``fallback`` ((k, 3, 3), (k, 3): the estimate's).
    References: paper Section 6.1.
    """
    from nec_casadi.solvers.initialization import essential_stack

    fit = essential_stack(a, b)
    if fit is not None and np.all(fit[2]):
        return fit[0], fit[1]
    pairs = [_linear_pair_or(ai, bi, Rf, pf) for ai, bi, Rf, pf in zip(a, b, *fallback)]
    return np.array([q[0] for q in pairs]), np.array([q[1] for q in pairs])


def _linear_pair_or(a: np.ndarray, b: np.ndarray, R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linear_pair`, or (R, p) where the pair has no 8-point motion."""
    try:
        return linear_pair(a, b)
    except DegenerateGeometryError:
        return R, p
