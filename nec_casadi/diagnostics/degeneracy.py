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
  when the pair is a pure rotation; T at most 1 + z sqrt(2 / (2 n_j - 3) + 2 / (N - d))
  (z = 2.33, 1% one-sided) means a rotation explains the pair within the noise: its
  translation direction is not observable, nor are the relative scales next to it;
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
from nec_casadi.diagnostics.consistency import gauss_newton_steps, pair_consistency
from nec_casadi.errors import DegenerateGeometryError
from nec_casadi.geometry import dot3, project_to_so3, project_to_so3_stack, so3_exp, so3_exp_stack

Z_ONE_PERCENT = 2.326  # one-sided 1% normal quantile
SCALE_STD_MAX = 0.5
TEST_POINTS = 5000  # the pure-rotation test uses at most about this many points per pair  # a relative scale with a larger predicted std is "not determined"


@dataclass(frozen=True)
class PairTest:
    """Pure-rotation test of one consecutive pair."""

    pair: str
    points: int
    statistic: float  # T = (S_R / dof) / sigma^2
    threshold: float
    translation_std_deg: float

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


CACHE_ELEMENTS = 8192  # transfer_batch works on at most about this many (pair, rotation, point) triples at once


def isotropic(D1: np.ndarray, D2: np.ndarray) -> bool:
    """Whether the metrics (k, 2, 2) of :func:`transfer_block` are isotropic (D1) and diagonal (D2)."""
    return not (np.any(D1[:, 0, 1]) or np.any(D2[:, 0, 1])) and np.array_equal(D1[:, 0, 0], D1[:, 1, 1])


def transfer_batch(Rs: np.ndarray, aT: np.ndarray, bT: np.ndarray, D1: np.ndarray, D2: np.ndarray,
                   iso: bool | None = None):
    """:func:`transfer_block` in blocks of points small enough for the cache (about 1.6x faster at
    9 pairs x 4 rotations x 1000 points than one pass over the whole stack).  ``iso``:
    :func:`isotropic` of (D1, D2) when known."""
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
    """
    y = Rs @ aT[:, None]  # (k, q, 3, n): R a, by coordinate
    y0, y1, w = y[:, :, 0], y[:, :, 1], y[:, :, 2]
    length = np.sqrt(aT[:, 0] * aT[:, 0] + aT[:, 1] * aT[:, 1] + aT[:, 2] * aT[:, 2])  # |a| = |R a|
    behind = np.any(w <= 1e-12 * length[:, None], axis=2)
    iw = 1.0 / w
    u0, u1 = y0 * iw, y1 * iw
    r0, r1 = bT[:, None, 0] - u0, bT[:, None, 1] - u1
    R = Rs[..., None]  # (k, q, 3, 3, 1): R[..., i, j, :] broadcasts over the points
    j11 = (R[:, :, 0, 0] - u0 * R[:, :, 2, 0]) * iw
    j12 = (R[:, :, 0, 1] - u0 * R[:, :, 2, 1]) * iw
    j21 = (R[:, :, 1, 0] - u1 * R[:, :, 2, 0]) * iw
    j22 = (R[:, :, 1, 1] - u1 * R[:, :, 2, 1]) * iw
    d11, d12, d22 = (D1[:, i, j, None, None] for i, j in ((0, 0), (0, 1), (1, 1)))
    e11, e12, e22 = (D2[:, i, j, None, None] for i, j in ((0, 0), (0, 1), (1, 1)))
    if iso:
        c11 = e11 + d11 * (j11 * j11 + j12 * j12)  # isotropic D1, diagonal D2 (square pixels)
        c12 = d11 * (j11 * j21 + j12 * j22)
        c22 = e22 + d11 * (j21 * j21 + j22 * j22)
    else:
        c11 = e11 + j11 * (d11 * j11 + d12 * j12) + j12 * (d12 * j11 + d22 * j12)
        c12 = e12 + j11 * (d11 * j21 + d12 * j22) + j12 * (d12 * j21 + d22 * j22)
        c22 = e22 + j21 * (d11 * j21 + d12 * j22) + j22 * (d12 * j21 + d22 * j22)
    s22 = np.sqrt(np.maximum(c22, 1e-300))
    scale = s22 * np.sqrt(np.maximum(c11 * c22 - c12 * c12, 1e-300))
    z = np.empty(y0.shape[:2] + (2,) + y0.shape[2:])
    np.divide(c22 * r0 - c12 * r1, scale, out=z[:, :, 0])
    np.divide(r1, s22, out=z[:, :, 1])
    return z, behind


FD_STEP = 1e-7  # forward-difference step of the rotation-only Gauss-Newton (radians)


PROBES = np.stack([np.eye(3)] + [so3_exp(FD_STEP * np.eye(3)[k]) for k in range(3)])  # I, exp(h e_k)


def _with_probes(R: np.ndarray) -> np.ndarray:
    """Each R of a stack (k, 3, 3) and its three forward-difference probes exp(h e_k) R: (k, 4, 3, 3)."""
    return PROBES[None] @ R[:, None]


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
    """
    aT, bT = np.ascontiguousarray(a.T)[None], np.ascontiguousarray(b[:, :2].T)[None]
    D1, D2 = D1[None], D2[None]
    iso = isotropic(D1, D2)
    na = a / np.sqrt(dot3(a, a))[:, None]
    nb = b / np.sqrt(dot3(b, b))[:, None]
    R = project_to_so3(nb.T @ na)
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
    step, one batched least-squares solve (:func:`nec_casadi.diagnostics.consistency.gauss_newton_steps`);
    each pair keeps its own stop rules (a probe behind the camera, no decrease, the verdict settled),
    and stops alone.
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


def judge_degeneracy(x: np.ndarray, visible: np.ndarray, K, metric: str, objective: float,
                     mask: np.ndarray, motion, hessian: np.ndarray, converged: bool = True,
                     D: np.ndarray | None = None) -> Degeneracy:
    """Whether each translation and relative scale is observable at the estimated noise.

    x (n, m, 3) calibrated points, visible (n, m), K as in Tracks, metric "pixel" or
    "calibrated", objective F_n and mask (n, 2m-3) at the estimate, hessian of F_n there;
    ``D`` the noise metric of (K, metric) when already known.  The pure-rotation fits of
    all pairs with equal point counts run as one batch (:func:`rotation_only_residuals`).
    """
    from nec_casadi.diagnostics.observability import motion_covariance, motion_std, noise_sigma

    m = x.shape[1]
    N = float(np.sum(mask))
    sigma, dof = noise_sigma(objective, int(round(N)), m)
    units = "px" if metric == "pixel" else "(calibrated units)"
    if not (converged and np.isfinite(sigma) and sigma > 0):  # sigma of a non-minimum means nothing
        return Degeneracy(sigma, (), (), (), False, (), "untested")
    try:
        cov = motion_covariance(hessian, objective, int(round(N)), m)[0]  # the sensitivity report's numbers
        rot_std, tra_std, scale_std = motion_std(cov, motion)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        rot_std = tra_std = np.full(m - 1, np.nan)
        scale_std = np.full(max(m - 2, 0), np.nan)
    D = noise_metric(K, m, metric) if D is None else D
    used = np.asarray(mask).sum(axis=1) > 0
    plans = []  # (pair j, its points, the even subset, threshold, dof)
    for j in range(m - 1):
        ok = visible[:, j] & visible[:, j + 1] & used
        nj = int(np.sum(ok))
        if 2 * nj - 3 < 1:
            continue
        idx = np.nonzero(ok)[0][:: max(1, nj // TEST_POINTS)]  # an even subset: linear time, ample power
        dof_r = 2 * idx.size - 3
        plans.append((j, nj, idx, 1.0 + Z_ONE_PERCENT * np.sqrt(2.0 / dof_r + 2.0 / max(dof, 1)), dof_r))
    S = {}
    for size in sorted({p[2].size for p in plans}):  # the pairs of equal point counts in one batch
        group = [p for p in plans if p[2].size == size]
        res = rotation_only_residuals(
            np.stack([x[idx, j] for j, _, idx, _, _ in group]), np.stack([x[idx, j + 1] for j, _, idx, _, _ in group]),
            np.stack([D[j][:2, :2] for j, *_ in group]), np.stack([D[j + 1][:2, :2] for j, *_ in group]),
            stop_above=np.array([thr * dof_r * sigma**2 for *_, thr, dof_r in group]))
        S.update({p[0]: float(v) for p, v in zip(group, res)})
    tests = [PairTest(f"{j + 1}-{j + 2}", nj, float(S[j] / dof_r / sigma**2), float(thr), float(tra_std[j]))
             for j, nj, _, thr, dof_r in plans]
    notes, directions = [], []
    bad = [t for t in tests if not t.observable]
    low = [t for t in bad if t.statistic < 2.0 - t.threshold]  # significantly below 1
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


SECOND_START_MAX_POINTS = 200  # wrong minima are a small-n effect; above this the check is skipped
MUCH_LOWER = 0.8  # a second start below this fraction of F_n makes the result suspect


def unit_scale_start(x: np.ndarray):
    """A truth-free alternative start: the 8-point pairs with unit relative scales (no triangulation)."""
    from nec_casadi.data.motion import Motion
    from nec_casadi.solvers.initialization import decompose_essential, eight_point_essential

    Rs, ps = [], []
    for j in range(x.shape[1] - 1):
        R, p = decompose_essential(eight_point_essential(x[:, j], x[:, j + 1]), x[:, j], x[:, j + 1])
        Rs.append(R)
        ps.append(p)
    return Motion(np.array(Rs), np.array(ps)).normalized()


PAIRWISE_MAX_POINTS = 50  # the pairwise-refined start (m - 1 two-view solves) only for m >= 4 and small n


def pairwise_start(x: np.ndarray, K, metric: str, options=None):
    """A truth-free alternative start: each consecutive pair refined alone by two-view F_n
    Newton from its 8-point estimate, the relative scales then triangulated (Section 6.1)."""
    from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
    from nec_casadi.data.motion import Motion
    from nec_casadi.solvers.initialization import (
        decompose_essential,
        eight_point_essential,
        relative_scale,
    )
    from nec_casadi.solvers.newton import riemannian_newton

    n, m, _ = x.shape
    D = noise_metric(K, m, metric)
    Rs, ps = [], []
    for j in range(m - 1):
        a, b = x[:, j], x[:, j + 1]
        R, p = decompose_essential(eight_point_essential(a, b), a, b)
        cost = NormalizedEpipolarCost(x[:, j:j + 2], D[j:j + 2], np.ones((n, 1)))
        two = riemannian_newton(cost, Motion(R[None], p[None]), options).motion
        Rs.append(two.rotations[0])
        ps.append(two.translations[0] / np.linalg.norm(two.translations[0]))
    scales = [1.0]
    for j in range(m - 2):
        scales.append(scales[-1] * relative_scale(x[:, j], x[:, j + 1], x[:, j + 2], Rs[j], ps[j], Rs[j + 1],
                                                  ps[j + 1]))
    return Motion(np.array(Rs), np.array([ps[j] * scales[j] for j in range(m - 1)])).normalized()


def second_start_notes(cost, x: np.ndarray, visible: np.ndarray, objective: float, converged: bool,
                       options=None, K=None, metric: str = "calibrated", solve=None) -> list[str]:
    """A note when a cheap second start reaches a much lower F_n (the result is a local minimum).

    Starts: the 8-point pairs with unit relative scales; for m >= 4 and n <= PAIRWISE_MAX_POINTS
    also each pair refined alone (:func:`pairwise_start`).  Only for m >= 3 views (with two
    views the second start is the first), complete tracks, at most SECOND_START_MAX_POINTS
    points and a converged first solve.  The result is not
    replaced: this is a diagnostic (better starts: docs/optimality.md).  ``solve``: the
    estimate's own solver, start -> NewtonResult (the C iteration with ``backend="c"``);
    None: :func:`nec_casadi.solvers.newton.riemannian_newton` on ``cost``.
    """
    from nec_casadi.errors import NecError
    from nec_casadi.solvers.newton import NewtonOptions, riemannian_newton

    n, m, _ = x.shape
    if m < 3 or n > SECOND_START_MAX_POINTS or not converged or not np.all(visible):
        return []
    starts = [("the 8-point pairs with unit relative scales", lambda: unit_scale_start(x))]
    if m >= 4 and n <= PAIRWISE_MAX_POINTS:
        starts.append(("each pair refined alone, then the scales", lambda: pairwise_start(x, K, metric, options)))
    opt = options or NewtonOptions()
    if solve is None:
        def solve(start):
            return riemannian_newton(cost, start, opt)
    for name, make in starts:
        try:
            other = solve(make())
        except (NecError, np.linalg.LinAlgError, ValueError):
            continue
        if other.value < MUCH_LOWER * objective:
            return [f"suspect minimum: a second start ({name}) reaches F_n = {other.value:.6g}, "
                    f"{objective / max(other.value, 1e-300):.2g} times lower than this result ({objective:.6g}): "
                    "the result is a local minimum, its errors may be large (try another --init)"]
    return []


SLOW_SOLVE_ITERATIONS = 15  # a first solve longer than this is evidence of a poor basin
FRONT_FRACTION_MIN = 0.95  # fewer points in front of both cameras of some pair: evidence too


def wrong_minimum_evidence(res, x: np.ndarray, visible: np.ndarray, motion, counts: tuple | None = None) -> bool:
    """Cheap evidence that the first solve may sit in a wrong basin (worth a second start).

    A long solve (more than SLOW_SOLVE_ITERATIONS Newton iterations: measured on the
    wrong minima of benchmarks/bench_degeneracy.py, 22-63 iterations against a median
    of 8-12 elsewhere) or a pair with fewer than FRONT_FRACTION_MIN of its points in
    front of both cameras (``counts``: (in front, seen) per pair of ``motion`` when already known).
    References: paper Section 6.1 (cheirality of the 8-point start).
    """
    from nec_casadi.solvers.initialization import front_counts

    n, m, _ = x.shape
    if m < 3 or n > SECOND_START_MAX_POINTS or not res.converged or not np.all(visible):
        return False  # second_start_notes would not run anyway
    if res.iterations > SLOW_SOLVE_ITERATIONS:
        return True
    front, seen = front_counts(motion, x, visible) if counts is None else counts
    return bool(np.any(front[seen > 0] / seen[seen > 0] < FRONT_FRACTION_MIN))


def predicted_std(res, mask: np.ndarray, motion) -> tuple[np.ndarray, np.ndarray] | None:
    """Per-pair rotation and translation std (deg) from Cov = 8 sigma^2 H^-1, None if not available."""
    from nec_casadi.diagnostics.observability import sensitivity_report

    try:
        rep = sensitivity_report(res.hessian, res.value, int(np.count_nonzero(mask)), motion)
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
        return None
    return rep.rotation_deg, rep.translation_deg


def assess_estimate(res, cost, tracks, x: np.ndarray, mask: np.ndarray, metric: str, motion,
                    options=None, solve=None, counts: tuple | None = None, D: np.ndarray | None = None,
                    visible: np.ndarray | None = None) -> Degeneracy:
    """The one hook of the estimate: too few points (an error), observability at the noise,
    the consistency of the estimate with each consecutive pair alone
    (:func:`nec_casadi.diagnostics.consistency.pair_consistency`: wrong minima, tracks wrong in a
    next-but-one pair) and the second-start check (run only on :func:`wrong_minimum_evidence`),
    as one :class:`Degeneracy` (notes include those of the last two).

    ``res``: the NewtonResult; ``motion``: the oriented result; ``solve``: the estimate's
    solver for the second start (see :func:`second_start_notes`); ``counts``: the cheirality
    counts (in front, seen) of ``motion`` when known; ``D`` the noise metric of (tracks.K, metric)
    and ``visible`` tracks.visible when known; the rest as in the estimate.
    """
    check_enough_points(mask, tracks.m, tracks.n)
    visible = tracks.visible if visible is None else visible
    D = noise_metric(tracks.K, tracks.m, metric) if D is None else D
    verdict = judge_degeneracy(x, visible, tracks.K, metric, res.value, mask, motion, res.hessian,
                               res.converged, D)
    std = (verdict.rotation_std, verdict.translation_std) if verdict.rotation_std else (
        predicted_std(res, mask, motion) if res.converged else None)  # the verdict's covariance, when it has one
    pairs = pair_consistency(x, visible, D, mask, motion, res.converged, getattr(cost, "loss", "trivial"), std)
    extra = list(pairs.notes)
    if wrong_minimum_evidence(res, x, visible, motion, counts):
        extra += second_start_notes(cost, x, visible, res.value, res.converged, options, tracks.K, metric,
                                    solve)
    return replace(verdict, notes=verdict.notes + tuple(extra))
