"""Packaging and conventions: version, dependency ranges, optional dependencies, help defaults."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from nec_casadi.cli.help_format import states_default
from nec_casadi.cli.main import build_parser, main
from nec_casadi.optional import MissingDependencyError, require
from nec_casadi.studies.reproduce.claims import jarque_bera_p

ROOT = Path(__file__).resolve().parents[2]


def test_version_from_the_installed_metadata():
    r = subprocess.run([sys.executable, "-m", "nec_casadi", "--version"], capture_output=True, text=True)
    assert r.returncode == 0
    assert r.stdout.strip() == f"nec {metadata.version('nec-casadi')}"


def test_runtime_dependencies_are_ranges_and_constraints_pin_the_generated_files():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for dep in project["dependencies"]:
        assert "==" not in dep and ">=" in dep and "<" in dep, dep
    pins = dict(line.split("==") for line in (ROOT / "constraints.txt").read_text().splitlines()
                if line and not line.startswith("#"))
    assert {"casadi", "sympy"} <= set(pins)
    names = {re.split(r"[<>=\[ ]", d)[0] for d in project["dependencies"]}
    assert {"casadi", "sympy", "numpy", "opencv-python-headless", "threadpoolctl"} == names
    assert "-c constraints.txt" in (ROOT / ".ci" / "run").read_text()
    # every optional package the code imports is in an extra
    extras = " ".join(" ".join(v) for v in project["optional-dependencies"].values())
    for pkg in ("matplotlib", "pycolmap", "poselib", "dask"):
        assert pkg in extras


def test_scipy_is_not_used():
    hits = [p for p in (ROOT / "nec_casadi").rglob("*.py")
            if re.search(r"^\s*(from|import) scipy", p.read_text(), re.M)]
    assert hits == []


def test_jarque_bera_p_separates_normal_from_skewed_samples():
    rng = np.random.default_rng(0)
    assert jarque_bera_p(rng.normal(size=2000)) > 0.01
    assert jarque_bera_p(rng.exponential(size=2000)) < 1e-6
    assert np.isnan(jarque_bera_p(np.ones(10)))


def test_require_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'nec-casadi\[colmap\]'"):
        require("pycolmap", purpose="reading a binary model")


def _fail(*args, **kwargs):
    raise AssertionError("work started before the optional dependency was checked")


def test_reproduce_without_matplotlib_exits_2_before_any_trial(monkeypatch, tmp_path, capsys):
    import nec_casadi.cli.commands.reproduce as cmd

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setattr(cmd, "reproduce_figure", _fail)
    out = tmp_path / "rep"
    assert main(["reproduce", "fig6.3", "--trials", "1", "--out", str(out)]) == 2
    assert "matplotlib" in capsys.readouterr().err and not out.exists()


def test_reproduce_scheduler_without_dask_exits_2(monkeypatch, tmp_path):
    import nec_casadi.cli.commands.reproduce as cmd

    monkeypatch.setitem(sys.modules, "dask", None)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    monkeypatch.setattr(cmd, "reproduce_figure", _fail)
    assert main(["reproduce", "fig6.3", "--no-plot", "--scheduler", "tcp://127.0.0.1:1",
                 "--out", str(tmp_path / "r")]) == 2


def test_bench_plots_without_matplotlib_exits_2_before_any_trial(monkeypatch, tmp_path, capsys):
    import nec_casadi.studies.bench as bench

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.setattr(bench, "run_benchmark", _fail)
    assert main(["bench", "--quick", "--plots", str(tmp_path / "p")]) == 2
    assert "nec-casadi[plots]" in capsys.readouterr().err


def test_bench_named_peer_without_its_package_exits_2(monkeypatch):
    import nec_casadi.studies.bench as bench

    monkeypatch.setitem(sys.modules, "poselib", None)
    monkeypatch.setattr(bench, "run_benchmark", _fail)
    assert main(["bench", "--quick", "--methods", "poselib_default"]) == 2


def test_binary_colmap_model_without_pycolmap_exits_2(monkeypatch, tmp_path, capsys):
    for name in ("cameras.bin", "images.bin", "points3D.bin"):
        (tmp_path / name).write_bytes(b"\0")
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    assert main(["import-colmap", str(tmp_path), "--out", str(tmp_path / "t.json")]) == 2
    assert "nec-casadi[colmap]" in capsys.readouterr().err and not (tmp_path / "t.json").exists()


def _parsers(parser: argparse.ArgumentParser, name: str = "nec"):
    yield name, parser
    for action in parser._actions:  # noqa: SLF001 - argparse has no public walk
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def _option_help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    """One option's help as ``nec ... --help`` prints it, on one line."""
    fmt = parser.formatter_class(prog=parser.prog)
    fmt.add_argument(action)
    return " ".join(fmt.format_help().split())


def test_every_option_help_states_its_default_and_choices():
    seen = 0
    for name, parser in _parsers(build_parser()):
        for action in parser._actions:  # noqa: SLF001
            if not action.option_strings or action.nargs == 0:
                continue
            seen += 1
            text = _option_help(parser, action)
            opt = f"{name} {action.option_strings[0]}"
            if action.default not in (None, argparse.SUPPRESS):
                assert states_default(text, action.default), f"{opt}: help does not state its default: {text}"
            if action.choices:
                assert "{" + ",".join(map(str, action.choices)) + "}" in text, f"{opt}: choices not listed"
    assert seen > 50


def _setuptools_config() -> dict:
    import tomllib

    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _package_folder(package: str, package_dir: dict) -> Path:
    for prefix, folder in package_dir.items():  # nec_casadi.codegen.templates -> codegen/templates
        if package == prefix or package.startswith(prefix + "."):
            return ROOT / folder / Path(*package[len(prefix) + 1:].split(".")) if package != prefix else ROOT / folder
    return ROOT / Path(*package.split("."))


def test_the_wheel_lists_every_package_and_ships_every_file_the_code_reads():
    """pyproject lists the packages by name: a new subpackage left out of the list, or a data file (a C template,
    the extension's source) that the package-data globs miss, would be missing from a wheel (`pip install .`
    without -e) and fail at run time only there."""
    cfg = _setuptools_config()
    listed, package_dir = set(cfg["packages"]), cfg["package-dir"]
    folders = {_package_folder(p, package_dir).resolve(): p for p in listed}
    assert all(f.is_dir() for f in folders), [p for f, p in folders.items() if not f.is_dir()]
    tracked = subprocess.run(["git", "ls-files", "nec_casadi", "derivations", "codegen"], cwd=ROOT,
                             capture_output=True, text=True).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    globs = cfg["package-data"]["*"]
    unlisted, unshipped = set(), []
    for name in tracked:
        path = (ROOT / name).resolve()
        if path.name == "__init__.py" and path.parent not in folders:
            unlisted.add(str(path.parent.relative_to(ROOT)))
        elif path.suffix != ".py" and path.parent in folders and not any(path.match(g) for g in globs):
            unshipped.append(name)
    assert not unlisted, f"packages missing from pyproject [tool.setuptools] packages: {sorted(unlisted)}"
    assert not unshipped, f"files the package-data globs {globs} leave out of the wheel: {unshipped}"
