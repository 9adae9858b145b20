"""The m-view estimate against each consecutive pair alone (diagnostics/consistency.py), seeded scenes.

Measured over more seeds: ``python benchmarks/bench_degeneracy.py`` (wrong minima of XX-YY-XY
at 3 px noted, no note on the generic cases) and docs/real_images.md ("Wrong or
ill-conditioned estimates").
"""

import shutil

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks, noise_metric
from nec_casadi.diagnostics.consistency import (
    consecutive_columns,
    f_quantile,
    pair_consistency,
)
from nec_casadi.diagnostics.two_view import pair_residuals, refine_pair
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import riemannian_newton
from tests.conftest import scene

NOTE = "than those two views alone"


@pytest.fixture(params=["python", "c"])
def backend(request):
    """pair_consistency's two backends: numpy, and the generated C scores (nec_pair_scores.c)."""
    if request.param == "c" and shutil.which("gcc") is None:
        pytest.skip("the C backend needs gcc")
    return request.param


def _noted(est) -> bool:
    return any(NOTE in n for n in est.notes)


def test_pair_residuals_are_the_two_view_terms_of_the_cost():
    """sum z^2 per point equals the CasADi two-view F_n terms (4.17), an independent path."""
    tr = scene("XY-YY", points=30, noise=1.0, seed=4)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    R, p = tr.truth.rotations[1], tr.truth.translations[1]
    cost = NormalizedEpipolarCost(x[:, 1:3], D[1:3], np.ones((tr.n, 1)))
    terms = cost.terms(Motion(R[None], p[None]))
    z = pair_residuals(R[None], p[None], x[:, 1], x[:, 2], D[1], D[2])[0]
    assert np.allclose(z**2, terms, rtol=1e-10, atol=1e-12)


def test_refine_pair_reaches_the_two_view_newton_minimum():
    tr = scene("XX-YY", points=25, noise=2.0, seed=5)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    R, p = tr.truth.rotations[0], tr.truth.translations[0]
    cost = NormalizedEpipolarCost(x[:, 0:2], D[0:2], np.ones((tr.n, 1)))
    newton = riemannian_newton(cost, Motion(R[None], p[None]))
    start, alone, R_alone, _, converged = refine_pair(x[:, 0], x[:, 1], D[0], D[1], R, p, stop_below=1e-8)
    assert start == pytest.approx(cost.value(Motion(R[None], p[None])), rel=1e-10)
    assert converged and alone == pytest.approx(newton.value, rel=1e-6)
    assert np.allclose(R_alone, newton.motion.rotations[0], atol=1e-5)


def test_f_quantile_against_tables():
    """F(5, 15) at 0.999 is 7.57 (tables); F(5, inf) = chi2(5) / 5 = 20.52 / 5."""
    assert f_quantile(5, 15) == pytest.approx(7.57, rel=0.02)
    assert f_quantile(5, 1e9) == pytest.approx(20.52 / 5, rel=0.02)
    assert f_quantile(5, 1e9) < f_quantile(5, 100) < f_quantile(5, 15)


def test_consecutive_columns_follow_the_visible_pairs():
    vis = np.array([[1, 1, 1, 1], [1, 0, 1, 1], [0, 1, 1, 0]], bool)
    # point 0: (1,2) (2,3) (3,4) are columns 0 1 2; point 1 sees 1, 3, 4: (3,4) is its column 1
    assert consecutive_columns(vis).tolist() == [[0, 1, 2], [-1, -1, 1], [-1, 0, -1]]


WRONG_MINIMA = (217, 162, 41, 72, 122, 188, 241)  # XX-YY-XY 3 px seeds (benchmarks/bench_consistency.py)


def test_wrong_local_minimum_is_noted(backend):
    """XX-YY-XY, 3 px: the first of the seeds measured as wrong local minima that still is one with
    this solver (a start at the truth reaches a much lower F_n) is noted; seed 217 was a local
    minimum that the second-start check missed.  At least one of them must still be one."""
    for seed in WRONG_MINIMA:
        tr = scene("XX-YY-XY", points=20, noise=3.0, seed=seed)
        est = estimate_motion(tr)
        if not (est.converged and max(est.errors["rotation_deg"]) > 5):
            continue
        truth_start = estimate_motion(tr, initial=tr.truth)
        if truth_start.objective < 0.7 * est.objective:  # a wrong minimum, not the noise's error
            break
    else:
        pytest.fail(f"none of the seeds {WRONG_MINIMA} ends in a wrong local minimum any more: pick new ones "
                    "with benchmarks/bench_consistency.py")
    assert _noted(est), (seed, est.notes)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    verdict = pair_consistency(x, tr.visible, D, est.selection.mask, est.motion, backend=backend)
    assert verdict.status == "inconsistent"
    # measured at seed 217: pairs 2-3 and 3-4, T 50.6 and 46.4 against 25.2, F_n 3.9 and 9.5 x their own
    named = [f for f in verdict.pairs if not f.consistent]
    assert named and max(f.statistic / f.threshold for f in named) > 1.5
    assert max(f.at_estimate / f.alone for f in named) > 3
    std = est.uncertainty.rotation_deg  # the largest shift is not covered by the predicted uncertainty
    assert max(f.rotation_shift_deg / std[int(f.pair[0]) - 1] for f in named) > 2
    assert not est.uncertainty.meaningful and est.uncertainty.status == "suspect_minimum"


@pytest.mark.parametrize("motions,noise", [("XX-YY", 1.0), ("XY-YY", 1.0), ("XX-YY-XY", 3.0)])
def test_no_note_on_generic_scenes(motions, noise, backend):
    """Right estimates (rotation error within the noise) carry no note and pass the test by a margin."""
    for seed in range(6):
        tr = scene(motions, points=20, noise=noise, seed=seed)
        est = estimate_motion(tr)
        assert est.converged and max(est.errors["rotation_deg"]) < 5, (seed, est.errors)
        assert not _noted(est), (seed, est.notes)
        x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
        verdict = pair_consistency(x, tr.visible, D, est.selection.mask, est.motion, backend=backend)
        assert verdict.status == "consistent"
        assert all(f.statistic < 0.8 * f.threshold for f in verdict.pairs), verdict.pairs


def test_a_temple_like_motion_is_inconsistent_in_a_narrow_configuration(backend):
    """A narrow, ill-conditioned configuration (20 deg field of view, 20 points): its estimate is
    not noted; a motion like the wrong templeRing 13-16-19 estimate (second translation collapsed
    to 5%, its rotation 17 deg off) is inconsistent with the second pair alone."""
    from nec_casadi.geometry import so3_exp

    tr = scene("XX-YY", points=20, noise=1.0, seed=6, fov_deg=20.0)
    est = estimate_motion(tr)
    assert not _noted(est) and est.uncertainty.meaningful
    Rs, ps = tr.truth.rotations.copy(), tr.truth.translations.copy()
    Rs[1] = so3_exp([0.0, 0.0, 0.3]) @ Rs[1]
    ps[1] = 0.05 * ps[1]
    two = pair_consistency(tr.calibrated(), tr.visible, noise_metric(tr.K, tr.m, "pixel"),
                           est.selection.mask, Motion(Rs, ps), backend=backend)
    assert two.status == "inconsistent" and not two.pairs[1].consistent


def test_untested_cases(backend):
    tr = scene("XX", points=20, noise=1.0, seed=0)  # two views: the pair is the estimate
    est = estimate_motion(tr)
    x, D = tr.calibrated(), noise_metric(tr.K, tr.m, "pixel")
    assert pair_consistency(x, tr.visible, D, est.selection.mask, est.motion, backend=backend).status == "untested"
    tr3 = scene("XX-YY", points=20, noise=1.0, seed=0)
    e3 = estimate_motion(tr3)
    x3, D3 = tr3.calibrated(), noise_metric(tr3.K, tr3.m, "pixel")
    for kw in ({"converged": False}, {"loss": "cauchy"}):
        assert pair_consistency(x3, tr3.visible, D3, e3.selection.mask, e3.motion, backend=backend,
                                **kw).status == "untested"


def test_missing_observations_use_the_visible_pairs(backend):
    """With 30% of the observations removed the test still runs (on each pair's co-visible points)."""
    tr = scene("XX-YY-XY", points=40, noise=1.0, seed=3)
    rng = np.random.default_rng(0)
    pts = tr.points.copy()
    drop = rng.random(pts.shape[:2]) < 0.3
    drop[:, :2] = False  # keep every track seen at least twice
    pts[drop] = np.nan
    gap = Tracks(pts, tr.K, tr.truth)
    est = estimate_motion(gap)
    x, D = gap.calibrated(), noise_metric(gap.K, gap.m, "pixel")
    verdict = pair_consistency(x, gap.visible, D, est.selection.mask, est.motion, backend=backend)
    assert verdict.status == "consistent" and len(verdict.pairs) == 3
    assert verdict.pairs[2].points < tr.n
