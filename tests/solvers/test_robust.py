"""The robust pass (estimate_motion(robust=True), nec solve --robust), outlier notes, exit statuses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.data.tracks import Tracks
from nec_casadi.objective.losses import (
    Z999,
    chi2_quantile,
    make_loss,
    robust_scale,
    term_level,
    term_outliers,
)
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.status import Status
from tests.conftest import scene


def _with_outliers(n_bad=8, seed=0, gaps=False):
    tr = scene("XX-YY-ZX", points=60, noise=0.5, seed=seed)
    pts = tr.points.copy()
    rng = np.random.default_rng(seed + 1)
    bad = rng.choice(tr.n, n_bad, replace=False)
    pts[bad, 1] += rng.normal(scale=25.0, size=(n_bad, 2))  # a wrong match in view 2
    if gaps:
        hide = rng.random(pts.shape[:2]) < 0.15
        hide[bad] = False
        pts[hide] = np.nan
    return Tracks(pts, tr.K, tr.truth), np.sort(bad)


@pytest.mark.parametrize("gaps", [False, True])
def test_robust_pass_rejects_the_wrong_matches_and_recovers_the_motion(gaps):
    tr, bad = _with_outliers(gaps=gaps)
    plain = estimate_motion(tr)
    robust = estimate_motion(tr, robust=True)
    assert robust.converged, robust.status
    assert set(bad) <= set(robust.rejected_tracks) and len(robust.rejected_tracks) <= len(bad) + 3
    assert max(robust.errors["rotation_deg"]) < 0.5 * max(plain.errors["rotation_deg"])
    # the result is indexed like the input: rejected tracks have no constraint and a zero term
    assert robust.selection.mask.shape[0] == tr.n and robust.terms.shape == (tr.n,)
    assert np.all(robust.selection.mask[list(robust.rejected_tracks)] == 0)
    assert robust.to_json()["rejected_tracks"] == list(robust.rejected_tracks)
    # without the flag, the notes say there are many outliers and name it
    assert any("--robust" in n for n in plain.notes), plain.notes
    assert not any("--robust" in n for n in robust.notes)


def test_clean_tracks_have_no_outlier_note_and_nothing_rejected():
    tr = scene("XX-YY", points=40, noise=1.0, seed=3)
    est = estimate_motion(tr)
    assert not any("--robust" in n for n in est.notes)
    assert est.rejected_tracks == () and est.to_json()["rejected_tracks"] == []


def test_one_scale_rule_and_one_outlier_rule_on_chi_square_terms():
    rng = np.random.default_rng(0)
    dof = np.full(20000, 5.0)
    s2 = 4.0 * 0.7**2  # t = 4 sigma^2 chi2(L) for the pixel metric
    t = s2 * rng.chisquare(5, dof.size)
    assert robust_scale(t, dof) == pytest.approx(9 * 5 * s2, rel=0.03)
    assert np.mean(term_outliers(t, dof)) < 0.003  # the 0.999 quantile: about 0.1% beyond
    t[:100] *= 100
    assert np.all(term_outliers(t, dof)[:100])
    assert make_loss("cauchy", robust_scale(t, dof)).scale > 0


@pytest.mark.parametrize("seed", range(6))
def test_outlier_rule_is_the_level_and_quantile_composed(seed):
    """term_outliers (written out) = the rule composed of term_level and chi2_quantile, entry for entry,
    with fractional, zero and integer dofs and NaN / inf terms."""
    rng = np.random.default_rng(seed)
    n = 150
    dof = [rng.integers(0, 12, n).astype(float), rng.uniform(0.0, 3.0, n), np.ones(n)][seed % 3]
    t = rng.chisquare(np.maximum(dof, 1)) * 10.0 ** rng.uniform(-6, 3)
    t[rng.random(n) < 0.1] *= 100
    t[rng.integers(0, n, 2)] = [np.inf, np.nan]
    for z in (Z999, 1.0):
        ref = (dof > 0) & (t > chi2_quantile(np.maximum(dof, 1), z) * max(term_level(t, dof), 1e-300))
        assert np.array_equal(term_outliers(t, dof, z), ref)


def test_nec_solve_robust_writes_rejected_tracks(tmp_path, capsys):
    tr, bad = _with_outliers()
    path, out = tmp_path / "tracks.json", tmp_path / "motion.json"
    path.write_text(json.dumps(tr.to_json()))
    assert main(["solve", str(path), "--robust", "--out", str(out)]) == 0
    obj = json.loads(out.read_text())
    assert set(bad.tolist()) <= set(obj["rejected_tracks"])
    assert Status(obj["status"]).converged


def test_nec_solve_exit_status_3_when_not_converged_and_the_json_is_written(tmp_path, capsys):
    tr = scene("XX-YY", points=30, noise=1.0, seed=4)
    path, out = tmp_path / "tracks.json", tmp_path / "motion.json"
    path.write_text(json.dumps(tr.to_json()))
    assert main(["solve", str(path), "--max-iterations", "1", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "did not converge" in err and "max_iterations" in err and len(err.strip().splitlines()) == 1
    assert json.loads(out.read_text())["status"] == "max_iterations"
    assert main(["solve", str(path), "--out", str(out)]) == 0


def test_nec_solve_bad_loss_scale_is_exit_2(tmp_path, capsys):
    tr = scene("XX-YY", points=30, noise=1.0, seed=4)
    path = tmp_path / "tracks.json"
    path.write_text(json.dumps(tr.to_json()))
    assert main(["solve", str(path), "--loss", "cauchy", "--loss-scale", "-1"]) == 2
    assert "--loss-scale" in capsys.readouterr().err


@pytest.mark.skipif(__import__("shutil").which("gcc") is None, reason="the C backend needs gcc")
@pytest.mark.parametrize("gaps", [False, True])
def test_robust_pass_in_c_equals_python(gaps):
    tr, _ = _with_outliers(gaps=gaps)
    a, b = estimate_motion(tr, robust=True), estimate_motion(tr, robust=True, backend="c")
    assert a.rejected_tracks == b.rejected_tracks and a.status == b.status
    assert b.objective == pytest.approx(a.objective, rel=1e-10)
    np.testing.assert_allclose(b.motion.rotations, a.motion.rotations, atol=1e-10)
