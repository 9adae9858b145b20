"""``nec cache [list|prune|clear]``: the compiled-library cache (as ``pip cache``).

``list`` (the default): the cache folder, one line per build (current or not, kind, size, last use,
folder) and the totals.  ``prune [--dry-run]``: remove every build this installation no longer loads
and the crashed compiles (build-* folders older than an hour) inside the current ones.
``clear --yes``: remove every build.  Bad input (unknown action, an option of another action, a cache
path that is not a folder, a removal that fails) is one line and exit 2 (cli.main).

References: nec_casadi.backends.c_cache (what is current, what is removed); docs/codegen.md,
"The build cache".
"""

from __future__ import annotations

import argparse
import time

from nec_casadi.backends.c_cache import (
    CacheEntry,
    CacheRemoval,
    cache_entries,
    cache_folder,
    clear_cache,
    prune_cache,
)
from nec_casadi.errors import InputError
from nec_casadi.report.output import json_text

ACTIONS = ("list", "prune", "clear")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("action", nargs="?", default="list", metavar="ACTION",
                   help="list (default): the builds; prune: remove the builds that are not current; "
                   "clear: remove every build")
    p.add_argument("--dry-run", action="store_true", help="prune / clear: list what would be removed, remove nothing")
    p.add_argument("--yes", action="store_true", help="clear: confirm removing every build, current ones too")
    p.add_argument("--json", action="store_true", help="list: print one JSON object on stdout")


def run(args: argparse.Namespace) -> int:
    check_options(args)
    if args.action == "list":
        entries = cache_entries()
        if args.json:
            print(json_text(listing_json(entries), indent=2))
        else:
            print_listing(entries)
        return 0
    if args.action == "clear" and not (args.yes or args.dry_run):
        raise InputError("clear removes every build, current ones too: add --yes (or --dry-run to see them)")
    result = (prune_cache if args.action == "prune" else clear_cache)(dry_run=args.dry_run)
    print_removal(result)
    return 0


def check_options(args: argparse.Namespace) -> None:
    """InputError for an unknown action or an option that belongs to another action."""
    if args.action not in ACTIONS:
        raise InputError(f"unknown action {args.action!r} (choose {', '.join(ACTIONS)})")
    if args.dry_run and args.action == "list":
        raise InputError("--dry-run is for prune and clear")
    if args.yes and args.action != "clear":
        raise InputError("--yes is for clear")
    if args.json and args.action != "list":
        raise InputError("--json is for list")


def size_text(n: int) -> str:
    """Bytes as B / kB / MB / GB (powers of 1000, as du --si), one decimal."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def entry_text(e: CacheEntry) -> str:
    """One build on one line: current or not, kind, size, last use, folder name, notes."""
    kind = f"solver m={e.m}" if e.kind == "solver" else "extension"
    used = time.strftime("%Y-%m-%d %H:%M", time.localtime(e.last_used))
    notes = ("" if e.complete else "  (no library: failed or unfinished build)") + (
        "  (compiling now)" if e.busy else "")
    return f"{'current' if e.current else 'stale':8} {kind:13} {size_text(e.size_bytes):>9}  {used}  {e.path.name}{notes}"


def total_text(entries: list[CacheEntry] | tuple[CacheEntry, ...]) -> str:
    """'N builds (X MB)'."""
    return f"{len(entries)} build{'' if len(entries) == 1 else 's'} ({size_text(sum(e.size_bytes for e in entries))})"


def print_listing(entries: list[CacheEntry]) -> None:
    root = cache_folder()
    print(f"cache folder {root}" + ("" if root.exists() else " (does not exist: nothing built yet)"))
    for e in entries:
        print(entry_text(e))
    current = [e for e in entries if e.current]
    stale = [e for e in entries if not e.current]
    hint = "; `nec cache prune` removes them" if stale else ""
    print(f"total {total_text(entries)}: current {total_text(current)}, stale {total_text(stale)}{hint}")


def listing_json(entries: list[CacheEntry]) -> dict:
    return {
        "folder": str(cache_folder()),
        "builds": [{"folder": e.path.name, "kind": e.kind, "views": e.m, "size_bytes": e.size_bytes,
                    "mtime": e.mtime, "last_used": e.last_used, "current": e.current, "complete": e.complete,
                    "busy": e.busy} for e in entries],
        "size_bytes": sum(e.size_bytes for e in entries),
    }


def print_removal(r: CacheRemoval) -> None:
    verb = "would remove" if r.dry_run else "removed"
    print(f"cache folder {r.folder}")
    if r.dry_run:
        for e in r.builds:
            print(f"{verb} {entry_text(e)}")
        for t in r.temporaries:
            print(f"{verb} temporary {t.parent.name}/{t.name}")
    for e in r.busy:
        print(f"skipped (compiling now: a build-* folder younger than an hour) {e.path.name}")
    temps = f" and {len(r.temporaries)} old temporary folder{'' if len(r.temporaries) == 1 else 's'}" \
        if r.temporaries else ""
    print(f"{verb} {len(r.builds)} build{'' if len(r.builds) == 1 else 's'}{temps} ({size_text(r.freed_bytes)}); "
          f"kept {total_text(r.kept)}")
