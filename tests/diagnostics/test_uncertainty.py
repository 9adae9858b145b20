"""The uncertainty of an estimate (diagnostics/uncertainty.py) against seeded Monte Carlo trials."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.uncertainty import basis_name, reverse_translation
from nec_casadi.objective.constraints import constraint_pairs
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import NewtonOptions
from nec_casadi.studies.uncertainty_trials import monte_carlo, spread_ratios

TRIALS = 200


def test_predicted_spread_matches_monte_carlo_of_one_scene():
    """200 noise draws on one m = 3 scene: predicted vs observed mean squared angles.

    The tolerance is the Monte Carlo's own spread: three standard errors of the observed
    mean square (from the trials' variance of e^2, the chi-square spread), plus 10% for
    the first-order approximation.  The predicted numbers are each trial's own (sigma
    estimated from its F_n), as a user gets them.
    """
    mc = monte_carlo("XX-YY", 20, 1.0, TRIALS)
    assert not mc.not_meaningful, mc.not_meaningful[:3]
    ratio, tol = spread_ratios(mc)
    assert np.all(np.abs(ratio - 1) <= tol), (ratio, tol)
    # sigma^2 = F_n / 4 / dof is unbiased to first order; its relative std per trial is sqrt(2 / dof)
    rel = np.sqrt(2.0 / mc.dof) / np.sqrt(len(mc.sigma))
    assert np.mean(mc.sigma**2) == pytest.approx(1.0, abs=4 * rel + 0.02)


def test_uncertainty_fields_in_the_estimate_json():
    tr = simulate(SceneSpec(motions="XX-YY-ZX", points=25, noise_px=0.5, seed=3))
    est = estimate_motion(tr)
    u = est.to_json()["uncertainty"]
    d = 6 * tr.m - 7
    assert u["meaningful"] and u["status"] == "ok" and u["reason"] is None
    assert np.array(u["covariance"]).shape == (d, d)
    assert u["basis"] == basis_name(tr.m) == "omega_1..omega_3, sphere basis (5.6)-(5.7)"
    assert len(u["rotation_deg"]) == len(u["translation_deg"]) == tr.m - 1
    assert u["dof"] == 5 * 25 - d and u["sigma_units"] == "px"
    assert u["sigma_px"] == pytest.approx(0.5, rel=0.25)
    cov = np.array(u["covariance"])
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    # per pair: the square root of the trace of its rotation block, in degrees
    for i in range(tr.m - 1):
        blk = cov[3 * i: 3 * i + 3, 3 * i: 3 * i + 3]
        assert u["rotation_deg"][i] == pytest.approx(np.degrees(np.sqrt(np.trace(blk))))
    json.dumps(u)


def test_calibrated_metric_has_no_sigma_px():
    tr = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, seed=2))
    u = estimate_motion(tr, metric="calibrated").uncertainty
    assert u.units == "calibrated" and u.sigma_px is None and u.meaningful
    # calibrated units: 1 px over the focal length
    assert u.sigma == pytest.approx(1.0 / tr.K[0, 0, 0], rel=0.3)


def test_flat_direction_is_not_meaningful():
    est = estimate_motion(simulate(SceneSpec(motions="XX-XX", points=20, noise_px=0.0, seed=1)))
    u = est.uncertainty
    assert not u.meaningful and u.status == "flat_directions"
    assert "relative scale" in u.reason
    assert est.to_json()["uncertainty"]["meaningful"] is False


@pytest.mark.parametrize("backend", ["python", "c"])
def test_an_unobservable_translation_is_not_meaningful(backend):
    """A pure rotation with noise: the Hessian is not flat (the noise curves it), but the verdict finds the
    translations not observable; their predicted 2-3 deg did not bound errors of 70-100 deg."""
    est = estimate_motion(simulate(SceneSpec(motions="XX-YY", points=50, tr_ratio=0.0, seed=3)), backend=backend)
    assert est.degenerate and est.status == "converged_degenerate"
    u = est.uncertainty
    assert u.status == "not_observable" and not u.meaningful
    assert "translation 1-2 direction (not observable at this noise)" in u.reason
    assert est.to_json()["uncertainty"]["status"] == "not_observable"


def test_not_converged_and_robust_loss_are_not_meaningful():
    tr = simulate(SceneSpec(motions="XX-YY", points=20, noise_px=1.0, seed=4))
    est = estimate_motion(tr, options=NewtonOptions(max_iterations=1))
    assert not est.converged
    assert est.uncertainty.status == "not_converged" and not est.uncertainty.meaningful
    rob = estimate_motion(tr, loss="cauchy")
    assert rob.uncertainty.status == "robust_loss" and "cauchy" in rob.uncertainty.reason


def test_missing_observations_have_an_uncertainty():
    tr = simulate(SceneSpec(motions="XX-YY-YX", points=40, noise_px=1.0, seed=5))
    pts = tr.points.copy()
    pts[::3, 0] = np.nan
    pts[1::4, 3] = np.nan
    est = estimate_motion(Tracks(pts, tr.K, tr.truth))
    u = est.uncertainty
    assert u.meaningful
    assert u.constraints == int(np.count_nonzero(est.selection.mask))
    assert u.sigma_px == pytest.approx(1.0, rel=0.3)


def test_reverse_translation_is_the_hessian_at_minus_p():
    tr = simulate(SceneSpec(motions="XY-YZ", points=15, noise_px=1.0, seed=6))
    x = tr.calibrated()
    mask = np.ones((tr.n, len(constraint_pairs(tr.m))))
    cost = NormalizedEpipolarCost(x, noise_metric(tr.K, tr.m), mask)
    mo = tr.truth.normalized()
    H = cost.evaluate(mo).hessian
    H_minus = cost.evaluate(Motion(mo.rotations, -mo.translations)).hessian
    assert np.allclose(reverse_translation(H, tr.m), H_minus, rtol=1e-8, atol=1e-10 * np.abs(H).max())
    assert not np.allclose(H, H_minus, atol=1e-10 * np.abs(H).max())  # the cross blocks do change sign
