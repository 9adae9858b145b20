"""Robust losses on the per-point terms of F_n, built by one factory, with one scale rule.

A loss rho acts on a point's term t_i = b^T G^-1 b of (4.18), a squared residual:
F = sum_i rho(t_i).  With the pixel metric an inlier term is, to first order, four
times a whitened reprojection error with L_i degrees of freedom (the constraints the
point uses; derivations/out/errata.md), so t_i ~ s^2 chi2(L_i) with s^2 = 4 sigma_px^2.

- ``trivial``: rho = t (the paper's F_n);
- ``huber``:   rho = t up to c, 2 sqrt(c t) - c beyond;
- ``cauchy``:  rho = c log(1 + t / c).

The one scale rule (:func:`robust_scale`): c = 9 median(L) s^2 with s^2 the robust
per-dof level of the terms (:func:`term_level`): three standard deviations per
degree of freedom of a typical term.  The one outlier rule (:func:`term_outliers`):
t_i beyond the chi-square(L_i) 0.999 quantile at that level.  The C backend takes
the loss by :attr:`Loss.code` and the scale.

References: paper eq. 4.18 (the terms); Section 7 (real data, outliers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.errors import InputError

LOSS_CODES = {"trivial": 0, "huber": 1, "cauchy": 2}  # the C codes (nec_solver.h NEC_LOSS_*)
Z999 = 3.090  # standard normal 0.999 quantile
# c in [1e-50, 1e50]: (1 + t / c)^2 (cauchy) and c^1.5 (huber) stay far from overflow for every term t the
# data allow (t < 1e16); a scale outside is meaningless for terms in px^2 or calibrated units (1e-300 overflowed)
SCALE_RANGE = (1e-50, 1e50)


@dataclass(frozen=True)
class Loss:
    """One robust loss with its scale: ``loss(t)`` returns rho(t), rho'(t), rho''(t)."""

    name: str
    scale: float = 1.0

    @property
    def code(self) -> int:
        """The loss code of the generated C (``NEC_LOSS_*``)."""
        return LOSS_CODES[self.name]

    @property
    def trivial(self) -> bool:
        return self.name == "trivial"

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        c = self.scale
        if self.name == "trivial":
            return t, np.ones_like(t), np.zeros_like(t)
        if self.name == "huber":
            small = t <= c
            st = np.sqrt(np.where(small, c, t))
            rho = np.where(small, t, 2 * np.sqrt(c) * st - c)
            d1 = np.where(small, 1.0, np.sqrt(c) / st)
            d2 = np.where(small, 0.0, -0.5 * np.sqrt(c) / st**3)
            return rho, d1, d2
        return c * np.log1p(t / c), 1.0 / (1.0 + t / c), -1.0 / (c * (1.0 + t / c) ** 2)


def make_loss(name: str | Loss = "trivial", scale: float | None = 1.0) -> Loss:
    """The loss factory: a validated :class:`Loss` (unknown name or bad scale -> InputError).

    ``name`` may already be a Loss (returned as is when ``scale`` is None or equal).
    """
    if isinstance(name, Loss):
        return name if scale is None or float(scale) == name.scale else make_loss(name.name, scale)
    if name not in LOSS_CODES:
        raise InputError(f"unknown loss {name!r} (use {', '.join(LOSS_CODES)})")
    s = 1.0 if scale is None else scale
    try:
        s = float(s)
    except (TypeError, ValueError):
        raise InputError(f"loss scale must be a number, got {scale!r}") from None
    return Loss(name, check_scale(s))


def check_scale(s: float, name: str = "loss scale") -> float:
    """``s`` (as a float) if it is a finite loss scale in SCALE_RANGE, else an InputError naming ``name`` and
    the range."""
    try:
        s = float(s)
    except OverflowError:  # an integer beyond the float range
        raise InputError(f"{name} must be in [{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}], got an integer beyond "
                         "the float range") from None
    if not (np.isfinite(s) and s > 0):
        raise InputError(f"{name} must be finite and > 0, got {s:g}")
    if not SCALE_RANGE[0] <= s <= SCALE_RANGE[1]:
        raise InputError(f"{name} must be in [{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}] (in the units of the "
                         f"per-point term), got {s:g}")
    return s


def chi2_quantile(k, z: float) -> np.ndarray:
    """Wilson-Hilferty approximation of the chi-square quantile with k dof at normal quantile z."""
    k = np.asarray(k, float)
    return k * (1 - 2 / (9 * k) + z * np.sqrt(2 / (9 * k))) ** 3


def median(v: np.ndarray) -> float:
    """np.median of a 1-D array without NaN (the same value: the middle element, or the mean of the
    two middle ones), by one partition; np.median's generality costs more than the partition at n ~ 100."""
    n = v.size
    if n == 0:
        return float("nan")
    h = n // 2
    if n % 2:
        return float(np.partition(v, h)[h])
    a = np.partition(v, (h - 1, h))
    return float((a[h - 1] + a[h]) / 2.0)


def term_level(terms: np.ndarray, dof: np.ndarray) -> float:
    """Robust per-dof level s^2 of the terms: median of t_i / median(chi2(L_i)) over used points."""
    terms, dof = np.asarray(terms, float), np.asarray(dof, float)
    ok = (dof > 0) & np.isfinite(terms)
    if not np.any(ok):
        return 0.0
    return median(terms[ok] / chi2_quantile(dof[ok], 0.0))


def robust_scale(terms: np.ndarray, dof: np.ndarray) -> float:
    """The one loss scale rule: c = 9 median(L) s^2 (3 sigma per dof of a typical term)."""
    dof = np.asarray(dof, float)
    used = dof > 0
    if not np.any(used):
        return 1.0
    c = 9.0 * median(dof[used]) * term_level(terms, dof)
    return min(max(c, SCALE_RANGE[0]), SCALE_RANGE[1]) if np.isfinite(c) and c > 0 else 1.0


def term_outliers(terms: np.ndarray, dof: np.ndarray, z: float = Z999) -> np.ndarray:
    """Tracks whose term exceeds the chi-square(L_i) quantile at z, at the robust level s^2.

    :func:`term_level` and :func:`chi2_quantile` written out (the same values in fewer array
    passes: the quantile at z = 0 is k (1 - 2 / (9 k))^3)."""
    terms, dof = np.asarray(terms, float), np.asarray(dof, float)
    ok = dof > 0
    if not ok.any():
        return np.zeros(terms.shape, bool)
    level = ok & np.isfinite(terms)
    kl = dof[level]
    s2 = max(median(terms[level] / (kl * (1 - 2 / (9 * kl)) ** 3)) if level.any() else 0.0, 1e-300)
    k = np.maximum(dof, 1)
    a = 2 / (9 * k)
    return ok & (terms > k * (1 - a + z * np.sqrt(a)) ** 3 * s2)
