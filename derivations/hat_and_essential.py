"""The hat map (2.1), the epipolar constraint (4.1)-(4.2) and E_{j,j+2} (5.14).

Rotations are generic: a rotation matrix rational in an unnormalized quaternion,
so R^T R = I and det R = 1 hold identically and every identity below is an exact
rational-function identity.

References: paper eq. 2.1, 4.1, 4.2, 5.14.
"""

from __future__ import annotations

import sympy as sp
from nec_casadi.derivations.common import (
    Section,
    check,
    generic_rotation,
    hat,
    is_zero,
    latex,
    vec3,
)


def _hat_cross() -> bool:
    p, q = vec3("p"), vec3("q")
    return is_zero(hat(p) * q - p.cross(q))


def _rotation_is_generic() -> bool:
    R = generic_rotation("r")
    return is_zero(R.T * R - sp.eye(3)) and sp.cancel(R.det() - 1) == 0


def _hat_conjugation() -> bool:
    """hat(R p) = R hat(p) R^T, the lemma behind (5.14)."""
    R, p = generic_rotation("r"), vec3("p")
    return is_zero(hat(R * p) - R * hat(p) * R.T)


def _epipolar() -> bool:
    """q_k = R q_j + p, x = q / lambda: x_j^T (R^T hat(p)) x_k = 0 for all q_j, lambdas."""
    R, p, q = generic_rotation("r"), vec3("p"), vec3("q")
    lj, lk = sp.symbols("lambda_j lambda_k", positive=True)
    xj, xk = q / lj, (R * q + p) / lk
    return is_zero((xj.T * R.T * hat(p) * xk)[0])


def _skip_5_14() -> bool:
    R1, R2 = generic_rotation("r"), generic_rotation("s")
    p1, p2 = vec3("p"), vec3("t")
    E1, E2 = R1.T * hat(p1), R2.T * hat(p2)
    R31, p31 = R2 * R1, R2 * p1 + p2  # composition (4.1): q3 = R2 (R1 q1 + p1) + p2
    E13 = R31.T * hat(p31)
    return is_zero(E13 - (E1 * R2.T + R1.T * E2))


def derive() -> Section:
    ok_hat = _hat_cross()
    ok_rot = _rotation_is_generic()
    ok_conj = _hat_conjugation()
    ok_epi = _epipolar()
    ok_skip = _skip_5_14()
    p = vec3("p")
    text = f"""\
With $\\hat p = {latex(hat(p))}$ (2.1), SymPy expands $\\hat p q - p \\times q$ to zero.

Rotations are generic: $R$ is the rational quaternion parametrization
$R(a,b,c,d)$ divided by $a^2+b^2+c^2+d^2$, for which $R^T R = I$ and $\\det R = 1$
hold identically (checked), so every identity below is exact for all rotations.

**Epipolar constraint (4.1)-(4.2).** With $q_k = R_{{kj}} q_j + p_{{kj}}$ and
$x_j = q_j/\\lambda_j$, $x_k = q_k/\\lambda_k$:
$$\\lambda_j \\lambda_k\\, x_j^T R_{{kj}}^T \\hat p_{{kj}} x_k = (R_{{kj}} q_j)^T \\hat p_{{kj}} (R_{{kj}} q_j)
+ (R_{{kj}} q_j)^T (p_{{kj}} \\times p_{{kj}}) = 0,$$
so $E_{{jk}} = R_{{kj}}^T \\hat p_{{kj}}$; SymPy cancels the rational expression to zero.

**Next-but-one essential matrix (5.14).** Composing $q_{{j+2}} = R_2 (R_1 q_j + p_1) + p_2$
gives $R_{{j+2,j}} = R_2 R_1$, $p_{{j+2,j}} = R_2 p_1 + p_2$, and with the lemma
$\\widehat{{R p}} = R \\hat p R^T$ (checked for generic $R$):
$$E_{{j,j+2}} = R_1^T R_2^T (R_2 \\hat p_1 R_2^T + \\hat p_2) = E_{{j,j+1}} R_{{j+2,j+1}}^T + R_{{j+1,j}}^T E_{{j+1,j+2}}.$$
The library builds $E_{{j,j+2}}$ this way (`nec_casadi.objective.functions.essential_5_14`).
"""
    checks = (
        check("2.1", "p x q = hat(p) q for all p, q in R^3", ok_hat),
        check("2.1", "the quaternion parametrization is a generic rotation: R^T R = I, det R = 1",
              ok_rot),
        check("5.14", "lemma: hat(R p) = R hat(p) R^T for every rotation R", ok_conj),
        check("4.1/4.2", "q_k = R_kj q_j + p_kj implies x_j^T E_jk x_k = 0 with E_jk = R_kj^T hat(p_kj)",
              ok_epi),
        check("5.14", "E_{j,j+2} = E_{j,j+1} R_{j+2,j+1}^T + R_{j+1,j}^T E_{j+1,j+2} for generic rotations",
              ok_skip),
    )
    return Section("hat_and_essential", "Hat map, epipolar constraint and E_{j,j+2}", text, checks)
