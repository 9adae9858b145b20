"""The measured start of the corrected points (ConstrainedReducedCost(start="measured"), m = 2).

The passes of (4.16) from xbar = x (Kanatani's iterated Sampson correction, no 3D point) reach
the fixed point the triangulated start reaches: the same terms, value, gradient and Hessian on
seeded two-view scenes (1 px and 3 px, forward motion with the epipole in the image, a small
baseline); a point whose passes do not settle, or whose G is singular (on the epipoles), takes
the triangulated start and then equals that path; the estimator reaches the same motion.
References: paper eq. 4.3-4.4, 4.16; docs/optimality.md "The two-view start".
"""

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import motion_arrays
from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import noise_metric
from nec_casadi.errors import InputError
from nec_casadi.solvers.corrected import refine_corrected
from nec_casadi.solvers.corrected_cost import ConstrainedReducedCost, default_start
from nec_casadi.solvers.corrected_kkt import measured_points
from nec_casadi.solvers.estimate import initial_motion

SCENES = {  # name: SceneSpec arguments (two views)
    "generic_1px": dict(motions="XY", noise_px=1.0, seed=0),
    "generic_3px": dict(motions="XY", noise_px=3.0, seed=1),
    "forward_3px": dict(motions="ZX", noise_px=3.0, seed=2),  # the epipole in the image: points near it
    "small_baseline_3px": dict(motions="ZY", noise_px=3.0, tr_ratio=0.02, seed=3),
}


def _problem(points=40, **kw):
    tr = simulate(SceneSpec(points=points, **kw))
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m)
    return tr, x, D, np.ones((points, 1))


def _rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-300))


def _essentials(cost, motion) -> np.ndarray:
    return np.array(cost.jets(*motion_arrays(motion))[0]).ravel()


@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize("path", ["kkt", "chart"])
def test_measured_start_equals_triangulated_start(name, path):
    tr, x, D, mask = _problem(**SCENES[name])
    tri = ConstrainedReducedCost(x, D, mask, path=path, start="triangulated")
    mea = ConstrainedReducedCost(x, D, mask, path=path, start="measured")
    for mot in (initial_motion(x, tr.visible).normalized(), tr.truth.normalized()):
        a, b = tri.evaluate(mot), mea.evaluate(mot)
        assert _rel(b.terms, a.terms) < 1e-10
        assert abs(b.value - a.value) < 1e-10 * a.value
        assert _rel(b.gradient, a.gradient) < 1e-9  # both within rtol 1e-10 of the fixed point
        assert _rel(b.hessian, a.hessian) < 1e-9
        assert np.abs(mea.last.points - tri.last.points).max() < 1e-9
        assert mea.last.chart == 0 or path == "chart"  # measured points take the KKT path


def test_measured_points_settle_at_strict_minima_in_a_few_passes():
    tr, x, D, mask = _problem(**SCENES["generic_1px"])
    cost = ConstrainedReducedCost(x, D, mask, start="measured")
    ms = measured_points(cost.blocks[0], _essentials(cost, tr.truth.normalized()))
    assert ms.ok.all() and ms.passes.max() <= 6  # measured: 3-5 passes at 1 px


@pytest.mark.filterwarnings("ignore:invalid value encountered")  # the triangulation of the point on the baseline
def test_a_point_on_the_epipoles_falls_back_to_the_triangulated_start():
    """Forward translation, no rotation (1 deg from the truth): x = (0, 0, 1) in both views is both
    epipoles, G = 0 exactly."""
    tr, x, D, mask = _problem(points=20, motions="ZX", noise_px=1.0, seed=5, rotation_deg=1.0)
    x = x.copy()
    x[0] = [0.0, 0.0, 1.0]
    mot = Motion(np.eye(3)[None], np.array([[0.0, 0.0, 1.0]]))
    tri = ConstrainedReducedCost(x, D, mask, path="kkt", start="triangulated")
    mea = ConstrainedReducedCost(x, D, mask, path="kkt", start="measured")
    ms = measured_points(mea.blocks[0], _essentials(mea, mot))
    assert not ms.ok[0] and ms.ok[1:].all()
    a, b = tri.evaluate(mot), mea.evaluate(mot)
    assert np.isfinite(b.value) and np.isfinite(b.gradient).all() and np.isfinite(b.hessian).all()
    assert b.terms[0] == a.terms[0]
    assert _rel(b.terms, a.terms) < 1e-10 and _rel(b.gradient, a.gradient) < 1e-9 and _rel(b.hessian, a.hessian) < 1e-9


def test_a_point_whose_passes_do_not_settle_falls_back():
    """Small baseline, 3 px, seed 8, at the true motion: point 80's passes from x wander (measured: not
    settled after 12), the triangulated start settles; the measured cost then equals the triangulated one."""
    tr, x, D, mask = _problem(points=100, motions="ZY", noise_px=3.0, tr_ratio=0.02, seed=8)
    mot = tr.truth.normalized()
    tri = ConstrainedReducedCost(x, D, mask, path="kkt", start="triangulated")
    mea = ConstrainedReducedCost(x, D, mask, path="kkt", start="measured")
    ms = measured_points(mea.blocks[0], _essentials(mea, mot))
    assert not ms.ok[80] and ms.passes[80] == 12
    a, b = tri.evaluate(mot), mea.evaluate(mot)
    assert b.terms[80] == a.terms[80]
    assert _rel(b.terms, a.terms) < 1e-10 and _rel(b.gradient, a.gradient) < 1e-9 and _rel(b.hessian, a.hessian) < 1e-9


@pytest.mark.parametrize("name", ["generic_3px", "forward_3px"])
def test_the_estimator_reaches_the_same_motion_in_as_many_iterations(name):
    tr, x, D, mask = _problem(**SCENES[name])
    init = initial_motion(x, tr.visible).normalized()
    a, _ = refine_corrected(x, D, mask, init, correction_start="triangulated")
    b, cost = refine_corrected(x, D, mask, init)  # the default at m = 2: measured
    assert cost.start == "measured"
    assert b.iterations <= a.iterations
    assert np.abs(b.motion.rotations - a.motion.rotations).max() < 1e-9
    assert np.abs(b.motion.translations - a.motion.translations).max() < 1e-9


def test_default_start_and_errors():
    assert default_start(2) == "measured" and default_start(3) == "triangulated"
    assert default_start(2, "triangulated") == "triangulated"
    _, x, D, mask = _problem(points=10, motions="XY", seed=0)
    with pytest.raises(InputError) as err:
        ConstrainedReducedCost(x, D, mask, start="middle")
    assert "\n" not in str(err.value) and "start" in str(err.value)
