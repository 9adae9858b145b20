"""The motion of m frames: m-1 consecutive rotations and translations.

Convention: motion i maps frame i to frame i+1, q_{i+1} = R_i q_i + p_i
(the paper's R_{i+1,i}, p_{i+1,i}).  The stacked translation
P = [p_1; ...; p_{m-1}] is a point of the sphere S^{3m-4} (unit norm).

References: paper eq. 5.1-5.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.errors import InputError
from nec_casadi.geometry import compose


@dataclass(frozen=True)
class Motion:
    """m-1 consecutive motions; ``translations`` rows are p_i."""

    rotations: np.ndarray  # (m-1, 3, 3)
    translations: np.ndarray  # (m-1, 3)

    def __post_init__(self):
        R = _motion_array(self.rotations, "rotations", (3, 3)).reshape(-1, 3, 3)
        p = _motion_array(self.translations, "translations", (3,)).reshape(-1, 3)
        if R.shape[0] != p.shape[0] or R.shape[0] < 1:
            raise InputError(
                f"motion needs as many rotations as translations (got {R.shape[0]} and {p.shape[0]})"
            )
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(p))):
            raise InputError("motion has NaN or infinite entries")
        object.__setattr__(self, "rotations", R)
        object.__setattr__(self, "translations", p)

    @classmethod
    def trusted(cls, rotations: np.ndarray, translations: np.ndarray) -> Motion:
        """A Motion from float arrays already known to be (m-1, 3, 3) and (m-1, 3) and finite.

        For solver outputs on the hot path (the C backend), where the checks of the
        constructor would cost more than the solve itself.
        """
        motion = object.__new__(cls)
        object.__setattr__(motion, "rotations", rotations)
        object.__setattr__(motion, "translations", translations)
        return motion

    @property
    def views(self) -> int:
        return self.rotations.shape[0] + 1

    @property
    def stacked_translation(self) -> np.ndarray:
        return self.translations.reshape(-1)

    def normalized(self) -> Motion:
        """The same motion with unit-norm stacked translation (paper eq. 5.2)."""
        p = self.translations
        big = float(np.abs(p).max())
        if big == 0.0:
            raise InputError("motion has zero translation: the stacked translation has no direction")
        if not NORM_SAFE[0] <= big <= NORM_SAFE[1]:  # the sum of squares would overflow or underflow
            p = p / big
        return Motion.trusted(self.rotations, p / float(np.linalg.norm(p)))  # finite: each |p_ij| / n <= 1

    def pair(self, j: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_kj, p_kj) mapping frame j to frame k (0-based, j < k)."""
        R, p = np.eye(3), np.zeros(3)
        for i in range(j, k):
            R, p = compose(R, p, self.rotations[i], self.translations[i])
        return R, p

    def camera_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(R_k1, p_k1) of every view k relative to view 1, q_k = R_k1 q_1 + p_k1: (m,3,3), (m,3)."""
        Rs, ps = [np.eye(3)], [np.zeros(3)]
        for k in range(1, self.views):
            R, p = self.pair(0, k)
            Rs.append(R)
            ps.append(p)
        return np.array(Rs), np.array(ps)

    def to_json(self) -> dict:
        return {"rotations": self.rotations.tolist(), "translations": self.translations.tolist()}

    @staticmethod
    def from_json(obj, source: str = "motion") -> Motion:
        """A motion given by the user (truth, --init): JSON numbers, rotations checked as rotations."""
        from nec_casadi.data.tracks import numbers

        if not isinstance(obj, dict) or "rotations" not in obj or "translations" not in obj:
            raise InputError(f"{source}: expected an object with 'rotations' and 'translations'")
        R = numbers(obj["rotations"], (-1, 3, 3), f"{source}: rotations")
        p = numbers(obj["translations"], (-1, 3), f"{source}: translations")
        if R.shape[0] != p.shape[0]:
            raise InputError(f"{source}: {R.shape[0]} rotations but {p.shape[0]} translations")
        check_rotations(R, source)
        return Motion(R, p)


ROTATION_TOL = 1e-6
NORM_SAFE = (1e-150, 1e150)  # max |p_ij| for which the plain 2-norm neither overflows nor loses digits


def check_motion(point, m: int, name: str, owner: str) -> Motion:
    """``point`` if it is a Motion of ``m`` views, else an InputError naming it (``name``) and what needs m
    views (``owner``): the one check of the manifold's points and of the costs' evaluation points."""
    if not isinstance(point, Motion):
        raise InputError(f"{name} must be a Motion, got {type(point).__name__}")
    if point.views != m:
        raise InputError(f"{name} has {point.views} views; {owner} has m = {m}")
    return point


def _motion_array(value, name: str, block: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of shape ``block`` or (k, *block), else an InputError naming the argument."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"motion {name} must be an array of numbers of shape {_shapes(block)}, "
                         f"got {type(value).__name__}") from None
    if a.shape[-len(block):] != block or a.ndim > len(block) + 1:
        raise InputError(f"motion {name} must have shape {_shapes(block)}, got {a.shape}")
    return a


def _shapes(block: tuple[int, ...]) -> str:
    return f"{block} or (k, {', '.join(map(str, block))})"


def check_rotations(R: np.ndarray, source: str = "motion") -> None:
    """Each R_i orthogonal within ROTATION_TOL (max |R^T R - I|) with determinant +1.

    References: paper Section 2 (R in SO(3)).
    """
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    if not np.all(np.isfinite(R)):
        i = int(np.nonzero(~np.all(np.isfinite(R), axis=(1, 2)))[0][0])
        raise InputError(f"{source}: rotation {i + 1} has NaN or infinite entries")
    for i, (a, b, c) in enumerate(R.tolist()):  # plain floats: a few us per rotation (numpy's calls: 18 us)
        err = max(abs(_dot(u, v) - (1.0 if u is v else 0.0)) for u, v in
                  ((a, a), (b, b), (c, c), (a, b), (a, c), (b, c)))  # the rows' Gram matrix R R^T
        if not err <= ROTATION_TOL:
            raise InputError(f"{source}: rotation {i + 1} is not a rotation (|R^T R - I| = {err:.2g}, "
                             f"tolerance {ROTATION_TOL:g})")
        det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0])
        if det < 0:
            raise InputError(f"{source}: rotation {i + 1} has determinant {det:.3g} (a reflection, not a rotation)")


def _dot(u: list, v: list) -> float:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
