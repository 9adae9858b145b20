"""``nec cache`` through the CLI's main entry: list, prune (--dry-run), clear (--yes), bad input exit 2.

The current build is faked by its folder name (the key build_library would use; no compile here:
tests/backends/test_c_cache.py checks a real build).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from nec_casadi.backends import c_build
from nec_casadi.cli.main import main

STALE = ("m3-0123456789abcdef", "ext-fedcba9876543210")


def make(root: Path, name: str, size: int) -> None:
    folder = root / name
    folder.mkdir()
    lib = f"libnec_m{name[1:name.index('-')]}.so" if name.startswith("m") else "nec_c_extension.so"
    (folder / lib).write_bytes(b"\0" * size)
    t = time.time() - 7200
    os.utime(folder / lib, (t, t))


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    root.mkdir()
    monkeypatch.setenv("NEC_CACHE_DIR", str(root))
    make(root, current_name(), 2500)
    for name in STALE:
        make(root, name, 1200)
    (root / "notes.txt").write_text("not a build")
    return root


def current_name() -> str:
    return f"m3-{c_build.library_key(3, c_build.cflags())}"


def nec(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_list_shows_the_folder_each_build_and_the_total(cache, capsys):
    code, out, err = nec(capsys, "cache")
    lines = out.splitlines()
    assert code == 0 and err == ""
    assert lines[0] == f"cache folder {cache}" and len(lines) == 5
    current = [ln for ln in lines[1:4] if ln.endswith(current_name())]
    assert len(current) == 1 and current[0].startswith("current  solver m=3") and "2.5 kB" in current[0]
    assert sum(ln.startswith("stale") for ln in lines[1:4]) == 2
    assert lines[4].startswith("total 3 builds (4.9 kB): current 1 build (2.5 kB), stale 2 builds (2.4 kB)")
    assert nec(capsys, "cache", "list")[1] == out
    code, out, _ = nec(capsys, "cache", "list", "--json")
    obj = json.loads(out)
    assert code == 0 and obj["size_bytes"] == 4900
    assert {b["folder"]: b["current"] for b in obj["builds"]} == {current_name(): True, STALE[0]: False,
                                                                   STALE[1]: False}


def test_prune_dry_run_leaves_everything(cache, capsys):
    before = sorted(p.name for p in cache.iterdir())
    code, out, _ = nec(capsys, "cache", "prune", "--dry-run")
    assert code == 0 and sorted(p.name for p in cache.iterdir()) == before
    assert sum(ln.startswith("would remove stale") for ln in out.splitlines()) == 2
    assert out.splitlines()[-1] == "would remove 2 builds (2.4 kB); kept 1 build (2.5 kB)"


def test_prune_removes_only_the_stale_builds(cache, capsys):
    code, out, _ = nec(capsys, "cache", "prune")
    assert code == 0 and out.splitlines()[-1] == "removed 2 builds (2.4 kB); kept 1 build (2.5 kB)"
    assert sorted(p.name for p in cache.iterdir()) == sorted([current_name(), "notes.txt"])


def test_clear_needs_yes(cache, capsys):
    code, out, err = nec(capsys, "cache", "clear")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and "--yes" in err
    assert len(list(cache.iterdir())) == 4
    code, out, _ = nec(capsys, "cache", "clear", "--yes")
    assert code == 0 and [p.name for p in cache.iterdir()] == ["notes.txt"]
    assert nec(capsys, "cache")[1].splitlines()[-1].startswith("total 0 builds (0 B)")


@pytest.mark.parametrize("argv, message", [
    (["cache", "tidy"], "unknown action 'tidy'"),
    (["cache", "list", "--dry-run"], "--dry-run is for prune and clear"),
    (["cache", "prune", "--yes"], "--yes is for clear"),
    (["cache", "prune", "--json"], "--json is for list"),
])
def test_bad_input_is_one_line_exit_2(cache, capsys, argv, message):
    code, out, err = nec(capsys, *argv)
    assert code == 2 and out == "" and err.startswith(f"nec cache: error: {message}")
    assert len(err.strip().splitlines()) == 1


def test_a_cache_path_that_is_a_file_is_exit_2(tmp_path, monkeypatch, capsys):
    (tmp_path / "f").write_text("x")
    monkeypatch.setenv("NEC_CACHE_DIR", str(tmp_path / "f"))
    for action in ("list", "prune"):
        code, out, err = nec(capsys, "cache", action)
        assert code == 2 and out == "" and err.strip().splitlines() == [
            f"nec cache: error: the cache folder {tmp_path / 'f'} is not a folder (check NEC_CACHE_DIR / "
            "XDG_CACHE_HOME)"]


def test_a_failed_removal_is_exit_2(cache, capsys, monkeypatch):
    from nec_casadi.backends import c_cache

    def refuse(path, *args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(c_cache.shutil, "rmtree", refuse)
    code, out, err = nec(capsys, "cache", "prune")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "could not remove 2 of 2 folders" in err and "Permission denied" in err
