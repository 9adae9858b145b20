"""The robust pass with gross outliers: one observation of a few tracks replaced by a uniform random pixel.

Such an outlier is hundreds of px off; a few of them turned the linear initialization on all tracks by
10 deg and more, and the Cauchy stage from there ended in a wrong minimum that kept outliers and rejected
good tracks while saying converged (XX-YY-XY, 60 tracks, 3 outliers: 7 of 8 seeds at 2-40 deg).  The
robust pass now starts from its LMedS consensus (nec_casadi.solvers.robust.robust_start).
"""

from __future__ import annotations

import numpy as np
import pytest

from nec_casadi.data.tracks import Tracks
from nec_casadi.solvers.estimate import estimate_motion
from tests.conftest import scene


def _gross(seed: int, n_bad: int):
    """An XX-YY-XY scene of 60 tracks (1 px), ``n_bad`` tracks with one view at a uniform random pixel."""
    tr = scene("XX-YY-XY", points=60, noise=1.0, seed=seed)
    rng = np.random.default_rng(100 + seed)
    pts = tr.points.copy()
    bad = np.sort(rng.choice(tr.n, n_bad, replace=False))
    size = 2 * tr.K[0][:2, 2]  # the image: principal point at its centre
    for i in bad:
        pts[i, rng.integers(tr.m)] = rng.random(2) * size
    return Tracks(pts, tr.K, tr.truth), bad


@pytest.mark.parametrize(("seed", "n_bad"), [(s, 3) for s in range(6)] + [(0, 6), (2, 6)])
def test_robust_pass_rejects_uniform_gross_outliers_and_recovers_the_motion(seed, n_bad):
    tr, bad = _gross(seed, n_bad)
    est = estimate_motion(tr, robust=True)
    assert est.converged, est.status
    assert set(bad.tolist()) <= set(est.rejected_tracks), (bad, est.rejected_tracks)
    assert len(est.rejected_tracks) <= n_bad + 2, est.rejected_tracks
    assert max(est.errors["rotation_deg"]) < 1.0, est.errors["rotation_deg"]
    assert any("LMedS inliers" in n for n in est.notes), est.notes


def test_gross_outliers_with_the_fn_estimator():
    tr, bad = _gross(1, 3)
    est = estimate_motion(tr, robust=True, estimator="fn")
    assert est.converged and set(bad.tolist()) <= set(est.rejected_tracks)
    assert max(est.errors["rotation_deg"]) < 1.0, est.errors["rotation_deg"]
