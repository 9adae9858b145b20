"""The files and command options the README and docs/ name exist: nothing renamed or removed leaves a stale reference.

Every backticked name ending in .py, .c, .h, .md, .toml or .ipynb in README.md and docs/*.md must be a file git
tracks: a path with a slash must end a tracked path (``solvers/newton.py`` or ``nec_casadi/solvers/newton.py``),
a bare name must be the name of a tracked file.  Placeholders (an upper-case folder such as ``DIR/``) and
``a.c/.h`` pairs are read as meant.

Every measurement file ``docs/NAME.json`` they cite is tracked too (other ``.json`` names are mostly a command's
output in an example).  Every ``--option`` of a ``nec COMMAND ...`` the documents show (inline or in a code block) must be an option of
that command's parser.

References: none (documentation hygiene).
"""

from __future__ import annotations

import argparse
import functools
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from nec_casadi.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]
NAMED = re.compile(r"`([A-Za-z0-9_./-]+\.(?:py|c|h|md|toml|ipynb))`")


@functools.cache
def tracked_files() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return tuple(out.split())


def named_files(text: str) -> list[str]:
    """The file names a document names, placeholders and ``x.c/.h`` pairs expanded or left out."""
    names = []
    for raw in NAMED.findall(text):
        raw = raw.removeprefix("./")
        if re.match(r"^[A-Z]+/", raw):  # DIR/tracks.json: a folder the user chooses
            continue
        if raw.endswith(".c/.h"):
            names += [raw[:-5] + ".c", raw[:-5] + ".h"]
        else:
            names.append(raw)
    return names


def missing_references(text: str, tracked: list[str]) -> list[str]:
    basenames = {Path(t).name for t in tracked}
    missing = []
    for name in named_files(text):
        found = (any(t == name or t.endswith("/" + name) for t in tracked) if "/" in name else name in basenames)
        if not found:
            missing.append(name)
    return missing


def test_a_stale_reference_is_found():
    tracked = ["nec_casadi/solvers/newton.py", "README.md"]
    assert missing_references("`solvers/newton.py`, `newton.py`, `DIR/x.py`, `README.md`", tracked) == []
    assert missing_references("`newton.c/.h`", tracked) == ["newton.c", "newton.h"]
    assert missing_references("see `test_real_data.py` and `solvers/old.py`", tracked) == [
        "test_real_data.py", "solvers/old.py"]


@pytest.mark.parametrize("doc", ["README.md"] + sorted(p.name for p in (ROOT / "docs").glob("*.md")))
def test_every_file_a_document_names_exists(doc):
    path = ROOT / doc if doc == "README.md" else ROOT / "docs" / doc
    assert missing_references(path.read_text(), tracked_files()) == []


def command_options() -> dict[str, set[str]]:
    """Each nec command's option strings, from its parser."""
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return {name: {s for a in sp._actions for s in a.option_strings} for name, sp in sub.choices.items()}


def unknown_options(text: str, options: dict[str, set[str]]) -> list[str]:
    """``command --option`` for each option a shown ``nec command ...`` gives that the command lacks."""
    text = re.sub(r"\\\n\s*", " ", text)  # shell line continuations
    shown = re.findall(r"`(nec [^`]+)`", text)
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
        shown += [ln.strip() for ln in block.splitlines() if ln.strip().startswith("nec ")]
    bad = []
    for cmd in shown:
        tok = cmd.split()
        if len(tok) < 2 or tok[1] not in options:
            continue
        for opt in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", cmd.split(" #")[0]):
            if opt not in options[tok[1]]:
                bad.append(f"{tok[1]} {opt}")
    return bad


def test_an_unknown_option_is_found():
    options = {"solve": {"--json", "--out"}}
    assert unknown_options("`nec solve t.json --json` and\n```bash\nnec solve t.json --jsn  # x --y\n```",
                           options) == ["solve --jsn"]


@pytest.mark.parametrize("doc", ["README.md"] + sorted(p.name for p in (ROOT / "docs").glob("*.md")))
def test_every_option_a_document_shows_exists(doc):
    path = ROOT / doc if doc == "README.md" else ROOT / "docs" / doc
    assert unknown_options(path.read_text(), command_options()) == []


DOCS_JSON = re.compile(r"(?<![\w/])(docs/[A-Za-z0-9_.-]+\.json)")


@pytest.mark.parametrize("doc", ["README.md"] + sorted(p.name for p in (ROOT / "docs").glob("*.md")))
def test_every_measurement_file_a_document_cites_is_tracked(doc):
    path = ROOT / doc if doc == "README.md" else ROOT / "docs" / doc
    tracked = tracked_files()
    assert sorted({name for name in DOCS_JSON.findall(path.read_text()) if name not in tracked}) == []


def test_a_cited_measurement_file_is_found():
    assert DOCS_JSON.findall("see docs/bench_x.json (and out/docs/y.json)") == ["docs/bench_x.json"]
