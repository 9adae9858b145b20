"""Seeded Monte Carlo of ``MotionEstimate.uncertainty`` on one fixed scene.

One noise-free Table 6.1 scene, then fresh noise draws; each trial's estimate carries its
own predicted per-pair standard deviations (sigma estimated from its F_n).  The
comparison is the mean of the predicted squared angles against the mean of the observed
squared errors, with the tolerance of the Monte Carlo's own spread: three standard
errors of the observed mean square plus 10% (the first-order approximation).  Used by
tests/diagnostics/test_uncertainty.py (200 trials) and benchmarks/bench_uncertainty.py.

References: paper Section 6.1 (error measures); covariance 8 sigma^2 H^-1 (docs/constrained.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.geometry import motion_errors
from nec_casadi.solvers.estimate import estimate_motion


@dataclass(frozen=True)
class MonteCarlo:
    """Per meaningful trial: predicted and observed angles (deg) of every pair, and sigma (px)."""

    predicted: np.ndarray  # (trials, 2(m-1)): rotations then translation directions
    observed: np.ndarray
    sigma: np.ndarray
    m: int
    dof: int  # degrees of freedom of the last meaningful trial's sigma
    not_meaningful: tuple[str, ...]  # the reasons of the trials left out


def monte_carlo(motions: str, points: int, noise: float, trials: int, scene_seed: int = 7,
                noise_seed: int = 2024) -> MonteCarlo:
    """``trials`` noise draws on the scene ``motions`` (seeded), estimated with the defaults."""
    clean = simulate(SceneSpec(motions=motions, points=points, noise_px=0.0, seed=scene_seed))
    rng = np.random.default_rng(noise_seed)
    pred, obs, sig, skipped, dof = [], [], [], [], 0
    for _ in range(trials):
        tr = Tracks(clean.points + rng.normal(scale=noise, size=clean.points.shape), clean.K, clean.truth)
        est = estimate_motion(tr)
        u = est.uncertainty
        if not u.meaningful:
            skipped.append(u.reason)
            continue
        e = motion_errors(est.motion.rotations, est.motion.translations, tr.truth.rotations,
                          tr.truth.translations)
        pred.append(np.concatenate([u.rotation_deg, u.translation_deg]))
        obs.append(np.concatenate([e["rotation_deg"], e["translation_deg"]]))
        sig.append(u.sigma_px)
        dof = u.dof
    return MonteCarlo(np.array(pred), np.array(obs), np.array(sig), clean.m, dof, tuple(skipped))


def spread_ratios(mc: MonteCarlo) -> tuple[np.ndarray, np.ndarray]:
    """(predicted / observed mean squares, tolerance 3 standard errors + 10%) per quantity."""
    ms_pred = np.mean(mc.predicted**2, axis=0)
    ms_obs = np.mean(mc.observed**2, axis=0)
    se = np.std(mc.observed**2, axis=0) / np.sqrt(len(mc.observed)) / ms_obs
    return ms_pred / ms_obs, 3 * se + 0.10
