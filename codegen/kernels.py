"""Motion-level CasADi kernels of the C backend, in natural coordinates u.

The C solver never differentiates a per-point expression.  It needs, per
motion, the entries e of the essential matrices E_l of (4.4) and their first
and second derivatives; everything per point (G, its solve, the Hessian
assembly 2 W^T G^-1 W - 2 Y^T D Y of nec_casadi.objective.functions) is loops in C.

Natural coordinates u = (omega_1, dp_1, omega_2, dp_2, ..., omega_{m-1}, dp_{m-1})
(6 per motion, interleaved so that constraint (j, k) touches the contiguous
range [6j, 6k)): R_i(u) = R_i (I + W + W^2/2), W = hat(omega_i) (second-order
exact geodesic 5.8), p_i(u) = p_i + dp_i.  The tangent coordinates delta =
(omega, c) of nec_casadi.solvers.manifold map to u linearly, u = T delta with
dp_i = V_i c, plus the sphere's second-order term p_i = P_i (1 - c^T c / 2) + V_i c
(5.9).  So, with g_u = Je_u^T s and H_u = Hessian of s^T e(u),

    Je = Je_u T,    Hess_delta(s^T e) = T^T H_u T - (g_p . P) I_c,

which reproduces motion_jets_5_10 and curvature_5_15 of nec_casadi.objective.functions
exactly (tests/test_codegen.py checks it).  Each E_l depends only on the
coordinates of its own pair: four small kernels (consecutive pair by (4.2),
next-but-one by (5.14); jets and curvature) serve every M, and the C code
scatters their outputs into the columns [6j, 6k) of constraint (j, k).

References: paper eq. 4.2, 4.4, 5.6-5.10, 5.14, 5.15.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from nec_casadi.objective.chart import reprojection_chart_4_3
from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.objective.functions import essential_4_2, essential_5_14
from nec_casadi.objective.functions import hat as _hat


def local_pose(tag: str):
    """R (3x3), p (3), local coordinates z = (omega, dp) and the perturbed (R(z), p(z))."""
    R, p = ca.SX.sym(f"R{tag}", 3, 3), ca.SX.sym(f"p{tag}", 3)
    z = ca.SX.sym(f"z{tag}", 6)
    W = _hat(z[0:3])
    return R, p, z, R @ (ca.SX.eye(3) + W + W @ W / 2), p + z[3:6]


def _local_essential(skip: bool):
    """Inputs, local coordinates z and vec(E_l(z)) of one constraint, by (4.2) or (5.14)."""
    R1, p1, z1, R1z, p1z = local_pose("1")
    E1 = essential_4_2()(R1z, p1z)
    if not skip:
        return [R1, p1], z1, ca.vec(E1)
    R2, p2, z2, R2z, p2z = local_pose("2")
    E2 = essential_4_2()(R2z, p2z)
    return [R1, p1, R2, p2], ca.vertcat(z1, z2), ca.vec(essential_5_14()(E1, R1z, E2, R2z))


def _names(skip: bool):
    return ["R1", "p1", "R2", "p2"] if skip else ["R", "p"]


@cache
def essential_jets(skip: bool) -> ca.Function:
    """vec(E_l) and its Jacobian J_l in the constraint's local coordinates, at z = 0.

    Consecutive pair (j, j+1): ``essential_jets_4_2`` (R_j, p_j) -> (e 9, J 9x6),
    z = (omega_j, dp_j).  Next-but-one pair (j, j+2): ``essential_jets_5_14``
    (R_j, p_j, R_{j+1}, p_{j+1}) -> (e 9, J 9x12), z = (omega_j, dp_j, omega_{j+1}, dp_{j+1}),
    i.e. the columns [6j, 6k) of u.  References: paper eq. 4.2, 5.10, 5.14.
    """
    args, z, e = _local_essential(skip)
    zero = ca.DM.zeros(z.shape[0])
    e0 = ca.substitute(e, z, zero)
    J0 = ca.densify(ca.substitute(ca.jacobian(e, z), z, zero))
    name = "essential_jets_5_14" if skip else "essential_jets_4_2"
    return ca.Function(name, args, [e0, J0], _names(skip), ["e", "J"])


@cache
def essential_curvature(skip: bool) -> ca.Function:
    """Hessian in z of s^T vec(E_l(z)) at z = 0 (6x6 or 12x12).

    ``essential_curvature_4_2`` / ``essential_curvature_5_14``: the second
    derivatives of one essential matrix along the geodesics (5.15), before the
    sphere's own curvature term (added in C, see module docstring).
    References: paper eq. 5.10, 5.15.
    """
    args, z, e = _local_essential(skip)
    s = ca.SX.sym("s", 9)
    H = ca.hessian(ca.dot(s, e), z)[0]
    H0 = ca.densify(ca.substitute(H, z, ca.DM.zeros(z.shape[0])))
    name = "essential_curvature_5_14" if skip else "essential_curvature_4_2"
    return ca.Function(name, args + [s], [H0], _names(skip) + ["s"], ["H"])


def all_kernels() -> list[ca.Function]:
    """The kernels of the generated code (independent of M): the four of the essential matrices and
    ``reprojection_chart_4_3`` (objective/chart.py: one (point, view) term of the corrected cost in
    the chart of its 3D point and its derivatives, used by nec_chart.c)."""
    return [essential_jets(False), essential_jets(True), essential_curvature(False), essential_curvature(True),
            reprojection_chart_4_3()]


def motion_jets_u(m: int, R: np.ndarray, P: np.ndarray, s: np.ndarray | None = None):
    """e (9L), Je_u (9L x 6(m-1)) and, with s, H_u: the local kernels scattered (as in C)."""
    Rs = [R[:, 3 * i: 3 * i + 3] for i in range(m - 1)]
    ps = [P[3 * i: 3 * i + 3] for i in range(m - 1)]
    pairs = constraint_pairs(m)
    U = 6 * (m - 1)
    e = np.zeros(9 * len(pairs))
    Ju = np.zeros((9 * len(pairs), U))
    Hu = np.zeros((U, U))
    for l, (j, k) in enumerate(pairs):
        skip = k == j + 2
        args = [Rs[j], ps[j]] + ([Rs[j + 1], ps[j + 1]] if skip else [])
        el, Jl = essential_jets(skip)(*args)
        e[9 * l: 9 * l + 9] = np.array(el).ravel()
        Ju[9 * l: 9 * l + 9, 6 * j: 6 * k] = np.array(Jl)
        if s is not None:
            Hu[6 * j: 6 * k, 6 * j: 6 * k] += np.array(essential_curvature(skip)(*args, s[9 * l: 9 * l + 9]))
    return e, Ju, Hu


def tangent_map(m: int, V: np.ndarray) -> np.ndarray:
    """T with u = T delta (dp_i = V_i c, omega_i = omega_i), (6(m-1)) x (6m-7)."""
    T = np.zeros((6 * (m - 1), 6 * m - 7))
    for i in range(m - 1):
        T[6 * i: 6 * i + 3, 3 * i: 3 * i + 3] = np.eye(3)
        T[6 * i + 3: 6 * i + 6, 3 * (m - 1):] = V[3 * i: 3 * i + 3, :]
    return T


def jets_in_delta(m: int, R: np.ndarray, P: np.ndarray, V: np.ndarray, s: np.ndarray | None = None):
    """Je and Hess_delta(s^T e) from the u kernels (the C backend's composition, in numpy).

    Returns (e, Je) or, with s, (e, Je, H).  References: module docstring; paper eq. 5.15.
    """
    e, Ju, Hu = motion_jets_u(m, R, P, s)
    T = tangent_map(m, V)
    Je = Ju @ T
    if s is None:
        return e, Je
    gu = Ju.T @ s
    gp = np.concatenate([gu[6 * i + 3: 6 * i + 6] for i in range(m - 1)])
    H = T.T @ Hu @ T
    nc = 3 * m - 4
    H[-nc:, -nc:] -= float(gp @ P) * np.eye(nc)
    return e, Je, H
