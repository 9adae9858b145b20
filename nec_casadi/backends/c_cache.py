"""The compiled-library cache: list its builds, prune the ones this installation no longer loads, clear it.

Every build of nec_casadi.backends.c_build lives in one folder of :func:`c_build.cache_dir`:
``m{M}-{key}`` (the solver for M views, ``libnec_m{M}.so``) or ``ext-{key}`` (the CPython extension).
Nothing else removes them, so every upgrade, template edit, Python or numpy change leaves the old
ones behind.  A build is *current* when its folder is the one this installation would load now with
its flags (NEC_CFLAGS, else -O3 -march=native): the same key as :func:`c_build.library_key` /
:func:`c_build.extension_key`, computed without building (and the portable key when the
-march=native build has no library, as build_library's retry would use).

Safety: only folders whose names match the two build patterns, directly inside the cache folder, are
ever removed; symbolic links are never followed (a link named like a build is ignored); a build folder
with a temporary ``build-*`` folder younger than an hour is being compiled right now and is left alone.
A removed build that a running process has loaded stays valid for that process (Linux keeps the mapped
file until it is unmapped); its next process rebuilds it.

References: none of the paper (tooling); docs/codegen.md, "The build cache".
"""

from __future__ import annotations

import os
import re
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from nec_casadi.backends import c_build
from nec_casadi.errors import InputError

SOLVER_FOLDER = re.compile(r"m([0-9]{1,4})-[0-9a-f]{16}")
EXTENSION_FOLDER = re.compile(r"ext-[0-9a-f]{16}")
TEMPORARY_PREFIX = c_build.TEMPORARY_PREFIX  # the temporary folders of build_library / build_extension
TEMPORARY_MAX_AGE = 3600.0  # seconds: an older build-* folder is a crashed compile


@dataclass(frozen=True)
class CacheEntry:
    """One build folder: ``kind`` "solver" (``m`` views) or "extension" (``m`` None); ``size_bytes`` of
    its files; ``mtime`` the newest modification in it; ``last_used`` the later of mtime and the
    library's access time; ``current`` as in the module docstring; ``complete`` when the library file is
    there; ``temporaries`` its build-* folders, ``busy`` when one of them is younger than an hour;
    ``old_temporaries`` the others (crashed compiles) and ``old_bytes`` their size."""

    path: Path
    kind: str
    m: int | None
    size_bytes: int
    mtime: float
    last_used: float
    current: bool
    complete: bool
    temporaries: tuple[Path, ...] = ()
    busy: bool = False
    old_temporaries: tuple[Path, ...] = ()
    old_bytes: int = 0


@dataclass(frozen=True)
class CacheRemoval:
    """What prune_cache / clear_cache removed (or, ``dry_run``, would remove): whole ``builds``, stale
    ``temporaries`` inside kept builds, the bytes freed, the builds ``kept`` and the ``busy`` ones skipped."""

    folder: Path
    dry_run: bool
    builds: tuple[CacheEntry, ...]
    temporaries: tuple[Path, ...]
    freed_bytes: int
    kept: tuple[CacheEntry, ...]
    busy: tuple[CacheEntry, ...]


def cache_folder() -> Path:
    """The cache folder (c_build.cache_dir); InputError when it exists and is not a folder."""
    root = c_build.cache_dir()
    if root.exists() and not root.is_dir():
        raise InputError(f"the cache folder {root} is not a folder (check NEC_CACHE_DIR / XDG_CACHE_HOME)")
    return root


def folder_kind(name: str) -> tuple[str, int | None] | None:
    """("solver", M) or ("extension", None) for a build folder name, None for any other name."""
    solver = SOLVER_FOLDER.fullmatch(name)
    if solver:
        return "solver", int(solver.group(1))
    return ("extension", None) if EXTENSION_FOLDER.fullmatch(name) else None


def library_file(kind: str, m: int | None) -> str:
    """The library's file name inside a build folder (as build_library / build_extension write it)."""
    return c_build.library_file(m) if kind == "solver" else c_build.extension_file()


def current_name(root: Path, kind: str, m: int | None, flags: tuple[str, ...]) -> set[str]:
    """The folder names this installation loads for (kind, m) with ``flags``: the key's, plus the portable
    key's when the -march=native build has no library (build_library / build_extension retry portable)."""
    def name(fl: tuple[str, ...]) -> str:
        return f"m{m}-{c_build.library_key(m, fl)}" if kind == "solver" else f"ext-{c_build.extension_key(fl)}"

    native = name(flags)
    names = {native}
    if "-march=native" in flags and not (root / native / library_file(kind, m)).is_file():
        names.add(name(c_build.portable(flags)))
    return names


def tree_stats(path: Path) -> tuple[int, float]:
    """(bytes, newest mtime) of a folder and everything in it; symbolic links counted, never followed."""
    size, newest = 0, os.lstat(path).st_mtime
    for dirpath, dirnames, filenames in os.walk(path, followlinks=False):
        for n in dirnames + filenames:
            try:
                st = os.lstat(os.path.join(dirpath, n))
            except OSError:  # removed meanwhile (a compile finishing)
                continue
            size += st.st_size if n in filenames else 0
            newest = max(newest, st.st_mtime)
    return size, newest


def temporaries(path: Path) -> list[Path]:
    """The build-* folders (not links) directly inside a build folder."""
    return sorted(p for p in path.iterdir() if p.name.startswith(TEMPORARY_PREFIX)
                  and p.is_dir() and not p.is_symlink())


def temporary_stats(path: Path, now: float) -> tuple[bool, int]:
    """(fresh, bytes) of a build-* folder: fresh when it or anything in it changed within TEMPORARY_MAX_AGE
    (a compile running); (False, 0) when it is already gone."""
    try:
        size, newest = tree_stats(path)
    except OSError:
        return False, 0
    return now - newest < TEMPORARY_MAX_AGE, size


def cache_entries(now: float | None = None) -> list[CacheEntry]:
    """Every build folder in the cache folder, by kind, M and last use (newest first); [] when the
    folder does not exist.  InputError when it is not a folder or cannot be read."""
    root = cache_folder()
    if not root.exists():
        return []
    now = time.time() if now is None else now
    flags = c_build.cflags()
    try:
        found = [(p, folder_kind(p.name)) for p in root.iterdir()]
    except OSError as exc:
        raise InputError(f"cannot read the cache folder {root}: {exc.strerror or exc}") from None
    current: dict[tuple[str, int | None], set[str]] = {}
    entries = []
    for path, kind in found:
        if kind is None or path.is_symlink() or not path.is_dir():
            continue
        if kind not in current:
            current[kind] = current_name(root, *kind, flags)
        try:
            entries.append(describe(path, *kind, path.name in current[kind], now))
        except FileNotFoundError:
            continue  # removed meanwhile
        except OSError as exc:
            raise InputError(f"cannot read the build folder {path}: {exc.strerror or exc}") from None
    return sorted(entries, key=lambda e: (e.kind != "solver", e.m or 0, -e.last_used, e.path.name))


def describe(path: Path, kind: str, m: int | None, current: bool, now: float) -> CacheEntry:
    """The CacheEntry of one build folder."""
    size, mtime = tree_stats(path)
    lib = path / library_file(kind, m)
    complete = lib.is_file() and not lib.is_symlink()
    used = max(mtime, os.lstat(lib).st_atime) if complete else mtime
    temps = tuple(temporaries(path))
    stats = [temporary_stats(t, now) for t in temps]
    old = tuple(t for t, (fresh, _) in zip(temps, stats) if not fresh)
    return CacheEntry(path, kind, m, size, mtime, used, current, complete, temps,
                      any(fresh for fresh, _ in stats), old, sum(b for fresh, b in stats if not fresh))


def removable(path: Path, root: Path) -> bool:
    """True for a build folder directly in ``root`` or a build-* folder directly in one (not links)."""
    if path.is_symlink() or not path.is_dir():
        return False
    if path.parent == root:
        return folder_kind(path.name) is not None
    return (path.parent.parent == root and folder_kind(path.parent.name) is not None
            and not path.parent.is_symlink() and path.name.startswith(TEMPORARY_PREFIX))


def remove(paths: list[Path], root: Path) -> None:
    """Remove each folder (never through a link); InputError naming the first failure, after trying all."""
    paths = [p for p in paths if os.path.lexists(p)]  # one gone meanwhile (another prune) is not an error
    for p in paths:
        if not removable(p, root):
            raise InputError(f"refusing to remove {p}: not a build folder of {root}")
    failed = []
    for p in paths:
        try:
            shutil.rmtree(p)
        except FileNotFoundError:
            continue  # removed meanwhile
        except OSError as exc:
            failed.append(f"{p}: {exc.strerror or exc}")
    if failed:
        more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
        raise InputError(f"could not remove {len(failed)} of {len(paths)} folders: {failed[0]}{more}")


def prune_cache(dry_run: bool = False, now: float | None = None) -> CacheRemoval:
    """Remove every build that is not current and every build-* folder older than an hour inside the
    current ones; never a current build, never a busy one (a compile younger than an hour inside).
    ``dry_run``: remove nothing, report what would go.  InputError when a removal fails."""
    return removal(lambda e: not e.current, dry_run, now)


def clear_cache(dry_run: bool = False, now: float | None = None) -> CacheRemoval:
    """Remove every build (current ones too; busy ones are skipped).  InputError when a removal fails."""
    return removal(lambda e: True, dry_run, now)


def removal(stale: Callable[[CacheEntry], bool], dry_run: bool, now: float | None) -> CacheRemoval:
    """Remove the entries ``stale`` selects (but busy ones) and the old temporaries of the others
    (the busy ones' too: only their fresh build-* folder is a running compile)."""
    now = time.time() if now is None else now
    root = cache_folder()
    entries = cache_entries(now)
    busy = tuple(e for e in entries if stale(e) and e.busy)
    builds = tuple(e for e in entries if stale(e) and not e.busy)
    kept = tuple(e for e in entries if not stale(e))
    temps = tuple(t for e in kept + busy for t in e.old_temporaries)
    freed = sum(e.size_bytes for e in builds) + sum(e.old_bytes for e in kept + busy)
    if not dry_run:
        remove([e.path for e in builds] + list(temps), root)
    return CacheRemoval(root, dry_run, builds, temps, freed, kept, busy)
