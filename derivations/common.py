"""Shared pieces of the derivations: the result records, SymPy helpers, exact scenes.

Every topic module exposes ``derive() -> Section``.  A :class:`Section` holds the
Markdown text of the topic (with LaTeX), its :class:`Check` records (one entry of
``checks.json`` each) and its :class:`Erratum` records (``errata.md``).  Values
are rounded or stated as bounds so that the output is identical on every machine.

References: paper eq. 2.1, 4.2 (the objects every module uses).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

import sympy as sp

STATUS_OK, STATUS_FAILED = "verified", "failed"


@dataclass(frozen=True)
class Check:
    """One claim of the paper, how it was checked and the result (an entry of checks.json)."""

    equation: str
    claim: str
    method: str  # "symbolic" | "symbolic+numeric"
    status: str  # "verified" | "failed"
    value: object = None

    def to_json(self) -> dict:
        return {
            "equation": self.equation,
            "claim": self.claim,
            "method": self.method,
            "status": self.status,
            "value": self.value,
        }


@dataclass(frozen=True)
class Erratum:
    """A printed formula that disagrees with what SymPy verifies."""

    equation: str
    printed: str
    corrected: str
    explanation: str
    library: str  # where the library uses the corrected form


@dataclass(frozen=True)
class Section:
    """One topic of derivations.md."""

    key: str
    title: str
    text: str
    checks: tuple[Check, ...] = ()
    errata: tuple[Erratum, ...] = field(default_factory=tuple)


def check(equation: str, claim: str, ok: bool, method: str = "symbolic", value=None) -> Check:
    return Check(equation, claim, method, STATUS_OK if ok else STATUS_FAILED, value)


def hat(v) -> sp.Matrix:
    """hat(v) of (2.1) for a SymPy 3-vector.  References: paper eq. 2.1."""
    return sp.Matrix([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def vec3(name: str) -> sp.Matrix:
    return sp.Matrix(sp.symbols(f"{name}1:4", real=True))


def mat3(name: str) -> sp.Matrix:
    return sp.Matrix(3, 3, sp.symbols(f"{name}1:10", real=True))


def image_point(name: str) -> sp.Matrix:
    """A generic image point (x, y, 1) of the perspective model (4.4, last constraint)."""
    a, b = sp.symbols(f"{name}_x {name}_y", real=True)
    return sp.Matrix([a, b, 1])


def quaternion_rotation(a, b, c, d) -> sp.Matrix:
    """A generic rotation, rational in the (unnormalized) quaternion (a, b, c, d)."""
    n = a**2 + b**2 + c**2 + d**2
    R = sp.Matrix(
        [
            [a**2 + b**2 - c**2 - d**2, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a**2 - b**2 + c**2 - d**2, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a**2 - b**2 - c**2 + d**2],
        ]
    )
    return R / n


def generic_rotation(name: str) -> sp.Matrix:
    return quaternion_rotation(*sp.symbols(f"{name}a {name}b {name}c {name}d", real=True))


def is_zero(M) -> bool:
    """Exact test that every entry of M is identically zero (cancel + expand)."""
    M = sp.Matrix(M) if not isinstance(M, sp.Expr) else sp.Matrix([M])
    return all(sp.expand(sp.cancel(sp.together(e))) == 0 for e in M)


def diag3(a, b, c) -> sp.Matrix:
    return sp.diag(a, b, c)


E3 = sp.Matrix([0, 0, 1])
D_PAPER = hat(E3).T * hat(E3)  # (4.9) block


class ExactRNG:
    """Seeded generator of exact rationals (deterministic on every machine)."""

    def __init__(self, seed: int):
        self._r = random.Random(seed)

    def rational(self, lo: float = -1.0, hi: float = 1.0, den: int = 1000) -> sp.Rational:
        return sp.Rational(self._r.randint(int(lo * den), int(hi * den)), den)

    def vector(self, k: int = 3, lo: float = -1.0, hi: float = 1.0, den: int = 1000) -> sp.Matrix:
        return sp.Matrix([self.rational(lo, hi, den) for _ in range(k)])

    def rotation(self) -> sp.Matrix:
        """A random exact rational rotation (quaternion with small integer entries)."""
        while True:
            q = [self._r.randint(-6, 6) for _ in range(4)]
            if q[0] != 0 and sum(v * v for v in q) > 0:
                return quaternion_rotation(*[sp.Integer(v) for v in q])


def bound_text(x: float, bound: float) -> str:
    """A machine-independent statement of a small residual against its threshold."""
    return f"below {bound:.0e}" if x < bound else f"above {bound:.0e}"


def rounded(x: float, digits: int = 3) -> float:
    """Round to ``digits`` significant digits (stable across machines for well-posed values)."""
    if x == 0:
        return 0.0
    return float(f"{x:.{digits}g}")


def latex(expr) -> str:
    return sp.latex(expr)
