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
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.errors import CalibrationError, InputError


@dataclass(frozen=True)
class Tracks:
    """n tracks through m views; ``points`` is (n, m, 2) with NaN where unseen."""

    points: np.ndarray
    K: np.ndarray | None = None  # (m, 3, 3) or None for calibrated input
    truth: Motion | None = None

    @property
    def n(self) -> int:
        return self.points.shape[0]

    @property
    def m(self) -> int:
        return self.points.shape[1]

    @property
    def visible(self) -> np.ndarray:
        return np.all(np.isfinite(self.points), axis=2)

    def complete(self) -> Tracks:
        """Only the tracks seen in every view."""
        keep = np.all(self.visible, axis=1)
        return Tracks(self.points[keep], self.K, self.truth)

    def calibrated(self) -> np.ndarray:
        """Homogeneous calibrated coordinates x = K^-1 [u, v, 1], (n, m, 3)."""
        h = np.concatenate([self.points, np.ones(self.points.shape[:2] + (1,))], axis=2)
        if self.K is None:
            return h
        Kinv = np.linalg.inv(self.K)  # (m,3,3)
        x = np.einsum("jab,ijb->ija", Kinv, h)
        return x / x[:, :, 2:3]

    def to_json(self) -> dict:
        pts = [
            [None if not np.all(np.isfinite(p)) else [float(p[0]), float(p[1])] for p in tr]
            for tr in self.points
        ]
        out: dict = {}
        if self.K is not None:
            out["K"] = self.K.tolist()
        out["tracks"] = pts
        if self.truth is not None:
            out["truth"] = self.truth.to_json()
        return out

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_json())


def write_json_atomic(path: str | Path, obj) -> None:
    """Write JSON so that a failure never leaves a truncated file behind."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1) + "\n")
    tmp.replace(path)


def check_K(K: np.ndarray, what: str = "K") -> np.ndarray:
    """Validate a 3x3 camera matrix of the form (2.7)."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CalibrationError(f"{what} must be a finite 3x3 matrix")
    if abs(K[2, 2]) < 1e-12 or abs(np.linalg.det(K)) < 1e-12 * max(1.0, abs(K[0, 0] * K[1, 1])):
        raise CalibrationError(f"{what} is singular")
    K = K / K[2, 2]
    if abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise CalibrationError(f"{what} is not upper triangular (expected [[fx,s,cx],[0,fy,cy],[0,0,1]])")
    return K


def tracks_from_json(obj, source: str = "tracks") -> Tracks:
    """Parse and validate the tracks JSON object."""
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
            try:
                u, v = float(p[0]), float(p[1])
            except (TypeError, ValueError):
                raise InputError(f"{source}: track {i} view {j} has a non-numeric coordinate") from None
            if not (math.isfinite(u) and math.isfinite(v)):
                raise InputError(f"{source}: track {i} view {j} has a NaN or infinite coordinate")
            row.append([u, v])
        rows.append(row)
    if m is None or m < 2:
        raise InputError(f"{source}: fewer than 2 views (got {m})")
    points = np.array(rows, dtype=float)
    K = None
    if obj.get("K") is not None:
        Karr = np.asarray(obj["K"], dtype=object)
        try:
            Kf = np.array(obj["K"], dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{source}: 'K' must be a 3x3 matrix or a list of m 3x3 matrices") from None
        if Kf.shape == (3, 3):
            Kf = np.repeat(Kf[None], m, axis=0)
        if Kf.shape != (m, 3, 3):
            raise InputError(f"{source}: 'K' must be 3x3 or {m} matrices of 3x3 (got shape {Karr.shape})")
        K = np.array([check_K(Kf[j], f"K of view {j}") for j in range(m)])
    truth = None
    if obj.get("truth") is not None:
        truth = Motion.from_json(obj["truth"])
        if truth.views != m:
            raise InputError(f"{source}: truth has {truth.views - 1} motions, expected {m - 1}")
    return Tracks(points, K, truth)


def load_tracks(path: str | Path) -> Tracks:
    """Read a tracks file; every problem becomes an :class:`InputError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    return tracks_from_json(obj, str(path))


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
    for j in range(m):
        K2inv = np.linalg.inv(K[j][:2, :2])
        D[j, :2, :2] = K2inv @ K2inv.T
    return D
