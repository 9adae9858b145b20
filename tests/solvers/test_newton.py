"""Riemannian Newton: convergence statistics on Table 6.1, degenerate motions, the TR step."""

import numpy as np
import pytest

from nec_casadi.geometry import motion_errors
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.initialization import eight_point_motion
from nec_casadi.solvers.newton import trust_region_step
from tests.conftest import scene


def test_trust_region_step_newton_inside_and_boundary_when_indefinite():
    H = np.diag([2.0, 4.0])
    g = np.array([1.0, 1.0])
    assert np.allclose(trust_region_step(g, H, 10.0), -g / np.diag(H))
    Hi = np.diag([-1.0, 3.0])
    p = trust_region_step(g, Hi, 0.5)
    assert np.isclose(np.linalg.norm(p), 0.5)
    assert g @ p + 0.5 * p @ Hi @ p < 0


def test_converges_and_beats_eight_point_on_table_6_1():
    """200 seeded trials, XX-YY, T/R 1, 1 px: >= 99% converge, errors below the 8-point's."""
    conv, rot_n, rot_8, tra_n, tra_8 = 0, [], [], [], []
    for seed in range(200):
        tr = scene("XX-YY", points=20, noise=1.0, seed=seed)
        est = estimate_motion(tr)
        conv += est.converged
        lin = eight_point_motion(tr.calibrated())
        e8 = motion_errors(lin.rotations, lin.translations, tr.truth.rotations, tr.truth.translations)
        rot_n.append(np.mean(est.errors["rotation_deg"]))
        tra_n.append(np.mean(est.errors["translation_deg"]))
        rot_8.append(np.mean(e8["rotation_deg"]))
        tra_8.append(np.mean(e8["translation_deg"]))
    assert conv >= 198, conv
    assert np.mean(rot_n) < np.mean(rot_8)
    assert np.mean(tra_n) < np.mean(tra_8)


@pytest.mark.parametrize("motions", ["XX-XX", "ZZ-ZZ", "YY-YY"])
def test_rectilinear_noise_free_reports_degenerate_scale(motions):
    tr = scene(motions, points=20, noise=0.0, seed=4, scales=(1.0, 2.0))
    est = estimate_motion(tr)
    assert est.degenerate and est.selection.degenerate_configuration
    assert est.status == "converged_degenerate"
    assert any("relative scale" in d for d in est.degenerate_directions)
    assert max(est.errors["rotation_deg"]) < 1e-6 and max(est.errors["translation_deg"]) < 1e-6


@pytest.mark.parametrize("motions,noise", [("XX-XX", 3.0), ("XX-XX-XX", 1.0), ("ZZ-ZZ-ZZ", 1.0)])
def test_rectilinear_noisy_ends_in_few_dozen_iterations_with_a_status(motions, noise):
    tr = scene(motions, points=20, noise=noise, seed=5)
    est = estimate_motion(tr)
    assert est.iterations <= 60 and est.status != "max_iterations"
    assert np.isfinite(est.objective) and np.all(np.isfinite(est.motion.rotations))


def test_noise_free_generic_recovers_truth_exactly():
    tr = scene("XY-YZ-ZX-XY", points=30, noise=0.0, seed=6, scales=(1.0, 0.5, 2.0, 1.0))
    est = estimate_motion(tr)
    assert est.converged
    assert max(est.errors["rotation_deg"]) < 1e-7
    assert max(est.errors["translation_deg"]) < 1e-7
    assert max(est.errors["scale_error"]) < 1e-8


def test_robust_loss_resists_outliers():
    tr = scene("XX-YY", points=40, noise=1.0, seed=7)
    pts = tr.points.copy()
    rng = np.random.default_rng(7)
    pts[:4, 2] += rng.uniform(30, 60, size=(4, 2))  # 4 tracks wrong in the third view
    from nec_casadi.data.tracks import Tracks

    bad = Tracks(pts, tr.K, tr.truth)
    plain = estimate_motion(bad)
    robust = estimate_motion(bad, loss="cauchy")
    assert robust.converged
    assert np.mean(robust.errors["rotation_deg"]) < 0.5 * np.mean(plain.errors["rotation_deg"])
