"""Does the multi-view estimate fit each consecutive pair about as well as that pair alone does?

A wrong local minimum of F_n (4.18), or tracks that are wrong in a next-but-one pair,
shows as a conflict between the constraints: the estimate's motion of a consecutive
pair (j, j+1) fits that pair's epipolar constraints much worse than the best two-view
motion of the same points.  The test is a likelihood ratio, grounded in the noise:

- per pair, the two-view terms 4 c_i^2 / G_i (c_i = x_j^T E x_{j+1}, G_i its gradient's
  squared norm in the metric D: eq. 4.17, the two-view F_n) at the estimate's pair
  motion, F_j(est), and at the two-view minimum nearest to it, F_j* (Gauss-Newton on
  the 5-dimensional pair manifold from the estimate and from the pair's 8-point motion);
- the noise level of the unrestricted model, the pairs alone:
  s^2 = sum_j F_j* / sum_j (n_j - 5);
- T_j = (F_j(est) - F_j*) / s^2.  At the global minimum of correct data, T_j is,
  to first order, a weighted sum of 5 chi-square(1) variables with weights in [0, 1]
  (the m-view estimate is the efficient one: Var(pair alone - m-view) = Var(pair alone)
  - Var(m-view)), so it is below 5 F(5, dof) at the 0.999 quantile;
- a pair is named when T_j is above that threshold (significant) *and* F_j(est) is
  above EXCESS_MIN = 2 times F_j* (large: the conflict costs the pair more than all
  of its noise).  The second condition keeps real sequences with many tracks from
  being named for small model errors that the test resolves (VGG house 0-9 from the
  images: T = 34.4 on 4-5 with F_j(est) / F_j* = 1.26, rotation errors 0.05-0.27 deg;
  the named cases below have 2.9 to 23); under the null it only matters for pairs of
  fewer than about 10 points (E[T_j] <= 5 against F_j* about (n_j - 5) s^2).

With more than MAX_POINTS points in a pair the test uses an even subset of them: the
m-view estimate, which uses all the data, is still the efficient one relative to the
subset's pair alone, so the bound holds; gross conflicts (the named cases below have
20-33 points per pair) keep their power, and the cost stays bounded.

Every pair gets its score, the Gauss-Newton predicted decrease at the estimate (one
vectorized pass with forward-difference probes).  A pair whose score is below GATE of
the threshold, in the pooled level s^2 or in its own level when that is lower, counts
with its quadratic-model minimum (value - score); the others are refined from both
starts until the predicted decrease is below SCORE_STOP of the threshold.  A refinement that stops
unconverged counts with its last value, an upper bound on F_j*: a lower bound on T_j,
so the test never names more than it should.  Cost: about m - 1 small vectorized
passes over at most MAX_POINTS points; no CasADi, no extra m-view solve.

Measured (docs/real_images.md, "Wrong or ill-conditioned estimates"; benchmarks/bench_consistency.py):
every wrong local minimum of XX-YY-XY at 3 px over seeds 0-299 named (7 of 7), no right
estimate of the 688 converged generic trials of benchmarks/bench_degeneracy.py (largest T
14.9), templeRing 13-16-19 with SIFT named (T = 74.9 and 181.8), no real sequence that works.

References: paper eq. 4.17 (two views), 4.18, Section 5 (Hessian, noise), Comment 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.geometry import cross3, dot3, hat_stack, norms, so3_exp, so3_exp_stack

Z_999 = 3.090  # one-sided 0.1% normal quantile
PAIR_DOF = 5  # a two-view motion: rotation and translation direction
STEPS = 12  # Gauss-Newton steps per pair at most
SCORE_STOP = 0.05  # stop once the predicted decrease is below this fraction of the threshold x s^2
GATE = 0.25  # a pair whose score is below this fraction of the threshold is not refined
MAX_POINTS = 300  # points per pair at most (an even subset: the test stays valid, its cost bounded)
EXCESS_MIN = 2.0  # F_j(est) / F_j* above which a significant conflict is also a large one
FD_STEP = 1e-7  # forward-difference step of the pair Jacobian (radians)


@dataclass(frozen=True)
class PairFit:
    """One consecutive pair: its F_n at the estimate and alone, and the statistic T."""

    pair: str
    points: int
    at_estimate: float  # F_j(est), two-view terms at the estimate's pair motion
    alone: float  # F_j*, the two-view minimum nearest to it (an upper bound when not converged)
    statistic: float  # T_j = (F_j(est) - F_j*) / s^2
    threshold: float  # 5 F(5, dof) at 0.999
    rotation_shift_deg: float = 0.0  # rotation angle between the estimate's pair and the pair alone
    translation_shift_deg: float = 0.0  # angle between their translation directions
    rotation_std_deg: float = float("nan")  # the estimate's predicted std of this pair (8 sigma^2 H^-1)
    translation_std_deg: float = float("nan")

    @property
    def consistent(self) -> bool:
        """Not both significant (T_j above the threshold) and large (the conflict costs the pair more
        than all of its noise: F_j(est) above EXCESS_MIN x F_j*)."""
        return not (self.statistic > self.threshold and self.at_estimate > EXCESS_MIN * self.alone)


@dataclass(frozen=True)
class Consistency:
    """Verdict of :func:`pair_consistency`; ``status`` "consistent", "inconsistent" or "untested"."""

    status: str
    pairs: tuple[PairFit, ...]
    sigma2: float  # s^2: the pairs' F_n per degree of freedom (4 sigma^2 in the units of the metric)
    notes: tuple[str, ...]


def f_quantile(d1: float, d2: float, z: float = Z_999) -> float:
    """Quantile of F(d1, d2) at normal quantile z (Paulson's cube-root approximation, no scipy)."""
    a, b = 1.0 - 2.0 / (9.0 * d2), 1.0 - 2.0 / (9.0 * d1)
    s1, s2 = 2.0 / (9.0 * d1), 2.0 / (9.0 * d2)
    qa = a * a - z * z * s2
    disc = a * a * b * b - qa * (b * b - z * z * s1)
    if qa <= 0 or disc < 0:
        return float("inf")  # too few dof for the approximation: never flag
    u = (a * b + np.sqrt(disc)) / qa
    return float(u**3)


def pair_residuals(Rs: np.ndarray, ps: np.ndarray, a: np.ndarray, b: np.ndarray, Da: np.ndarray,
                   Db: np.ndarray) -> np.ndarray:
    """Whitened two-view residuals (k, n), z = 2 c / sqrt(G), for each motion (R, p) of a stack.

    c = a^T E b with E = R^T hat(p) (x_j^T E_jk x_k = 0, eq. 4.2), G = (E b)^T Da (E b) +
    (E^T a)^T Db (E^T a): sum z^2 is the two-view F_n (4.17).  One pair of
    :func:`pair_residuals_batch`.  References: paper eq. 4.17.
    """
    return pair_residuals_batch(Rs[None], ps[None], a[None], b[None], Da[None], Db[None])[0]


ROW_LAYOUT_MIN = 4096  # (pair, motion, point) triples from which pair_residuals_batch works on coordinate rows


def pair_residuals_batch(Rs: np.ndarray, ps: np.ndarray, a: np.ndarray, b: np.ndarray, Da: np.ndarray,
                         Db: np.ndarray) -> np.ndarray:
    """:func:`pair_residuals` of k pairs with equal point counts: Rs (k, q, 3, 3), ps (k, q, 3),
    a, b (k, n, 3), Da, Db (k, 3, 3); (k, q, n).

    Large stacks are worked on coordinate rows (E b and E^T a as (k, q, 3, n); with diagonal
    metrics whose third entry is 0, noise_metric's blocks for square pixels or calibrated, G is
    summed without the zero terms): the same floating-point result as the matrix products, about
    1.4x faster at 9 pairs x 6 motions x 250 points, slower on small stacks.  References: paper eq. 4.17.
    """
    E = np.swapaxes(Rs, 2, 3) @ hat_stack(ps)  # (k, q, 3, 3)
    if E.shape[0] * E.shape[1] * a.shape[1] >= ROW_LAYOUT_MIN:
        return _residual_rows(E, a, b, Da, Db)
    Eb = b[:, None] @ np.swapaxes(E, 2, 3)  # (k, q, n, 3): E b
    Ea = a[:, None] @ E  # E^T a
    c = dot3(a[:, None], Eb)
    G = dot3(Eb @ Da[:, None], Eb) + dot3(Ea @ Db[:, None], Ea)
    return 2.0 * c / np.sqrt(np.maximum(G, 1e-300))


def _residual_rows(E: np.ndarray, a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray) -> np.ndarray:
    """:func:`pair_residuals_batch` from the essentials E (k, q, 3, 3), on coordinate rows."""
    aT = np.ascontiguousarray(np.swapaxes(a, 1, 2))[:, None]  # (k, 1, 3, n)
    bT = np.ascontiguousarray(np.swapaxes(b, 1, 2))[:, None]
    Eb = E @ bT  # (k, q, 3, n): E b
    Ea = np.swapaxes(E, 2, 3) @ aT  # E^T a
    c = aT[:, :, 0] * Eb[:, :, 0] + aT[:, :, 1] * Eb[:, :, 1] + aT[:, :, 2] * Eb[:, :, 2]
    if not (np.any(Da[:, 0, 1]) or np.any(Db[:, 0, 1]) or np.any(Da[:, 2]) or np.any(Db[:, 2])):
        da0, da1, db0, db1 = (M[:, None, i, i, None] for M in (Da, Db) for i in (0, 1))
        G = ((Eb[:, :, 0] * da0) * Eb[:, :, 0] + (Eb[:, :, 1] * da1) * Eb[:, :, 1]) + (
            (Ea[:, :, 0] * db0) * Ea[:, :, 0] + (Ea[:, :, 1] * db1) * Ea[:, :, 1])
    else:
        DEb = np.swapaxes(Da, 1, 2)[:, None] @ Eb
        DEa = np.swapaxes(Db, 1, 2)[:, None] @ Ea
        G = (DEb[:, :, 0] * Eb[:, :, 0] + DEb[:, :, 1] * Eb[:, :, 1] + DEb[:, :, 2] * Eb[:, :, 2]) + (
            DEa[:, :, 0] * Ea[:, :, 0] + DEa[:, :, 1] * Ea[:, :, 1] + DEa[:, :, 2] * Ea[:, :, 2])
    return 2.0 * c / np.sqrt(np.maximum(G, 1e-300))


def pair_value(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
               p: np.ndarray) -> float:
    """The two-view F_n (4.17) of the points (a, b) at (R, p).  References: paper eq. 4.17."""
    return float(np.sum(pair_residuals(R[None], (p / np.linalg.norm(p))[None], a, b, Da, Db) ** 2))


def pair_values(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
                p: np.ndarray) -> np.ndarray:
    """:func:`pair_value` of k pairs at once (R (k, 3, 3), p (k, 3)); (k,)."""
    q = p / norms(p)[:, None]
    return np.sum(pair_residuals_batch(R[:, None], q[:, None], a, b, Da, Db)[:, 0] ** 2, axis=1)


def _tangent(p: np.ndarray) -> np.ndarray:
    """An orthonormal basis (k, 3, 2) of the plane normal to each unit vector of p (k, 3)."""
    e = np.zeros_like(p)
    e[np.arange(len(p)), np.argmin(np.abs(p), axis=1)] = 1.0
    u = cross3(p, e)
    u /= norms(u)[:, None]
    return np.stack([u, cross3(p, u)], axis=2)


def _retract(R: np.ndarray, p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) (k, 3, 3), (k, 3) moved by the tangent steps d (k, 5)."""
    q = p + (_tangent(p) @ d[:, 3:, None])[:, :, 0]
    return so3_exp_stack(d[:, :3]) @ R, q / norms(q)[:, None]


ROTATION_PROBES = np.stack([so3_exp(FD_STEP * e) for e in np.eye(3)])  # exp(h e_k)


def _stack(R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each (R, p) of a stack and its 5 forward-difference probes (3 rotations, 2 translation
    directions): (k, 6, 3, 3), (k, 6, 3)."""
    q = p[:, None] + FD_STEP * np.swapaxes(_tangent(p), 1, 2)  # (k, 2, 3)
    q /= np.sqrt(dot3(q, q))[:, :, None]
    Rs = np.concatenate([R[:, None], ROTATION_PROBES[None] @ R[:, None], R[:, None], R[:, None]], axis=1)
    ps = np.concatenate([np.repeat(p[:, None], 4, axis=1), q], axis=1)
    return Rs, ps


def gauss_newton_steps(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The Gauss-Newton steps argmin |J_i^T d + r_i| of a stack: J (k, d, N) (transposed Jacobians),
    r (k, N); (k, d).  np.linalg.lstsq of each, batched: one thin SVD of the stack, singular
    values below lstsq's default cutoff (machine eps x max(N, d) of the largest) dropped, so a
    rank-deficient J gets lstsq's minimum-norm step (equal to lstsq's to rounding)."""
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

    ``per_pair``: the 5-column least squares by np.linalg.lstsq pair by pair (the refinement: the
    forward-difference Jacobian carries the residuals' rounding times 1 / FD_STEP, and over its
    iterations any other solver moves the refined two-view minima by up to 1e-7 relative); else
    one batched SVD solve (:func:`gauss_newton_steps`, the single score step: equal to lstsq's to
    rounding).  ``weight`` (k, n): residual weights (0 for padding points), batched solve only.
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
    value, step, predicted = np.empty(len(R)), np.empty((len(R), PAIR_DOF)), np.empty(len(R))
    for i in range(len(R)):
        J = Jt[i].T
        step[i] = np.linalg.lstsq(J, -z[i, 0], rcond=None)[0]
        value[i], predicted[i] = np.sum(z[i, 0] ** 2), np.sum((J @ step[i]) ** 2)
    return value, step, predicted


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
    p = p / norms(p)[:, None]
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
    """
    k = len(R)
    R, p = R.copy(), p / norms(p)[:, None]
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


def linear_pair_stack(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`linear_pair` of k pairs at once (a, b (k, n, 3)), batched when every pair is well posed
    (:func:`nec_casadi.solvers.initialization.essential_stack`), else pair by pair (which raises)."""
    from nec_casadi.solvers.initialization import essential_stack

    fit = essential_stack(a, b)
    if fit is not None and np.all(fit[2]):
        return fit[0], fit[1]
    pairs = [linear_pair(ai, bi) for ai, bi in zip(a, b)]
    return np.array([q[0] for q in pairs]), np.array([q[1] for q in pairs])


def consecutive_columns(visible: np.ndarray) -> np.ndarray:
    """(n, m-1): the mask column of each point's constraint on (j, j+1), -1 when it has none.

    A point seen in v_0 < ... < v_{r-1} has its consecutive visible pairs first (4.4 on its
    views, nec_casadi.objective.visibility.visible_pairs): (j, j+1) is column rank(j).
    """
    vis = np.asarray(visible, bool)
    rank = np.cumsum(vis, axis=1) - 1
    both = vis[:, :-1] & vis[:, 1:]
    return np.where(both, rank[:, :-1], -1)


def shift_deg(R1: np.ndarray, p1: np.ndarray, R2: np.ndarray, p2: np.ndarray) -> tuple[float, float]:
    """(rotation angle of R2 R1^T, angle between the lines of p1 and p2), degrees."""
    return shift_degs(R1[None], np.asarray(p1)[None], R2[None], np.asarray(p2)[None])[0]


def shift_degs(R1: np.ndarray, p1: np.ndarray, R2: np.ndarray, p2: np.ndarray) -> list[tuple[float, float]]:
    """:func:`shift_deg` of k motion pairs at once (R (k, 3, 3), p (k, 3))."""
    c = np.clip((np.trace(R2 @ np.swapaxes(R1, 1, 2), axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    q = np.abs(dot3(p1, p2)) / (norms(p1) * norms(p2))
    return list(zip(np.degrees(np.arccos(c)).tolist(), np.degrees(np.arccos(np.minimum(q, 1.0))).tolist()))


def pair_consistency(x: np.ndarray, visible: np.ndarray, D: np.ndarray, mask: np.ndarray, motion,
                     converged: bool = True, loss: str = "trivial", predicted_std=None) -> Consistency:
    """The likelihood-ratio test of the estimate against each consecutive pair alone (module doc).

    x (n, m, 3) calibrated points, visible (n, m), D (m, 3, 3) the noise metric, mask (n, 2m-3)
    at the estimate, ``motion`` the estimate.  Untested with 2 views (the pair is the estimate),
    a robust loss (F_n no sum of squares) or a non-converged solve.
    References: paper eq. 4.17, 4.18.
    """
    n, m, _ = x.shape
    if m < 3 or not converged or loss != "trivial":
        return Consistency("untested", (), float("nan"), ())
    cols = consecutive_columns(visible)
    used = []
    for j in range(m - 1):
        c = cols[:, j]
        ok = c >= 0
        ok[ok] = np.asarray(mask)[np.nonzero(ok)[0], c[ok]] > 0
        idx = np.nonzero(ok)[0]
        used.append(idx[:: -(-idx.size // MAX_POINTS)] if idx.size > MAX_POINTS else idx)  # even subset
    dof = sum(max(len(u) - PAIR_DOF, 0) for u in used)
    if dof < 1 or any(len(u) <= PAIR_DOF for u in used):
        return Consistency("untested", (), float("nan"), ())
    thr = PAIR_DOF * f_quantile(PAIR_DOF, dof)
    Rm, Pm = motion.rotations, motion.translations
    groups = [[j for j in range(m - 1) if len(used[j]) == size] for size in sorted({len(u) for u in used})]

    def batch(js):  # the pairs js (equal point counts) as stacks: a, b, Da, Db
        return (np.stack([x[used[j], j] for j in js]), np.stack([x[used[j], j + 1] for j in js]), D[js],
                D[[j + 1 for j in js]])

    # every pair's score in one vectorized pass: pairs with fewer points padded to the largest count
    size = max(len(u) for u in used)
    pad = [np.concatenate([u, np.full(size - len(u), u[0])]) for u in used]
    weight = np.array([np.arange(size) < len(u) for u in used], float)
    value, predicted, R, p = pair_scores(np.stack([x[u, j] for j, u in enumerate(pad)]),
                                         np.stack([x[u, j + 1] for j, u in enumerate(pad)]), D[:-1], D[1:],
                                         Rm, Pm, weight)
    scores = {j: (float(value[j]), float(predicted[j]), R[j], p[j]) for j in range(m - 1)}
    s2_hat = sum(max(scores[j][0] - scores[j][1], 0.0) for j in range(m - 1)) / dof  # the quadratic models' minima
    gated = []
    for j in range(m - 1):
        value, predicted = scores[j][:2]
        own = max(value - predicted, 0.0) / (len(used[j]) - PAIR_DOF)  # this pair's level, when s2_hat is inflated
        if predicted > GATE * thr * min(s2_hat, own):  # the score is evidence: the likelihood ratio decides
            gated.append(j)
    refined = {}
    stop = SCORE_STOP * thr * s2_hat
    for js in ([j for j in g if j in gated] for g in groups):
        if not js:
            continue
        # from the estimate's side, and from the pair's 8-point motion: the pair may itself sit in a
        # two-view local minimum near the estimate, or in a long valley (templeRing 13-16-19, pair 2-3)
        a, b, Da, Db = batch(js)
        R8, p8 = linear_pair_stack(a, b)
        k = len(js)
        twice = [np.concatenate([v, v]) for v in (a, b, Da, Db)]
        _, alone, R, p, _ = refine_pairs(*twice, np.concatenate([Rm[js], R8]), np.concatenate([Pm[js], p8]),
                                         np.full(2 * k, stop))
        for i, j in enumerate(js):
            w = i if alone[i] <= alone[k + i] else k + i  # the lower run; the estimate's side on a tie
            refined[j] = (float(alone[w]), R[w], p[w])
    fits = []
    for j in range(m - 1):
        value, predicted, R, p = scores[j]
        alone = value - predicted
        if j in refined:
            alone, R, p = refined[j]
        fits.append((j, len(used[j]), value, alone, R, p))
    shifts = shift_degs(Rm, Pm, np.array([f[4] for f in fits]), np.array([f[5] for f in fits]))
    fits = [(j, k, at, alone, sh) for (j, k, at, alone, _, _), sh in zip(fits, shifts)]
    s2 = sum(f[3] for f in fits) / dof
    std = (np.full(m - 1, np.nan), np.full(m - 1, np.nan)) if predicted_std is None else predicted_std
    pairs = tuple(PairFit(f"{j + 1}-{j + 2}", k, at, alone, (at - alone) / s2 if s2 > 0 else 0.0, thr,
                          sh[0], sh[1], float(std[0][j]), float(std[1][j]))
                  for j, k, at, alone, sh in fits)
    bad = [f for f in pairs if not f.consistent]
    notes = ()
    if bad:
        detail = "; ".join(
            f"pair {f.pair}: F_n {f.at_estimate:.4g} at the estimate, {f.alone:.4g} alone, likelihood ratio "
            f"{f.statistic:.1f} (threshold {f.threshold:.1f} at 0.1%), the pair alone {f.rotation_shift_deg:.2g} deg "
            f"of rotation away (predicted std {f.rotation_std_deg:.2g} deg)" for f in bad)
        notes = (
            f"suspect minimum: the {m}-view estimate fits pair(s) {', '.join(f.pair for f in bad)} much worse "
            f"than those two views alone do ({detail}): the next-but-one constraints pull the estimate away from "
            "the consecutive pairs, a wrong local minimum or tracks wrong in a next-but-one pair; its errors may "
            "be far above the predicted uncertainty (try another --init, check the tracks)",)
    return Consistency("inconsistent" if bad else "consistent", pairs, float(s2), notes)
