"""Tracks that repeat one another within the noise (diagnostics/distinct_tracks.py): counted, reported.

Seeded: 4 points tracked five times each (two views, 1 px) and points at 5e5 focal lengths (all in a
pixel or two) were converged estimates 150-170 deg off with nothing flagged; now they are degenerate with
a note, and their uncertainty is not meaningful.  Generic scenes, small ones with large noise included,
are never flagged.
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.diagnostics.distinct_tracks import distinct_note, distinct_tracks, minimum_tracks
from nec_casadi.solvers.estimate import estimate_motion


def test_minimum_tracks_count_constraints_against_unknowns():
    assert [minimum_tracks(m) for m in (2, 3, 4, 6, 10)] == [5, 4, 4, 4, 4]
    for m in range(2, 12):
        k = minimum_tracks(m)
        assert k * (2 * m - 3) >= 6 * m - 7 > (k - 1) * (2 * m - 3)


def test_distinct_tracks_counts_clusters():
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 500, (3, 2, 2))
    pts = np.repeat(centres, 10, axis=0) + rng.normal(0, 0.5, (30, 2, 2))
    assert distinct_tracks(pts, 5.0, 8) == 3
    assert distinct_tracks(pts, 5.0, 2) == 2  # capped
    assert distinct_tracks(pts, 1e-3, 8) == 8  # every track its own point at a tiny tolerance
    pts[0, 1] = np.nan  # unseen in view 2: compared in view 1 alone
    assert distinct_tracks(pts, 5.0, 8) == 3
    apart = np.full((2, 2, 2), np.nan)
    apart[0, 0] = apart[1, 1] = 1.0  # no common view: cannot be copies
    assert distinct_tracks(apart, 5.0, 8) == 2


def _repeated(copies: int, seed: int = 2) -> Tracks:
    clean = simulate(SceneSpec(motions="XY", points=4, noise_px=0.0, seed=seed))
    rng = np.random.default_rng(seed)
    pts = np.repeat(clean.points, copies, axis=0)
    return Tracks(pts + rng.normal(0, 1.0, pts.shape), clean.K, clean.truth)


@pytest.mark.parametrize("backend", ["python", "c"])
def test_four_points_tracked_five_times_are_not_observable(backend):
    est = estimate_motion(_repeated(5), backend=backend)
    note = [n for n in est.notes if "distinct point" in n]
    assert len(note) == 1 and "only 4 distinct point(s)" in note[0] and "2 views need 5" in note[0], est.notes
    assert est.degenerate and "the whole motion (too few distinct tracks)" in est.degenerate_directions
    assert not est.uncertainty.meaningful and est.uncertainty.status in ("not_observable", "not_converged")


def test_points_at_great_depth_are_one_point():
    """30 points within half a unit of one another at 5e5 focal lengths, a baseline of 0.3: one pixel."""
    rng = np.random.default_rng(1)
    X = np.array([0.0, 0.0, 5e5]) + rng.uniform(-0.5, 0.5, (30, 3))
    R = np.array([[1.0, 0, 0], [0, np.cos(0.1), -np.sin(0.1)], [0, np.sin(0.1), np.cos(0.1)]])
    p = np.array([0.3, 0.0, 0.0])
    K = np.array([[500.0, 0, 250], [0, 500.0, 250], [0, 0, 1]])
    views = [X, X @ R.T + p]
    pts = np.stack([(Y @ K.T)[:, :2] / Y[:, 2:] for Y in views], axis=1) + rng.normal(0, 1.0, (30, 2, 2))
    est = estimate_motion(Tracks(pts, K, Motion(R[None], p[None])))
    assert est.degenerate and any("distinct point" in n for n in est.notes), est.notes


@pytest.mark.parametrize("motions, n, noise", [("XY", 8, 5.0), ("XY", 15, 5.0), ("XX-YY", 10, 5.0),
                                               ("XX-YY-XY", 20, 1.0), ("XY", 100, 1.0)])
def test_generic_scenes_are_not_flagged(motions, n, noise):
    for seed in range(10):
        tr = simulate(SceneSpec(motions=motions, points=n, noise_px=noise, seed=seed))
        x = tr.calibrated()
        est = estimate_motion(tr)
        assert not any("distinct point" in note for note in est.notes), (seed, est.notes)
        assert distinct_note(tr.points, est.objective, int(est.selection.mask.sum()), "px", True) == (None, False)
        assert x.shape[0] == n


def test_no_redundancy_or_no_objective_gives_no_note():
    pts = np.zeros((3, 2, 2))
    assert distinct_note(pts, 1.0, 5, "px") == (None, False)  # N - d = 0: no noise estimate
    assert distinct_note(pts, float("nan"), 50, "px") == (None, False)
    assert distinct_note(pts, 1.0, 5 + 9, "px") == (None, False)  # 9 degrees of freedom: below MIN_DOF


def _repeated_views(motions: str, points: int, copies: int, seed: int) -> Tracks:
    clean = simulate(SceneSpec(motions=motions, points=points, noise_px=0.0, seed=seed))
    rng = np.random.default_rng(seed)
    pts = np.repeat(clean.points, copies, axis=0)
    return Tracks(pts + rng.normal(0, 1.0, pts.shape), clean.K, clean.truth)


@pytest.mark.parametrize("backend", ["python", "c"])
def test_too_few_distinct_tracks_for_the_linear_start_make_a_suspect_minimum(backend):
    """4 points tracked five times through 6 views: 4 x 9 constraints determine the 29 unknowns, but not the
    8-point start (seed 2: rotation errors up to 179 deg)."""
    tr = _repeated_views("XX-YY-ZX-YZ-XX", 4, 5, 2)
    est = estimate_motion(tr, backend=backend)
    note = [n for n in est.notes if "distinct point" in n]
    assert len(note) == 1 and note[0].startswith("suspect minimum: the 20 tracks hold only 4 distinct"), est.notes
    assert not est.uncertainty.meaningful
    if est.converged:
        assert est.uncertainty.status == "suspect_minimum"
    given = estimate_motion(tr, initial=tr.truth, backend=backend)  # a start given: no suspicion of it
    assert not any(n.startswith("suspect minimum: the 20 tracks") for n in given.notes), given.notes


def test_two_views_with_six_distinct_points_from_the_linear_start():
    tr = _repeated_views("XY", 6, 4, 3)
    est = estimate_motion(tr)
    assert any(n.startswith("suspect minimum: the 24 tracks hold only 6 distinct") for n in est.notes), est.notes
    assert not est.degenerate or est.degenerate_directions != ("the whole motion (too few distinct tracks)",)
