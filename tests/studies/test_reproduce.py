"""Tests of the Section 6 reproduction: seeded trials, executors, summaries, CLI, notebooks, tables.

Small trial counts only; the full runs are documented in docs/reproduce.md.
"""

from __future__ import annotations

import csv
import io
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.cli.main import main
from nec_casadi.data.scenes import SceneSpec, scene_motion, simulate
from nec_casadi.errors import InputError
from nec_casadi.report.tables import format_error_table
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.studies.reproduce import (
    figure_6_2,
    figure_6_3,
    figure_6_4,
    figure_specs,
    reproduce_figure,
)
from nec_casadi.studies.reproduce.common import trials_csv
from nec_casadi.studies.reproduce.executors import CHUNK, run_trials
from nec_casadi.studies.reproduce.progress import Progress
from nec_casadi.studies.reproduce.trials import (
    constrained_available,
    pair_tracks,
    run_constrained,
    run_multi_view,
    run_trial,
    scene_seed,
)

ROOT = Path(__file__).resolve().parents[2]
FAST_METHODS = ("eight_point", "two_view", "multi_view")


def key(results):
    """Everything of a result list except the timings (as text: NaN == NaN there)."""
    out = []
    for r in results:
        ms = tuple(replace(mr, seconds=0.0, cpu_seconds=0.0) for mr in r.methods)
        out.append(repr((r.spec, r.scene_seed, r.true_scale, r.status, ms)))
    return out


def small_specs():
    # 2 noise levels x 5 trials = 10 specs > CHUNK, so the pool really splits the work
    specs = figure_6_2.specs(trials=5, seed=3, noise_px=(1.0, 3.0), methods=FAST_METHODS)
    assert len(specs) > CHUNK
    return specs


@pytest.fixture(scope="module")
def serial_results():
    return run_trials(small_specs(), jobs=1)


def test_scene_seed_depends_on_every_part():
    base = scene_seed(0, "6.2", 1, 2)
    assert base == scene_seed(0, "6.2", 1, 2)
    others = {scene_seed(1, "6.2", 1, 2), scene_seed(0, "6.3", 1, 2), scene_seed(0, "6.2", 0, 2),
              scene_seed(0, "6.2", 1, 3)}
    assert base not in others and len(others) == 4


def test_trial_is_deterministic_and_uses_its_seed():
    spec = small_specs()[0]
    a, b = run_trial(spec), run_trial(spec)
    assert key([a]) == key([b])
    other = run_trial(replace(spec, trial=spec.trial + 1))
    assert other.methods[2].rotation_deg != a.methods[2].rotation_deg


def test_process_pool_gives_identical_results(serial_results):
    pooled = run_trials(small_specs(), jobs=2)
    assert key(pooled) == key(serial_results)


def test_dask_local_cluster_gives_identical_results(serial_results):
    distributed = pytest.importorskip("dask.distributed", reason="dask[distributed] not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = run_trials(small_specs(), scheduler=cluster.scheduler_address)
    assert key(remote) == key(serial_results)


def test_missing_dask_is_a_one_line_input_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    with pytest.raises(InputError, match="dask"):
        run_trials(small_specs()[:1], scheduler="tcp://127.0.0.1:1")


def test_methods_beat_eight_point_at_low_noise():
    specs = figure_6_2.specs(trials=12, seed=5, noise_px=(1.0,), methods=FAST_METHODS)
    res = run_trials(specs, jobs=1)
    s = figure_6_2.summarize(res)["methods"]
    for what in ("rotation_deg_mean", "translation_deg_mean"):
        assert s["multi_view"][what][0] < s["eight_point"][what][0]
        assert s["two_view"][what][0] < s["eight_point"][what][0]
    assert s["multi_view"]["rotation_deg_mean"][0] < 2.0


def test_two_view_is_estimate_on_the_pair_alone():
    tracks = simulate(SceneSpec(noise_px=1.0, seed=11))
    sub = pair_tracks(tracks, 1)
    assert sub.m == 2 and np.allclose(sub.points, tracks.points[:, 1:3])
    assert np.allclose(sub.truth.rotations[0], tracks.truth.rotations[1])
    from nec_casadi.studies.reproduce.trials import run_two_view

    tv = run_two_view(tracks)
    direct = estimate_motion(sub, estimator="fn").errors  # the paper's two-view F_n (4.17)
    assert tv.rotation_deg[1] == pytest.approx(direct["rotation_deg"][0])
    assert tv.translation_deg[1] == pytest.approx(direct["translation_deg"][0])
    assert np.isnan(tv.scale)


def test_figure_6_2_summary_matches_the_csv(serial_results):
    summary = figure_6_2.summarize(serial_results)
    assert set(summary) >= {"figure", "noise_px", "methods"}
    assert summary["figure"] == "6.2" and summary["noise_px"] == [1.0, 3.0]
    assert set(summary["methods"]) == set(FAST_METHODS)
    for st in summary["methods"].values():
        assert set(st) == {"rotation_deg_mean", "translation_deg_mean", "rotation_deg_std",
                           "translation_deg_std"}
        assert all(len(v) == 2 for v in st.values())
    rows = list(csv.DictReader(io.StringIO(trials_csv(serial_results))))
    assert len(rows) == len(serial_results) * len(FAST_METHODS)
    mv = [r for r in rows if r["method"] == "multi_view" and r["setting_index"] == "1"]
    per_trial = [0.5 * (float(r["translation_deg_12"]) + float(r["translation_deg_23"])) for r in mv]
    assert summary["methods"]["multi_view"]["translation_deg_mean"][1] == pytest.approx(
        np.mean(per_trial))
    assert summary["methods"]["multi_view"]["translation_deg_std"][1] == pytest.approx(
        np.std(per_trial))


def test_figure_6_3_combinations_and_rectilinear_marks():
    specs = figure_6_3.specs(trials=1, seed=0)
    assert [s.scene.motions for s in specs] == list(figure_6_3.COMBINATIONS)
    assert len(figure_6_3.COMBINATIONS) == 9
    summary = figure_6_3.summarize(run_trials(specs, jobs=1))
    rect = sorted(k for k, e in summary["combinations"].items() if e["rectilinear"])
    assert rect == ["XX-XX", "YY-YY", "ZZ-ZZ"]
    assert summary["noise_px"] == 3.0
    for e in summary["combinations"].values():
        assert e["translation_deg_mean"] is not None and e["translation_deg_mean"] < 45


def test_figure_6_4_scales_and_statistics():
    specs = figure_6_4.specs(trials=4, seed=1, rectilinear="zz-zz")
    assert {s.scene.motions for s in specs} == {"ZZ-ZZ", "XX-YY"}
    ratio = np.linalg.norm(scene_motion(specs[0].scene).translations, axis=1)
    assert ratio[1] / ratio[0] == pytest.approx(2.0)
    summary = figure_6_4.summarize(run_trials(specs, jobs=1))
    assert summary["true_scale"] == pytest.approx(2.0)
    assert set(summary["cases"]) == {"rectilinear", "generic"}
    for c in summary["cases"].values():
        s = np.array([v for v in c["scales"] if v is not None])
        assert len(c["scales"]) == 4
        assert c["mean"] == pytest.approx(s.mean()) and c["median"] == pytest.approx(np.median(s))
        assert c["std"] == pytest.approx(s.std())
    assert abs(summary["cases"]["generic"]["median"] - 2.0) < 0.3


@pytest.mark.parametrize("bad", ["XY-XY", "XX-YY", "XX", "XX-XX-XX", "QQ-QQ"])
def test_figure_6_4_rejects_non_rectilinear(bad):
    with pytest.raises(InputError):
        figure_6_4.specs(trials=1, rectilinear=bad)


def test_constrained_curve_close_to_multi_view():
    if not constrained_available():
        pytest.skip("nec_casadi.comparisons.constrained not installed")
    tracks = simulate(SceneSpec(noise_px=1.0, seed=21))
    c, mv = run_constrained(tracks), run_multi_view(tracks)
    assert not c.status.startswith("error"), c.status
    assert np.allclose(c.rotation_deg, mv.rotation_deg, atol=0.3)
    assert np.allclose(c.translation_deg, mv.translation_deg, atol=0.5)


def test_default_fig6_2_methods_and_trial_counts():
    specs = figure_specs("fig6.2", trials=1)
    assert len(specs) == len(figure_6_2.DEFAULT_NOISE)
    assert specs[0].methods[:3] == FAST_METHODS
    assert ("constrained" in specs[0].methods) == constrained_available()
    assert (figure_6_2.DEFAULT_TRIALS, figure_6_3.DEFAULT_TRIALS, figure_6_4.DEFAULT_TRIALS) == (
        500, 100, 100)


def test_cli_writes_png_csv_json(tmp_path, capsys):
    out = tmp_path / "o"
    rc = main(["reproduce", "fig6.4", "--trials", "2", "--seed", "4", "--out", str(out), "--jobs",
               "1", "--json", "--no-progress"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["figure"] == "6.4"
    assert summary == json.loads((out / "fig6_4_summary.json").read_text())
    assert (out / "fig6_4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((out / "fig6_4_trials.csv").open()))
    assert len(rows) == 4 and {r["setting"] for r in rows} == {"rectilinear", "generic"}
    assert not list(out.glob("*.tmp"))
    info = json.loads((out / "fig6_4_run.json").read_text())
    assert info["trials"] == 4 and info["executor"] == "serial" and info["cpu_seconds_total"] > 0


def test_cli_fig6_4_other_rectilinear_motion_gets_its_own_files(tmp_path):
    out = tmp_path / "o"
    assert main(["reproduce", "fig6.4", "--trials", "1", "--rectilinear", "ZZ-ZZ", "--out", str(out),
                 "--jobs", "1", "--no-progress", "--no-plot"]) == 0
    summary = json.loads((out / "fig6_4_zz-zz_summary.json").read_text())
    assert summary["cases"]["rectilinear"]["motions"] == "ZZ-ZZ"
    assert not (out / "fig6_4_zz-zz.png").exists() and not (out / "fig6_4_summary.json").exists()


@pytest.mark.parametrize("argv", [
    ["fig6.2", "--trials", "0"],
    ["fig6.4", "--trials", "1", "--rectilinear", "XY-XY"],
    ["fig6.3", "--trials", "1", "--noise", "1,2"],
    ["fig6.2", "--trials", "1", "--jobs", "0"],
])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys, argv):
    out = tmp_path / "o"
    assert main(["reproduce", *argv, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("nec reproduce: error:")
    assert not out.exists()


def test_cli_unusable_out_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["reproduce", "fig6.4", "--trials", "1", "--out", str(blocker / "d")]) == 2
    assert "cannot create output directory" in capsys.readouterr().err
    assert blocker.read_text() == "x"


def test_reproduce_figure_without_out_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = reproduce_figure("fig6.4", trials=1, jobs=1, progress=False)
    assert run.files == {} and list(tmp_path.iterdir()) == []
    assert run.status == "ok"


def test_progress_bar_non_tty_prints_tenths():
    buf = io.StringIO()
    p = Progress(50, "x", stream=buf)
    for _ in range(50):
        p.update(1)
    p.close()
    lines = buf.getvalue().splitlines()
    assert 2 <= len(lines) <= 11 and "50/50" in lines[-1]


def test_error_table_format():
    text = format_error_table({"rotation_deg": [0.78, 1.94, 0.91], "translation_deg": [9.0, 2.8, 1.7],
                               "scale_error": [0.0658, float("nan")]})
    lines = text.splitlines()
    assert lines[0] == "Motion estimate errors in degrees"
    assert any(ln.startswith("1-2") and "0.78\N{DEGREE SIGN}" in ln and "9.00\N{DEGREE SIGN}" in ln
               for ln in lines)
    assert "Scale estimate error" in text and "6.58%" in text and "n/a" in text
    two = format_error_table({"rotation_deg": [1.0], "translation_deg": [2.0], "scale_error": []},
                             ascii_only=True)
    assert "Scale" not in two and "1.00 deg" in two and two.isascii()


def test_error_table_from_an_estimate():
    est = estimate_motion(simulate(SceneSpec(noise_px=1.0, seed=2, scales=(1.0, 2.0))))
    text = format_error_table(est.errors)
    assert f"{est.errors['rotation_deg'][1]:.2f}" in text
    assert f"{100 * est.errors['scale_error'][0]:.2f}%" in text


@pytest.mark.parametrize("bad", [{"rotation_deg": [1.0], "translation_deg": []},
                                 {"rotation_deg": ["a"], "translation_deg": [1.0]}, [1, 2]])
def test_error_table_bad_input(bad):
    with pytest.raises(InputError):
        format_error_table(bad)


@pytest.mark.parametrize("name", ["fig6_2", "fig6_3", "fig6_4"])
def test_notebook_paired_and_stored_without_outputs(name):
    jupytext = pytest.importorskip("jupytext")
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    script = jupytext.read(ROOT / "notebooks" / f"{name}.py")
    assert [c.source for c in nb.cells] == [c.source for c in script.cells]
    assert nb.metadata["jupytext"]["formats"] == "ipynb,py:percent"
    for c in nb.cells:
        if c.cell_type == "code":
            assert c.outputs == [] and c.execution_count is None


@pytest.mark.parametrize("name", ["fig6_2", "fig6_3", "fig6_4"])
def test_notebook_executes_with_small_trial_count(name, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("NEC_TRIALS", "2")
    monkeypatch.setenv("NEC_JOBS", "1")
    monkeypatch.setenv("NEC_OUT", str(tmp_path))
    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    assert (tmp_path / f"{name}.png").exists()
    summary = json.loads((tmp_path / f"{name}_summary.json").read_text())
    assert summary["trials"] == 2
    kinds = {o.output_type for c in nb.cells for o in c.get("outputs", [])}
    assert "error" not in kinds and "display_data" in kinds


def test_claims_from_a_small_run(tmp_path):
    from nec_casadi.studies.reproduce.claims import claims
    from nec_casadi.studies.reproduce.claims import main as claims_main

    reproduce_figure("fig6.2", trials=3, out=tmp_path, jobs=1, progress=False, plot=False,
                     noise_px=(1.0, 2.0), methods=FAST_METHODS)
    reproduce_figure("fig6.3", trials=1, out=tmp_path, jobs=1, progress=False, plot=False)
    reproduce_figure("fig6.4", trials=3, out=tmp_path, jobs=1, progress=False, plot=False)
    c = claims(tmp_path)
    summary = json.loads((tmp_path / "fig6_2_summary.json").read_text())
    mv, tv, ep = (summary["methods"][k]["rotation_deg_mean"] for k in
                  ("multi_view", "two_view", "eight_point"))
    assert c["fig6.2"]["order_holds"]["rotation"] == [a < b < d for a, b, d in zip(mv, tv, ep)]
    assert all(0 <= w <= 1 for w in c["fig6.2"]["win_rates"]["translation"]["multi_view<two_view"])
    assert set(c["fig6.3"]["by_translation_axis"]) == set("XYZ")
    assert set(c["fig6.4"]) == {"rectilinear XX-XX", "generic XX-YY"}
    assert c["fig6.4"]["generic XX-YY"]["n"] == 3
    # solver side: status counts, scale error by converged / not converged, sign reversals
    groups = c["fig6.4"]["rectilinear XX-XX"]["scale_error_by_status"]
    assert groups["converged"]["n"] + groups["not_converged"]["n"] == 3
    assert sum(c["fig6.3"]["status_counts"]["XX-XX"].values()) == 1
    assert set(c["fig6.3"]["scale_error_by_status"]) == set(c["fig6.3"]["status_counts"])
    assert set(c["fig6.2"]["reversed_pairs"]) == {"two_view", "multi_view"}
    assert all(len(v) == 2 and min(v) >= 0 for v in c["fig6.2"]["reversed_pairs"].values())
    assert all(max(v for k, v in t.items() if k != "trial") > 45
               for t in c["fig6.2"]["far_off_trials_at_highest_noise"])
    assert claims_main([str(tmp_path / "missing")]) == 2


def test_progress_bar_on_a_terminal_redraws_in_place():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    buf = Tty()
    p = Progress(4, "fig", stream=buf)
    for _ in range(4):
        p.update(1)
    p.close()
    text = buf.getvalue()
    assert text.count("\r") == 5 and text.endswith("\n") and "4/4" in text and text.count("\n") == 1
