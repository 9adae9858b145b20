"""A second start: is a converged solve a local minimum that a cheap other start beats?

Wrong minima of F_n are a small-n, m >= 3 effect (benchmarks/bench_degeneracy.py).  When the first solve
shows evidence of a poor basin (:func:`wrong_minimum_evidence`: a long solve, or a pair with points behind
its cameras), :func:`second_start_notes` solves again from truth-free starts (the 8-point pairs with unit
relative scales; for m >= 4 and few points each pair refined alone, then the scales) and adds a "suspect
minimum" note when one reaches a much lower F_n.  The result is not replaced: this is a diagnostic
(better starts: docs/optimality.md); :func:`nec_casadi.diagnostics.degeneracy.assess_estimate` runs it.

References: paper Section 6.1 (initialization, cheirality, relative scales).
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.tracks import noise_metric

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
    from nec_casadi.solvers.newton import DEFAULT_OPTIONS, riemannian_newton

    n, m, _ = x.shape
    if m < 3 or n > SECOND_START_MAX_POINTS or not converged or not np.all(visible):
        return []
    starts = [("the 8-point pairs with unit relative scales", lambda: unit_scale_start(x))]
    if m >= 4 and n <= PAIRWISE_MAX_POINTS:
        starts.append(("each pair refined alone, then the scales", lambda: pairwise_start(x, K, metric, options)))
    opt = options or DEFAULT_OPTIONS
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
