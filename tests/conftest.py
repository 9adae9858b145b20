"""Shared fixtures: seeded scenes; every random case names its seed so a failure reproduces."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.data.datasets import data_dir
from nec_casadi.data.scenes import SceneSpec, simulate

REPO = Path(__file__).resolve().parents[1]


DATA = data_dir()  # the shared real data (env NEC_DATA_DIR); tests that need it skip without it
NEEDS_DATA = [
    pytest.mark.data,
    pytest.mark.skipif(not DATA.is_dir(), reason=f"shared data not found at {DATA} (set NEC_DATA_DIR)"),
]
HOUSE = DATA / "vgg_model_house"
TEMPLE = DATA / "middlebury_templeRing"
CHESS = DATA / "opencv_chessboard_9x6"


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def scene(motions="XX-YY", points=20, noise=1.0, seed=0, **kw):
    return simulate(SceneSpec(motions=motions, points=points, noise_px=noise, seed=seed, **kw))


def assert_taylor_slopes(cost, point, ev, rng, directions: int = 2, ts=None) -> None:
    """The Taylor remainders of ``cost`` at ``point`` (its evaluation ``ev``) fall with slopes 2 and 3
    along seeded random tangent directions (pymanopt's check_gradient / check_hessian)."""
    from nec_casadi.solvers.manifold import taylor_slopes

    ts = np.logspace(-4, -2, 7) if ts is None else ts
    for _ in range(directions):
        d = cost.manifold.random_tangent_vector(point, rng)
        s2 = taylor_slopes(cost.manifold, cost.value, point, d, ev.gradient, ts=ts)
        s3 = taylor_slopes(cost.manifold, cost.value, point, d, ev.gradient, ev.hessian, ts=ts)
        assert abs(s2 - 2) < 0.1 and abs(s3 - 3) < 0.15, (s2, s3)


@pytest.fixture(scope="module")
def private_cache(tmp_path_factory):
    """Compile the C backend into a fresh cache folder (NEC_CACHE_DIR) so the build itself is tested."""
    old = os.environ.get("NEC_CACHE_DIR")
    os.environ["NEC_CACHE_DIR"] = str(tmp_path_factory.mktemp("nec-cache"))
    yield
    if old is None:
        os.environ.pop("NEC_CACHE_DIR", None)
    else:
        os.environ["NEC_CACHE_DIR"] = old
