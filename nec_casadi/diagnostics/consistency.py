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

from nec_casadi.geometry import so3_exp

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
    (E^T a)^T Db (E^T a): sum z^2 is the two-view F_n (4.17).  References: paper eq. 4.17.
    """
    P = np.zeros((len(ps), 3, 3))
    P[:, 0, 1], P[:, 0, 2], P[:, 1, 2] = -ps[:, 2], ps[:, 1], -ps[:, 0]
    P -= np.transpose(P, (0, 2, 1))  # hat(p) of each motion
    E = np.transpose(Rs, (0, 2, 1)) @ P  # (k, 3, 3)
    Eb = np.matmul(b[None], np.transpose(E, (0, 2, 1)))  # (k, n, 3): E b
    Ea = np.matmul(a[None], E)  # E^T a
    c = np.sum(a[None] * Eb, axis=2)
    G = np.sum((Eb @ Da) * Eb, axis=2) + np.sum((Ea @ Db) * Ea, axis=2)
    return 2.0 * c / np.sqrt(np.maximum(G, 1e-300))


def pair_value(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
               p: np.ndarray) -> float:
    """The two-view F_n (4.17) of the points (a, b) at (R, p).  References: paper eq. 4.17."""
    return float(np.sum(pair_residuals(R[None], (p / np.linalg.norm(p))[None], a, b, Da, Db) ** 2))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors (np.cross costs about 0.1 ms a call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _tangent(p: np.ndarray) -> np.ndarray:
    """An orthonormal basis (3, 2) of the plane normal to the unit vector p."""
    e = np.zeros(3)
    e[int(np.argmin(np.abs(p)))] = 1.0
    u = _cross(p, e)
    u /= np.sqrt(u @ u)
    return np.stack([u, _cross(p, u)], axis=1)


def _retract(R: np.ndarray, p: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = p + _tangent(p) @ d[3:]
    return so3_exp(d[:3]) @ R, q / np.linalg.norm(q)


ROTATION_PROBES = np.stack([so3_exp(FD_STEP * e) for e in np.eye(3)])  # exp(h e_k)


def _stack(R: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, p) and its 5 forward-difference probes (3 rotations, 2 translation directions)."""
    q = p[None] + FD_STEP * _tangent(p).T  # (2, 3)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    Rs = np.concatenate([R[None], ROTATION_PROBES @ R, np.stack([R, R])])
    ps = np.concatenate([np.stack([p] * 4), q])
    return Rs, ps


def _gauss_newton_step(R: np.ndarray, p: np.ndarray, a, b, Da, Db) -> tuple[float, np.ndarray, float]:
    """(F at (R, p), the Gauss-Newton step, its predicted decrease of F: the score statistic x s^2)."""
    Rs, ps = _stack(R, p)
    z = pair_residuals(Rs, ps, a, b, Da, Db)
    J = ((z[1:] - z[0]) / FD_STEP).T  # (n, 5), forward differences
    step, *_ = np.linalg.lstsq(J, -z[0], rcond=None)
    return float(np.sum(z[0] ** 2)), step, float(np.sum((J @ step) ** 2))


def pair_score(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray,
               p: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(F at (R, p), the Gauss-Newton predicted decrease of F there, the R and p after that step):
    the cheap score test.  References: paper eq. 4.17.
    """
    p = p / np.linalg.norm(p)
    value, step, predicted = _gauss_newton_step(R, p, a, b, Da, Db)
    return (value, predicted, *_retract(R, p, step))


def refine_pair(a: np.ndarray, b: np.ndarray, Da: np.ndarray, Db: np.ndarray, R: np.ndarray, p: np.ndarray,
                stop_below: float = 0.0) -> tuple[float, float, np.ndarray, np.ndarray, bool]:
    """(F at (R, p), F at the two-view minimum nearest to it, that minimum's R and p, converged), by
    Gauss-Newton with step halving.

    Converged: the predicted decrease fell below ``stop_below`` (F units); it also stops when
    no step decreases F or after STEPS steps.  References: paper eq. 4.17.
    """
    p = p / np.linalg.norm(p)
    start = best = None
    converged = False
    for _ in range(STEPS):
        value, step, predicted = _gauss_newton_step(R, p, a, b, Da, Db)
        start = value if start is None else start
        best = value
        if predicted < stop_below:
            converged = True
            break
        t = 1.0
        while t > 1e-3:  # step halving: accept the first decrease
            Rn, pn = _retract(R, p, t * step)
            if pair_value(a, b, Da, Db, Rn, pn) < best:
                R, p = Rn, pn
                break
            t *= 0.5
        else:
            break
    return start, min(best, pair_value(a, b, Da, Db, R, p)), R, p, converged


def linear_pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pair's own 8-point motion: a second start of its two-view minimum (near a wrong m-view
    minimum the pair can sit in a two-view local minimum too, or in a long valley).
    References: paper Section 6.1."""
    from nec_casadi.solvers.initialization import decompose_essential, eight_point_essential

    return decompose_essential(eight_point_essential(a, b), a, b)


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
    c = np.clip((np.trace(R2 @ R1.T) - 1.0) / 2.0, -1.0, 1.0)
    q = abs(float(p1 @ p2)) / (np.linalg.norm(p1) * np.linalg.norm(p2))
    return float(np.degrees(np.arccos(c))), float(np.degrees(np.arccos(min(q, 1.0))))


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
    data = [(x[u, j], x[u, j + 1], D[j], D[j + 1], motion.rotations[j], motion.translations[j])
            for j, u in enumerate(used)]
    scores = [pair_score(*d) for d in data]  # one vectorized pass per pair
    s2_hat = sum(max(s[0] - s[1], 0.0) for s in scores) / dof  # the pairs' minima by their quadratic models
    fits = []
    for (j, u), d, (value, predicted, R, p) in zip(enumerate(used), data, scores):
        alone = value - predicted
        own = max(value - predicted, 0.0) / (len(u) - PAIR_DOF)  # this pair's level, when s2_hat is inflated
        if predicted > GATE * thr * min(s2_hat, own):  # the score is evidence: the likelihood ratio decides
            stop = SCORE_STOP * thr * s2_hat
            # from the estimate's side, and from the pair's 8-point motion: the pair may itself sit in a
            # two-view local minimum near the estimate, or in a long valley (templeRing 13-16-19, pair 2-3)
            runs = [refine_pair(*d, stop_below=stop), refine_pair(*d[:4], *linear_pair(d[0], d[1]), stop_below=stop)]
            _, alone, R, p, _ = min(runs, key=lambda r: r[1])
        fits.append((j, len(u), value, alone, shift_deg(d[4], d[5], R, p)))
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
