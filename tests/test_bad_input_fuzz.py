"""Seeded fuzz test of the JSON tracks reader (issue 14): mutated valid inputs.

Mutations: type swaps, deletions, duplications, huge numbers, NaN, deep nesting.  The
outcome of reading and solving is a valid estimate (finite, unit stacked translation,
rotations in SO(3)) or a NecError (InputError, DegenerateGeometryError), never another
exception.
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import parse_json, tracks_from_json
from nec_casadi.errors import NecError
from nec_casadi.solvers.estimate import estimate_motion

SEEDS = range(8)
CASES_PER_SEED = 40  # 320 cases
REPLACEMENTS = ["1.5", True, False, None, [], {}, [1.0], 1e308, -1e308, 10**400, math.nan, 0, -1, 1e-320]


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


def _get(node, path):
    for k in path:
        node = node[k]
    return node


def mutate(obj, rng: np.random.Generator):
    """One to three random mutations of a copy of obj."""
    obj = copy.deepcopy(obj)
    for _ in range(int(rng.integers(1, 4))):
        paths = [p for p in _paths(obj) if p]
        path = paths[int(rng.integers(len(paths)))]
        parent, key = _get(obj, path[:-1]), path[-1]
        kind = int(rng.integers(5))
        if kind == 0:  # type swap / huge / NaN
            parent[key] = REPLACEMENTS[int(rng.integers(len(REPLACEMENTS)))]
        elif kind == 1:  # deletion
            del parent[key]
        elif kind == 2 and isinstance(parent, list):  # duplication
            parent.insert(key, copy.deepcopy(parent[key]))
        elif kind == 3:  # nesting
            v = parent[key]
            for _ in range(int(rng.integers(1, 500))):  # deeper: as text, below
                v = [v]
            parent[key] = v
        else:  # scale a number
            v = parent[key]
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                parent[key] = v * float(10.0 ** rng.integers(-30, 300))
    return obj


BASE = simulate(SceneSpec(motions="XX-YY", points=12, noise_px=1.0, seed=3)).to_json()


def check_outcome(obj, wrap: int = 0):
    text = "[" * wrap + json.dumps(obj) + "]" * wrap
    try:
        tracks = tracks_from_json(parse_json(text, "fuzz"), "fuzz")
        est = estimate_motion(tracks, backend="c")
    except NecError as exc:
        assert str(exc) and "\n" not in str(exc)
        return "error"
    R, P = est.motion.rotations, est.motion.stacked_translation
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(P)) and np.isfinite(est.objective)
    assert abs(np.linalg.norm(P) - 1.0) < 1e-9
    assert np.allclose(np.einsum("kji,kjl->kil", R, R), np.eye(3), atol=1e-9)
    assert np.all(np.linalg.det(R) > 0)
    return "estimate"


@pytest.mark.parametrize("seed", SEEDS)
def test_fuzz_tracks_reader(seed):
    rng = np.random.default_rng(1000 + seed)
    outcomes = [check_outcome(mutate(BASE, rng), int(rng.choice([0, 0, 0, 0, 0, 0, 0, 10**5])))
                for _ in range(CASES_PER_SEED)]
    assert set(outcomes) <= {"error", "estimate"}
