"""The batched 8-point initialization is the per-pair one, bitwise, with the same errors in order.

The reference is the composition of the per-pair functions (eight_point_essential,
decompose_essential, check_baseline, relative_scale), which stay public (the image front ends
use them); the batched path must reproduce it exactly, since its start feeds every solve.
"""

import numpy as np
import pytest

from nec_casadi.data.motion import Motion
from nec_casadi.errors import DegenerateGeometryError, InputError
from nec_casadi.geometry import (
    motion_errors,
    norms,
    project_to_so3,
    project_to_so3_stack,
    rotation_error_deg,
    so3_exp,
    so3_exp_stack,
    translation_error_deg,
)
from nec_casadi.solvers.initialization import (
    check_baseline,
    decompose_essential,
    eight_point_essential,
    linear_initialization,
    relative_scale,
    signed_front_counts,
    triangulate_depths,
)
from nec_casadi.studies.bench.cases import GENERIC
from tests.conftest import scene


def per_pair_initialization(x: np.ndarray) -> Motion:
    """Section 6.1 one pair at a time, from the per-pair functions."""
    m = x.shape[1]
    Rs, ps = [], []
    for j in range(m - 1):
        if np.all(np.isfinite(x[:, j:j + 2])):  # first: a pure rotation has no rank-8 design
            check_baseline(x[:, j], x[:, j + 1], f"{j + 1}-{j + 2}")
        R, p = decompose_essential(eight_point_essential(x[:, j], x[:, j + 1]), x[:, j], x[:, j + 1])
        Rs.append(R)
        ps.append(p)
    scales = [1.0]
    for j in range(m - 2):
        scales.append(scales[-1] * relative_scale(x[:, j], x[:, j + 1], x[:, j + 2], Rs[j], ps[j], Rs[j + 1],
                                                  ps[j + 1]))
    return Motion(np.array(Rs), np.array([ps[j] * scales[j] for j in range(m - 1)])).normalized()


@pytest.mark.parametrize("m, n, noise", [(2, 20, 1.0), (3, 100, 3.0), (6, 100, 1.0), (10, 300, 1.0)])
def test_linear_initialization_is_the_per_pair_one_bitwise(m, n, noise):
    for seed in range(2):
        x = scene(GENERIC[m], points=n, noise=noise, seed=seed).calibrated()
        got, want = linear_initialization(x), per_pair_initialization(x)
        assert np.array_equal(got.rotations, want.rotations) and np.array_equal(got.translations, want.translations)


def test_pure_rotation_ties_resolved_as_per_pair():
    """Noisy pure rotation: cheirality counts can tie; the batched choice is the per-pair one."""
    for seed in range(5):
        x = scene("XX-YY", points=20, noise=1.0, seed=seed, tr_ratio=0.0).calibrated()
        got, want = linear_initialization(x), per_pair_initialization(x)
        assert np.array_equal(got.translations, want.translations), seed


def _error(f, *args):
    with pytest.raises((InputError, DegenerateGeometryError)) as exc:
        f(*args)
    return type(exc.value), str(exc.value)


def test_errors_are_the_per_pair_ones_in_order():
    x = scene("XX-YY-XY", points=20, noise=1.0, seed=0).calibrated()
    free = scene("XX-YY-XY", points=20, noise=1e-6, seed=0, tr_ratio=0.0).calibrated()
    cases = [free]  # pure rotation, 1e-6 px: pair 1-2 refused by the baseline check
    y = x.copy()
    y[:, 2:] = free[:, 2:]  # pairs 1-2 fine, 2-3 mixed, 3-4 a noise-free pure rotation
    cases.append(y)
    y = x.copy()
    y[:, 2] = x[:, 1]  # view 3 = view 2: pair 2-3 has no baseline
    cases.append(y)
    y = x.copy()
    y[7:] = x[0]  # 7 distinct tracks: no epipolar geometry (the design's rank is below 8)
    cases.append(y)
    exact = scene("XX-YY-XY", points=20, noise=0.0, seed=0, tr_ratio=0.0).calibrated()
    cases.append(exact)  # an exact pure rotation: its design has rank below 8 too; named as a pure rotation
    exact_at = len(cases) - 1
    y = x.copy()
    y[:, 3, :2] = 0.25  # view 4: identical points (the normalization refuses it)
    cases.append(y)
    y = x.copy()
    y[3, 1, 0] = np.nan  # not finite
    cases.append(y)
    y = x.copy()
    y[:, 1] = x[:1, 1]  # view 2 identical too: its pair 1-2 fails first
    y[:, 2] = x[:, 1]
    cases.append(y)
    errors = [_error(linear_initialization, y) for y in cases]
    assert errors == [_error(per_pair_initialization, y) for y in cases]
    text = " ".join(e[1] for e in errors)
    for kind in ("views 1-2 show no translation", "views 3-4 show no translation", "views 2-3 show no translation",
                 "general position", "same point", "NaN"):
        assert kind in text, (kind, errors)
    assert errors[exact_at][1].startswith("views 1-2 show no translation"), errors[exact_at]


def test_signed_front_counts_triangulate_each_pair_on_its_visible_points():
    tr = scene("XX-YY-XY", points=30, noise=1.0, seed=2)
    x = tr.calibrated()
    rng = np.random.default_rng(1)
    vis = rng.random(x.shape[:2]) > 0.2
    x[~vis] = np.nan
    front, behind, seen = signed_front_counts(tr.truth, x, vis)
    for j in range(tr.m - 1):
        ok = vis[:, j] & vis[:, j + 1]
        l1, l2 = triangulate_depths(x[ok, j], x[ok, j + 1], tr.truth.rotations[j], tr.truth.translations[j])
        assert (front[j], behind[j], seen[j]) == (np.sum((l1 > 0) & (l2 > 0)), np.sum((l1 < 0) & (l2 < 0)), ok.sum())


def test_stacked_geometry_is_the_one_matrix_geometry_bitwise():
    rng = np.random.default_rng(4)
    w = np.concatenate([rng.normal(size=(20, 3)), 1e-9 * rng.normal(size=(3, 3))])
    assert all(np.array_equal(so3_exp_stack(w)[i], so3_exp(w[i])) for i in range(len(w)))
    assert np.array_equal(norms(w), [np.linalg.norm(v) for v in w])
    M = rng.normal(size=(20, 3, 3))
    assert all(np.array_equal(project_to_so3_stack(M)[i], project_to_so3(M[i])) for i in range(len(M)))


def test_motion_errors_are_the_per_pair_errors():
    tr = scene("XX-YY-XY", points=20, noise=1.0, seed=0)
    est = linear_initialization(tr.calibrated())
    err = motion_errors(est.rotations, est.translations, tr.truth.rotations, tr.truth.translations)
    rot = [rotation_error_deg(a, b) for a, b in zip(est.rotations, tr.truth.rotations)]
    tra = [translation_error_deg(a, b) for a, b in zip(est.translations, tr.truth.translations)]
    assert np.allclose(err["rotation_deg"], rot, rtol=1e-12) and np.allclose(err["translation_deg"], tra, rtol=1e-12)
    zero = motion_errors(est.rotations, np.zeros_like(est.translations), tr.truth.rotations, tr.truth.translations)
    assert np.all(np.isnan(zero["translation_deg"]))
