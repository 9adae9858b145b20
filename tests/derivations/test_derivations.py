"""`nec derive --check`: the SymPy derivations pass and the committed derivations/out/ is current.

The derivations run once per test session (``generate.sections`` is cached), so the
corruption tests reuse them.  References: derivations/generate.py.
"""

from __future__ import annotations

import json
import shutil

import pytest
from nec_casadi.derivations import generate
from nec_casadi.derivations.common import Check, Section

from nec_casadi.cli.main import main as nec


def test_nec_derive_check_passes(capsys):
    code = nec(["derive", "--check"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "output identical" in out.out


def test_checks_json_schema():
    checks = json.loads((generate.OUT / "checks.json").read_text())
    assert len(checks) >= 40
    for c in checks:
        assert set(c) == {"equation", "claim", "method", "status", "value"}
        assert c["method"] in ("symbolic", "symbolic+numeric")
        assert c["status"] == "verified"
    factor = [c["value"] for c in checks if isinstance(c["value"], dict) and "fn_vs_reprojection_factor" in c["value"]]
    assert factor and factor[0]["fn_vs_reprojection_factor"] == 4
    required = {"2.1", "4.1/4.2", "5.14", "4.15", "4.18", "5.2", "5.15", "Comment 1", "4.17"}
    assert required <= {c["equation"] for c in checks}


@pytest.mark.parametrize("name", generate.FILES)
def test_corrupted_committed_file_is_named(tmp_path, capsys, name):
    folder = tmp_path / "out"
    shutil.copytree(generate.OUT, folder)
    path = folder / name
    lines = path.read_text().splitlines()
    k = len(lines) // 2
    lines[k] = lines[k] + " corrupted"
    path.write_text("\n".join(lines) + "\n")
    code = nec(["derive", "--check", "--out", str(folder)])
    err = capsys.readouterr().err
    assert code == 1
    assert f"{name}: differs from the regenerated output at line {k + 1}" in err
    others = [f for f in generate.FILES if f != name]
    assert not any(f"{f}: differs" in err for f in others)


def test_missing_committed_file_is_named(tmp_path, capsys):
    folder = tmp_path / "out"
    shutil.copytree(generate.OUT, folder)
    (folder / "errata.md").unlink()
    assert nec(["derive", "--check", "--out", str(folder)]) == 1
    assert "errata.md: missing" in capsys.readouterr().err


def test_failed_check_fails_the_run(tmp_path, monkeypatch, capsys):
    bad = Section("fake", "Fake", "text", (Check("0.0", "a deliberately false claim", "symbolic", "failed"),))
    monkeypatch.setattr(generate, "sections", lambda: (bad,))
    assert generate.run(tmp_path / "o", False) == 1
    assert "FAILED: (0.0) a deliberately false claim" in capsys.readouterr().err
    assert json.loads((tmp_path / "o" / "checks.json").read_text())[0]["status"] == "failed"


def test_bad_out_is_one_line_error(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert nec(["derive", "--out", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0]
