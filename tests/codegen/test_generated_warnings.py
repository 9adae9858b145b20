"""The committed generated C compiles without a warning under its Makefile's -std=c99 -Wall, at every committed M.

An unused variable (nec_eigen.c) and the M = 2-only workspace helpers unused at other M (nec_objective.c)
were warnings until the sixteenth session; a user's build with -Werror would stop on them.  Objects only, -O1
(the unused-function and maybe-uninitialized analyses run from -O1).  References: codegen/templates.
"""

from __future__ import annotations

import shutil
import subprocess

import pytest
from nec_casadi.codegen.generate import LIBRARY_SOURCES

from tests.conftest import REPO

GEN = REPO / "codegen" / "gen"
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


@pytest.mark.parametrize("m", [2, 3, 4])
def test_generated_sources_compile_without_warnings(m, tmp_path):
    for src in (*LIBRARY_SOURCES, "nec_solve_main.c"):
        cmd = ["gcc", "-std=c99", "-Wall", "-O1", "-c", str(GEN / f"m{m}" / src), "-o",
               str(tmp_path / "o.o")]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr[:2000]
