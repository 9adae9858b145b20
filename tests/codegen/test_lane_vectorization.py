"""The two-view lane loops vectorize without AVX-512 (AVX2, and SSE2: the portable -O3 build).

The lane loops of nec_measured_lanes2.c (the passes of (4.16) over 8 points) and of lanes_hessian2
(nec_corrected_lanes2.h, the points' KKT Hessians) select with ``a ? b : c`` where an arm may trap.  gcc
if-converts such a loop, and so vectorizes it, only where the target masks (AVX-512) or where the unit is
compiled without trapping math (NEC_LANE_MATH_BEGIN of nec_internal.h).  Without it these loops stayed scalar:
the two-view corrected solve took 38 us with AVX2 against 28 us with it (benchmarks/bench_isa_builds.py).
gcc's own report (-fopt-info-vec-missed) is the check: no lane loop of those files is left with "control flow
in loop".  gcc only, x86-64 only (the flags name its vector extensions).

References: paper eq. 4.16 (the passes), 5.10-5.15 (the Hessian).
"""

from __future__ import annotations

import platform
import re
import shutil
import subprocess

import pytest

from tests.conftest import REPO

GEN = REPO / "codegen" / "gen" / "m2"
LANE_FILES = ("nec_measured_lanes2.c", "nec_corrected_lanes2.h")
TARGETS = {"avx2": ("-mavx2", "-mfma"), "sse2": ()}


def gcc_version() -> str | None:
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    out = subprocess.run([gcc, "--version"], capture_output=True, text=True, check=False).stdout
    return out if "Free Software Foundation" in out else None  # not clang behind the name


pytestmark = [
    pytest.mark.skipif(gcc_version() is None, reason="needs gcc (the report is gcc's -fopt-info)"),
    pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86-64 vector flags"),
]


def lane_loops(name: str) -> set[int]:
    """The lines of the loops over the lanes (``for (p = 0; p < P ...``) between NEC_LANE_MATH_BEGIN and _END of
    a generated file; not the loop that gathers the lanes' inputs by index (``p < count && ok[p] ? p : -1``, no
    vector load: scalar on SSE2 and cheap)."""
    lines = (GEN / name).read_text().splitlines()
    out, inside = set(), False
    for k, line in enumerate(lines, 1):
        inside = (inside or "NEC_LANE_MATH_BEGIN" in line) and "NEC_LANE_MATH_END" not in line
        if inside and re.search(r"for \(p = 0; p < (P|NEC_MEASURED_LANES); \+\+p\)", line) \
                and "padding" not in line:
            out.add(k)
    return out


def missed_lane_loops(source: str, flags: tuple[str, ...], tmp_path, folder=GEN) -> list[str]:
    """gcc's "not vectorized: control flow in loop" reports of the lane loops, compiling ``source`` of
    ``folder`` (the lane loops' lines: those of codegen/gen/m2)."""
    cmd = ["gcc", "-std=c99", "-O3", *flags, "-fPIC", "-c", source, "-o", str(tmp_path / "o.o"),
           "-fopt-info-vec-missed"]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=folder)
    loops = {name: lane_loops(name) for name in LANE_FILES}
    missed = set()
    for line in out.stderr.splitlines():
        hit = re.search(r"(nec_\w+\.[ch]):(\d+):\d+: missed: not vectorized: control flow in loop", line)
        if hit and hit.group(1) in loops and int(hit.group(2)) in loops[hit.group(1)]:
            missed.add(line)
    return sorted(missed)


def test_the_lane_loops_are_found():
    assert len(lane_loops("nec_measured_lanes2.c")) >= 3  # lanes_check, pass_lanes2, the gather of the result
    assert len(lane_loops("nec_corrected_lanes2.h")) >= 4  # the LDL^T, B' and Z, the Hessian, s


@pytest.mark.parametrize("target", sorted(TARGETS))
@pytest.mark.parametrize("source", ["nec_measured_lanes2.c", "nec_corrected.c"])
def test_lane_loops_vectorize(source, target, tmp_path):
    missed = missed_lane_loops(source, TARGETS[target], tmp_path)
    assert missed == [], "\n".join(missed)


def test_the_check_sees_a_scalar_lane_loop(tmp_path):
    """The same report with NEC_LANE_MATH_BEGIN and _END emptied: lane loops are scalar again (so the test can
    fail).  The macros are redefined on one line each, so the files' line numbers stay."""
    copy = tmp_path / "src"
    copy.mkdir()
    for f in GEN.iterdir():
        if f.suffix in (".c", ".h"):
            shutil.copy(f, copy / f.name)
    header = copy / "nec_internal.h"
    text, count = re.subn(r"#define NEC_LANE_MATH_BEGIN \\\n.*\n", "#define NEC_LANE_MATH_BEGIN\n\n",
                          header.read_text())
    assert count == 1
    text, count = re.subn(r'#define NEC_LANE_MATH_END _Pragma\("GCC pop_options"\)', "#define NEC_LANE_MATH_END",
                          text)
    assert count == 1
    header.write_text(text)
    for source in ("nec_measured_lanes2.c", "nec_corrected.c"):
        assert missed_lane_loops(source, TARGETS["avx2"], tmp_path, copy), source
