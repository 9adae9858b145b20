"""F_n (4.18) posed to Ipopt: unit quaternions and the unit-norm stacked translation
as equality constraints, exact Hessian of the Lagrangian by CasADi.

The per-point kernel (same constraint masks as the Riemannian Newton solver) is
mapped over the points of each visibility pattern in an MX graph, so the
expression size does not grow with n.  This is the same objective as
:mod:`nec_casadi.backends.casadi_vm`, minimized by a general-purpose constrained solver
instead of the Riemannian Newton method of Section 5.

Cost: the exact Hessian of the Lagrangian through the symbolic solve of each
point's G is evaluated by CasADi AD over the mapped kernel; it dominates
(about 1.7 s per evaluation at (m, n) = (6, 200), benchmarks/bench_methods.py).
A lifted form (y_i with G_i y_i = b_i as constraints) was tried and rejected: it
was slower and diverged at (6, 200).

Masks: as the Riemannian Newton solve (:func:`nec_casadi.solvers.estimate.estimate_motion`),
Ipopt starts on the masks the selection rule gives at the start and ends on the final ones.
At a degenerate start (e.g. parallel translations and equal rotations) the final masks
make a point's Grammian singular there, and F_n is 0/0.  The masks of a reduced point may
tie no two consecutive translations together; F_n on them is then invariant under reversing
the translations of each untied group, whose sign the first solve leaves arbitrary: it is
fixed by cheirality before the second solve (as the initialization fixes it).

References: paper eq. 4.18, 5.1-5.2 (the manifold as constraints), Comment 1, Section 6.1.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from nec_casadi.comparisons.constrained import (
    IpoptOptions,
    Measurements,
    essentials_symbolic,
    motion_from_vector,
    motion_start,
    pairs_of_mask,
    quat_to_rotation,
    run_ipopt,
)
from nec_casadi.data.motion import Motion
from nec_casadi.solvers.initialization import signed_front_counts


@dataclass(frozen=True)
class NormalizedIpoptResult:
    """Ipopt's minimum of F_n (units^2 of the metric).

    ``stages``: Ipopt solves run (2: first on the start masks); ``message``: what Ipopt or
    CasADi printed (IpoptRun.message), or which solve failed.
    """

    motion: Motion
    objective: float
    iterations: int
    time_s: float
    status: str
    converged: bool
    stages: int = 1
    message: str = ""


def normalized_ipopt_problem(meas: Measurements, mask: np.ndarray) -> dict:
    """The NLP {x, f, g} of F_n with |q_i|^2 = 1 and |P|^2 = 1.  References: paper eq. 4.18.

    Points are grouped by visibility pattern; each group maps the kernel of its r
    visible views (``normalized_epipolar_4_18_sub``, nec_casadi.objective.visibility), so
    tracks with missing views get the same F_n as the Riemannian Newton solver.
    """
    from nec_casadi.objective.visibility import group_by_visibility, normalized_epipolar_4_18_sub

    m = meas.m
    pairs = pairs_of_mask(meas, mask)
    col = {p: i for i, p in enumerate(pairs)}
    q = ca.MX.sym("q", 4 * (m - 1))
    P = ca.MX.sym("P", 3 * (m - 1))
    Rs = [quat_to_rotation(ca.vertsplit(q[4 * i: 4 * i + 4])) for i in range(m - 1)]
    ps = [P[3 * i: 3 * i + 3] for i in range(m - 1)]
    E = dict(zip(pairs, essentials_symbolic(Rs, ps, m, pairs)))
    groups, _ = group_by_visibility(meas.visible)
    f = 0
    for g in groups:
        v = list(g.views)
        X = np.ascontiguousarray(meas.x[g.index][:, v].reshape(g.index.size, -1).T)
        Dflat = np.concatenate([meas.D[j].T.reshape(-1) for j in v])
        e = ca.vertcat(*[ca.vec(E[p]) for p in g.pairs])
        W = np.ascontiguousarray(mask[np.ix_(g.index, [col[p] for p in g.pairs])].T)
        f += ca.sum2(normalized_epipolar_4_18_sub(len(v)).map(g.index.size, "serial")(X, Dflat, e, W))
    g_ = [ca.sumsqr(q[4 * i: 4 * i + 4]) - 1 for i in range(m - 1)] + [ca.sumsqr(P) - 1]
    return {"x": ca.vertcat(q, P), "f": f, "g": ca.vertcat(*g_)}


def tied_groups(meas: Measurements, mask: np.ndarray) -> list[list[int]]:
    """The consecutive translations (0 .. m-2) grouped by the kept constraints of ``mask`` that span
    more than one of them (pair (j, k) with k > j + 1 ties p_j .. p_{k-1}); F_n on ``mask`` is
    invariant under reversing all the translations of one group.  References: paper eq. 5.14."""
    parent = list(range(meas.m - 1))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for l, (j, k) in enumerate(pairs_of_mask(meas, mask)):
        if k > j + 1 and np.any(mask[:, l] > 0):
            for i in range(j + 1, k):
                parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for i in range(meas.m - 1):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())


def orient_groups(meas: Measurements, motion: Motion, mask: np.ndarray) -> Motion:
    """Reverse the translations of each group of :func:`tied_groups` that has decisively more points
    behind the cameras than in front (the rule of solvers.estimate_result.orient_by_cheirality)."""
    front, behind, _ = signed_front_counts(motion, meas.x, meas.visible)
    signs = np.ones(meas.m - 1)
    for g in tied_groups(meas, mask):
        if int(behind[g].sum()) > 2 * int(front[g].sum()):
            signs[g] = -1.0
    return Motion(motion.rotations, motion.translations * signs[:, None]) if np.any(signs < 0) else motion


def _solve(meas: Measurements, begin: Motion, mask: np.ndarray, opt: IpoptOptions):
    return run_ipopt("normalized_epipolar_ipopt", normalized_ipopt_problem(meas, mask), motion_start(begin),
                     meas.m, opt)


def solve_normalized_ipopt(
    meas: Measurements, initial: Motion, mask: np.ndarray, options: IpoptOptions | None = None,
    start_mask: np.ndarray | None = None,
) -> NormalizedIpoptResult:
    """Minimize F_n by Ipopt from ``initial`` with per-point constraint masks ``mask``.

    ``start_mask``: the masks of the selection rule at ``initial`` (the Riemannian Newton's first
    solve), same layout as ``mask``; when they differ, Ipopt minimizes F_n on them first, then
    on ``mask`` from there (translation signs the first masks leave free oriented by
    :func:`orient_groups`).  A failed first solve is the result (``message`` says so).
    """
    opt = options or IpoptOptions()
    begin, iterations, time_s, stages = initial, 0, 0.0, 1
    if start_mask is not None and not np.array_equal(np.asarray(start_mask) > 0, np.asarray(mask) > 0):
        first = _solve(meas, initial, start_mask, opt)
        iterations, time_s, stages = first.iterations, first.time_s, 2
        if not first.converged:
            note = f"the first solve (the masks selected at the start) ended {first.status}"
            return NormalizedIpoptResult(motion_from_vector(first.x, meas.m), first.objective, first.iterations,
                                         first.time_s, first.status, False, 1,
                                         note + (f": {first.message}" if first.message else ""))
        begin = orient_groups(meas, motion_from_vector(first.x, meas.m), start_mask)
    run = _solve(meas, begin, mask, opt)
    return NormalizedIpoptResult(
        motion_from_vector(run.x, meas.m), run.objective, iterations + run.iterations, time_s + run.time_s,
        run.status, run.converged, stages, run.message,
    )
