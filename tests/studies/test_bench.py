"""nec bench: the JSON document on a tiny case, unavailable methods, the shared
metrics, and THE check of issue 8: for m = 2 our minimizer of F_n with the
calibrated metric equals PoseLib's TRIVIAL-loss refine_relative_pose from the
same start (both minimize the two-view Sampson objective (4.17)).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import Tracks
from nec_casadi.geometry import so3_exp, translation_error_deg
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.studies.bench.cases import _trial, simulated_case
from nec_casadi.studies.bench.metrics import reprojection_rms_px, rotation_difference_deg
from nec_casadi.studies.bench.run import METHOD_NAMES, Method, run_benchmark
from tests.conftest import scene

ROW_KEYS = {
    "case", "method", "status", "time_s_median", "time_s_mean", "rotation_deg_median",
    "rotation_deg_mean", "translation_deg_median", "translation_deg_mean", "scale_error_median",
    "scale_error_mean", "reprojection_rms_px", "time_ratio_to_nec_c",
}
ISSUE_METHODS = {
    "nec_c", "nec_c_default_start", "nec_c_solver", "nec_python", "ipopt_constrained", "ipopt_bundle", "opencv_5pt_ransac",
    "opencv_5pt_lmeds", "poselib_trivial", "poselib_default", "pycolmap_two_view", "pycolmap_ba",
    "nec_python_corrected", "nec_c_fn_default_start", "nec_c_corrected", "nec_c_corrected_solver",
    "poselib_trivial_whole", "pycolmap_ba_whole",
}


def test_method_names_are_the_issues():
    assert set(METHOD_NAMES) == ISSUE_METHODS


def test_json_document_on_a_tiny_case(capsys, tmp_path):
    out = tmp_path / "bench.json"
    code = main(["bench", "--cases", "m3_n20_1px", "--trials", "1", "--repeats", "1", "--json",
                 "--methods", "nec_python,opencv_5pt_ransac,poselib_trivial,pycolmap_ba",
                 "--out", str(out)])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert json.loads(out.read_text()) == doc
    assert {"machine", "versions", "results"} <= set(doc)
    assert doc["machine"]["cores"] >= 1 and "numpy" in doc["versions"]
    assert [r["method"] for r in doc["results"]] == [
        "nec_python", "opencv_5pt_ransac", "poselib_trivial", "pycolmap_ba"]
    for r in doc["results"]:
        assert r["case"] == "m3_n20_1px"
        assert r["status"] in ("ok", "unavailable")
        if r["status"] == "unavailable":
            assert r["reason"]
            continue
        assert ROW_KEYS <= set(r)
        assert r["time_s_median"] > 0 and 0 <= r["rotation_deg_median"] < 20
        assert r["scale_error_median"] is not None  # m = 3 has one relative scale
        assert r["reprojection_rms_px"] > 0
    nec = doc["results"][0]
    assert nec["time_ratio_to_nec_python"] == pytest.approx(1.0)
    assert nec["rotation_diff_to_nec_python_deg_max"] == pytest.approx(0.0, abs=1e-9)


def test_c_solver_method_times_the_solver_and_is_a_target(capsys):
    pytest.importorskip("nec_casadi.backends.generated_c")
    code = main(["bench", "--cases", "m2_n100_1px", "--trials", "1", "--repeats", "1", "--json",
                 "--methods", "nec_c,nec_c_solver,nec_python,poselib_trivial"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    rows = {r["method"]: r for r in doc["results"]}
    assert {"nec_c", "nec_c_solver"} <= set(doc["methods"])
    solver = rows["nec_c_solver"]
    if solver["status"] == "unavailable":
        pytest.skip(solver["reason"])
    assert solver["status"] == "ok" and ROW_KEYS <= set(solver)
    assert solver["time_s_median"] > 0
    # the same minimum as the API call (same inputs, same C iteration, sign by cheirality)
    assert solver["rotation_diff_to_nec_python_deg_max"] == pytest.approx(0.0, abs=1e-6)
    assert solver["translation_deg_median"] == pytest.approx(rows["nec_c"]["translation_deg_median"],
                                                            abs=1e-6)
    names = [t["target"] for t in doc["targets"]]
    assert "nec_c_solver no slower than poselib_trivial at m2_n100_1px" in names
    (t,) = [t for t in doc["targets"] if t["target"].startswith("nec_c_solver no slower")]
    assert t["status"] in ("met", "missed") and t["ratio"] > 0


def test_untimed_prepare_and_finish_are_outside_the_timer():
    import time

    method = Method("stub", lambda: None, lambda arg: (time.sleep(0.01), arg)[1], "stub",
                    prepare=lambda trial: (time.sleep(0.2), "prepared")[1],
                    finish=lambda trial, res: (time.sleep(0.2), (res, "ok"))[1])
    timer: list = []
    assert method.call(None, timer) == ("prepared", "ok")
    assert len(timer) == 1 and 0.01 <= timer[0] < 0.15


def test_unavailable_method_is_reported_not_raised():
    missing = Method("poselib_trivial", lambda: "poselib not installed (test)", None, "stub")
    doc = run_benchmark([simulated_case(2, 20, 1.0, 1)], methods=(missing,), repeats=1)
    (row,) = doc["results"]
    assert row["status"] == "unavailable" and "not installed" in row["reason"]


def test_failing_method_is_reported_not_raised():
    def boom(trial):
        raise RuntimeError("peer crashed")

    doc = run_benchmark([simulated_case(2, 20, 1.0, 1)],
                        methods=(Method("opencv_5pt_lmeds", lambda: None, boom, "stub"),), repeats=1)
    (row,) = doc["results"]
    assert row["status"] == "failed" and "peer crashed" in json.dumps(row["solver_status"])


def test_bad_method_name_exits_2_without_output(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--quick", "--methods", "nec_fortran", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nec_fortran" in err[0]
    assert not out.exists()


def test_reprojection_rms_zero_at_truth_and_grows_with_error():
    tracks = scene("XX-YY-XY", points=30, noise=0.0, seed=3)
    trial = _trial(tracks, 3)
    truth = tracks.truth.normalized()
    exact = reprojection_rms_px(tracks.points, tracks.K, trial.x, truth)
    bad = Motion(np.array([so3_exp([0.01, 0, 0]) @ R for R in truth.rotations]), truth.translations)
    assert exact < 1e-6
    assert reprojection_rms_px(tracks.points, tracks.K, trial.x, bad) > 0.1


def _anisotropic(seed: int) -> Tracks:
    """A two-view scene re-imaged with a skewed, anisotropic K: pixel and calibrated metrics differ."""
    tr = scene("XY", points=50, noise=2.0, seed=seed)
    K = np.array([[320.0, 15.0, 240.0], [0.0, 200.0, 260.0], [0.0, 0.0, 1.0]])
    h = np.concatenate([tr.points, np.ones(tr.points.shape[:2] + (1,))], axis=2)
    uv = np.einsum("ab,ijb->ija", K @ np.linalg.inv(tr.K[0]), h)[:, :, :2]
    return Tracks(uv, np.repeat(K[None], 2, axis=0), tr.truth)


@pytest.mark.parametrize("seed", range(4))
def test_m2_minimizer_equals_poselib_trivial_refinement(seed):
    poselib = pytest.importorskip("poselib", reason="poselib not installed: pip install poselib")
    assert poselib  # the import is the point
    from nec_casadi.studies.bench.peers import poselib_refine

    trial = _trial(_anisotropic(seed), seed)
    ours = estimate_motion(trial.tracks, initial=trial.initial, metric="calibrated", estimator="fn")
    theirs, status = poselib_refine(trial)
    assert ours.converged and status == "ok"
    # both moved well away from the shared 8-point start ...
    assert rotation_difference_deg(ours.motion, trial.initial) > 1e-2
    # ... to the same minimum of the Sampson objective (4.17)
    assert rotation_difference_deg(ours.motion, theirs) < 1e-4
    assert translation_error_deg(ours.motion.translations[0], theirs.translations[0]) < 1e-4
    # with the pixel metric (a different objective for this K) the minimizers differ
    pixel = estimate_motion(trial.tracks, initial=trial.initial, metric="pixel", estimator="fn")
    assert rotation_difference_deg(pixel.motion, theirs) > 1e-3


def test_quick_set_has_the_issues_cases():
    from nec_casadi.studies.bench.cases import quick_cases

    assert {"m2_n100_1px", "m4_n50_1px"} <= {c.name for c in quick_cases()}


def test_benchmark_restores_blas_threads():
    from nec_casadi.studies.bench.threads import _openblas_functions

    setter, getter = _openblas_functions()
    if getter is None:
        pytest.skip("OpenBLAS thread functions not found in this numpy build")
    before = getter()
    doc = run_benchmark([simulated_case(2, 20, 1.0, 1)],
                        methods=(Method("nec_python", lambda: None, lambda t: (t.initial, "stub"),
                                        "stub"),), repeats=1)
    assert doc["machine"]["threads"]["openblas"] == 1
    assert getter() == before


@pytest.mark.data
def test_house_case_loads_with_truth():
    from nec_casadi.studies.bench.cases import case_trials, house_case
    from tests.conftest import data_dir

    if not (data_dir() / "vgg_model_house").is_dir():
        pytest.skip(f"VGG Model House not found under {data_dir()} (set NEC_DATA_DIR)")
    (trial,) = case_trials(house_case(3))
    assert trial.tracks.m == 3 and trial.tracks.n == 298  # the data README's count for views 0-2
    assert trial.tracks.truth is not None and 590 < trial.focal < 680


@pytest.mark.parametrize("module,check", [("poselib", "poselib_available"),
                                          ("pycolmap", "pycolmap_available"),
                                          ("cv2", "opencv_available")])
def test_missing_peer_gives_a_reason(monkeypatch, module, check):
    import sys

    from nec_casadi.studies.bench import peers
    monkeypatch.setitem(sys.modules, module, None)  # import now raises ImportError
    reason = getattr(peers, check)()
    assert reason and "not installed" in reason


def test_out_into_missing_folder_exits_2_before_running(tmp_path, capsys):
    out = tmp_path / "missing" / "bench.json"
    assert main(["bench", "--quick", "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_accuracy_targets_use_pycolmap_when_it_ran():
    from nec_casadi.studies.bench.targets import accuracy_targets

    def row(method, mean):
        return {"case": "m8_n100_1px", "method": method, "status": "ok", "rotation_deg_mean": mean}

    rows = [row("ipopt_bundle", 0.75), row("pycolmap_ba", 0.19), row("nec_python_corrected", 0.1905),
            row("nec_python", 0.229)]
    out = {t["target"]: t for t in accuracy_targets(rows)}
    a = out["nec_python_corrected mean rotation error within 2% of pycolmap_ba at m8_n100_1px"]
    assert a["status"] == "met" and a["ratio"] == pytest.approx(0.1905 / 0.19)
    assert out["nec_python mean rotation error within 2% of pycolmap_ba at m8_n100_1px"]["status"] == "missed"
    only_ipopt = accuracy_targets([r for r in rows if r["method"] != "pycolmap_ba"])
    assert len(only_ipopt) == 2 and all("ipopt_bundle" in t["target"] for t in only_ipopt)


def test_ipopt_constrained_uses_the_corrected_estimators_masks():
    """The Ipopt (4.3)-(4.4) comparison on a case whose selection flags a point (the issue's baseline
    case): it runs (an array was passed as ``reduce`` before) and reaches the corrected estimate."""
    from nec_casadi.geometry import rotation_error_deg
    from nec_casadi.solvers.estimate import estimate_motion
    from nec_casadi.studies.bench.cases import Trial
    from nec_casadi.studies.bench.ours import ipopt_run
    from tests.diagnostics.test_noise_grammian import _baseline_case

    tr = _baseline_case(3)
    est = estimate_motion(tr)
    trial = Trial(tr, tr.calibrated(), est.initial, 250.0, 3)
    motion, _, status = ipopt_run(trial, "constrained")
    assert status == "Solve_Succeeded"
    assert max(rotation_error_deg(a, b) for a, b in zip(motion.rotations, est.motion.rotations)) < 1e-5


@pytest.mark.parametrize("bare,whole", [("poselib_trivial", "poselib_trivial_whole"), ("pycolmap_ba", "pycolmap_ba_whole")])
def test_peer_alone_and_from_the_tracks_give_the_same_motion(bare, whole):
    """The peer's library call alone (inputs built untimed, as our solvers') and as a user calls it from
    the tracks (inputs built in the timed call) are the same computation; only the timed part differs."""
    from nec_casadi.studies.bench.cases import case_trials, simulated_case
    from nec_casadi.studies.bench.run import METHODS

    by_name = {m.name: m for m in METHODS}
    a, b = by_name[bare], by_name[whole]
    if a.unavailable():
        pytest.skip(a.unavailable())
    assert a.prepare is not None and b.prepare is None  # what is timed differs
    trial = case_trials(simulated_case(3, 30, 1.0, 1))[0]
    (ma, sa), (mb, sb) = a.call(trial, []), b.call(trial, [])
    assert sa == sb
    assert np.allclose(ma.rotations, mb.rotations, atol=1e-12) and np.allclose(ma.translations, mb.translations,
                                                                                atol=1e-12)


@pytest.mark.parametrize("m,seed", [(2, 0), (2, 3), (6, 1)])
def test_solver_prepare_selects_as_the_c_backend_and_as_python(m, seed):
    """The C solvers' untimed prepare selects in C, as ``estimate_motion(backend="c")`` does: the masks of the
    Python ``select_constraints`` (the prepare of the earlier sessions), so the timed solve is the same call, bit for
    bit."""
    from nec_casadi.backends.generated_corrected import solve_c_corrected
    from nec_casadi.studies.bench import ours
    from nec_casadi.studies.bench.cases import case_trials

    trial = case_trials(simulated_case(m, 60, 1.0, seed + 1))[seed]
    c, py = ours.nec_c_corrected_solver_prepare(trial), ours.nec_c_corrected_solver_prepare(trial, "python")
    assert np.array_equal(c[2], py[2]) and np.array_equal(c[0], py[0]) and np.array_equal(c[1], py[1])
    assert np.array_equal(ours.nec_c_solver_prepare(trial)[2], ours.nec_c_solver_prepare(trial, "python")[2])
    a, b = solve_c_corrected(*c), solve_c_corrected(*py)
    assert a.motion.rotations.tobytes() == b.motion.rotations.tobytes() and a.iterations == b.iterations
