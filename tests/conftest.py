"""Shared fixtures: seeded scenes; every random case names its seed so a failure reproduces."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.scenes import SceneSpec, simulate

REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    return Path(os.environ.get("NEC_DATA_DIR", REPO.parent / "shared" / "data"))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def scene(motions="XX-YY", points=20, noise=1.0, seed=0, **kw):
    return simulate(SceneSpec(motions=motions, points=points, noise_px=noise, seed=seed, **kw))
