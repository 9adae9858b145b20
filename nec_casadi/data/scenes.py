"""Simulated scenes of Table 6.1 and Section 6.1.

n points uniformly in the truncated pyramid of a 90 deg field of view between
depths 100 and 400 units of focal length (u.f.l.), seen by a 500 x 500 px camera
with focal length 250 px (principal point at the image centre), Gaussian pixel
noise.  Motions are written as in the paper: ``XY-YY`` is a first motion with
translation along X and rotation about Y, then one along Y about Y.  The
translation is set by the T/R ratio at the centre of the cloud:
||p_i|| = ratio * theta * depth_centre * scale_i.

References: paper Table 6.1, Section 6.1, Figure 6.1.
"""

from __future__ import annotations

from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.geometry import so3_exp

AXES = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}
FOCAL_PX = 250.0
IMAGE_PX = 500
DEPTH_RANGE = (100.0, 400.0)


@dataclass(frozen=True)
class SceneSpec:
    """Parameters of one simulated scene (Table 6.1 defaults)."""

    motions: str = "XX-YY"
    points: int = 20
    noise_px: float = 1.0
    tr_ratio: float = 1.0
    rotation_deg: float = 20.0
    scales: tuple[float, ...] | None = None
    fov_deg: float = 90.0
    depth: tuple[float, float] = DEPTH_RANGE
    seed: int = 0


def parse_motions(text: str) -> list[tuple[str, str]]:
    """'XY-YY' -> [('X','Y'), ('Y','Y')] (translation axis, rotation axis)."""
    parts = text.strip().upper().split("-")
    out = []
    for p in parts:
        if len(p) != 2 or p[0] not in AXES or p[1] not in AXES:
            raise InputError(f"bad motion {p!r} in {text!r}: use pairs like XY (translation X, rotation Y)")
        out.append((p[0], p[1]))
    return out


def scene_motion(spec: SceneSpec) -> Motion:
    """The true motion of a scene (unnormalized: ||p_i|| from the T/R ratio); the spec checked first by
    :func:`check_spec` (a few microseconds), as :func:`simulate` does."""
    check_spec(spec)
    pairs = parse_motions(spec.motions)
    scales = spec.scales or tuple([1.0] * len(pairs))
    if len(scales) != len(pairs):
        raise InputError(f"{len(scales)} scales given for {len(pairs)} motions")
    theta = np.radians(spec.rotation_deg)
    centre = 0.5 * (spec.depth[0] + spec.depth[1])
    cum = np.cumprod([1.0] + list(scales[1:]) if len(scales) else [1.0])
    Rs, ps = [], []
    for i, (ta, ra) in enumerate(pairs):
        Rs.append(so3_exp(theta * AXES[ra]))
        ps.append(spec.tr_ratio * theta * centre * scales[0] * cum[i] * AXES[ta])
    return Motion(np.array(Rs), np.array(ps))


MAX_POINTS = 10**6  # a few seconds to simulate (10^7 took over a minute and gigabytes)
COUNTS = ("points", "seed")
NUMBERS = ("noise_px", "tr_ratio", "rotation_deg", "fov_deg")


SIMULATE_OPTIONS = {"noise_px": "--noise-px", "tr_ratio": "--tr-ratio", "rotation_deg": "--rotation-deg",
                    "scales": "--scales"}  # the command-line option of each field (nec simulate's)


def check_spec(spec: SceneSpec, options: dict[str, str] = SIMULATE_OPTIONS) -> None:
    """Every number of a scene finite and in range (an :class:`InputError` otherwise, naming the field's
    command-line option in ``options``: ``nec simulate``'s by default)."""
    if not isinstance(spec, SceneSpec):
        raise InputError(f"a scene is given as a SceneSpec (e.g. SceneSpec(motions='XX-YY')), got {_kind(spec)}")
    check_spec_types(spec)
    if not 1 <= spec.points <= MAX_POINTS:
        raise InputError(f"a scene needs between 1 and {MAX_POINTS:g} points (got {spec.points})")
    if spec.seed < 0:
        raise InputError(f"SceneSpec.seed must be a non-negative integer (got {spec.seed})")
    o = options
    checks = [(f"noise std ({o['noise_px']})", spec.noise_px, 0.0, 1e4),
              (f"T/R ratio ({o['tr_ratio']})", spec.tr_ratio, 0.0, 1e6),
              (f"rotation angle ({o['rotation_deg']})", spec.rotation_deg, -360.0, 360.0),
              ("field of view", spec.fov_deg, 1e-3, 179.0)]
    checks += [(f"relative scale ({o['scales']})", v, 1e-6, 1e6) for v in (spec.scales or ())]
    for name, v, lo, hi in checks:
        if not (np.isfinite(v) and lo <= v <= hi):
            raise InputError(f"{name} must be a finite number in [{lo:g}, {hi:g}] (got {v:g})")
    if not (0 < spec.depth[0] < spec.depth[1] < 1e8):
        raise InputError(f"depth range must satisfy 0 < near < far < 1e8 (got {spec.depth})")


def check_spec_types(spec: SceneSpec) -> None:
    """Integers for the counts, real numbers for the rest, a string of motions: else an InputError naming the
    field (a string or a float count reached numpy as a TypeError)."""
    for name in COUNTS:
        if not _is_int(getattr(spec, name)):
            raise InputError(f"SceneSpec.{name} must be an integer, got {_kind(getattr(spec, name))}")
    values = [(name, getattr(spec, name)) for name in NUMBERS]
    values += [("scales", v) for v in _sequence(spec.scales, "scales")]
    values += [("depth", v) for v in _sequence(spec.depth, "depth", 2)]
    for name, v in values:
        if isinstance(v, bool) or not isinstance(v, Real):
            raise InputError(f"SceneSpec.{name} must be a number, got {_kind(v)}")
    if not isinstance(spec.motions, str):
        raise InputError(f"SceneSpec.motions must be a string such as 'XX-YY', got {_kind(spec.motions)}")


def _is_int(v) -> bool:
    return isinstance(v, Integral) and not isinstance(v, bool)


def _kind(v) -> str:
    return f"{type(v).__name__} {str(v)[:20]!r}"


def _sequence(v, name: str, length: int | None = None) -> tuple:
    """The entries of an optional tuple field (None: none), its length checked when given."""
    if v is None and length is None:
        return ()
    if not isinstance(v, (tuple, list)) or (length is not None and len(v) != length):
        want = f"a sequence of {length} numbers" if length else "a sequence of numbers or None"
        raise InputError(f"SceneSpec.{name} must be {want}, got {_kind(v)}")
    return tuple(v)


def simulate(spec: SceneSpec) -> Tracks:
    """Tracks (pixels, with K and truth) of a seeded random scene.

    Points are drawn in camera 1's pyramid and kept only when they are in front
    of every camera (depth > 1 u.f.l.) and inside every image.
    """
    motion = scene_motion(spec)  # checks the spec
    rng = np.random.default_rng(spec.seed)
    m = motion.views
    uv = _visible_projections(spec, motion, rng)  # (n, m, 2)
    uv = uv + rng.normal(scale=abs(spec.noise_px), size=uv.shape)  # abs: numpy refuses the scale -0.0
    K = np.array([[FOCAL_PX, 0, IMAGE_PX / 2], [0, FOCAL_PX, IMAGE_PX / 2], [0, 0, 1.0]])
    return Tracks(uv, np.repeat(K[None], m, axis=0), motion)


def _visible_projections(spec: SceneSpec, motion: Motion, rng: np.random.Generator) -> np.ndarray:
    """The pixels (n, m, 2) of the first n drawn points that every view sees, in drawing order (batches of
    4n points, at most 200 batches)."""
    half = np.tan(np.radians(spec.fov_deg) / 2)
    chunks, have = [], 0
    for _ in range(200):
        if have >= spec.points:
            break
        N = 4 * spec.points
        z = rng.uniform(spec.depth[0], spec.depth[1], N)
        X = np.stack([rng.uniform(-1, 1, N) * half * z, rng.uniform(-1, 1, N) * half * z, z], 1)
        ok, imgs = _project(X, motion)
        idx = np.nonzero(ok)[0][: spec.points - have]
        chunks.append(np.stack([uv[idx] for uv in imgs], axis=1))
        have += idx.size
    if have < spec.points:
        raise InputError(f"motion {spec.motions} leaves too few points visible in every view")
    return np.concatenate(chunks)


def _project(X: np.ndarray, motion: Motion) -> tuple[np.ndarray, list[np.ndarray]]:
    """Which points (N, 3) of frame 1 every view sees (depth > 1, inside the image) and their pixels per view."""
    ok = np.ones(X.shape[0], bool)
    imgs = []
    q = X.copy()
    for j in range(motion.views):
        if j > 0:
            q = q @ motion.rotations[j - 1].T + motion.translations[j - 1]
        uv = FOCAL_PX * q[:, :2] / np.where(q[:, 2:3] > 1.0, q[:, 2:3], 1.0) + IMAGE_PX / 2
        ok &= (q[:, 2] > 1.0) & np.all((uv >= 0) & (uv <= IMAGE_PX), axis=1)
        imgs.append(uv)
    return ok, imgs
