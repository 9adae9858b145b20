"""The corrected estimator: derivatives of the reduced constrained objective by Taylor slopes,
equality with the Ipopt optimum of (4.3)-(4.4), the estimator option of the API and the CLI.

References: paper eq. 4.3-4.4, 4.16-4.18, Section 5; derivations/corrected.py.
"""

import json

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.comparisons.bundle import triangulate
from nec_casadi.comparisons.constrained import measurements, solve_constrained
from nec_casadi.data.tracks import noise_metric
from nec_casadi.errors import InputError
from nec_casadi.geometry import rotation_error_deg
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost
from nec_casadi.solvers.corrected_kkt import LinearizedCost
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import taylor_slopes
from tests.conftest import assert_taylor_slopes, scene


def _setup(motions, seed, n=20):
    tr = scene(motions, points=n, noise=1.0, seed=seed)
    return tr, tr.calibrated(), noise_metric(tr.K, tr.m), np.ones((n, 2 * tr.m - 3))


@pytest.mark.parametrize("motions,seed", [("XY", 0), ("XX-YY", 1), ("XX-YY-XY", 2)])
def test_taylor_slopes_fixed_linearization_points(motions, seed):
    tr, x, D, mask = _setup(motions, seed)
    rng = np.random.default_rng(seed)
    cost = LinearizedCost(x, D, mask)
    cost = LinearizedCost(x, D, mask, cost.X + 1e-3 * rng.normal(size=cost.X.shape) * (np.arange(cost.X.shape[0]) % 3 != 2)[:, None])
    pt = tr.truth.normalized()
    ev = cost.evaluate(pt)
    d = cost.manifold.random_tangent_vector(pt, rng)
    assert abs(taylor_slopes(cost.manifold, cost.value, pt, d, ev.gradient) - 2) < 0.1
    assert abs(taylor_slopes(cost.manifold, cost.value, pt, d, ev.gradient, ev.hessian) - 3) < 0.1


@pytest.mark.parametrize("motions,seed", [("XY", 0), ("XX-YY", 1), ("XX-YY-XY", 2)])
def test_taylor_slopes_reduced_constrained_objective(motions, seed):
    """Exact gradient (envelope) and exact Hessian (KKT sensitivity): slopes 2 and 3."""
    tr, x, D, mask = _setup(motions, seed)
    rng = np.random.default_rng(seed)
    cost = ConstrainedReducedCost(x, D, mask)
    pt = tr.truth.normalized()
    ev = cost.evaluate(pt)
    assert_taylor_slopes(cost, pt, ev, rng)
    # the fixed-xbar Hessian is only a model of it: it differs
    lin = LinearizedCost(x, D, mask, cost.last.points).evaluate(pt)
    assert np.allclose(lin.gradient, ev.gradient, rtol=1e-7, atol=1e-9 * np.abs(ev.gradient).max())
    assert np.abs(lin.hessian - ev.hessian).max() > 1e-6 * np.abs(ev.hessian).max()


@pytest.mark.parametrize("motions,seed", [("XX-YY", 3), ("XX-YY-XY", 2)])
def test_corrected_estimator_equals_ipopt_constrained_optimum(motions, seed):
    tr, x, D, mask = _setup(motions, seed, n=30)
    est = estimate_motion(tr, estimator="corrected")
    assert est.converged, est.status
    meas = measurements(tr)
    con = solve_constrained(meas, est.initial, triangulate(meas, est.initial).projections, est.selection.mask)
    assert con.converged
    assert est.objective / 4 == pytest.approx(con.objective, rel=1e-10)
    for Ra, Rb in zip(est.motion.rotations, con.motion.rotations):
        assert rotation_error_deg(Ra, Rb) < 1e-6
    assert np.allclose(est.motion.normalized().stacked_translation, con.motion.stacked_translation, atol=1e-8)
    f = ConstrainedReducedCost(x, D, est.selection.mask).value
    assert f(estimate_motion(tr, estimator="fn").motion) > f(est.motion)  # the F_n minimum is not the constrained one


def test_estimator_option_errors():
    tr = scene("XX-YY", points=12, noise=1.0, seed=0)
    with pytest.raises(InputError, match="unknown estimator"):
        estimate_motion(tr, estimator="bundle")


def test_cli_estimator(tmp_path, capsys):
    tr = scene("XX-YY", points=20, noise=1.0, seed=4)
    path = tmp_path / "t.json"
    tr.save(path)
    assert main(["solve", str(path), "--json", "--estimator", "corrected"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["converged"]
    assert out["converged"] and out["estimator"] == "corrected"
    assert main(["solve", str(path), "--json", "--estimator", "fn"]) == 0
    fn = json.loads(capsys.readouterr().out)
    assert out["rotations"] != fn["rotations"] and fn["estimator"] == "fn"
    assert main(["solve", str(path), "--json"]) == 0  # the default
    auto = json.loads(capsys.readouterr().out)
    assert auto["rotations"] == out["rotations"] and auto["estimator"] == "corrected"
    with pytest.raises(SystemExit) as exc:
        main(["solve", str(path), "--estimator", "nope"])
    assert exc.value.code == 2
