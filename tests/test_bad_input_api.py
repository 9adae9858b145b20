"""Bad input to the Python API: a specific InputError naming the argument, never a traceback from numpy,
casadi or the C (found by an audit of the public API; each case failed before its check).

References: README, "Library"; nec_casadi.errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.backends.generated_c import CNormalizedEpipolarCost
from nec_casadi.data.motion import Motion, check_rotations
from nec_casadi.errors import InputError
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import NewtonOptions
from tests.conftest import scene

BACKENDS = ["python", "c"]


@pytest.fixture(scope="module")
def three_views():
    return scene("XX-YY", points=30, noise=1.0, seed=1)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("how", ["scaled", "reflected", "nan"])
def test_an_initial_that_is_not_a_rotation(three_views, backend, how):
    """A start of non-rotations was iterated to non-rotations (determinants 8, -1, 1e18) reported converged."""
    R, p = three_views.truth.rotations, three_views.truth.translations
    bad = {"scaled": 2 * R, "reflected": -R, "nan": np.where(np.eye(3) > 0, np.nan, R)}[how]
    with pytest.raises(InputError, match="NaN" if how == "nan" else "initial: rotation 1"):
        estimate_motion(three_views, initial=Motion(bad, p), backend=backend)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("value", [2.0, -1.0, float("nan"), float("inf"), "x", True])
def test_grammian_threshold_out_of_range(three_views, backend, value):
    with pytest.raises(InputError, match="grammian_threshold"):
        estimate_motion(three_views, grammian_threshold=value, backend=backend)


@pytest.mark.parametrize("kw", [dict(max_iterations=2**31), dict(max_iterations=2.5), dict(max_iterations=-1),
                                dict(initial_radius=float("nan")), dict(initial_radius=0.0), dict(eta=2.0),
                                dict(stall_window=0), dict(step_tol=-1.0)])
def test_newton_options_out_of_range(kw):
    """max_iterations = 2**31 wrapped around in the C int (0 iterations, 'max_iterations')."""
    with pytest.raises(InputError, match=f"NewtonOptions.{next(iter(kw))}"):
        NewtonOptions(**kw)


def test_wrong_argument_types(three_views):
    with pytest.raises(InputError, match="tracks must be a Tracks"):
        estimate_motion(three_views.points)
    with pytest.raises(InputError, match="initial must be a Motion"):
        estimate_motion(three_views, initial={"rotations": []})
    with pytest.raises(InputError, match="options must be NewtonOptions"):
        estimate_motion(three_views, options={"max_iterations": 3})


@pytest.mark.parametrize("cost_type", [NormalizedEpipolarCost, CNormalizedEpipolarCost])
def test_the_cost_at_a_motion_of_other_views(three_views, cost_type):
    """The C read past its arrays: a NaN for a 2-view motion on a 3-view cost, a plain number for 6 views."""
    x = three_views.calibrated()
    cost = cost_type(x, np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (3, 3, 3)), np.ones((x.shape[0], 3)))
    R, p = three_views.truth.rotations, three_views.truth.translations
    for motion in (Motion(R[:1], p[:1]).normalized(), Motion(np.concatenate([R, R, R[:1]]), np.concatenate([p, p, p[:1]]))):
        with pytest.raises(InputError, match="views; the cost has m = 3"):
            cost.value(motion)
        with pytest.raises(InputError, match="views; the cost has m = 3"):
            cost.evaluate(motion)
    assert np.isfinite(cost.value(three_views.truth))


@pytest.mark.parametrize("cost_type", [NormalizedEpipolarCost, CNormalizedEpipolarCost])
def test_the_cost_inputs_shapes(three_views, cost_type):
    x = three_views.calibrated()
    D, mask = np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (3, 3, 3)), np.ones((x.shape[0], 3))
    for args, what in (((x[..., :2], D, mask), "x must be"), ((x, np.eye(3), mask), "D must be"),
                       ((x, D, mask[:, :2]), "mask must be"), ((x, D, mask[:5]), "mask must be"),
                       ((x[:, :1], D[:1], mask[:, :0]), "x must be"), ((x, D * np.nan, mask), "D must be")):
        with pytest.raises(InputError, match=what):
            cost_type(*args)


def test_check_rotations_names_nan_and_reflections():
    R = np.array([np.eye(3), np.eye(3)])
    R[1, 2, 2] = np.nan  # a NaN after a finite row: the plain-float max would have skipped it
    with pytest.raises(InputError, match="rotation 2 has NaN"):
        check_rotations(R)
    with pytest.raises(InputError, match="rotation 2 has determinant"):
        check_rotations(np.array([np.eye(3), -np.eye(3)]))
    check_rotations(np.array([np.eye(3)]))
