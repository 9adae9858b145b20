"""The build cache (backends/c_cache.py): what is current, what prune and clear remove, what they never touch.

One real build_library(2) per module (about 7 s) into a private cache; every test copies it into its own
fresh NEC_CACHE_DIR next to fake build folders made here, so no test sees another's removals.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from nec_casadi.backends import c_build, c_cache
from nec_casadi.backends.c_cache import cache_entries, clear_cache, prune_cache
from nec_casadi.errors import InputError

STALE = "m2-0123456789abcdef"
STALE_EXT = "ext-fedcba9876543210"
HOUR = 3600.0


@pytest.fixture(scope="module")
def real_build(tmp_path_factory) -> Path:
    """The folder of one real build_library(2) with this installation's flags."""
    old = os.environ.get("NEC_CACHE_DIR")
    os.environ["NEC_CACHE_DIR"] = str(tmp_path_factory.mktemp("nec-real-cache"))
    try:
        return c_build.build_library(2, c_build.cflags()).parent
    finally:
        if old is None:
            os.environ.pop("NEC_CACHE_DIR", None)
        else:
            os.environ["NEC_CACHE_DIR"] = old


def fake_build(root: Path, name: str, size: int = 1000, age: float = 2 * HOUR) -> Path:
    """A build folder with a library file of ``size`` bytes, ``age`` seconds old."""
    kind, m = c_cache.folder_kind(name)
    folder = root / name
    folder.mkdir()
    lib = folder / c_cache.library_file(kind, m)
    lib.write_bytes(b"\0" * size)
    set_age(folder, age)
    return folder


def set_age(path: Path, age: float) -> None:
    """Set the access and modification times of ``path`` and everything in it to ``age`` seconds ago."""
    t = time.time() - age
    for p in [*path.rglob("*"), path]:
        os.utime(p, (t, t), follow_symlinks=False)


@pytest.fixture
def cache(tmp_path, monkeypatch, real_build) -> Path:
    """A fresh cache: the real current m2 build, a stale m2 and a stale extension, and things that are not
    builds (another file, a badly named folder, a link named like a build pointing outside)."""
    root = tmp_path / "cache"
    root.mkdir()
    monkeypatch.setenv("NEC_CACHE_DIR", str(root))
    shutil.copytree(real_build, root / real_build.name)
    fake_build(root, STALE, 1500)
    fake_build(root, STALE_EXT, 700)
    (root / "README").write_text("not a build")
    (root / "m2-not-a-key").mkdir()
    outside = tmp_path / "outside"
    (outside / "keep").mkdir(parents=True)
    (root / "m3-00000000000000aa").symlink_to(outside, target_is_directory=True)
    return root


def names(root: Path) -> set[str]:
    return {p.name for p in root.iterdir()}


def test_entries_tell_the_real_build_current_and_the_others_stale(cache, real_build):
    entries = {e.path.name: e for e in cache_entries()}
    assert set(entries) == {real_build.name, STALE, STALE_EXT}  # the file, the bad name, the link: ignored
    real = entries[real_build.name]
    assert real.current and real.complete and real.kind == "solver" and real.m == 2 and not real.busy
    assert real.size_bytes == sum(p.stat().st_size for p in real_build.rglob("*") if p.is_file())
    assert real.path.name == f"m2-{c_build.library_key(2, c_build.cflags())}"
    stale, ext = entries[STALE], entries[STALE_EXT]
    assert not stale.current and stale.m == 2 and stale.size_bytes == 1500
    assert not ext.current and ext.kind == "extension" and ext.m is None and ext.size_bytes == 700
    assert stale.last_used == pytest.approx(time.time() - 2 * HOUR, abs=60)


def test_extension_current_and_the_portable_retry(cache, monkeypatch):
    monkeypatch.setattr(c_build, "cflags", lambda: ("-O3", "-march=native"))
    native = f"ext-{c_build.extension_key(('-O3', '-march=native'))}"
    portable = f"ext-{c_build.extension_key(('-O3',))}"
    fake_build(cache, portable)
    current = {e.path.name for e in cache_entries() if e.current}
    assert portable in current  # no native build: the portable one is what build_extension loads
    fake_build(cache, native)
    current = {e.path.name for e in cache_entries() if e.current}
    assert native in current and portable not in current


def test_prune_dry_run_removes_nothing(cache, real_build):
    before = sorted(str(p) for p in cache.rglob("*"))
    result = prune_cache(dry_run=True)
    assert result.dry_run and {e.path.name for e in result.builds} == {STALE, STALE_EXT}
    assert result.freed_bytes == 2200 and [e.path.name for e in result.kept] == [real_build.name]
    assert sorted(str(p) for p in cache.rglob("*")) == before


def test_prune_keeps_the_current_build_and_everything_not_a_build(cache, real_build, tmp_path):
    result = prune_cache()
    assert {e.path.name for e in result.builds} == {STALE, STALE_EXT}
    assert names(cache) == {real_build.name, "README", "m2-not-a-key", "m3-00000000000000aa"}
    assert (cache / real_build.name / "libnec_m2.so").read_bytes() == (real_build / "libnec_m2.so").read_bytes()
    assert (tmp_path / "outside" / "keep").is_dir()  # the link was not followed
    assert prune_cache().builds == ()


def test_prune_removes_old_temporaries_only_and_skips_a_build_being_compiled(cache, real_build):
    current = cache / real_build.name
    (current / "build-old" / "src").mkdir(parents=True)
    (current / "build-old" / "src" / "a.c").write_text("int x;")
    set_age(current / "build-old", 2 * HOUR)
    (current / "build-new").mkdir()  # a compile running now
    (current / "build-link").symlink_to(cache / STALE, target_is_directory=True)
    compiling = fake_build(cache, "m4-00000000000000bb")
    (compiling / "build-now").mkdir()
    result = prune_cache()
    assert [t.name for t in result.temporaries] == ["build-old"]
    assert names(current) == {"libnec_m2.so", "build-new", "build-link"}
    assert [e.path.name for e in result.busy] == [compiling.name] and compiling.is_dir()
    set_age(compiling, 2 * HOUR)  # the compile crashed an hour ago: the folder goes
    prune_cache()
    assert not compiling.exists()


def test_clear_removes_every_build_and_nothing_else(cache):
    result = clear_cache()
    assert len(result.builds) == 3 and result.kept == ()
    assert names(cache) == {"README", "m2-not-a-key", "m3-00000000000000aa"}
    assert cache_entries() == []


def test_a_failed_removal_is_one_input_error_after_trying_the_others(cache, monkeypatch):
    real_rmtree = shutil.rmtree

    def rmtree(path, *args, **kwargs):
        if Path(path).name == STALE:
            raise PermissionError(13, "Permission denied")
        real_rmtree(path, *args, **kwargs)

    monkeypatch.setattr(c_cache.shutil, "rmtree", rmtree)
    with pytest.raises(InputError, match=rf"could not remove 1 of 2 folders: .*{STALE}: Permission denied"):
        prune_cache()
    assert (cache / STALE).is_dir() and not (cache / STALE_EXT).exists()


def test_refuses_a_path_that_is_not_a_build_folder(cache):
    with pytest.raises(InputError, match="refusing to remove"):
        c_cache.remove([cache / "m2-not-a-key"], cache)
    with pytest.raises(InputError, match="refusing to remove"):
        c_cache.remove([cache / "m3-00000000000000aa"], cache)
    assert (cache / "m2-not-a-key").is_dir()


def test_missing_and_non_folder_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NEC_CACHE_DIR", str(tmp_path / "none"))
    assert cache_entries() == [] and prune_cache().builds == ()
    (tmp_path / "file").write_text("x")
    monkeypatch.setenv("NEC_CACHE_DIR", str(tmp_path / "file"))
    with pytest.raises(InputError, match="is not a folder"):
        cache_entries()
