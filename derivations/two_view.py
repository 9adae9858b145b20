"""The two-view closed form (4.17) from the general expression (4.16).

For m = 2 the Grammian is 1 x 1 and (4.16) collapses to the crossed normalized
epipolar constraint; SymPy compares the general expression (built by the
pseudo-array multiplication of (4.11)) with the printed (4.17) for a generic E,
generic measured x and generic x~, and then with x~ replaced by x (4.18).

References: paper eq. 4.11, 4.16, 4.17, 4.18.
"""

from __future__ import annotations

import sympy as sp
from nec_casadi.derivations.common import E3, Section, check, hat, image_point, is_zero, latex, mat3
from nec_casadi.derivations.multiview import fn_term


def printed_4_17(E, x1, x2, xt1, xt2):
    """(4.17) as printed, one point."""
    num = ((x1.T * E * xt2)[0] + (xt1.T * E * x2)[0]) ** 2
    u, v = hat(E3) * E * xt2, hat(E3) * E.T * xt1
    return num / ((u.T * u)[0] + (v.T * v)[0])


def derive() -> Section:
    E = mat3("e")
    x1, x2 = image_point("x1"), image_point("x2")
    xt1, xt2 = image_point("xt1"), image_point("xt2")
    general = fn_term({(1, 2): E}, [x1, x2], 2, xt=[xt1, xt2])
    ok_417 = is_zero(general - printed_4_17(E, x1, x2, xt1, xt2))
    fn2 = fn_term({(1, 2): E}, [x1, x2], 2)
    c = (x1.T * E * x2)[0]
    u, v = hat(E3) * E * x2, hat(E3) * E.T * x1
    closed = 4 * c**2 / ((u.T * u)[0] + (v.T * v)[0])
    ok_418 = is_zero(fn2 - closed)
    C, N1, N2 = sp.symbols("c N_1 N_2")
    text = f"""\
For $m = 2$, $E\\cdot\\tilde X = [E_{{12}}\\tilde x_2;\\ E_{{12}}^T \\tilde x_1]$ (4.11) and $G$ is the scalar
$\\|\\hat e_3 E_{{12}} \\tilde x_2\\|^2 + \\|\\hat e_3 E_{{12}}^T \\tilde x_1\\|^2$, so each term of (4.16) is
$$\\frac{{(x_1^T E_{{12}} \\tilde x_2 + \\tilde x_1^T E_{{12}} x_2)^2}}
{{\\|\\hat e_3 E_{{12}}\\tilde x_2\\|^2 + \\|\\hat e_3 E_{{12}}^T \\tilde x_1\\|^2}},$$
which SymPy confirms equals (4.17) for generic $E_{{12}}$, $x$, $\\tilde x$.  With $\\tilde x$ replaced by $x$
(4.18) the numerator becomes $(2 x_1^T E_{{12}} x_2)^2$:
$$F_n^{{(m=2)}} = {latex(4 * C**2 / (N1 + N2))},\\quad c = x_1^T E_{{12}} x_2,\\ N_1 = \\|\\hat e_3 E_{{12}} x_2\\|^2,\\
N_2 = \\|\\hat e_3 E_{{12}}^T x_1\\|^2,$$
four times the classical normalized (Sampson) epipolar error; see the next section for what the factor 4 means.
"""
    checks = (
        check("4.16/4.17", "for m = 2 the general expression (4.16) equals the printed closed form (4.17) "
              "(generic E, x, x~)", ok_417),
        check("4.17/4.18", "for m = 2, F_n (x~ = x) = 4 (x1^T E x2)^2 / (||e3^ E x2||^2 + ||e3^ E^T x1||^2)",
              ok_418),
    )
    return Section("two_view", "The two-view closed form (4.17)", text, checks)
