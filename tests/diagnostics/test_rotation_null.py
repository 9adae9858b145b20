"""The pure-rotation test's null (diagnostics/rotation_null.py): its draws by a second path, its
calibration against F_n's solves of noisy pure rotations, and the verdicts it changes."""

import numpy as np
import pytest

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import noise_metric
from nec_casadi.diagnostics import rotation_null
from nec_casadi.diagnostics.degeneracy import LONG_SOLVE_ITERATIONS, flat_stop, judge_degeneracy
from nec_casadi.geometry import project_to_so3
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import NewtonOptions


def _pair(n: int, seed: int, ratio: float = 0.0, motions: str = "XY"):
    t = simulate(SceneSpec(motions=motions, points=n, noise_px=1.0, tr_ratio=ratio, seed=seed))
    x, D = t.calibrated(), noise_metric(t.K, t.m, "pixel")
    return t, (x[:, 0], x[:, 1], D[0, :2, :2], D[1, :2, :2])


def _draws_direct(a, b, D1, D2, Z):
    """The null's (S_R*, S_E*) draw by draw from the definitions: C, its Cholesky, the lines (u; 1) x p,
    least squares for the rotation's columns (np.linalg.lstsq), the minimum over the same directions."""
    R = project_to_so3((b / np.linalg.norm(b, axis=1)[:, None]).T @ (a / np.linalg.norm(a, axis=1)[:, None]))
    P = rotation_null.half_sphere(rotation_null.directions(a.shape[0]))
    rows_r, rows_e = [], []
    for i in range(a.shape[0]):
        y = R @ a[i]
        Jp = np.array([[1 / y[2], 0, -y[0] / y[2] ** 2], [0, 1 / y[2], -y[1] / y[2] ** 2]])
        J = (Jp @ R)[:, :2]
        L = np.linalg.cholesky(np.linalg.inv(D2 + J @ D1 @ J.T))
        yx = np.array([[0, -y[2], y[1]], [y[2], 0, -y[0]], [-y[1], y[0], 0]])
        rows_r.append(L.T @ Jp @ yx)
        lines = np.cross(np.array([y[0] / y[2], y[1] / y[2], 1.0]), P)[:, :2]
        q = np.linalg.solve(L, lines.T).T
        rows_e.append((q / np.linalg.norm(q, axis=1)[:, None], L.T @ Jp @ yx))
    Wr = np.concatenate(rows_r)
    s_r, s_e = [], []
    for z in Z:
        zf = z.reshape(-1)
        s_r.append(np.sum((zf - Wr @ np.linalg.lstsq(Wr, zf, rcond=None)[0]) ** 2))
        best = np.inf
        for g in range(P.shape[0]):
            A = np.array([u[g] @ z[i] for i, (u, _) in enumerate(rows_e)])
            Bg = np.array([u[g] @ W for u, W in rows_e])
            best = min(best, np.sum((A - Bg @ np.linalg.lstsq(Bg, A, rcond=None)[0]) ** 2))
        s_e.append(best)
    return np.array(s_r), np.array(s_e)


def test_draws_equal_a_direct_evaluation():
    _, args = _pair(12, 3)
    s_r, s_e = rotation_null.pair_draws(*args, np.random.default_rng(5))
    Z = np.random.default_rng(5).standard_normal((rotation_null.SAMPLES, 12, 2))[:4]
    d_r, d_e = _draws_direct(*args, Z)
    assert np.allclose(s_r[:4], d_r, rtol=1e-9) and np.allclose(s_e[:4], d_e, rtol=1e-8)


def test_null_mean_matches_the_solves_of_pure_rotations():
    """T of F_n's solves of 40 noisy pure rotations (m = 2, n = 100, 1 px) against the drawn T*'s mean:
    both about 1.24 (1.0 is what the fixed threshold assumed)."""
    n, observed = 100, []
    for seed in range(40):
        t, _ = _pair(n, seed)
        est = estimate_motion(t, backend="c", estimator="fn")
        v = judge_degeneracy(t.calibrated(), t.visible, t.K, "pixel", est.objective, est.selection.mask,
                             est.motion, est.hessian, True, None, "c")
        observed.append(v.pairs[0].statistic)
    _, args = _pair(n, 0)
    s_r, s_e = rotation_null.pair_draws(*args, np.random.default_rng(0))
    drawn = (s_r / (2 * n - 3)) / (s_e / (n - 5))
    assert 1.15 < np.mean(observed) < 1.35 and abs(np.mean(drawn) - np.mean(observed)) < 0.06


def test_thresholds_are_deterministic_and_above_the_nominal():
    _, (a, b, D1, D2) = _pair(40, 1)
    pairs = [(a, b, D1, D2, 2 * 40 - 3, 40)]
    first, again = rotation_null.null_thresholds(pairs, 35), rotation_null.null_thresholds(pairs, 35)
    nominal = 1.0 + 2.326 * np.sqrt(2 / 77 + 2 / 35)
    assert first == again and first[0] > nominal


@pytest.mark.parametrize("n,least", [(20, 29), (40, 30)])
def test_two_view_pure_rotation_flagged(n, least):
    """m = 2, 1 px, 30 seeds: flagged in 29 and 30 (22 and 26 with the fixed threshold; 27 and 30 with the
    150-direction grid at every n: rotation_null.directions)."""
    flagged = sum(any("not observable" in s for s in estimate_motion(_pair(n, seed)[0], backend="c").notes)
                  for seed in range(30))
    assert flagged >= least


@pytest.mark.parametrize("ratio", [1.0, 0.3])
def test_no_false_alarm_on_two_view_scenes(ratio):
    for seed in range(20):
        est = estimate_motion(_pair(20, seed, ratio)[0], backend="c")
        assert not any("observable" in s for s in est.notes), (seed, est.notes)


def test_a_stalled_solve_of_a_pure_rotation_is_explained():
    """F_n on a noisy 3-view pure rotation (seed 0) stalls ill-conditioned after 84 iterations: the note
    says why; a solve cut short (max_iterations 1) on a generic scene gets no such note."""
    t, _ = _pair(60, 0, motions="XX-YY")
    est = estimate_motion(t, backend="c", estimator="fn")
    assert str(est.status) == "stalled_ill_conditioned"
    assert any("likely not observable: the solve did not converge" in s for s in est.notes)
    assert est.degenerate and not est.converged
    for seed in range(5):
        cut = estimate_motion(_pair(20, seed, 1.0, "XX-YY-XY")[0], backend="c", estimator="fn",
                              options=NewtonOptions(max_iterations=1))
        assert not cut.converged and not any("observable" in s for s in cut.notes)


def test_a_long_solve_out_of_iterations_is_tested_as_a_flat_stop():
    """F_n on a noisy 3-view pure rotation (n = 300, seed 4) runs out of iterations after 116: explained as a
    stalled solve is (flat_stop: out of iterations after LONG_SOLVE_ITERATIONS or more); a short budget is not."""
    t = simulate(SceneSpec(motions="XX-YY", points=300, noise_px=1.0, tr_ratio=0.0, seed=4))
    est = estimate_motion(t, backend="c", estimator="fn")
    assert str(est.status) == "max_iterations" and est.iterations >= LONG_SOLVE_ITERATIONS
    assert any("likely not observable: the solve did not converge" in s for s in est.notes)

    class Res:
        def __init__(self, status, iterations):
            self.status, self.iterations = status, iterations

    assert flat_stop(Res("max_iterations", LONG_SOLVE_ITERATIONS))
    assert not flat_stop(Res("max_iterations", LONG_SOLVE_ITERATIONS - 1))
    assert flat_stop(Res("stalled_ill_conditioned", 3)) and flat_stop(Res("trust_region_collapsed", 3))
    assert not flat_stop(Res("non_finite", 200))


def test_the_grid_is_finer_for_fewer_points():
    assert [rotation_null.directions(n) for n in (5, 20, 40, 100, 200, 10_000)] == [1500, 1500, 750, 300, 150, 150]


def test_undefined_linearizations_keep_the_nominal_threshold():
    """Too few points, a NaN, a singular metric: None (no draw, no warning), and the pair's part of F_n
    counted as a chi-square."""
    _, (a, b, D1, D2) = _pair(30, 2)
    rng = np.random.default_rng(0)
    nan = a.copy()
    nan[4, 0] = np.nan
    with np.errstate(all="raise"):
        assert rotation_null.pair_sample(a[:3], b[:3], D1, D2, rng) is None
        assert rotation_null.pair_sample(nan, b, D1, D2, rng) is None
        assert rotation_null.pair_sample(a, b, 0 * D1, 0 * D2, rng) is None
        assert rotation_null.pair_sample(a, b, D1, D2, rng) is not None
    assert rotation_null.null_thresholds([(a[:3], b[:3], D1, D2, 3, 3), (a, b, D1, D2, 57, 30)], 30)[0] is None
