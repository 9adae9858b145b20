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
passes over at most MAX_POINTS points; no CasADi, no extra m-view solve.  With backend "c"
the scores and refinements run in the generated C (nec_pair_scores.c, the same numbers):
benchmarks/bench_c_pair_scores.py, docs/bench_c_pair_scores.json.

Measured (docs/real_images.md, "Wrong or ill-conditioned estimates"; benchmarks/bench_consistency.py):
every wrong local minimum of XX-YY-XY at 3 px over seeds 0-299 named (7 of 7), no right
estimate of the 688 converged generic trials of benchmarks/bench_degeneracy.py (largest T
14.9), templeRing 13-16-19 with SIFT named (T = 74.9 and 181.8), no real sequence that works.

References: paper eq. 4.17 (two views), 4.18, Section 5 (Hessian, noise), Comment 5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.diagnostics.two_view import PAIR_DOF, linear_pair_stack, pair_scores, refine_pairs
from nec_casadi.geometry import dot3, norms

Z_999 = 3.090  # one-sided 0.1% normal quantile
SCORE_STOP = 0.05  # stop once the predicted decrease is below this fraction of the threshold x s^2
GATE = 0.25  # a pair whose score is below this fraction of the threshold is not refined
MAX_POINTS = 300  # points per pair at most (an even subset: the test stays valid, its cost bounded)
EXCESS_MIN = 2.0  # F_j(est) / F_j* above which a significant conflict is also a large one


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


def used_points(visible: np.ndarray, mask: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The points of each consecutive pair (j, j+1) that the test uses: seen in both views with that
    constraint kept (mask > 0), an even subset of them beyond MAX_POINTS.  (indices, counts): the
    pairs' point indices one pair after another (pair j's are the next counts[j]).
    """
    mask = np.asarray(mask)
    n = mask.shape[0]
    if visible is None or np.asarray(visible).all():  # complete tracks: (j, j+1) is mask column j
        use = mask[:, : m - 1] > 0
        if use.all():  # every consecutive constraint kept (the common case): no search
            idx = np.arange(n) if n <= MAX_POINTS else np.arange(n)[:: -(-n // MAX_POINTS)]
            return np.tile(idx, m - 1), np.full(m - 1, len(idx))
    else:
        cols = consecutive_columns(visible)
        use = np.take_along_axis(mask, np.maximum(cols, 0), axis=1) > 0
        use &= cols >= 0
    pair, idx = np.nonzero(use.T)
    counts = np.bincount(pair, minlength=m - 1)
    if counts.max() > MAX_POINTS:  # an even subset of the larger pairs
        parts = np.split(idx, np.cumsum(counts)[:-1])
        parts = [i[:: -(-i.size // MAX_POINTS)] if i.size > MAX_POINTS else i for i in parts]
        idx, counts = np.concatenate(parts), np.array([len(i) for i in parts])
    return idx, counts


def _scores(x, D, used, Rm, Pm, backend: str):
    """Every pair's (value, predicted decrease, R, p after the step, shifts or None) at the estimate,
    in one pass."""
    m = x.shape[1]
    if backend == "c":
        from nec_casadi.backends.generated_pair_scores import view_pair_scores_c

        return view_pair_scores_c(x, D, np.arange(m - 1), used[1], used[0], Rm, Pm)
    # pairs with fewer points padded to the largest count
    parts = np.split(used[0], np.cumsum(used[1])[:-1])
    size = max(len(u) for u in parts)
    pad = [np.concatenate([u, np.full(size - len(u), u[0])]) for u in parts]
    weight = np.array([np.arange(size) < len(u) for u in parts], float)
    return (*pair_scores(np.stack([x[u, j] for j, u in enumerate(pad)]),
                         np.stack([x[u, j + 1] for j, u in enumerate(pad)]), D[:-1], D[1:], Rm, Pm, weight), None)


def _refined(x, D, used, gated, Rm, Pm, stop: float, backend: str) -> dict:
    """pair -> (F_j*, R, p) of the gated pairs, refined from the estimate's side and from the pair's
    8-point motion (the pair may itself sit in a two-view local minimum near the estimate, or in a long
    valley: templeRing 13-16-19, pair 2-3); the lower run, the estimate's side on a tie."""
    parts = np.split(used[0], np.cumsum(used[1])[:-1])
    sizes = sorted({len(parts[j]) for j in gated})
    runs = []  # (pairs, a, b, 8-point R, p) of each group of equal point counts
    for js in ([j for j in gated if len(parts[j]) == size] for size in sizes):
        a, b = np.stack([x[parts[j], j] for j in js]), np.stack([x[parts[j], j + 1] for j in js])
        runs.append((js, a, b, *linear_pair_stack(a, b, (Rm[js], Pm[js]))))
    refined = {}
    if backend == "c" and runs:
        from nec_casadi.backends.generated_pair_scores import view_pair_refine_c

        js = [j for r in runs for j in r[0]]
        k = len(js)
        R8, p8 = np.concatenate([r[3] for r in runs]), np.concatenate([r[4] for r in runs])
        views = np.array(js + js)
        _, alone, R, p, _, _ = view_pair_refine_c(x, D, views, [len(parts[j]) for j in views],
                                                  np.concatenate([parts[j] for j in views]),
                                                  np.concatenate([Rm[js], R8]), np.concatenate([Pm[js], p8]),
                                                  np.full(2 * k, stop))
        for i, j in enumerate(js):
            w = i if alone[i] <= alone[k + i] else k + i  # the lower run; the estimate's side on a tie
            refined[j] = (float(alone[w]), R[w], p[w])
        return refined
    for js, a, b, R8, p8 in runs:
        k = len(js)
        Da, Db = D[js], D[[j + 1 for j in js]]
        twice = [np.concatenate([v, v]) for v in (a, b, Da, Db)]
        _, alone, R, p, _ = refine_pairs(*twice, np.concatenate([Rm[js], R8]), np.concatenate([Pm[js], p8]),
                                         np.full(2 * k, stop))
        for i, j in enumerate(js):
            w = i if alone[i] <= alone[k + i] else k + i  # the lower run; the estimate's side on a tie
            refined[j] = (float(alone[w]), R[w], p[w])
    return refined


def pair_consistency(x: np.ndarray, visible: np.ndarray, D: np.ndarray, mask: np.ndarray, motion,
                     converged: bool = True, loss: str = "trivial", predicted_std=None,
                     backend: str = "python") -> Consistency:
    """The likelihood-ratio test of the estimate against each consecutive pair alone (module doc).

    x (n, m, 3) calibrated points, visible (n, m), D (m, 3, 3) the noise metric, mask (n, 2m-3)
    at the estimate, ``motion`` the estimate.  Untested with 2 views (the pair is the estimate),
    a robust loss (F_n no sum of squares) or a non-converged solve.  ``backend`` "c": the
    two-view scores and refinements in the generated C (nec_pair_scores.c; the same numbers to
    rounding), "python": numpy.
    References: paper eq. 4.17, 4.18.
    """
    n, m, _ = x.shape
    D = np.asarray(D, float)
    if m < 3 or not converged or loss != "trivial":
        return Consistency("untested", (), float("nan"), ())
    used = used_points(visible, mask, m)
    counts = used[1].tolist()
    dof = sum(max(c - PAIR_DOF, 0) for c in counts)
    if dof < 1 or min(counts) <= PAIR_DOF:
        return Consistency("untested", (), float("nan"), ())
    thr = PAIR_DOF * f_quantile(PAIR_DOF, dof)
    Rm, Pm = motion.rotations, motion.translations
    value, predicted, R, p, shifts = _scores(x, D, used, Rm, Pm, backend)  # every pair's score in one pass
    value, predicted = value.tolist(), predicted.tolist()
    s2_hat = sum(max(v - q, 0.0) for v, q in zip(value, predicted)) / dof  # the quadratic models' minima
    gated = [j for j in range(m - 1)  # the score is evidence (own: this pair's level, when s2_hat is inflated)
             if predicted[j] > GATE * thr * min(s2_hat, max(value[j] - predicted[j], 0.0) / (counts[j] - PAIR_DOF))]
    alone = [v - q for v, q in zip(value, predicted)]
    if gated:
        refined = _refined(x, D, used, gated, Rm, Pm, SCORE_STOP * thr * s2_hat, backend)
        R, p = R.copy(), p.copy()
        for j, (a, Rj, pj) in refined.items():
            alone[j], R[j], p[j] = a, Rj, pj
        shifts = None
    shifts = shift_degs(Rm, Pm, R, p) if shifts is None else shifts.tolist()
    s2 = sum(alone) / dof
    std = (np.full(m - 1, np.nan), np.full(m - 1, np.nan)) if predicted_std is None else predicted_std
    rs, ts = np.asarray(std[0], float).tolist(), np.asarray(std[1], float).tolist()
    pairs = tuple(PairFit(f"{j + 1}-{j + 2}", counts[j], value[j], alone[j],
                          (value[j] - alone[j]) / s2 if s2 > 0 else 0.0, thr, shifts[j][0], shifts[j][1], rs[j], ts[j])
                  for j in range(m - 1))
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
