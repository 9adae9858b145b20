"""The corrected estimator's masks (solvers/corrected.py keep_noise_flagged): a point that the
noise rule alone would reduce keeps every constraint, so the estimate is bundle adjustment's.

References: paper eq. 4.3-4.4, 4.14, Comment 1; docs/optimality.md "The noise rule and the
corrected estimator".
"""

from dataclasses import replace

import numpy as np
import pytest

from nec_casadi.comparisons.bundle import solve_bundle, triangulate
from nec_casadi.comparisons.constrained import measurements
from nec_casadi.data.tracks import noise_metric
from nec_casadi.geometry import rotation_error_deg
from nec_casadi.objective.constraints import select
from nec_casadi.solvers.corrected import keep_noise_flagged
from nec_casadi.solvers.estimate import estimate_motion
from tests.conftest import scene
from tests.diagnostics.test_noise_grammian import _baseline_case


def _noise_flagged(sel) -> np.ndarray:
    return np.flatnonzero((sel.rcond >= sel.threshold) & (sel.snr < sel.noise_k**2))


def test_noise_flagged_points_keep_every_constraint_and_are_listed():
    tr = _baseline_case(3)
    sel = estimate_motion(tr, estimator="fn").selection  # the rule at the estimate, with its covariance
    flagged = _noise_flagged(sel)
    assert 7 in flagged and sel.mask[7].sum() < sel.mask.shape[1]
    kept = keep_noise_flagged(sel, None)
    assert kept.noise_kept == tuple(flagged.tolist())
    assert np.all(kept.mask[flagged] == 1.0)
    assert not set(flagged) & set(kept.reduced + kept.unobservable)
    others = np.setdiff1d(np.arange(tr.n), flagged)
    assert np.array_equal(kept.mask[others], sel.mask[others])


def test_dependence_reduced_points_stay_reduced():
    """Noise-free rectilinear motion: every point's Grammian is singular (Comment 2); the reduced sets stay."""
    tr = scene("XX-XX", points=20, noise=0.0, seed=2)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    sel = select(x, D, tr.truth.normalized(), 1e-9)
    assert sel.degenerate_configuration and len(sel.reduced) > 10
    kept = keep_noise_flagged(sel, None)
    dependent = np.flatnonzero(sel.rcond < sel.threshold)
    assert np.array_equal(kept.mask[dependent], sel.mask[dependent])


def test_gaps_keep_the_visible_pattern():
    """A point seen in views 1 and 2 only has one constraint: kept, its mask is [1, 0, 0]."""
    tr = _baseline_case(4)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    vis = np.ones((tr.n, tr.m), bool)
    vis[5, 2] = vis[3, 0] = False  # point 5 in views 1-2 only, point 3 in views 2-3 only
    sel = select(np.where(vis[:, :, None], x, np.nan), D, tr.truth.normalized(), 1e-9, visible=vis)
    mask, snr = sel.mask.copy(), sel.snr.copy()
    mask[[5, 3]], snr[[5, 3]] = 0.0, 1.0  # both flagged by the noise rule alone (their rcond passes)
    sel = replace(sel, mask=mask, snr=snr, unobservable=(3, 5))
    kept = keep_noise_flagged(sel, vis)
    assert kept.noise_kept == (3, 5) and kept.unobservable == ()
    assert kept.mask[5].tolist() == [1.0, 0.0, 0.0] and kept.mask[3].tolist() == [1.0, 0.0, 0.0]
    rest = ~np.isin(np.arange(tr.n), kept.noise_kept)
    assert np.array_equal(kept.mask[rest], sel.mask[rest])


@pytest.mark.parametrize("backend", ["python", "c"])
def test_the_corrected_estimate_is_bundle_adjustment_where_the_noise_rule_flags_points(backend):
    tr = _baseline_case(3)
    est = estimate_motion(tr, backend=backend)
    fn = estimate_motion(tr, estimator="fn")
    assert est.converged and 7 in est.selection.noise_kept
    assert 7 in fn.selection.reduced + fn.selection.unobservable  # F_n keeps the rule
    assert any("keeps them all" in n for n in est.notes)
    meas = measurements(tr)
    ba = solve_bundle(meas, est.motion, triangulate(meas, est.motion).points)
    assert ba.converged
    for Ra, Rb in zip(est.motion.rotations, ba.motion.rotations):
        assert rotation_error_deg(Ra, Rb) < 1e-6
    assert est.objective / 4 == pytest.approx(ba.objective, rel=1e-8)
