"""Degeneracy judged against the noise: is the translation (and each relative scale) observable?

At exact zero (noise-free pure rotation) the initialization refuses the data
(``initialization.check_baseline``).  With noise a pure rotation, a tiny baseline or
points at infinity still give a "converged" F_n minimum whose translation is noise.
The test here asks whether a rotation alone explains the points *within the noise*:

- sigma^2 from the estimate: sigma^2 = (F_n / 4) / (N - (6m - 7))
  (diagnostics/observability.py: F_n is four times the first-order reprojection error);
- per consecutive pair j, j+1 the best pure-rotation fit x_{j+1} ~ R x_j (Procrustes
  on the bearings, then Gauss-Newton on the whitened transfer residuals
  r = x_{j+1} - pi(R x_j), covariance sigma^2 (D_{j+1} + J D_j J^T), J = d pi(R x) / dx);
  its residual S_R = sum r^T (D_{j+1} + J D_j J^T)^-1 r has 2 n_j - 3 degrees of freedom;
- likelihood-ratio (F) test: T = (S_R / (2 n_j - 3)) / sigma^2 is about F(2 n_j - 3, N - d)
  when the pair is a pure rotation, were F_n's minimum a regular one; the fixed threshold
  1 + z sqrt(2 / (2 n_j - 3) + 2 / (N - d)) (z = 2.33, 1% one-sided) stands for pairs far
  above it, and a pair near it gets the 99th percentile of T under the pure-rotation null
  drawn for its own points (:mod:`nec_casadi.diagnostics.rotation_null`: F_n's minimum over
  an undetermined translation direction is below the chi-square, so T's null is above 1 by
  O(1 / sqrt(n))); T at most its threshold means a rotation explains the pair within the
  noise: its translation direction is not observable, nor are the relative scales next to it;
- the predicted angular standard deviation of each translation (and the std of each
  relative scale) from Cov = 8 sigma^2 H^-1 is reported with it.

Also: too few points left in F_n to determine the 6m - 7 unknowns (e.g. every point left
out after coordinates x 1e12) is a :class:`DegenerateGeometryError`, never "converged".

References: paper Section 6.1 (initialization, T/R ratio), Comment 5, Sections 1 and 5
(Hessian, covariance), eq. 4.9 (D).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from nec_casadi.data.tracks import noise_metric
from nec_casadi.diagnostics import rotation_null as null_rotation
from nec_casadi.diagnostics.consistency import pair_consistency
from nec_casadi.diagnostics.rotation_only import rotation_only_residuals
from nec_casadi.diagnostics.second_start import second_start_notes, wrong_minimum_evidence
from nec_casadi.errors import DegenerateGeometryError

Z_ONE_PERCENT = 2.326  # one-sided 1% normal quantile
SCALE_STD_MAX = 0.5
TEST_POINTS = 5000  # the pure-rotation test uses at most about this many points per pair  # a relative scale with a larger predicted std is "not determined"


@dataclass(frozen=True)
class PairTest:
    """Pure-rotation test of one consecutive pair."""

    pair: str
    points: int
    statistic: float  # T = (S_R / dof) / sigma^2
    threshold: float  # T's 99th percentile under the null when drawn (rotation_null), else the nominal
    translation_std_deg: float
    lower: float = 0.0  # below this T is significantly under 1 (the nominal 1 - z sqrt(...)): a suspect minimum

    @property
    def observable(self) -> bool:
        return not self.statistic <= self.threshold


@dataclass(frozen=True)
class Degeneracy:
    """Verdict of :func:`judge_degeneracy`: notes to add, and whether the result is degenerate."""

    sigma: float
    pairs: tuple[PairTest, ...]
    scale_std: tuple[float, ...]
    notes: tuple[str, ...]
    degenerate: bool
    directions: tuple[str, ...]
    status: str  # "observable", "translation_unobservable", "scale_unobservable" or "untested"
    rotation_std: tuple[float, ...] = ()  # per pair, deg, from 8 sigma^2 H^-1 (empty when untested)
    translation_std: tuple[float, ...] = ()


def minimum_points(m: int) -> int:
    """Fewest points whose 2m-3 constraints each can fix the 6m-7 unknowns: ceil((6m-7)/(2m-3))."""
    return -(-(6 * m - 7) // (2 * m - 3))


def check_enough_points(mask: np.ndarray, m: int, n_total: int) -> None:
    """DegenerateGeometryError when fewer points enter F_n than the unknowns need."""
    used = int(np.sum(np.asarray(mask).sum(axis=1) > 0))
    need = minimum_points(m)
    if used < need:
        raise DegenerateGeometryError(
            f"only {used} of {n_total} points enter F_n (the others have singular Grammians or are "
            f"unseen): at least {need} are needed for the {6 * m - 7} unknowns of {m} views")


def pair_plans(visible: np.ndarray, mask: np.ndarray, dof: int) -> list:
    """Per consecutive pair j with 2 n_j - 3 >= 1 points seen in both views and used in F_n:
    (j, n_j, the points tested (an even subset of at most about TEST_POINTS: linear time, ample
    power), the threshold 1 + z sqrt(2 / dof_r + 2 / dof), dof_r = 2 n' - 3).  When every pair has
    every used point (complete tracks) the plans share one index array.
    References: paper Section 6.1.
    """
    used = np.asarray(mask).sum(axis=1) > 0
    ok = visible[:, :-1] & visible[:, 1:] & used[:, None]  # (n, m-1)
    counts = ok.sum(axis=0)
    n_used = int(used.sum())
    shared = np.nonzero(used)[0][:: max(1, n_used // TEST_POINTS)] if np.all(counts == n_used) else None
    plans = []
    for j, nj in enumerate(int(c) for c in counts):
        if 2 * nj - 3 < 1:
            continue
        idx = shared if shared is not None else np.nonzero(ok[:, j])[0][:: max(1, nj // TEST_POINTS)]
        dof_r = 2 * idx.size - 3
        plans.append((j, nj, idx, 1.0 + Z_ONE_PERCENT * np.sqrt(2.0 / dof_r + 2.0 / max(dof, 1)), dof_r))
    return plans


def rotation_only_python(x: np.ndarray, plans: list, D: np.ndarray, stops: list) -> dict:
    """S_R of each plan (j, n_j, its points, threshold, dof) of :func:`judge_degeneracy` by
    :func:`rotation_only_residuals`, the pairs of equal point counts in one batch; {j: S_R}.
    ``stops``: the settled-verdict thresholds of the plans.  References: paper Section 6.1.
    """
    S = {}
    for size in sorted({p[2].size for p in plans}):  # the pairs of equal point counts in one batch
        group = [p for p in plans if p[2].size == size]
        js = [p[0] for p in group]
        if all(np.array_equal(p[2], group[0][2]) for p in group):  # the same points (complete tracks)
            xs = np.swapaxes(x[group[0][2]], 0, 1)  # (m, n', 3): one gather for all the pairs
            a, b = xs[js], xs[[j + 1 for j in js]]
        else:
            a = np.stack([x[idx, j] for j, _, idx, _, _ in group])
            b = np.stack([x[idx, j + 1] for j, _, idx, _, _ in group])
        stop = np.array([s for p, s in zip(plans, stops) if p[2].size == size])
        res = rotation_only_residuals(a, b, D[js][:, :2, :2], D[[j + 1 for j in js]][:, :2, :2], stop_above=stop)
        S.update({j: float(v) for j, v in zip(js, res)})
    return S


def rotation_only_c(x: np.ndarray, plans: list, D: np.ndarray, stops: list) -> dict:
    """:func:`rotation_only_python` by the generated C (nec_rotation_only.c), every pair in one call;
    the points gathered once (complete tracks: one (m, n', 3) copy whose consecutive views are the
    pairs' a and b).  References: paper Section 6.1.
    """
    from nec_casadi.backends.generated_rotation_only import rotation_only_packed

    js = [p[0] for p in plans]
    first, second = (slice(js[0], js[-1] + 1), slice(js[0] + 1, js[-1] + 2)) if js == list(
        range(js[0], js[0] + len(js))) else (js, [j + 1 for j in js])  # consecutive pairs: views, no copies
    idx0 = plans[0][2]
    if all(p[2] is idx0 or np.array_equal(p[2], idx0) for p in plans):  # complete tracks
        xt = x.transpose(1, 0, 2)
        xs = np.ascontiguousarray(xt if idx0.size == x.shape[0] else xt[:, idx0])  # (m, n', 3): one copy
        a, b = xs[first].reshape(-1, 3), xs[second].reshape(-1, 3)
    else:
        a = np.concatenate([x[idx, j] for j, _, idx, _, _ in plans])
        b = np.concatenate([x[idx, j + 1] for j, _, idx, _, _ in plans])
    counts = np.array([p[2].size for p in plans], np.int32)
    D2 = np.ascontiguousarray(D[:, :2, :2])
    res = rotation_only_packed(counts, np.ascontiguousarray(a, float), np.ascontiguousarray(b, float),
                               np.ascontiguousarray(D2[first]), np.ascontiguousarray(D2[second]),
                               stop_above=np.array(stops, float), m=x.shape[1])
    return {j: float(v) for j, v in zip(js, res)}


def pair_tests(x: np.ndarray, visible: np.ndarray, mask: np.ndarray, D: np.ndarray, sigma: float, dof: int,
               backend: str, tra_std=None) -> list[PairTest]:
    """The pure-rotation test of every consecutive pair with points: T = (S_R / dof_r) / sigma^2 against
    its threshold (the fits stop early once above it).  References: paper Section 6.1.
    """
    plans = pair_plans(visible, mask, dof)
    caps = [null_rotation.cap(thr) for *_, thr, _ in plans]
    stops = [c * dof_r * sigma**2 for c, (*_, dof_r) in zip(caps, plans)]  # above its cap the verdict is settled
    S = (rotation_only_c(x, plans, D, stops) if backend == "c" and plans else
         rotation_only_python(x, plans, D, stops))
    T = {j: float(S[j] / dof_r / sigma**2) for j, _, _, _, dof_r in plans}
    thresholds = {j: float(thr) for j, _, _, thr, _ in plans}
    drawn = [p for p, c in zip(plans, caps) if T[p[0]] < c]  # only these can be pure rotations
    if drawn:
        pairs = [(x[idx, j], x[idx, j + 1], D[j, :2, :2], D[j + 1, :2, :2], dof_r, nj)
                 for j, nj, idx, _, dof_r in drawn]
        drawn_thr = null_rotation.null_thresholds(pairs, dof)
        thresholds.update((p[0], t) for p, t in zip(drawn, drawn_thr) if t is not None)
    return [PairTest(f"{j + 1}-{j + 2}", nj, T[j], thresholds[j],
                     float("nan") if tra_std is None else float(tra_std[j]), 2.0 - float(thr))
            for j, nj, _, thr, _ in plans]


def unconverged_verdict(x: np.ndarray, visible: np.ndarray, mask: np.ndarray, D: np.ndarray, sigma: float,
                        dof: int, backend: str) -> Degeneracy:
    """The pure-rotation test of a solve that ended before a minimum by a flat model (FLAT_STOPS; one out of
    iterations may be far from any minimum, where a rotation can fit as well as the estimate: not tested).

    Its F_n is above the minimum, so sigma^2 from it is an upper bound of the noise and no test of
    observability; what the same statistic still says is whether a pure rotation explains a pair's
    points as well as the estimate does (T at most its threshold).  When it does, the solve's end
    is explained (a flat translation: a pure rotation or a tiny baseline) and said so; no covariance,
    scale or suspect-minimum verdict (those need a minimum).  References: paper Section 6.1.
    """
    tests = pair_tests(x, visible, mask, D, sigma, dof, backend)
    bad = [t for t in tests if not t.observable]
    notes = tuple(f"translation {t.pair} likely not observable: the solve did not converge, and a pure rotation "
                  f"explains the points as well as the estimate does (rotation-only residual {t.statistic:.2f} x "
                  f"the estimate's per dof, threshold {t.threshold:.2f}): a pure rotation or a tiny baseline "
                  "leaves the translation flat" for t in bad)
    directions = tuple(f"translation {t.pair} direction (likely not observable)" for t in bad)
    return Degeneracy(float(sigma), tuple(tests), (), notes, bool(bad), directions,
                      "translation_unobservable" if bad else "untested")


def judge_degeneracy(x: np.ndarray, visible: np.ndarray, K, metric: str, objective: float,
                     mask: np.ndarray, motion, hessian: np.ndarray, converged: bool = True,
                     D: np.ndarray | None = None, backend: str = "python", eigen=None,
                     flat_stop: bool = False) -> Degeneracy:
    """Whether each translation and relative scale is observable at the estimated noise.

    x (n, m, 3) calibrated points, visible (n, m), K as in Tracks, metric "pixel" or
    "calibrated", objective F_n and mask (n, 2m-3) at the estimate, hessian of F_n there;
    ``D`` the noise metric of (K, metric) when already known.  The pure-rotation fits of
    all pairs with equal point counts run as one batch (:func:`rotation_only_residuals`);
    ``backend`` "c": all pairs in one call of the generated C (:func:`rotation_only_c`, the same
    S_R to rounding), "python": numpy; ``eigen``: the eigendecomposition of the symmetrized
    ``hessian`` when known (observability.motion_covariance); ``flat_stop``: a solve not converged
    ended by a flat model (:func:`flat_stop`), then tested by
    :func:`unconverged_verdict`.
    """
    from nec_casadi.diagnostics.observability import motion_covariance, motion_std, noise_sigma

    m = x.shape[1]
    N = float(np.sum(mask))
    sigma, dof = noise_sigma(objective, int(round(N)), m)
    units = "px" if metric == "pixel" else "(calibrated units)"
    if not (np.isfinite(sigma) and sigma > 0):
        return Degeneracy(sigma, (), (), (), False, (), "untested")
    D = noise_metric(K, m, metric) if D is None else np.asarray(D, float)
    if not converged:  # sigma of a non-minimum is no noise level: compare with the estimate's own fit
        if not flat_stop:  # out of iterations or non-finite: perhaps far from any minimum, nothing to say
            return Degeneracy(sigma, (), (), (), False, (), "untested")
        return unconverged_verdict(x, visible, mask, D, sigma, dof, backend)
    try:
        cov = motion_covariance(hessian, objective, int(round(N)), m, eigen=eigen)[0]  # the sensitivity report's
        rot_std, tra_std, scale_std = motion_std(cov, motion)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        rot_std = tra_std = np.full(m - 1, np.nan)
        scale_std = np.full(max(m - 2, 0), np.nan)
    tests = pair_tests(x, visible, mask, D, sigma, dof, backend, tra_std)
    notes, directions = [], []
    bad = [t for t in tests if not t.observable]
    low = [t for t in bad if t.statistic < t.lower]  # significantly below 1
    if low:
        notes.append(f"suspect minimum: a pure rotation fits pair(s) {', '.join(t.pair for t in low)} better "
                     f"than the estimate does (rotation-only residual {min(t.statistic for t in low):.2f} x "
                     "sigma^2 per dof, expected about 1): F_n is at a spurious local minimum, try another start")
    for t in bad:
        notes.append(f"translation {t.pair} not observable at this noise: a pure rotation explains the points "
                     f"within the noise (sigma {sigma:.3g} {units}; rotation-only residual {t.statistic:.2f} x "
                     f"sigma^2 per dof, threshold {t.threshold:.2f}; predicted translation std "
                     f"{t.translation_std_deg:.3g} deg): its direction and the scales next to it are noise")
        directions.append(f"translation {t.pair} direction (not observable at this noise)")
    bad_pairs = {int(t.pair.split("-")[0]) - 1 for t in bad}
    scale_bad = []
    for i, s in enumerate(scale_std):
        if i in bad_pairs or i + 1 in bad_pairs:
            scale_bad.append(i)
        elif not s <= SCALE_STD_MAX:
            scale_bad.append(i)
            notes.append(f"relative scale between translations {i + 1}-{i + 2} and {i + 2}-{i + 3} not "
                         f"determined at this noise: predicted std {100 * s:.0f}%")
            directions.append(f"relative scale {i + 1} (not determined at this noise)")
    status = ("translation_unobservable" if bad else "scale_unobservable" if scale_bad else "observable")
    return Degeneracy(float(sigma), tuple(tests), tuple(float(s) for s in scale_std), tuple(notes),
                      bool(bad or scale_bad), tuple(directions), status,
                      tuple(float(s) for s in rot_std), tuple(float(s) for s in tra_std))


FLAT_STOPS = ("stalled_ill_conditioned", "trust_region_collapsed")  # stops explained by a flat model
# A solve out of iterations after this many crept on a flat model too (F_n on noisy three-view pure rotations:
# 108-118 iterations, 6 of 80 at n = 100, 300); a short budget (max_iterations=1 on generic scenes: 11 false notes
# in 180) ends anywhere, so it is not tested.
LONG_SOLVE_ITERATIONS = 50
def predicted_std(res, mask: np.ndarray, motion) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-pair rotation and translation std (deg) from Cov = 8 sigma^2 H^-1, None if not available."""
    from nec_casadi.diagnostics.observability import sensitivity_report

    try:
        rep = sensitivity_report(res.hessian, res.value, int(np.count_nonzero(mask)), motion)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        return None
    return rep.rotation_deg, rep.translation_deg


def flat_stop(res) -> bool:
    """Whether an unconverged solve ended by a flat model: a FLAT_STOPS status, or out of iterations after
    LONG_SOLVE_ITERATIONS or more (the pure-rotation test of :func:`unconverged_verdict` then runs)."""
    status = str(res.status)
    return status in FLAT_STOPS or (status == "max_iterations" and res.iterations >= LONG_SOLVE_ITERATIONS)


def assess_estimate(res, cost, tracks, x: np.ndarray, mask: np.ndarray, metric: str, motion,
                    options=None, solve=None, counts: tuple | None = None, D: np.ndarray | None = None,
                    visible: np.ndarray | None = None, backend: str = "python", eigen=None) -> Degeneracy:
    """The one hook of the estimate: too few points (an error), observability at the noise,
    the consistency of the estimate with each consecutive pair alone
    (:func:`nec_casadi.diagnostics.consistency.pair_consistency`: wrong minima, tracks wrong in a
    next-but-one pair) and the second-start check (:mod:`nec_casadi.diagnostics.second_start`, run only on
    its :func:`wrong_minimum_evidence`),
    as one :class:`Degeneracy` (notes include those of the last two).

    ``res``: the NewtonResult; ``motion``: the oriented result; ``solve``: the estimate's
    solver for the second start (see :func:`second_start_notes`); ``counts``: the cheirality
    counts (in front, seen) of ``motion`` when known; ``D`` the noise metric of (tracks.K, metric)
    and ``visible`` tracks.visible when known; ``backend`` that of the estimate (its kernels:
    "c" runs the generated C mirrors); ``eigen`` the eigendecomposition of the symmetrized
    ``res.hessian`` when known; the rest as in the estimate.
    """
    check_enough_points(mask, tracks.m, tracks.n)
    visible = tracks.visible if visible is None else visible
    D = noise_metric(tracks.K, tracks.m, metric) if D is None else D
    verdict = judge_degeneracy(x, visible, tracks.K, metric, res.value, mask, motion, res.hessian,
                               res.converged, D, backend, eigen, flat_stop(res))
    std = (verdict.rotation_std, verdict.translation_std) if verdict.rotation_std else (
        predicted_std(res, mask, motion) if res.converged else None)  # the verdict's covariance, when it has one
    pairs = pair_consistency(x, visible, D, mask, motion, res.converged, getattr(cost, "loss", "trivial"), std,
                             backend)
    extra = list(pairs.notes)
    if wrong_minimum_evidence(res, x, visible, motion, counts):
        extra += second_start_notes(cost, x, visible, res.value, res.converged, options, tracks.K, metric,
                                    solve)
    return replace(verdict, notes=verdict.notes + tuple(extra))
