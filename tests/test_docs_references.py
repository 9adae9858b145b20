"""The files the README and docs/ name exist: a module, test or script renamed or removed leaves no stale reference.

Every backticked name ending in .py, .c, .h, .md, .toml or .ipynb in README.md and docs/*.md must be a file git
tracks: a path with a slash must end a tracked path (``solvers/newton.py`` or ``nec_casadi/solvers/newton.py``),
a bare name must be the name of a tracked file.  Placeholders (an upper-case folder such as ``DIR/``) and
``a.c/.h`` pairs are read as meant.

References: none (documentation hygiene).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NAMED = re.compile(r"`([A-Za-z0-9_./-]+\.(?:py|c|h|md|toml|ipynb))`")


def tracked_files() -> list[str]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the tracked files are unknown")
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return out.split()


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
