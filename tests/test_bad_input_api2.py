"""Bad input to the Python API, second audit: a specific InputError naming the argument, never a bare
ValueError / TypeError / AttributeError, a NaN or an overflow warning (each case failed before its check).

References: README, "Library"; nec_casadi.errors.
"""

from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from nec_casadi.backends.generated_c import CNormalizedEpipolarCost
from nec_casadi.cli.main import main
from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import MAX_POINTS, SceneSpec, simulate
from nec_casadi.data.tracks import load_tracks
from nec_casadi.errors import InputError
from nec_casadi.objective.losses import robust_scale
from nec_casadi.report.output import write_json_atomic
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.manifold import MotionManifold
from tests.conftest import scene

COSTS = [NormalizedEpipolarCost, CNormalizedEpipolarCost]
R1, P1 = np.eye(3)[None], np.array([[1.0, 0.0, 0.0]])
HUGE = "7" * 5000  # beyond Python's 4300-digit int conversion limit


@pytest.fixture(scope="module")
def three_views():
    return scene("XX-YY", points=30, noise=1.0, seed=1)


def one_line_exit_2(argv, capsys) -> str:
    """main(argv) returns (or, for a usage error, exits with) 2 with one line on stderr, no traceback; that line."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# --- 1. Motion: shapes and types named; normalized() without overflow --------------------------------

@pytest.mark.parametrize("R, p, what", [
    (np.eye(2), P1, r"rotations must have shape \(3, 3\) or \(k, 3, 3\), got \(2, 2\)"),
    (np.ones((2, 9)), np.ones((2, 3)), r"rotations must have shape .*got \(2, 9\)"),
    ("abc", P1, "rotations must be an array of numbers"),
    (None, P1, r"rotations must have shape .*got \(\)"),
    ([[1, 2], [3]], P1, "rotations must be an array of numbers"),
    (R1, "x", "translations must be an array of numbers"),
    (R1, np.ones((1, 4)), r"translations must have shape \(3,\) or \(k, 3\), got \(1, 4\)"),
    (np.repeat(R1, 2, 0), np.ones((3, 2)), r"translations must have shape .*got \(3, 2\)"),
])
def test_motion_shapes_and_types(R, p, what):
    with pytest.raises(InputError, match="motion " + what):
        Motion(R, p)


@pytest.mark.parametrize("scale", [1e200, 1e-200, 1e300])
def test_motion_normalized_does_not_overflow(scale):
    """1e200 p overflowed the 2-norm (a warning) to a zero translation; 1e-200 p lost its digits."""
    p = np.array([[3.0, -4.0, 12.0], [1.0, 2.0, 2.0]])
    R = np.repeat(R1, 2, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = Motion(R, scale * p).normalized().translations
    np.testing.assert_allclose(got, p / np.linalg.norm(p), rtol=1e-14)
    assert Motion(R, p).normalized().translations.tolist() == (p / np.linalg.norm(p)).tolist()


# --- 2. MotionManifold: m, tangent vectors and points named ------------------------------------------

@pytest.mark.parametrize("m", [1, 2.5, "3", True, None, 10**30])
def test_manifold_bad_m(m):
    with pytest.raises(InputError, match="number of views m"):
        MotionManifold(m)


def test_manifold_bad_tangent_and_point():
    man = MotionManifold(3)
    point = man.random_point(np.random.default_rng(0))
    for delta in (np.zeros(5), np.zeros(12), np.zeros((11, 1)), "x", None, np.full(11, np.nan),
                  np.r_[np.zeros(10), np.inf]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no RuntimeWarning on the way (a NaN tangent was one)
            with pytest.raises(InputError, match="tangent vector"):
                man.exp(point, delta)
    for bad in (None, "x", np.eye(3)):
        with pytest.raises(InputError, match="point must be a Motion"):
            man.exp(bad, np.zeros(11))
        with pytest.raises(InputError, match="must be a Motion"):
            man.log(point, bad)
    with pytest.raises(InputError, match="point has 2 views; the manifold has m = 3"):
        man.exp(Motion(R1, P1), np.zeros(11))
    with pytest.raises(InputError, match="other has 2 views"):
        man.log(point, Motion(R1, P1))
    assert np.allclose(man.log(point, man.exp(point, np.full(11, 0.01))), 0.01)


# --- 3. a tracks file with a 5000-digit integer ------------------------------------------------------

def _tracks_text(three_views, where: str) -> str:
    obj = json.loads(json.dumps({"K": three_views.K[0].tolist(), "tracks": three_views.points.tolist(),
                                 "truth": three_views.truth.to_json()}))
    target = {"track": obj["tracks"][0][1], "K": obj["K"][0], "truth": obj["truth"]["translations"][0]}[where]
    target[0] = "HUGE"
    return json.dumps(obj).replace('"HUGE"', HUGE, 1)


@pytest.mark.parametrize("where, field", [("track", "track 0 view 1 u"), ("K", r"K\[0\]\[0\]"),
                                          ("truth", r"truth: translations\[0\]\[0\]")])
def test_tracks_file_with_a_5000_digit_integer(three_views, tmp_path, capsys, where, field):
    """int() refused the literal: Python's ValueError (the int string conversion limit)."""
    path = tmp_path / "huge.json"
    path.write_text(_tracks_text(three_views, where))
    with pytest.raises(InputError, match=f"huge.json: {field}"):
        load_tracks(path)
    line = one_line_exit_2(["solve", path], capsys)
    assert "huge.json" in line and len(line) < 200


# --- 4. write_json_atomic of a value JSON cannot hold ------------------------------------------------

def _cycle() -> list:
    a: list = []
    a.append(a)
    return a


@pytest.mark.parametrize("value, what", [({"a": {1, 2}}, "set"), ([object()], "object"),
                                         (_cycle(), "contains itself")])
def test_write_json_atomic_of_a_non_json_value(tmp_path, value, what):
    """A TypeError (or a ValueError / RecursionError); the target and the folder stay as they were."""
    target = tmp_path / "out.json"
    target.write_text('{"old": 1}\n')
    with pytest.raises(InputError, match=f"cannot write as JSON: .*{what}"):
        write_json_atomic(target, value)
    assert target.read_text() == '{"old": 1}\n' and os.listdir(tmp_path) == ["out.json"]
    with pytest.raises(InputError, match="cannot write as JSON"):
        write_json_atomic(tmp_path / "new.json", value)
    assert os.listdir(tmp_path) == ["out.json"]


# --- 5. SceneSpec: types of the counts, a maximum that simulates in seconds --------------------------

@pytest.mark.parametrize("kw, field", [(dict(points="20"), "points"), (dict(points=20.5), "points"),
                                       (dict(points=True), "points"), (dict(seed="1"), "seed"),
                                       (dict(seed=1.5), "seed"), (dict(noise_px="1"), "noise_px"),
                                       (dict(motions=5), "motions"), (dict(scales="1,2"), "scales"),
                                       (dict(depth=(100.0,)), "depth"), (dict(depth=(1, "400")), "depth")])
def test_scene_spec_types(kw, field):
    with pytest.raises(InputError, match=f"SceneSpec.{field} must be"):
        simulate(SceneSpec(**kw))
    with pytest.raises(InputError, match="seed must be a non-negative"):
        simulate(SceneSpec(seed=-1))


def test_scene_maximum_points_consistent_with_the_cli(tmp_path, capsys):
    """10^7 points took over a minute to simulate (10^6: about 4 s); the CLI's bound is the same."""
    assert MAX_POINTS == 10**6
    with pytest.raises(InputError, match="between 1 and 1e[+]06 points"):
        simulate(SceneSpec(points=MAX_POINTS + 1))
    out = tmp_path / "s.json"
    line = one_line_exit_2(["simulate", "--points", MAX_POINTS + 1, "--out", out], capsys)
    assert "must be an integer in [1, 1000000]" in line and not out.exists()


def _reference_points(spec: SceneSpec) -> np.ndarray:
    """The per-point loop simulate() had before it selected the visible points by array (the same draws)."""
    from nec_casadi.data.scenes import FOCAL_PX, IMAGE_PX, scene_motion

    rng, motion = np.random.default_rng(spec.seed), scene_motion(spec)
    half, proj = np.tan(np.radians(spec.fov_deg) / 2), []
    while len(proj) < spec.points:
        N = 4 * spec.points
        z = rng.uniform(spec.depth[0], spec.depth[1], N)
        q = np.stack([rng.uniform(-1, 1, N) * half * z, rng.uniform(-1, 1, N) * half * z, z], 1)
        ok, imgs = np.ones(N, bool), []
        for j in range(motion.views):
            q = q if j == 0 else q @ motion.rotations[j - 1].T + motion.translations[j - 1]
            uv = FOCAL_PX * q[:, :2] / np.where(q[:, 2:3] > 1.0, q[:, 2:3], 1.0) + IMAGE_PX / 2
            ok &= (q[:, 2] > 1.0) & np.all((uv >= 0) & (uv <= IMAGE_PX), axis=1)
            imgs.append(uv)
        proj += [[imgs[j][i] for j in range(motion.views)] for i in np.nonzero(ok)[0]][: spec.points - len(proj)]
    uv = np.array(proj)
    return uv + rng.normal(scale=spec.noise_px, size=uv.shape)


@pytest.mark.parametrize("spec", [SceneSpec(), SceneSpec(motions="XY-YZ-ZX", points=500, seed=3),
                                  SceneSpec(motions="ZZ-XY", points=300, rotation_deg=45, tr_ratio=3, seed=5)])
def test_simulate_unchanged(spec):
    """The array selection draws and keeps exactly the points of the per-point loop (bit for bit)."""
    assert np.array_equal(simulate(spec).points, _reference_points(spec))


# --- 6. a loss scale whose use overflows ---------------------------------------------------------------

@pytest.mark.parametrize("backend", ["python", "c"])
@pytest.mark.parametrize("loss, scale", [("cauchy", 1e-300), ("cauchy", 1e-200), ("huber", 1e300)])
def test_loss_scale_out_of_range(three_views, backend, loss, scale):
    """cauchy 1e-300 leaked 'overflow encountered in square' (and stopped after 0 iterations)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputError, match=r"loss scale must be in \[1e-50, 1e\+50\]"):
            estimate_motion(three_views, loss=loss, loss_scale=scale, backend=backend)
    x, D = three_views.calibrated(), np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (3, 3, 3))
    for cost_type in COSTS:
        with pytest.raises(InputError, match=r"loss scale must be in \[1e-50, 1e\+50\]"):
            cost_type(x, D, np.ones((x.shape[0], 3)), loss=loss, loss_scale=scale)


def test_loss_scale_an_integer_beyond_the_float_range(three_views):
    """10**400 reached math.isfinite (C cost: OverflowError) or np.isfinite (TypeError): now named."""
    x, D = three_views.calibrated(), np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (3, 3, 3))
    with pytest.raises(InputError, match="beyond the float range"):
        CNormalizedEpipolarCost(x, D, np.ones((x.shape[0], 3)), loss="cauchy", loss_scale=10**400)


def test_loss_scale_range_in_the_cli_and_the_scale_rule(three_views, tmp_path, capsys):
    path = tmp_path / "t.json"
    three_views.save(path)
    assert "[1e-50, 1e+50]" in one_line_exit_2(["solve", path, "--loss", "cauchy", "--loss-scale", "1e-300"], capsys)
    assert robust_scale(np.full(10, 1e-80), np.full(10, 3)) == 1e-50  # the rule's scale kept in range


# --- 7. the F_n costs on NaN data or at a translation with no direction --------------------------------

@pytest.mark.parametrize("cost_type", COSTS)
def test_cost_on_nan_data(three_views, cost_type):
    x, D, mask = three_views.calibrated(), np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (3, 3, 3)), np.ones((30, 3))
    bad = x.copy()
    bad[3, 1, 0] = np.nan
    with pytest.raises(InputError, match=r"x has NaN or infinite entries .*point 4, view 2"):
        cost_type(bad, D, mask)
    with pytest.raises(InputError, match="x has NaN"):
        cost_type(x * np.inf, D, mask)
    visible = np.ones((30, 3), bool)
    with pytest.raises(InputError, match="x has NaN"):
        cost_type(bad, D, mask, visible)
    visible[3, 1] = False  # unseen: anything may be there
    assert np.isfinite(cost_type(bad, D, mask[:, :3], visible).value(three_views.truth))


@pytest.mark.parametrize("cost_type", COSTS)
def test_cost_at_a_translation_with_no_direction(three_views, cost_type):
    x, D = three_views.calibrated(), np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (3, 3, 3))
    cost = cost_type(x, D, np.ones((30, 3)))
    R, p = three_views.truth.rotations, three_views.truth.normalized().translations
    for P, what in ((np.zeros_like(p), "is zero"), (p * np.nan, "NaN or infinite"), (np.full_like(p, np.inf), "NaN or infinite"),
                    (p * 1e200, "outside"), (p * 1e-200, "outside")):
        for call in (cost.value, cost.evaluate):
            with pytest.raises(InputError, match=f"translation {what}|translation has .*{what}"):
                call(Motion.trusted(R, P))
    assert cost.value(Motion(R, 5 * p)) == pytest.approx(cost.value(Motion(R, p)), rel=1e-12)
