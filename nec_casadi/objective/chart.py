"""The corrected cost of a fully constrained point in the chart of its 3D point, as CasADi Functions.

For a point with all 2r-3 constraints of (4.4) kept (mask 1) and seen in r views, the
feasible set {x~ : x~_j^T E_jk x~_k = 0} is, near a regular point, the set of projections
x~_k = pi([A_k | b_k] X) of one homogeneous 3D point X (A_k, b_k: the camera of view k
relative to view 1).  Both sets are 3-dimensional; each new view's point is fixed by the two
epipolar lines of (k-1, k) and (k-2, k).  So the per-point minimum of (4.3),

    t = 4 min_{x~ on (4.4)} sum_k |x~_k - x_k|^2_{D_k^+},

equals 4 min_X sum_k d_k^T W_k d_k with d_k = pi(h_k) - x_k, h_k = [A_k | b_k] X,
W_k = (D_k's 2x2 block)^-1, and its derivatives in the motion follow from 3 unknowns per
point instead of the 4r-3 of the KKT system (objective/corrected.py constrained_kkt_4_5):

    the chart X = Xh + N c (Xh unit in R^4, N an orthonormal basis of its complement),
    g_a   = dt/da at the stationary c = 0            (envelope, as the multipliers' l_e),
    H_red = H_aa - H_ac H_cc^-1 H_ca                 (implicit function theorem),

with a the entries (vec A_k column-major, b_k) of the cameras.  In the motion's tangent
coordinates: gradient Ja^T sum g_a, Hessian Ja^T (sum H_red) Ja + camera_poses_curvature(sum g_a).
H_red is chart-independent at a stationary point.  Checked in derivations/ and against the
KKT path (tests/solvers/test_corrected_chart.py).

References: paper eq. 4.1, 4.3-4.4, 5.6-5.10, 5.15.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from nec_casadi.objective.functions import geodesic_point, motion_symbols


@cache
def reprojection_chart_4_3() -> ca.Function:
    """One (point, view) term 4 d^T W d and its derivatives in (c, a) at the chart centre c = 0.

    Inputs: x (2, the measured image-plane point of the view), W (2x2, the inverse of D's
    2x2 block), Xh (4, the homogeneous point), N (4x3, basis of Xh's complement), a (12:
    vec(A) column-major, then b).  Outputs t, g_c (3), H_cc (3x3), g_a (12), H_aa (12x12),
    H_ac (12x3), all at c = 0.  References: paper eq. 4.1, 4.3.
    """
    x, W = ca.SX.sym("x", 2), ca.SX.sym("W", 2, 2)
    Xh, N, a = ca.SX.sym("Xh", 4), ca.SX.sym("N", 4, 3), ca.SX.sym("a", 12)
    c = ca.SX.sym("c", 3)
    A, b = ca.reshape(a[:9], 3, 3), a[9:12]
    X = Xh + N @ c
    h = A @ X[:3] + b * X[3]
    d = h[:2] / h[2] - x
    t = 4 * ca.dot(d, W @ d)
    z = ca.vertcat(c, a)
    H, g = ca.hessian(t, z)
    out = [t, g[:3], H[:3, :3], g[3:], H[3:, 3:], H[3:, :3]]
    out = ca.substitute(out, [c], [ca.SX.zeros(3)])
    return ca.Function("reprojection_chart_4_3", [x, W, Xh, N, a], out,
                       ["x", "W", "Xh", "N", "a"], ["t", "g_c", "H_cc", "g_a", "H_aa", "H_ac"])


def _camera_poses(Rs, ps, m):
    """(A_k, b_k) of views 2..m relative to view 1 (q_k = A_k q_1 + b_k), stacked as a (12(m-1))."""
    A, b = ca.SX.eye(3), ca.SX.zeros(3)
    out = []
    for i in range(m - 1):
        A, b = Rs[i] @ A, Rs[i] @ b + ps[i]
        out += [ca.vec(A), b]
    return ca.vertcat(*out)


@cache
def camera_poses_jets(m: int) -> ca.Function:
    """a (the cameras of views 2..m, 12(m-1)) and Ja = da/ddelta along the geodesics.

    Inputs R, P, V as motion_jets_5_10.  References: paper eq. 4.1, 5.6-5.10.
    """
    R, P, V, delta = motion_symbols(m)
    a = _camera_poses(*geodesic_point(R, P, V, delta, m), m)
    zero = ca.DM.zeros(6 * m - 7)
    a0, Ja0 = ca.substitute([a, ca.jacobian(a, delta)], [delta], [zero])
    return ca.Function(f"camera_poses_jets_m{m}", [R, P, V], [a0, Ja0], ["R", "P", "V"], ["a", "Ja"])


@cache
def camera_poses_curvature(m: int) -> ca.Function:
    """Hessian of s^T a(delta) at delta = 0 (the second derivatives of the cameras, as 5.15)."""
    R, P, V, delta = motion_symbols(m)
    s = ca.SX.sym("s", 12 * (m - 1))
    a = _camera_poses(*geodesic_point(R, P, V, delta, m), m)
    H = ca.substitute(ca.hessian(ca.dot(s, a), delta)[0], delta, ca.DM.zeros(6 * m - 7))
    return ca.Function(f"camera_poses_curvature_m{m}", [R, P, V, s], [H], ["R", "P", "V", "s"], ["H"])
