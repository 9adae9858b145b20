"""Bad input, JSON readers and writer: every JSON file the user gives is read by the hardened parse_json
(an InputError naming the file, never a JSONDecodeError, ValueError, AttributeError or a silent default);
a large tracks file is written by json's C encoder; scene_motion and MotionManifold.exp check their
arguments (each case failed before its change).

References: README, "Library"; nec_casadi.errors; nec_casadi.report.output.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from nec_casadi.data.colmap_write import image_names_of
from nec_casadi.data.datasets import truth_for_images
from nec_casadi.data.scenes import SceneSpec, scene_motion, simulate
from nec_casadi.data.tracks import Tracks, load_tracks
from nec_casadi.errors import CalibrationError, InputError
from nec_casadi.report.output import json_text, standard, write_json_atomic
from nec_casadi.solvers.manifold import MotionManifold
from nec_casadi.studies.reproduce.claims import claims
from nec_casadi.studies.reproduce.claims import main as claims_main
from tests.test_bad_input_api2 import HUGE, one_line_exit_2

IMAGES = ["a.png", "b.png", "c.png"]
TRUTH = {"rotations": [np.eye(3).tolist()] * 2, "translations": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]}
K_OK = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]


def _file(tmp_path, text: str | bytes, name: str = "t.json"):
    path = tmp_path / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


# --- 1a. a JSON truth file (nec track --truth, truth_for_images) -------------------------------------

BAD_TRUTH = [
    ("[1, 2]", InputError, "expected a JSON object"),  # was AttributeError: 'list' has no 'get'
    ('{"rotations": [[[1, 0, 0], [0, 1, 0], [0, 0, 1]]], "translations": [[NaN, 0, 0]]}', InputError,
     "non-standard JSON constant NaN"),
    (json.dumps(TRUTH).replace("1.0", HUGE, 1), InputError, r"t.json: rotations\[0\]\[0\]\[0\]"),  # was ValueError: int limit
    ("[" * 100000 + "]" * 100000, InputError, "t.json: JSON nested too deep"),  # was RecursionError
    (b'{"K": "\xff"}', InputError, "t.json: not a UTF-8 text file"),  # was UnicodeDecodeError
    ('{"rotations": 1', InputError, "t.json: malformed JSON"),
    (json.dumps({**TRUTH, "K": [[1, 2], [3]]}), CalibrationError, "t.json: K must be"),  # was ValueError
    (json.dumps({**TRUTH, "K": "abc"}), CalibrationError, "t.json: K must be"),  # was ValueError
    (json.dumps({**TRUTH, "K": [[1.0, 0.0], [0.0, 1.0]]}), CalibrationError, r"t.json: K must be 3x3"),  # was
    (json.dumps({**TRUTH, "K": [K_OK] * 2}), CalibrationError, r"t.json: K must be 3x3 or 3 matrices"),  # returned
    (json.dumps({**TRUTH, "K": [[-5.0, 0, 1], [0, 5, 1], [0, 0, 1]]}), CalibrationError, "positive focal"),
]


@pytest.mark.parametrize("text, error, what", BAD_TRUTH)
def test_truth_json_file(tmp_path, text, error, what):
    with pytest.raises(error, match=what):
        truth_for_images(_file(tmp_path, text), IMAGES)


@pytest.mark.parametrize("text, error, what", [BAD_TRUTH[0], BAD_TRUTH[3], BAD_TRUTH[6]])
def test_truth_json_file_on_the_command_line(tmp_path, capsys, text, error, what):
    """nec track reads --truth before any image: one line, exit 2, no tracks file."""
    out = tmp_path / "tracks.json"
    line = one_line_exit_2(["track", *IMAGES, "--truth", _file(tmp_path, text), "--out", out], capsys)
    assert "t.json" in line and not out.exists()


def test_truth_json_file_valid_unchanged(tmp_path):
    """The same motion and the same K (as given, one 3x3 repeated per image) as before."""
    mot, K = truth_for_images(_file(tmp_path, json.dumps({"truth": TRUTH, "K": K_OK})), IMAGES)
    assert mot.rotations.tolist() == TRUTH["rotations"] and mot.translations.tolist() == TRUTH["translations"]
    assert K.tolist() == [K_OK] * 3
    assert truth_for_images(_file(tmp_path, json.dumps(TRUTH)), IMAGES)[1] is None


# --- 1b. the image names of a tracks file (nec solve --colmap) ---------------------------------------

@pytest.mark.parametrize("text, what", [('{"images": ["a", "b"], "tracks": [', "malformed JSON"),
                                        ('{"images": ["a", "b"], "x": NaN}', "non-standard JSON constant NaN"),
                                        (b'{"images": ["\xff"]}', "not a UTF-8 text file")])
def test_image_names_of_a_malformed_file(tmp_path, text, what):
    """Was None (the COLMAP model silently written with default names; NaN was even accepted)."""
    with pytest.raises(InputError, match=f"t.json: {what}"):
        image_names_of(_file(tmp_path, text), 2)


def test_image_names_of_a_file_with_a_huge_integer(tmp_path):
    """load_tracks reads a >300-digit integer (as a float); image_names_of dropped the names (None)."""
    assert image_names_of(_file(tmp_path, '{"images": ["a", "b"], "x": ' + HUGE + "}"), 2) == ["a", "b"]
    with pytest.raises(InputError, match="cannot read"):
        image_names_of(tmp_path / "missing.json", 2)


# --- 1c. the summaries and trial CSVs read by the claims script --------------------------------------

@pytest.mark.parametrize("summary, csv, what", [("{", None, "fig6_2_summary.json: malformed JSON"),
                                                ('{"x": Infinity}', None, "constant Infinity"),
                                                (b"\xff", None, "fig6_2_summary.json: not a UTF-8"),
                                                ("{}", b"trial\n\xff\n", "fig6_2_trials.csv: not a UTF-8")])
def test_claims_of_malformed_outputs(tmp_path, capsys, summary, csv, what):
    """Was a JSONDecodeError / UnicodeDecodeError traceback (Infinity was accepted)."""
    _file(tmp_path, summary, "fig6_2_summary.json")
    if csv is not None:
        _file(tmp_path, csv, "fig6_2_trials.csv")
    with pytest.raises(InputError, match=what):
        claims(tmp_path)
    assert claims_main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and what.split(":")[0] in err


METHODS_6_2 = {k: {"rotation_deg_mean": [e], "translation_deg_mean": [e]}
              for k, e in (("multi_view", 1.0), ("two_view", 2.0), ("eight_point", 3.0))}


def _claims_outputs(tmp_path, **replace):
    """A small valid set of nec reproduce outputs (fig6.2, fig6.3, fig6.4), each file's text replaceable."""
    combo = {"rectilinear": False, "translation_deg_mean": 1.0, "translation_deg_median": 1.0,
             "rotation_deg_mean": 1.0, "status_counts": {"converged": 1}}
    case = {"motions": "XX-XX", "scales": [1.0, 1.1, 0.9], "status_counts": {"converged": 3}}
    head = "trial,method,setting_index,status,scale_error,rotation_deg_mean,translation_deg_mean\n"
    files = {
        "fig6_2_summary.json": json.dumps({"noise_px": [1.0], "trials": 1, "methods": METHODS_6_2}),
        "fig6_2_trials.csv": head + "".join(f"0,{k},0,converged,0.1,{e},{e}\n" for k, e in
                                             (("multi_view", 1), ("two_view", 2), ("eight_point", 3))),
        "fig6_3_summary.json": json.dumps({"method": "multi_view", "combinations": {
            k: {**combo, "rectilinear": k[:2] == k[3:]} for k in ("XX-XX", "YY-XX", "ZZ-XX")}}),
        "fig6_3_trials.csv": head + "".join(f"0,multi_view,{i},converged,0.1,1,1\n" for i in range(3)),
        "fig6_4_summary.json": json.dumps({"method": "multi_view", "true_scale": 1.0,
                                           "cases": {"rectilinear": case}}),
        "fig6_4_trials.csv": head + "".join(f"{t},multi_view,0,converged,0.1,1,1\n" for t in range(3)),
    }
    for name, text in {**files, **replace}.items():
        _file(tmp_path, text, name)


def _drop_column(name: str) -> str:
    """The fig6.2 trial table of _claims_outputs without the column name."""
    rows = [r.split(",") for r in
            ["trial,method,setting_index,status,scale_error,rotation_deg_mean,translation_deg_mean",
             "0,multi_view,0,converged,0.1,1,1", "0,two_view,0,converged,0.1,2,2"]]
    k = rows[0].index(name)
    return "".join(",".join(r[:k] + r[k + 1:]) + "\n" for r in rows)


def test_claims_of_the_small_valid_outputs(tmp_path):
    _claims_outputs(tmp_path)
    c = claims(tmp_path)
    assert c["fig6.2"]["order_holds"] == {"rotation": [True], "translation": [True]}
    assert c["fig6.3"]["hardest_axis_by_mean"] == "X" and c["fig6.4"]["rectilinear XX-XX"]["n"] == 3


NOT_FIG6_2 = "fig6_2_summary.json: not a summary of nec reproduce fig6.2"
NOT_TRIALS_6_2 = "fig6_2_trials.csv: not a trial table of nec reproduce fig6.2"


@pytest.mark.parametrize("name, text, what", [
    ("fig6_2_summary.json", "{}", rf"{NOT_FIG6_2} \(no key 'methods'\)"),  # was KeyError
    ("fig6_2_summary.json", "[1]", rf"{NOT_FIG6_2} \(.*list"),  # was TypeError
    ("fig6_2_summary.json", '{"noise_px": [1], "trials": 1, "methods": {"multi_view": {}}}',
     rf"{NOT_FIG6_2} \(no key 'rotation_deg_mean'\)"),  # was KeyError
    ("fig6_2_summary.json", json.dumps({"noise_px": [1], "trials": 1, "methods": {
        **METHODS_6_2, "multi_view": {"rotation_deg_mean": "abc", "translation_deg_mean": [1.0]}}}),
     rf"{NOT_FIG6_2} \(methods.multi_view.rotation_deg_mean is not a list of numbers\)"),  # was TypeError
    ("fig6_2_summary.json", json.dumps({"noise_px": "1", "trials": 1, "methods": METHODS_6_2}),
     rf"{NOT_FIG6_2} \(noise_px is not a list of numbers\)"),  # was a claim of the noise levels "1"
    ("fig6_2_trials.csv", _drop_column("method"), rf"{NOT_TRIALS_6_2} \(no column 'method'\)"),  # was KeyError
    ("fig6_2_trials.csv", _drop_column("setting_index"), rf"{NOT_TRIALS_6_2} \(no column 'setting_index'\)"),
    ("fig6_2_trials.csv", _drop_column("trial"), rf"{NOT_TRIALS_6_2} \(no column 'trial'\)"),
    ("fig6_2_trials.csv", "trial,method,setting_index,rotation_deg_mean\nx,multi_view,0,1\n",
     rf"{NOT_TRIALS_6_2} \(invalid literal"),  # was ValueError
    ("fig6_3_summary.json", '{"method": "multi_view", "combinations": {"XX-XX": {"translation_deg_mean": 1}}}',
     r"fig6_3_summary.json: not a summary of nec reproduce fig6.3 \(no key 'translation_deg_median'\)"),
    ("fig6_3_summary.json", '{"combinations": {"XX-XX": {"translation_deg_mean": 1, "translation_deg_median": 1, '
     '"rotation_deg_mean": "1"}}}',
     r"fig6_3_summary.json: not a summary of nec reproduce fig6.3 \(combinations.XX-XX.rotation_deg_mean is not a "
     r"number\)"),  # was a numpy UFuncTypeError
    ("fig6_3_trials.csv", "method,setting_index\nmulti_view,0\n",
     r"fig6_3_trials.csv: not a trial table of nec reproduce fig6.3 \(no column 'status'\)"),
    ("fig6_4_summary.json", "{}", r"fig6_4_summary.json: not a summary of nec reproduce fig6.4 \(no key 'cases'\)"),
    ("fig6_4_summary.json", '{"method": "m", "true_scale": 1, "cases": {"r": {"motions": "XX-XX", "scales": "abc"}}}',
     r"fig6_4_summary.json: not a summary of nec reproduce fig6.4 \(cases.r.scales is not a list of numbers\)"),
    ("fig6_4_trials.csv", "method,setting_index,status\nmulti_view,0,converged\n",
     r"fig6_4_trials.csv: not a trial table of nec reproduce fig6.4 \(no column 'scale_error'\)"),
])
def test_claims_of_outputs_without_a_key_or_of_a_wrong_type(tmp_path, capsys, name, text, what):
    """Was a KeyError / TypeError / ValueError traceback; now one line naming the file, exit 2, nothing on stdout."""
    _claims_outputs(tmp_path, **{name: text})
    with pytest.raises(InputError, match=what):
        claims(tmp_path)
    assert claims_main([str(tmp_path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"claims: error: {tmp_path / name}: not a ")


def test_claims_of_a_level_where_a_method_failed(tmp_path):
    """A mean of None (every trial of the level failed) leaves that level's order unknown (was a TypeError)."""
    methods = {k: {"rotation_deg_mean": [e, 1.0], "translation_deg_mean": [e, 1.0]}
               for k, e in (("multi_view", 1.0), ("two_view", None), ("eight_point", 3.0))}
    _claims_outputs(tmp_path, **{"fig6_2_summary.json": json.dumps(
        {"noise_px": [1.0, 2.0], "trials": 1, "methods": methods})})
    assert claims(tmp_path)["fig6.2"]["order_holds"]["rotation"] == [None, False]


def test_claims_of_a_combination_where_every_trial_failed(tmp_path):
    """Means of None (every trial of the combination failed) are left out of the means over combinations."""
    ok = {"translation_deg_mean": 2.0, "translation_deg_median": 1.5, "rotation_deg_mean": 0.5}
    failed = dict.fromkeys(ok, None)
    combos = {k: {**e, "rectilinear": k[:2] == k[3:], "status_counts": {"converged": 1}}
              for k, e in (("XX-XX", ok), ("YY-XX", failed), ("ZZ-XX", {**ok, "translation_deg_mean": 3.0}))}
    _claims_outputs(tmp_path, **{"fig6_3_summary.json": json.dumps({"method": "multi_view", "combinations": combos})})
    out = claims(tmp_path)["fig6.3"]
    assert out["by_translation_axis"]["Y"]["translation_deg_mean"] is None
    assert out["hardest_axis_by_mean"] == "Z" and out["worst_combination"] == "ZZ-XX"
    assert out["generic_translation_deg_mean"] == 3.0 and out["rectilinear_translation_deg_mean"] == 2.0


# --- 2. writing a large tracks file -----------------------------------------------------------------

@pytest.fixture(scope="module")
def big_tracks() -> Tracks:
    """10^4 points (1.25 MB of compact JSON, above PRETTY_MAX_CHARS), two views unseen."""
    t = simulate(SceneSpec(points=10_000, seed=4))
    pts = t.points.copy()
    pts[3, 1] = pts[9998, 0] = np.nan
    return Tracks(pts, t.K, t.truth)


def test_large_tracks_file_uses_the_c_encoder(big_tracks, tmp_path, monkeypatch):
    """json's pure-Python encoder (indent) took 12 of the 38 s of a 10^6-point nec simulate; refuse it."""
    def pure_python(*args, **kwargs):
        raise AssertionError("the pure-Python JSON encoder")

    monkeypatch.setattr(json.encoder, "_make_iterencode", pure_python)
    path = tmp_path / "big.json"
    big_tracks.save(path)
    back = load_tracks(path)
    assert np.array_equal(back.points, big_tracks.points, equal_nan=True)  # float repr: bit for bit
    assert np.array_equal(back.K, big_tracks.K)
    assert np.array_equal(back.truth.translations, big_tracks.truth.translations)
    lines = path.read_text().splitlines()
    assert [ln[:9] for ln in lines] == ["{", ' "K": [[[', ' "tracks"', ' "truth":', "}"]


def test_large_json_same_values_as_before(big_tracks):
    """The top-level-indented text holds the values of json.dumps(standard(obj), indent=1)."""
    obj = {**big_tracks.to_json(), "nan": math.nan, "np": np.float32(0.5), "arr": np.array([1.0, np.inf])}
    assert json.loads(json_text(obj, indent=1)) == json.loads(json.dumps(standard(obj), indent=1))
    assert json_text(obj) == json.dumps(standard(obj))


def test_small_json_byte_for_byte_as_before(tmp_path):
    """Below PRETTY_MAX_CHARS the text is json's indent=1 text, as before."""
    obj = {"a": math.nan, "b": [1.0, -0.0, 5e-324, 1e300], "c": np.arange(3), "d": {"e": (np.int64(4), "é")},
           1: True}
    path = tmp_path / "small.json"
    write_json_atomic(path, obj)
    assert path.read_text() == json.dumps(standard(obj), indent=1, allow_nan=False) + "\n"
    t = simulate(SceneSpec(points=30))
    assert json_text(t.to_json(), 1) == json.dumps(standard(t.to_json()), indent=1)


def test_to_json_unchanged(big_tracks):
    """The one-pass to_json gives the per-point loop's lists (None where unseen)."""
    ref = [[None if not np.all(np.isfinite(p)) else [float(p[0]), float(p[1])] for p in tr]
           for tr in big_tracks.points]
    got = big_tracks.to_json()["tracks"]
    assert got == ref and got[3][1] is None and got[9998][0] is None


def test_large_json_of_a_non_json_value_leaves_no_file(big_tracks, tmp_path):
    path = tmp_path / "out.json"
    with pytest.raises(InputError, match="cannot write as JSON: .*set"):
        write_json_atomic(path, {**big_tracks.to_json(), "bad": {1, 2}})
    assert os.listdir(tmp_path) == []


# --- 3. scene_motion checks its spec -----------------------------------------------------------------

@pytest.mark.parametrize("kw, what", [(dict(noise_px=math.inf), "noise std"), (dict(points="20"), "points"),
                                      (dict(rotation_deg=math.nan), "rotation angle"),
                                      (dict(tr_ratio=-1.0), "T/R ratio"), (dict(depth=(5.0, 1.0)), "depth")])
def test_scene_motion_checks_its_spec(kw, what):
    """Was a motion (or NaN rotations) for a spec that simulate refuses."""
    with pytest.raises(InputError, match=what):
        scene_motion(SceneSpec(**kw))


def test_reproduce_with_an_infinite_noise(tmp_path, capsys):
    """Was exit 0 with every trial 'error: InputError' in the outputs; now refused before any output."""
    out = tmp_path / "r"
    line = one_line_exit_2(["reproduce", "fig6.4", "--trials", "1", "--noise", "inf", "--no-plot",
                            "--no-progress", "--out", out], capsys)
    assert "noise std (--noise)" in line and "--noise-px" not in line and not out.exists()


# --- 4. MotionManifold.exp: the time t ---------------------------------------------------------------

@pytest.mark.parametrize("t, what", [("1", "real number, got str"), (None, "real number, got NoneType"),
                                     (True, "real number, got bool"), ([1.0], "real number, got list"),
                                     (math.nan, "finite, got nan"), (-math.inf, "finite, got -inf"),
                                     (10**400, "finite, got an integer beyond"),
                                     (np.bool_(True), "real number, got bool"),
                                     (np.array(True), "real number, got ndarray"),
                                     (np.complex128(0.5), "real number, got complex128"),
                                     (np.array(0.5 + 0j), "real number, got ndarray"),
                                     (np.array("1"), "real number, got ndarray"),
                                     (np.array(0.5, dtype=object), "real number, got ndarray"),
                                     (np.array([0.5]), "real number, got ndarray"),
                                     (np.ones((1, 1)), "real number, got ndarray"),
                                     (np.array(np.inf), "finite, got inf"), (np.float32(np.nan), "finite, got nan"),
                                     (np.array(np.nan, dtype=np.float16), "finite, got nan")])
def test_exp_time(t, what):
    man = MotionManifold(3)
    point = man.random_point(np.random.default_rng(0))
    with pytest.raises(InputError, match=f"geodesic time t must be (a )?{what}"):
        man.exp(point, np.full(11, 0.01), t)


def test_exp_time_valid_unchanged():
    man = MotionManifold(3)
    point, d = man.random_point(np.random.default_rng(0)), np.full(11, 0.01)
    for t in (2, 0.5, np.float64(0.5), np.float32(0.25)):
        assert np.array_equal(man.exp(point, d, t).rotations, man.exp(point, d * float(t)).rotations)


@pytest.mark.parametrize("t", [np.array(0.5), np.array(0.25, dtype=np.float32), np.array(2), np.array(3, dtype=np.uint8),
                               np.float16(0.5), np.int64(2), np.uint8(3), np.array(0.5)[()], np.float64(2) * 0.25])
def test_exp_time_of_numpy(t):
    """A 0-d integer or floating array was refused ("must be a real number, got ndarray"); numpy scalars kept."""
    man = MotionManifold(3)
    point, d = man.random_point(np.random.default_rng(0)), np.full(11, 0.01)
    assert MotionManifold.check_time(t) == float(t) and type(MotionManifold.check_time(t)) is float
    assert np.array_equal(man.exp(point, d, t).translations, man.exp(point, d * float(t)).translations)
    assert np.array_equal(man.retraction(point, d, t).rotations, man.exp(point, d, float(t)).rotations)
