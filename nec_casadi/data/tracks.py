"""Point tracks through m views: the project's JSON input format.

Format: ``{"K": 3x3 | [m of 3x3] | absent, "tracks": [[[u, v] | null, ...m], ...n],
"truth": {"rotations": [m-1 of 3x3], "translations": [m-1 of 3]} | absent}``.
With K the coordinates are pixels (origin at the top-left pixel centre as given
by K, u right, v down); without K they are calibrated coordinates (z = 1).

References: paper eq. 2.7 (K), Section 2 (x = K^-1 x_im).
"""

from __future__ import annotations

import json
import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import CalibrationError, InputError
from nec_casadi.report.output import write_json_atomic

MAX_ABS = 1e8  # |coordinate|, |K entry|, |calibrated coordinate|: products of three stay far from overflow
K_TOL = 1e-9
MAX_TEXT_BYTES = 4 << 30  # a user's text file read whole (10^6 tracks through 10 views: about 0.3 GB)


@dataclass(frozen=True)
class Tracks:
    """n tracks through m views; ``points`` is (n, m, 2) with NaN where unseen.

    ``K`` is one 3x3 matrix (the same camera in every view) or (m, 3, 3); it is stored
    as (m, 3, 3).  The constructor validates everything (:class:`InputError`): shapes,
    finite coordinates below ``MAX_ABS`` (NaN only as a whole unseen pair), each K of
    the form (2.7), calibrated coordinates below ``MAX_ABS``, a truth with m views.
    """

    points: np.ndarray
    K: np.ndarray | None = None  # (m, 3, 3) or None for calibrated input
    truth: Motion | None = None

    def __post_init__(self):
        pts = check_points(self.points)
        object.__setattr__(self, "points", pts)
        m = pts.shape[1]
        if self.K is not None:
            object.__setattr__(self, "K", check_K_views(self.K, m))
        if self.truth is not None:
            if not isinstance(self.truth, Motion):
                raise InputError("truth must be a Motion")
            if self.truth.views != m:
                raise InputError(f"truth has {self.truth.views - 1} motions, expected {m - 1}")
        x = self._calibrate()
        x.flags.writeable = False
        object.__setattr__(self, "_calibrated", x)  # computed once: the tracks are immutable
        vis = np.all(np.isfinite(pts), axis=2)
        vis.flags.writeable = False
        object.__setattr__(self, "_visible", vis)
        big = np.abs(x[..., :2]) > MAX_ABS
        if np.any(big):
            i, j = (int(v) for v in np.argwhere(big)[0][:2])
            raise InputError(f"track {i} view {j}: calibrated coordinate above {MAX_ABS:g} (a focal length "
                             "too small for the coordinates, or a point at 90 deg from the optical axis)")

    @property
    def n(self) -> int:
        return self.points.shape[0]

    @property
    def m(self) -> int:
        return self.points.shape[1]

    @property
    def visible(self) -> np.ndarray:
        """(n, m) bool, which views see each track (a fresh array)."""
        return self._visible.copy()

    def complete(self) -> Tracks:
        """Only the tracks seen in every view."""
        keep = np.all(self.visible, axis=1)
        if not np.any(keep):
            raise InputError("no track is seen in every view")
        return Tracks(self.points[keep], self.K, self.truth)

    def calibrated(self) -> np.ndarray:
        """Homogeneous calibrated coordinates x = K^-1 [u, v, 1], (n, m, 3) (NaN where unseen; a fresh copy of
        the array computed once by the constructor, which checks it)."""
        return self._calibrated.copy()

    def _calibrate(self) -> np.ndarray:
        h = np.concatenate([self.points, np.ones(self.points.shape[:2] + (1,))], axis=2)
        if self.K is None:
            return h
        Kinv = np.linalg.inv(self.K)  # (m,3,3)
        x = np.einsum("jab,ijb->ija", Kinv, h)
        return x / x[:, :, 2:3]

    def to_json(self) -> dict:
        """The tracks file's object: plain lists, ``None`` for an unseen view (numpy's tolist, one pass)."""
        pts = self.points.tolist()
        for i, j in np.argwhere(~self._visible).tolist():
            pts[i][j] = None
        out: dict = {}
        if self.K is not None:
            out["K"] = self.K.tolist()
        out["tracks"] = pts
        if self.truth is not None:
            out["truth"] = self.truth.to_json()
        return out

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_json())


def check_points(points) -> np.ndarray:
    """(n, m, 2) float coordinates, finite below MAX_ABS, NaN only as a whole unseen [u, v]."""
    try:
        raw = np.asarray(points) if not isinstance(points, np.ndarray) else points
    except (TypeError, ValueError):
        raise InputError("points must be an (n, m, 2) array of numbers (ragged nesting)") from None
    if raw.dtype.kind not in "fiu":  # strings, booleans and objects are not coordinates
        raise InputError(f"points must be an (n, m, 2) array of numbers (got dtype {raw.dtype})")
    pts = np.asarray(raw, dtype=float)
    if pts.ndim != 3 or pts.shape[2] != 2 or pts.shape[0] < 1 or pts.shape[1] < 2:
        raise InputError(f"points must be (n >= 1, m >= 2, 2), got shape {pts.shape}")
    nan = np.isnan(pts)
    half = nan[..., 0] != nan[..., 1]
    bad = half | np.any(np.isinf(pts) | (np.abs(np.where(nan, 0.0, pts)) > MAX_ABS), axis=2)
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        what = "one NaN coordinate (unseen is both NaN)" if half[i, j] else f"an infinite coordinate or one above {MAX_ABS:g}"
        raise InputError(f"track {i} view {j} has {what}")
    return pts


def check_K_views(K, m: int) -> np.ndarray:
    """One 3x3 K (the same in every view) or m of them -> (m, 3, 3), each checked by :func:`check_K`."""
    try:
        raw = np.asarray(K) if not isinstance(K, np.ndarray) else K
    except (TypeError, ValueError):
        raise CalibrationError("K must be a 3x3 matrix or a list of m 3x3 matrices (ragged nesting)") from None
    if raw.dtype.kind not in "fiu":
        raise CalibrationError(f"K must be a 3x3 matrix or a list of m 3x3 matrices of numbers (got dtype {raw.dtype})")
    Kf = np.asarray(raw, dtype=float)
    if Kf.shape == (3, 3):
        Kf = np.repeat(Kf[None], m, axis=0)
    if Kf.shape != (m, 3, 3):
        raise CalibrationError(f"K must be 3x3 or {m} matrices of 3x3 (got shape {Kf.shape})")
    return np.array([check_K(Kf[j], f"K of view {j}" if m > 1 else "K") for j in range(m)])


def check_K(K: np.ndarray, what: str = "K") -> np.ndarray:
    """Validate a 3x3 camera matrix of the form (2.7): [[fx, s, cx], [0, fy, cy], [0, 0, 1]].

    Finite entries below MAX_ABS, upper triangular, last row [0, 0, 1], fx > 0, fy > 0,
    and not numerically singular.  References: paper eq. 2.7.
    """
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CalibrationError(f"{what} must be a finite 3x3 matrix")
    if np.max(np.abs(K)) > MAX_ABS:
        raise CalibrationError(f"{what} has an entry above {MAX_ABS:g} in absolute value")
    if abs(K[1, 0]) > K_TOL or abs(K[2, 0]) > K_TOL or abs(K[2, 1]) > K_TOL:
        raise CalibrationError(f"{what} is not upper triangular (expected [[fx,s,cx],[0,fy,cy],[0,0,1]])")
    if abs(K[2, 2] - 1.0) > K_TOL:
        raise CalibrationError(f"{what} must have last row [0, 0, 1] (got K[2][2] = {K[2, 2]:g})")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f"{what} needs positive focal lengths (got fx = {K[0, 0]:g}, fy = {K[1, 1]:g})")
    if K[0, 0] * K[1, 1] < 1e-12 * max(1.0, float(np.max(np.abs(K[:2, 2])))) ** 2:
        raise CalibrationError(f"{what} is singular (focal lengths {K[0, 0]:g}, {K[1, 1]:g})")
    K = K.copy()
    K[1, 0] = K[2, 0] = K[2, 1] = 0.0
    K[2, 2] = 1.0
    return K


def _number(v, where: str) -> float:
    """A JSON number (int or float, not a bool or a string), finite and below MAX_ABS."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where} is not a number (got {type(v).__name__} {str(v)[:20]!r})")
    f = float(v) if abs(v) < 1e300 or isinstance(v, float) else math.inf
    if not math.isfinite(f):
        raise InputError(f"{where} is NaN or infinite (or beyond the float range)")
    if abs(f) > MAX_ABS:
        raise InputError(f"{where} is {f:.3g}, above {MAX_ABS:g} in absolute value")
    return f


def numbers(obj, shape: tuple[int, ...], where: str) -> np.ndarray:
    """A nested list of JSON numbers of the given shape (-1: any length >= 1) as a float array."""
    def walk(o, dims, path):
        if not dims:
            return _number(o, f"{where}{path}")
        if not isinstance(o, list):
            raise InputError(f"{where}{path} is not a list")
        if dims[0] >= 0 and len(o) != dims[0]:
            raise InputError(f"{where}{path} has {len(o)} entries, expected {dims[0]}")
        if len(o) == 0:
            raise InputError(f"{where}{path} is empty")
        return [walk(v, dims[1:], f"{path}[{k}]") for k, v in enumerate(o)]

    return np.array(walk(obj, list(shape), ""), dtype=float)


def tracks_from_json(obj, source: str = "tracks") -> Tracks:
    """Parse and validate the tracks JSON object (numbers must be JSON numbers)."""
    if not isinstance(obj, dict) or "tracks" not in obj:
        raise InputError(f"{source}: expected an object with a 'tracks' list")
    raw = obj["tracks"]
    if not isinstance(raw, list) or len(raw) == 0:
        raise InputError(f"{source}: 'tracks' must be a non-empty list")
    m = None
    rows = []
    for i, tr in enumerate(raw):
        if not isinstance(tr, list):
            raise InputError(f"{source}: track {i} is not a list of points")
        if m is None:
            m = len(tr)
        elif len(tr) != m:
            raise InputError(f"{source}: tracks of unequal length (track 0 has {m} views, track {i} has {len(tr)})")
        row = []
        for j, p in enumerate(tr):
            if p is None:
                row.append([math.nan, math.nan])
                continue
            if not (isinstance(p, list) and len(p) == 2):
                raise InputError(f"{source}: track {i} view {j} is not a [u, v] pair or null")
            row.append([_number(p[0], f"{source}: track {i} view {j} u"),
                        _number(p[1], f"{source}: track {i} view {j} v")])
        rows.append(row)
    if m is None or m < 2:
        raise InputError(f"{source}: fewer than 2 views (got {m})")
    points = np.array(rows, dtype=float)
    K = None
    if obj.get("K") is not None:
        rawK = obj["K"]
        depth = 0
        probe = rawK
        while isinstance(probe, list) and probe:
            probe, depth = probe[0], depth + 1
        K = numbers(rawK, (3, 3) if depth == 2 else (m, 3, 3), f"{source}: K")
    check_image_names(obj.get("images"), m, source)
    truth = None
    if obj.get("truth") is not None:
        truth = Motion.from_json(obj["truth"], f"{source}: truth")
        if truth.views != m:
            raise InputError(f"{source}: truth has {truth.views - 1} motions, expected {m - 1}")
    try:
        return Tracks(points, K, truth)
    except InputError as exc:
        raise type(exc)(f"{source}: {exc}") from None


def check_image_names(names, m: int, source: str = "tracks") -> list[str] | None:
    """The optional ``images`` field (nec import-colmap writes it, nec solve --colmap reads it): None,
    or a list of ``m`` distinct non-empty strings; anything else is an InputError naming the field."""
    if names is None:
        return None
    if not isinstance(names, list) or len(names) != m:
        got = f"{len(names)} entries" if isinstance(names, list) else type(names).__name__
        raise InputError(f"{source}: 'images' must be a list of {m} image names, one per view (got {got})")
    for k, name in enumerate(names):
        if not isinstance(name, str) or not name.strip():
            raise InputError(f"{source}: 'images' entry {k} must be a non-empty string (got {json.dumps(name)})")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{source}: 'images' names must be distinct ({json.dumps(dup[0])} repeats)")
    return list(names)


def _reject_constant(name: str):
    raise InputError(f"non-standard JSON constant {name} (use null for an unseen point)")


def _json_int(digits: str) -> int | float:
    """A JSON integer; one of more than 300 characters as the float it rounds to (|v| >= 1e299, +-inf beyond
    309 digits), which :func:`_number` refuses as too large: int() raised a ValueError beyond 4300 digits."""
    return int(digits) if len(digits) <= 300 else float(digits)


def parse_json(text: str, source: str):
    """json.loads with every problem (syntax, NaN/Infinity literals, nesting depth) as InputError."""
    try:
        return json.loads(text, parse_constant=_reject_constant, parse_int=_json_int)
    except json.JSONDecodeError as exc:
        raise InputError(f"{source}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise InputError(f"{source}: JSON nested too deep") from None
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


def read_text_file(path: str | Path) -> str:
    """The text of a file given by the user; unreadable, not UTF-8, a device (``/dev/zero``: endless) or
    longer than :data:`MAX_TEXT_BYTES` (a pipe that does not end) is an InputError naming it."""
    try:
        with open(path_argument(path), "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
                raise InputError(f"{path}: a device, not a file")
            data = f.read(MAX_TEXT_BYTES + 1)
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if len(data) > MAX_TEXT_BYTES:
        raise InputError(f"{path}: longer than {MAX_TEXT_BYTES >> 30} GiB, not read")
    try:
        return data.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None


def path_argument(path, what: str = "a file path") -> Path:
    """``path`` as a Path when it is a str or os.PathLike (not bytes), else an InputError naming its type."""
    if not isinstance(path, (str, os.PathLike)) or isinstance(path, bytes):
        raise InputError(f"{what} must be a str or a path, got {type(path).__name__}")
    return Path(path)


def read_json_file(path: str | Path):
    """A JSON file given by the user, read by :func:`parse_json` (every problem an InputError naming it)."""
    return parse_json(read_text_file(path), str(path))


def load_tracks(path: str | Path) -> Tracks:
    """Read a tracks file; every problem becomes an :class:`InputError`."""
    path = path_argument(path, "the tracks file")
    try:
        return tracks_from_json(read_json_file(path), str(path))
    except RecursionError:
        raise InputError(f"{path}: JSON nested too deep") from None


def noise_metric(K: np.ndarray | None, m: int, metric: str = "auto") -> np.ndarray:
    """Per-view 3x3 blocks of D (4.9), generalized to isotropic pixel noise.

    ``calibrated``: the paper's D = hat(e3)^T hat(e3) = diag(1, 1, 0).
    ``pixel``: diag(K2^-1 K2^-T, 0) with K2 the upper-left 2x2 of K, the covariance
    that isotropic unit pixel noise induces on calibrated coordinates; equals
    D / f^2 when K = diag(f, f, 1).  ``auto``: pixel when K is given.

    References: paper eq. 4.9; derivations/pixel_metric.py.
    """
    if metric not in ("auto", "pixel", "calibrated"):
        raise InputError(f"unknown noise metric {metric!r} (use auto, pixel or calibrated)")
    if metric == "auto":
        metric = "pixel" if K is not None else "calibrated"
    D = np.zeros((m, 3, 3))
    if metric == "calibrated":
        D[:, 0, 0] = D[:, 1, 1] = 1.0
        return D
    if K is None:
        raise InputError("the pixel noise metric needs K")
    K2inv = np.linalg.inv(np.asarray(K, float)[:, :2, :2])  # all views at once
    D[:, :2, :2] = K2inv @ np.swapaxes(K2inv, 1, 2)
    return D
