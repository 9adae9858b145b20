"""Motion-level CasADi kernels of the C backend, in natural coordinates u.

The C solver never differentiates a per-point expression.  It needs, per
motion, the entries e of the essential matrices E_l of (4.4) and their first
and second derivatives; everything per point (G, its solve, the Hessian
assembly 2 W^T G^-1 W - 2 Y^T D Y of nec_casadi.objective) is loops in C.

Natural coordinates u = (omega_1, dp_1, omega_2, dp_2, ..., omega_{m-1}, dp_{m-1})
(6 per motion, interleaved so that constraint (j, k) touches the contiguous
range [6j, 6k)): R_i(u) = R_i (I + W + W^2/2), W = hat(omega_i) (second-order
exact geodesic 5.8), p_i(u) = p_i + dp_i.  The tangent coordinates delta =
(omega, c) of nec_casadi.manifold map to u linearly, u = T delta with
dp_i = V_i c, plus the sphere's second-order term p_i = P_i (1 - c^T c / 2) + V_i c
(5.9).  So, with g_u = Je_u^T s and H_u = Hessian of s^T e(u),

    Je = Je_u T,    Hess_delta(s^T e) = T^T H_u T - (g_p . P) I_c,

which reproduces motion_jets_5_10 and curvature_5_15 of nec_casadi.objective
exactly (tests/test_codegen.py checks it); the kernel size grows only linearly
with m (one block per constraint) instead of with the whole per-point Hessian.

References: paper eq. 4.2, 4.4, 5.6-5.10, 5.14, 5.15.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from nec_casadi.constraints import constraint_pairs
from nec_casadi.objective import essential_4_2, essential_5_14


def _hat(v):
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]), ca.horzcat(-v[1], v[0], 0)
    )


def _essentials_u(m: int):
    """Symbols R (3 x 3(m-1)), p (3(m-1)), u (6(m-1)) and e(u) (9L), by (4.2) and (5.14)."""
    R = ca.SX.sym("R", 3, 3 * (m - 1))
    p = ca.SX.sym("p", 3 * (m - 1))
    u = ca.SX.sym("u", 6 * (m - 1))
    ess, skip = essential_4_2(), essential_5_14()
    Rs, Ec = [], []
    for i in range(m - 1):
        W = _hat(u[6 * i: 6 * i + 3])
        Ri = R[:, 3 * i: 3 * i + 3] @ (ca.SX.eye(3) + W + W @ W / 2)
        Rs.append(Ri)
        Ec.append(ess(Ri, p[3 * i: 3 * i + 3] + u[6 * i + 3: 6 * i + 6]))
    es = []
    for j, k in constraint_pairs(m):
        E = Ec[j] if k == j + 1 else skip(Ec[j], Rs[j], Ec[j + 1], Rs[j + 1])
        es.append(ca.vec(E))
    return R, p, u, ca.vertcat(*es)


@cache
def essential_jets_5_10(m: int) -> ca.Function:
    """e (all E_l entries, column-major, stacked) and Je_u = de/du at u = 0.

    Inputs R = [R_1 ... R_{m-1}] (3 x 3(m-1)), p (3(m-1)).  Output Je_u is dense
    (9L x 6(m-1)); its nonzeros of constraint (j, k) lie in columns [6j, 6k).
    References: paper eq. 4.2, 5.10, 5.14.
    """
    R, p, u, e = _essentials_u(m)
    z = ca.DM.zeros(u.shape[0])
    e0 = ca.substitute(e, u, z)
    J0 = ca.densify(ca.substitute(ca.jacobian(e, u), u, z))
    return ca.Function(f"essential_jets_5_10_m{m}", [R, p], [e0, J0], ["R", "p"], ["e", "Je_u"])


@cache
def essential_curvature_5_15(m: int) -> ca.Function:
    """H_u = Hessian in u of s^T e(u) at u = 0 (dense 6(m-1) x 6(m-1)).

    The second derivatives of the essential matrices along the geodesics (5.15),
    before the sphere's own curvature term (added in C, see module docstring).
    References: paper eq. 5.10, 5.15.
    """
    R, p, u, e = _essentials_u(m)
    s = ca.SX.sym("s", e.shape[0])
    H = ca.hessian(ca.dot(s, e), u)[0]
    H0 = ca.densify(ca.substitute(H, u, ca.DM.zeros(u.shape[0])))
    return ca.Function(f"essential_curvature_5_15_m{m}", [R, p, s], [H0], ["R", "p", "s"], ["H_u"])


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
    e, Ju = (np.array(a) for a in essential_jets_5_10(m)(R, P))
    T = tangent_map(m, V)
    Je = Ju @ T
    if s is None:
        return e.ravel(), Je
    Hu = np.array(essential_curvature_5_15(m)(R, P, s))
    gu = Ju.T @ s
    gp = np.concatenate([gu[6 * i + 3: 6 * i + 6] for i in range(m - 1)])
    H = T.T @ Hu @ T
    nc = 3 * m - 4
    H[-nc:, -nc:] -= float(gp @ P) * np.eye(nc)
    return e.ravel(), Je, H
