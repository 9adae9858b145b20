"""Plain F_n on the 10 ground-truth VGG house views (issue 7, open point 2).

With the default Grammian rule (1e-9) Newton creeps through steep valleys made
by points whose Grammian (4.14) is nearly singular (352 of 672 points below
1e-4 at the end point) and stops at max_iterations (or trust_region_collapsed)
far from the minimum (|g| about 9e4 px^2/rad).  With the real-data rule of
nec run (reduced constraint set below 1e-4) it converges in about 10 iterations.
Skipped with a clear message when the shared data is absent.
"""

from __future__ import annotations

import numpy as np

from nec_casadi.data.datasets import vgg_model_house
from tests.conftest import NEEDS_DATA

pytestmark = NEEDS_DATA


def test_plain_fn_on_the_ten_gt_house_views_converges_with_the_real_data_grammian_rule():
    from nec_casadi.pipeline import GRAMMIAN_THRESHOLD
    from nec_casadi.solvers.estimate import estimate_motion

    tr = vgg_model_house(views=range(10))  # all 672 tracks, the 6 GT outlier points included
    est = estimate_motion(tr, grammian_threshold=GRAMMIAN_THRESHOLD)  # trivial loss
    assert est.status == "converged_decrement", est.status
    assert est.iterations <= 20  # measured: 9
    assert est.gradient_norm < 1.0  # measured: 6e-4 px^2/rad (the unconverged end point: 9e4)
    assert np.all(est.hessian_eigenvalues > 0)
    assert max(est.errors["rotation_deg"]) < 0.3  # measured: 0.03-0.15 deg (1e-9 rule: up to 0.51)
    assert max(est.errors["translation_deg"]) < 1.0
    assert len(est.selection.reduced) > 100 and not est.selection.unobservable


def test_default_rule_on_the_ten_gt_house_views_reports_the_near_singular_grammians():
    """With the default rule the stop is not a convergence, and the notes say what to do."""
    from nec_casadi.solvers.estimate import estimate_motion
    from nec_casadi.solvers.newton import NewtonOptions

    tr = vgg_model_house(views=range(10))
    est = estimate_motion(tr, options=NewtonOptions(max_iterations=15), estimator="fn")
    assert not est.converged, est.status
    hint = [n for n in est.notes if "nearly singular Grammian" in n]
    assert hint and "--grammian-threshold 0.0001" in hint[0], est.notes
    assert int(hint[0].split(" of ")[0]) > 100  # measured: several hundred of 672
