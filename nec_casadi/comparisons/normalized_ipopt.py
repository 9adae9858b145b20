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

References: paper eq. 4.18, 5.1-5.2 (the manifold as constraints).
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


@dataclass(frozen=True)
class NormalizedIpoptResult:
    """Ipopt's minimum of F_n (units^2 of the metric)."""

    motion: Motion
    objective: float
    iterations: int
    time_s: float
    status: str
    converged: bool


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


def solve_normalized_ipopt(
    meas: Measurements, initial: Motion, mask: np.ndarray, options: IpoptOptions | None = None
) -> NormalizedIpoptResult:
    """Minimize F_n by Ipopt from ``initial`` with per-point constraint masks ``mask``."""
    opt = options or IpoptOptions()
    nlp = normalized_ipopt_problem(meas, mask)
    run = run_ipopt("normalized_epipolar_ipopt", nlp, motion_start(initial), meas.m, opt)
    return NormalizedIpoptResult(
        motion_from_vector(run.x, meas.m), run.objective, run.iterations, run.time_s,
        run.status, run.converged,
    )
