"""Constrained (4.3)-(4.4), bundle adjustment and F_n in Ipopt against the Riemannian Newton F_n.

Seeded Table 6.1 scenes.  References: paper eq. 4.3-4.4, 4.18, Proposition 3.2;
derivations/fn_vs_reprojection.py (F_n = 4 x the first-order reprojection error).
"""

from __future__ import annotations

import json

import casadi as ca
import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.comparisons.compare import METHODS, compare_methods
from nec_casadi.comparisons.constrained import (
    IpoptOptions,
    measurements,
    quat_to_rotation,
    rotation_to_quat,
    run_ipopt,
)
from nec_casadi.geometry import so3_exp
from tests.conftest import scene


def _max_errors(report) -> float:
    e = report.errors
    return max(max(e["rotation_deg"]), max(e["translation_deg"]), max(e["scale_error"], default=0.0))


@pytest.mark.parametrize("motions,seed", [("XX-YY", 0), ("XY-YZ-ZX", 1)])
def test_noise_free_all_methods_recover_truth(motions, seed):
    c = compare_methods(scene(motions, points=20, noise=0.0, seed=seed))
    assert set(c.methods) == set(METHODS)
    for name, r in c.methods.items():
        assert r.converged, (name, r.status)
        assert _max_errors(r) < 1e-8, (name, r.errors)
        assert r.reprojection_rms_px < 1e-8, name


@pytest.fixture(scope="module")
def table_6_1_runs():
    return [compare_methods(scene("XX-YY", points=20, noise=1.0, seed=s)) for s in range(4)]


def _agree(c, a, b) -> dict:
    return next(x for x in c.agreement if x["methods"] == [a, b])


def test_normalized_and_constrained_agree_in_median(table_6_1_runs):
    rot = [_agree(c, "normalized", "constrained")["rotation_deg"] for c in table_6_1_runs]
    assert np.median(rot) < 0.01, rot
    for c in table_6_1_runs:
        assert all(r.converged for r in c.methods.values()), c.status


def test_newton_and_ipopt_find_the_same_minimum_of_fn(table_6_1_runs):
    for c in table_6_1_runs:
        a = c.methods["normalized"].objective
        b = c.methods["normalized_ipopt"].objective
        assert abs(a - b) <= 1e-8 * a
        assert _agree(c, "normalized", "normalized_ipopt")["rotation_deg"] < 1e-6


def test_constrained_and_bundle_coincide_for_generic_motion(table_6_1_runs):
    for c in table_6_1_runs:
        con, ba = c.methods["constrained"], c.methods["bundle"]
        assert abs(con.objective - ba.objective) <= 1e-4 * ba.objective
        assert _agree(c, "constrained", "bundle")["rotation_deg"] < 0.002
        assert not any("disagree" in n for n in c.notes)


def test_corrected_estimator_reaches_the_ipopt_constrained_optimum(table_6_1_runs):
    """Two solvers of (4.3)-(4.4): the corrected estimator (x~ eliminated) and Ipopt (x~ unknowns)."""
    for c in table_6_1_runs:
        cor, con = c.methods["corrected"], c.methods["constrained"]
        assert cor.converged and cor.objective == pytest.approx(con.objective, rel=1e-8)
        assert _agree(c, "corrected", "constrained")["rotation_deg"] < 1e-5
        assert cor.extra["corrected_rms"] == pytest.approx(con.extra["corrected_rms"], rel=1e-8)


def test_fn_is_four_times_the_constrained_optimum(table_6_1_runs):
    # derivations/fn_vs_reprojection.py: F_n = 4 min_x~ F + O(noise^3)
    ratios = [c.methods["normalized"].objective / c.methods["constrained"].objective for c in table_6_1_runs]
    assert np.all(np.abs(np.array(ratios) - 4.0) < 0.02), ratios


def test_reprojection_rms_is_on_a_common_scale(table_6_1_runs):
    for c in table_6_1_runs:
        rms = {k: r.reprojection_rms_px for k, r in c.methods.items()}
        # bundle adjustment minimizes exactly this quantity
        assert rms["bundle"] <= min(rms.values()) + 1e-9
        # 1 px noise: sum of squares ~ sigma^2 chi^2 with 2mn - 3n - (6m - 7) = 49 dof
        obs, dof = 60, 49
        assert 0.5 < rms["bundle"] ** 2 * obs / dof < 1.6
        con = c.methods["constrained"]
        assert con.extra["corrected_rms"] == pytest.approx(rms["constrained"], rel=1e-6)


def test_ipopt_non_convergence_is_a_status():
    c = compare_methods(scene("XX-YY", noise=1.0, seed=5), options=IpoptOptions(max_iter=1))
    for name in ("normalized_ipopt", "constrained", "bundle"):
        r = c.methods[name]
        assert r.status == "Maximum_Iterations_Exceeded", (name, r.status)
        assert not r.converged
        assert np.all(np.isfinite(r.motion.rotations))
    assert c.status.startswith("not_converged")


def test_infeasible_problem_is_a_status():
    x = ca.SX.sym("x")
    run = run_ipopt("infeasible", {"x": x, "f": x**2, "g": x**2 + 1}, np.array([1.0]), 1, IpoptOptions())
    assert not run.converged
    assert run.status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def test_quaternion_round_trip():
    rng = np.random.default_rng(7)
    for _ in range(20):
        R = so3_exp(rng.normal(size=3) * 1.5)
        q = rotation_to_quat(R)
        assert np.linalg.norm(q) == pytest.approx(1.0)
        assert np.allclose(quat_to_rotation(q), R, atol=1e-12)


def test_calibrated_metric_has_calibrated_units():
    tr = scene("XX-YY", noise=1.0, seed=2)
    meas = measurements(tr, "calibrated")
    assert meas.units == "calibrated"
    assert np.allclose(meas.y, tr.calibrated()[:, :, :2])


def test_cli_compare_json(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene("XY-YZ-ZX", points=50, noise=2.0, seed=3).to_json()))
    assert main(["compare", str(path), "--json"]) == 0

    def no_nan(c):
        raise AssertionError(f"non-strict JSON constant {c}")

    out = json.loads(capsys.readouterr().out, parse_constant=no_nan)
    assert set(out["methods"]) == set(METHODS)
    for r in out["methods"].values():
        for key in ("rotations", "translations", "objective", "reprojection_rms_px", "iterations",
                    "time_s", "status", "errors"):
            assert key in r
        assert np.linalg.norm(r["translations"]) == pytest.approx(1.0)
    assert len(out["agreement"]) == len(METHODS) * (len(METHODS) - 1) // 2
    assert "unobservable_points" in out["grammian"] and "threshold" in out["grammian"]
    assert len(out["sensitivity"]["std"]["rotation_deg"]) == 3


def test_cli_compare_table_and_bad_input(tmp_path, capsys):
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scene("XX-YY", noise=1.0, seed=4).to_json()))
    assert main(["compare", str(path)]) == 0
    text = capsys.readouterr().out
    assert "normalized_ipopt" in text and "bundle" in text and "agreement" in text
    assert main(["compare", str(tmp_path / "missing.json")]) == 2
    assert "error" in capsys.readouterr().err
    assert main(["compare", str(path), "--methods", "normalized,nope"]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["compare", str(bad), "--json"]) == 2


def test_constrained_below_bundle_is_explained_by_points_in_a_trifocal_plane():
    """(4.4) is not sufficient for a point in the plane of three camera centres: there x~ can slide
    along coinciding epipolar lines, so (4.3)-(4.4) can go below bundle adjustment.  Seed 1 of this
    scene has such points; each one reported must lie in such a plane, the others need not."""
    from nec_casadi.comparisons.bundle import triangulate
    from nec_casadi.comparisons.compare import inconsistent_corrections
    from nec_casadi.comparisons.constrained import solve_constrained
    from nec_casadi.solvers.estimate import estimate_motion

    tr = scene("XY-YZ-ZX", points=50, noise=2.0, seed=1)
    est = estimate_motion(tr, estimator="fn")
    meas = measurements(tr)
    start = triangulate(meas, est.initial)
    con = solve_constrained(meas, est.initial, start.projections, est.selection.mask)
    bad = inconsistent_corrections(meas, con.corrected, con.motion)
    assert con.converged and len(bad) >= 1
    X = triangulate(meas, con.motion).points
    Rs, ps = con.motion.camera_poses()
    C = np.array([-R.T @ p for R, p in zip(Rs, ps)])

    def plane_angle_deg(i):
        out = []
        for j in range(tr.m - 2):
            nrm = np.cross(C[j + 1] - C[j], C[j + 2] - C[j])
            nrm /= np.linalg.norm(nrm)
            out.append(np.degrees(np.arcsin(abs((X[i] - C[j]) @ nrm) / np.linalg.norm(X[i] - C[j]))))
        return min(out)

    angles = np.array([plane_angle_deg(i) for i in range(tr.n)])
    assert np.all(angles[list(bad)] < 0.5), angles[list(bad)]
    assert np.median(angles) > 2.0
    c = compare_methods(tr)
    assert c.methods["constrained"].objective < c.methods["bundle"].objective
    assert any("not the projection of any 3D point" in n for n in c.notes)


def test_tracks_with_missing_views():
    tr = scene("XY-YZ-ZX", points=50, noise=1.0, seed=4)
    pts = tr.points.copy()
    rng = np.random.default_rng(0)
    for i in range(10, 30):
        pts[i, rng.integers(0, 4)] = np.nan
    from nec_casadi.data.tracks import Tracks

    c = compare_methods(Tracks(pts, tr.K, tr.truth))
    for name, r in c.methods.items():
        assert r.converged, (name, r.status)
        assert max(r.errors["rotation_deg"]) < 1.0, name
        assert np.isfinite(r.reprojection_rms_px)
    # (4.4) on each track's visible sub-sequence (nec_casadi.objective.visibility) is sufficient again:
    # constrained = bundle, and both F_n solvers minimize the same partial F_n
    M = c.methods
    assert abs(M["constrained"].objective - M["bundle"].objective) <= 1e-4 * M["bundle"].objective
    assert M["normalized_ipopt"].objective == pytest.approx(M["normalized"].objective, rel=1e-8)
