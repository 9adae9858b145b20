"""Grammian (observability) and sensitivity (Hessian, covariance) diagnostics.

References: paper eq. 4.14, Comment 1, Comment 5, Sections 1 and 5; the
covariance Cov = 8 sigma^2 H^-1 is derived in nec_casadi/diagnostics.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.comparisons.compare import compare_methods
from nec_casadi.comparisons.constrained import measurements
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.diagnostics.observability import (
    grammian_report,
    motion_std,
    noise_sigma,
    sensitivity_report,
)
from nec_casadi.geometry import motion_errors
from nec_casadi.solvers.estimate import estimate_motion
from tests.conftest import scene

F, C = 250.0, 250.0  # the simulated camera (scenes.py)


def _project(truth: Motion, X: np.ndarray) -> np.ndarray:
    out, q = [], X.astype(float)
    for j in range(truth.views):
        if j > 0:
            q = truth.rotations[j - 1] @ q + truth.translations[j - 1]
        out.append(F * q[:2] / q[2] + C)
    return np.array(out)


def _with_baseline_point(noise: float, insert_at: int = 7, seed: int = 3) -> Tracks:
    """ZX-YY (first translation along the optical axis) plus one point on the line through
    camera centres 1 and 2: its images in views 1 and 2 are the epipoles."""
    tr = scene("ZX-YY", points=20, noise=noise, seed=seed)
    T = tr.truth
    R, p = T.rotations[0], T.translations[0]
    X = 150.0 * R.T @ p / np.linalg.norm(p)  # centre 2 is -R^T p: X is on the line, in front
    uv = _project(T, X) + np.random.default_rng(seed).normal(scale=noise, size=(T.views, 2))
    pts = np.concatenate([tr.points[:insert_at], uv[None], tr.points[insert_at:]], axis=0)
    return Tracks(pts, tr.K, T)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_point_on_the_baseline_is_the_only_unobservable_one(noise):
    tr = _with_baseline_point(noise)
    c = compare_methods(tr)
    g = c.grammian
    assert g.unobservable == (7,)
    assert not g.degenerate_configuration
    js = g.to_json()
    assert js["unobservable_points"] == [7] and js["threshold"] == g.threshold and "explanation" in js
    (reason,) = g.reasons
    assert reason["kind"] == "line through camera centres" and reason["views"] == [1, 2]
    assert reason["angle_deg"] < 0.1
    for name, r in c.methods.items():
        assert np.all(np.isfinite(r.motion.rotations)) and np.all(np.isfinite(r.motion.translations)), name
        assert np.isfinite(r.objective) and np.isfinite(r.reprojection_rms_px), name
        assert max(r.errors["rotation_deg"]) < 0.05 + 10 * noise, (name, r.errors)


def test_point_in_the_plane_of_the_camera_centres_is_unobservable():
    """XY-XY seed 1: point 15 is within 1 deg of the plane of the three centres (not near any
    baseline); its three epipolar constraints are dependent there, G is singular, and the
    constrained optimum's x~ for it is not the projection of a 3D point."""
    c = compare_methods(scene("XY-XY", noise=1.0, seed=1))
    g = c.grammian
    assert g.unobservable == (15,)
    (reason,) = g.reasons
    assert reason["kind"] == "plane of camera centres" and reason["angle_deg"] < 1.0
    assert any("[15] is not the projection" in n for n in c.notes)


def test_generic_motion_has_no_unobservable_points():
    for seed in range(3):
        tr = scene("XX-YY", noise=1.0, seed=seed)
        est = estimate_motion(tr)
        meas = measurements(tr)
        g = grammian_report(meas.x, meas.D, est.motion, meas.visible)
        assert g.status == "observable" and g.unobservable == ()
        assert np.all(np.isfinite(g.det)) and np.all(g.det > 0)


@pytest.mark.parametrize("motions,noise", [("XX-XX", 1.0), ("XX-XX", 0.0), ("ZZ-ZZ", 1.0), ("XX-XX-XX", 1.0)])
def test_rectilinear_motion_is_reported_as_a_degenerate_configuration(motions, noise):
    c = compare_methods(scene(motions, noise=noise, seed=1), methods=("normalized", "constrained"))
    g = c.grammian.to_json()
    assert g["degenerate_configuration"] and g["status"] == "degenerate_configuration"
    assert g["unobservable_points"] == []  # not a list of every point
    assert "collinear" in g["explanation"]
    for r in c.methods.values():
        assert np.all(np.isfinite(r.motion.rotations))


def test_noise_free_rectilinear_scale_is_a_near_null_direction():
    est = estimate_motion(scene("XX-XX", noise=0.0, seed=1))
    rep = sensitivity_report(est.hessian, est.objective, int(est.selection.mask.sum()), est.motion)
    assert len(rep.near_null) == 1 and "relative scale" in rep.near_null[0]
    assert rep.status == "near_null_directions"


def test_sigma_from_the_residual():
    for noise in (0.5, 2.0):
        tr = scene("XY-YZ", points=100, noise=noise, seed=11)
        est = estimate_motion(tr)
        sigma, dof = noise_sigma(est.objective, int(est.selection.mask.sum()), tr.m)
        assert dof == 3 * 100 - 11
        assert sigma == pytest.approx(noise, rel=0.15)


def test_motion_std_of_a_known_covariance():
    mo = Motion(np.repeat(np.eye(3)[None], 2, axis=0), np.array([[1.0, 0, 0], [0, 2.0, 0]])).normalized()
    s = 1e-3
    rot, tra, sc = motion_std(np.eye(11) * s**2, mo)
    assert np.allclose(rot, np.degrees(np.sqrt(3) * s))
    # dP isotropic in the 5-dim tangent space: the normal part of dp_i has variance 2 s^2
    ps = np.linalg.norm(mo.translations, axis=1)
    assert tra == pytest.approx(np.degrees(np.sqrt(2) * s / ps), rel=0.2)
    assert sc.shape == (1,) and sc[0] > 0


def test_predicted_spread_matches_monte_carlo():
    """40 seeded Table 6.1 trials (XX-YY, T/R 1, 1 px): predicted RMS within 35% of the observed.

    The 200-trial check (25%) is benchmarks/bench_covariance.py.
    """
    pred, obs = [], []
    for s in range(40):
        tr = scene("XX-YY", points=20, noise=1.0, seed=1000 + s)
        est = estimate_motion(tr)
        if not est.converged:
            continue
        rep = sensitivity_report(est.hessian, est.objective, int(est.selection.mask.sum()), est.motion)
        e = motion_errors(est.motion.rotations, est.motion.translations, tr.truth.rotations,
                          tr.truth.translations)
        pred.append(np.concatenate([rep.rotation_deg, rep.translation_deg]))
        obs.append(np.concatenate([e["rotation_deg"], e["translation_deg"]]))
    assert len(pred) >= 38
    ratio = np.sqrt(np.mean(np.square(pred), axis=0)) / np.sqrt(np.mean(np.square(obs), axis=0))
    assert np.all((ratio > 0.65) & (ratio < 1.35)), ratio


@pytest.mark.data
def test_vgg_house_constrained_equals_bundle():
    from nec_casadi.data.datasets import data_dir, vgg_model_house

    root = data_dir() / "vgg_model_house"
    if not root.exists():
        pytest.skip(f"real data not found at {root} (set NEC_DATA_DIR)")
    c = compare_methods(vgg_model_house(root, views=(0, 1, 2), min_views=3))
    con, ba = c.methods["constrained"], c.methods["bundle"]
    assert con.converged and ba.converged
    assert abs(con.objective - ba.objective) <= 1e-4 * ba.objective
    best_fn = min(c.methods["normalized"].objective, c.methods["normalized_ipopt"].objective)
    assert best_fn / con.objective == pytest.approx(4.0, rel=0.05)
    assert c.grammian.baseline_angles_deg[0] > 5.0  # nearly, not exactly, collinear centres
