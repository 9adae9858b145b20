"""Degeneracy judged against the noise (diagnostics/degeneracy.py), on seeded Table 6.1 scenes."""

import numpy as np
import pytest

from nec_casadi.diagnostics.degeneracy import minimum_points
from nec_casadi.diagnostics.rotation_only import rotation_only_residual
from nec_casadi.geometry import so3_exp
from nec_casadi.solvers.estimate import estimate_motion
from tests.conftest import scene

BACKENDS = ["python", "c"]  # "c": the solve and judge_degeneracy's pure-rotation test in the generated C


def _unobservable(est) -> bool:
    return any("not observable at this noise" in n for n in est.notes)


def _rotation_only(backend: str):
    """rotation_only_residual of the backend (the C kernel through its wrapper for "c")."""
    if backend == "python":
        return rotation_only_residual
    from nec_casadi.backends.generated_rotation_only import rotation_only_residuals_c

    def c(a, b, D1, D2, steps=5, stop_above=None):
        return float(rotation_only_residuals_c([a], [b], D1[None], D2[None], steps,
                                               None if stop_above is None else np.array([stop_above]))[0])
    return c


@pytest.mark.parametrize("backend", BACKENDS)
def test_no_false_alarm_on_generic_scenes(backend):
    """XX-YY and XY-YY, 1 px, T/R 1: never "not observable" (benchmarks/bench_degeneracy.py: 0 in 688)."""
    for seed in range(12):
        for motions in ("XX-YY", "XY-YY"):
            est = estimate_motion(scene(motions, points=20, noise=1.0, seed=seed), backend=backend)
            assert not _unobservable(est), (motions, seed, est.notes)
            assert est.status != "converged_degenerate", (motions, seed)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("ratio", [0.0, 1e-6])
def test_pure_rotation_and_tiny_baseline_flagged(ratio, backend):
    flagged = converged = 0
    for seed in range(10):
        est = estimate_motion(scene("XX-YY", points=20, noise=1.0, seed=seed, tr_ratio=ratio), backend=backend)
        if est.converged:
            converged += 1
            flagged += _unobservable(est) and est.status == "converged_degenerate"
    assert converged >= 5 and flagged >= converged - 1, (flagged, converged)


@pytest.mark.parametrize("backend", BACKENDS)
def test_rotation_only_residual_is_chi_square(backend):
    """Pure rotation with unit noise in both images: S_R / (2n - 3) close to 1 (whitened residuals)."""
    rng = np.random.default_rng(7)
    n = 4000
    R = so3_exp([0.1, -0.2, 0.05])
    a = np.c_[rng.uniform(-0.8, 0.8, (n, 2)), np.ones(n)]
    y = a @ R.T
    b = y / y[:, 2:3]
    s = 1e-3
    a_noisy, b_noisy = a.copy(), b.copy()
    a_noisy[:, :2] += rng.normal(scale=s, size=(n, 2))
    b_noisy[:, :2] += rng.normal(scale=s, size=(n, 2))
    D = np.eye(2) * s**2
    ratio = _rotation_only(backend)(a_noisy, b_noisy, D, D) / (2 * n - 3)
    assert 0.9 < ratio < 1.1, ratio


def test_minimum_points():
    assert [minimum_points(m) for m in (2, 3, 4, 10)] == [5, 4, 4, 4]


@pytest.mark.parametrize("backend", BACKENDS)
def test_early_stop_keeps_the_residual_above_the_verdict(backend):
    """stop_above: S_R of a translating pair stays within 1e-3 of the converged value, above the bound."""
    from nec_casadi.data.tracks import noise_metric

    tr = scene("XX-YY", points=40, noise=1.0, seed=3)
    x = tr.calibrated()
    D = noise_metric(tr.K, tr.m, "pixel")
    args = (x[:, 0], x[:, 1], D[0][:2, :2], D[1][:2, :2])
    fit = _rotation_only(backend)
    full = fit(*args)
    bound = 1e-3 * full  # far below: the verdict "observable" is settled early
    early = fit(*args, stop_above=bound)
    assert full <= early <= full * (1 + 1e-3) and early > bound


def test_second_start_needs_evidence():
    """A short solve with every point in front gives no evidence; a long one does (m >= 3 only)."""
    from nec_casadi.diagnostics.second_start import SLOW_SOLVE_ITERATIONS, wrong_minimum_evidence

    tr = scene("XX-YY", points=30, noise=1.0, seed=1)
    est = estimate_motion(tr, backend="c")
    x = tr.calibrated()
    res = type("Res", (), {"iterations": est.iterations, "converged": est.converged})()
    assert est.iterations <= SLOW_SOLVE_ITERATIONS
    assert not wrong_minimum_evidence(res, x, tr.visible, est.motion)
    res.iterations = SLOW_SOLVE_ITERATIONS + 1
    assert wrong_minimum_evidence(res, x, tr.visible, est.motion)
    two = scene("XY", points=30, noise=1.0, seed=1)
    e2 = estimate_motion(two, backend="c")
    assert not wrong_minimum_evidence(res, two.calibrated(), two.visible, e2.motion)


def loop_std(cov, motion):
    """The per-pair formulas of the predicted std (the reference of observability.motion_std)."""
    from nec_casadi.solvers.manifold import sphere_basis

    m, k = motion.views, 3 * (motion.views - 1)
    rot = np.degrees(np.sqrt([np.trace(cov[3 * i: 3 * i + 3, 3 * i: 3 * i + 3]) for i in range(m - 1)]))
    P = motion.stacked_translation
    V = sphere_basis(P)
    CP = V @ cov[k:, k:] @ V.T
    ps = P.reshape(m - 1, 3)
    tra, lin = [], []
    for i in range(m - 1):
        pn = np.linalg.norm(ps[i])
        u = ps[i] / pn
        Pi = np.eye(3) - np.outer(u, u)
        tra.append(np.degrees(np.sqrt(max(np.trace(Pi @ CP[3 * i: 3 * i + 3, 3 * i: 3 * i + 3] @ Pi), 0.0)) / pn))
        a = np.zeros(k)
        a[3 * i: 3 * i + 3] = u / pn
        lin.append(a)
    scale = [np.sqrt(max((lin[i + 1] - lin[i]) @ CP @ (lin[i + 1] - lin[i]), 0.0)) for i in range(m - 2)]
    return rot, np.array(tra), np.array(scale)


@pytest.mark.parametrize("m", [2, 3, 6, 10])
def test_motion_std_is_the_per_pair_formulas(m):
    """observability.motion_std (all pairs at once) gives the per-pair formulas' numbers."""
    from nec_casadi.data.motion import Motion
    from nec_casadi.diagnostics.observability import motion_std

    rng = np.random.default_rng(m)
    d = 6 * m - 7
    A = rng.normal(size=(d, d))
    cov = 1e-4 * A @ A.T
    mo = Motion(np.stack([so3_exp(rng.normal(size=3)) for _ in range(m - 1)]), rng.normal(size=(m - 1, 3)))
    for got, want in zip(motion_std(cov, mo.normalized()), loop_std(cov, mo.normalized())):
        assert got.shape == want.shape and np.allclose(got, want, rtol=1e-12, atol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_exact_pure_rotation_from_a_given_start_is_reported_not_raised(backend):
    """Noise-free pure rotation, m = 3, a start given (so no 8-point refuses it): the pair-consistency
    check's second start (each pair's 8-point motion, whose design has no rank 8 here) falls back to the
    estimate's, and the estimate is reported degenerate with each flat direction named once.  Before,
    the 8-point's DegenerateGeometryError escaped from the diagnostics (with its "general position" text)."""
    from nec_casadi.data.motion import Motion

    tr = scene("XX-YY", points=20, noise=0.0, seed=0, tr_ratio=0.0)
    start = Motion(tr.truth.rotations, np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    est = estimate_motion(tr, initial=start, backend=backend)
    assert est.status == "converged_degenerate", est.status
    assert any("translation" in d for d in est.degenerate_directions), est.degenerate_directions
    assert len(set(est.degenerate_directions)) == len(est.degenerate_directions), est.degenerate_directions
    assert np.allclose(est.errors["rotation_deg"], 0.0, atol=1e-6), est.errors
