"""The nec_solve text reader (nec_solve_main.c) under -fsanitize=address,undefined.

Good and hostile inputs (issue 14: counts parsed as integers with range checks before
any cast, every number finite, too few points an input error), then a seeded fuzz of
mutated valid inputs: byte flips, truncation, huge numbers, NaN, negative counts.
Every run must end in a valid result (exit 0, a status line and m-1 motion lines of
finite numbers) or one error line on stderr (exit 2, nothing on stdout), with no
sanitizer report.  Skipped when the compiler has no ASan/UBSan runtime.
"""

from __future__ import annotations

import math
import shutil
import subprocess

import numpy as np
import pytest

from tests.codegen.test_codegen import bad_inputs, build, run_solver
from tests.conftest import REPO

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
GEN = REPO / "codegen" / "gen"
# float-cast-overflow: not part of gcc's "undefined"; it is what flagged the old header cast (1e300 -> int)
SANITIZE = ("-O1 -g -fsanitize=address,undefined,float-cast-overflow -fno-sanitize-recover=all "
            "-fno-omit-frame-pointer")
STATUSES = {"converged_decrement", "converged_step", "max_iterations", "trust_region_collapsed", "non_finite",
            "stalled_ill_conditioned"}
M = 3


def sanitizers_supported(tmp_path) -> bool:
    src = tmp_path / "probe.c"
    src.write_text("int main(void) { return 0; }\n")
    proc = subprocess.run(["gcc", *SANITIZE.split(), str(src), "-o", str(tmp_path / "probe")],
                          capture_output=True, text=True)
    return proc.returncode == 0 and subprocess.run([str(tmp_path / "probe")]).returncode == 0


@pytest.fixture(scope="module")
def asan_solver(tmp_path_factory):
    """The committed M = 3 code built with ASan and UBSan (skip when the compiler lacks them)."""
    d = tmp_path_factory.mktemp("asan_m3")
    if not sanitizers_supported(d):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    for f in (GEN / f"m{M}").iterdir():
        shutil.copy(f, d / f.name)
    proc = build(d, SANITIZE)
    assert proc.returncode == 0, proc.stderr
    return d / "nec_solve"


def good_input() -> str:
    return (GEN / f"m{M}" / "sample_input.txt").read_text()


def gap_input() -> str:
    """The sample with every third point unseen in view 2 ('- -'): the visible != NULL path."""
    body = body_lines(good_input())
    pts = body[2 * M:]
    for i in range(0, len(pts), 3):
        tok = pts[i].split()
        pts[i] = " ".join(tok[:2] + ["-", "-"] + tok[4:])
    return "\n".join(body[: 2 * M] + pts) + "\n"


def body_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def check_run(proc, what: str) -> str:
    """A valid result ('ok') or one clean error line ('error'); never a sanitizer report."""
    assert "Sanitizer" not in proc.stderr and "runtime error" not in proc.stderr, (what, proc.stderr[-2000:])
    assert proc.returncode in (0, 2), (what, proc.returncode, proc.stderr[-2000:])
    if proc.returncode == 2:
        err = proc.stderr.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("nec_solve: error:"), (what, proc.stderr)
        assert proc.stdout == "", what
        return "error"
    lines = proc.stdout.strip().splitlines()
    status, it, F = lines[0].split()
    assert status in STATUSES and int(it) >= 0 and (math.isfinite(float(F)) or status == "non_finite"), what
    rows = [[float(v) for v in ln.split()] for ln in lines[1:M]]
    assert len(rows) == M - 1 and all(len(r) == 12 for r in rows), what
    assert status == "non_finite" or np.all(np.isfinite(rows)), what
    return "ok"


def with_header(text: str, header: str) -> str:
    body = body_lines(text)
    return "\n".join([header] + body[1:]) + "\n"


def hostile_inputs(good: str):
    """(what, input, expected stderr fragment or None for a valid result)."""
    body = body_lines(good)
    head, pts = body[0], body[2 * M:]
    n = len(pts)
    yield "header 1e300 30", with_header(good, "1e300 30"), "m must be an integer"
    yield "header 3 1e300", with_header(good, "3 1e300"), "n must be an integer"
    yield "header n overflows long", with_header(good, "3 99999999999999999999999"), "n must be from 1"
    yield "header m overflows long", with_header(good, "-99999999999999999999999 3"), "m must be from 2"
    yield "negative m", with_header(good, f"-3 {n}"), "m must be from 2"
    yield "negative n", with_header(good, "3 -30"), "n must be from 1"
    yield "zero n", with_header(good, "3 0"), "n must be from 1"
    yield "n beyond the limit", with_header(good, "3 100000001"), "n must be from 1"
    yield "huge n, few lines", with_header(good, "3 100000000"), "unexpected end of input"
    yield "m missing", with_header(good, "3"), "n is missing"
    yield "three header entries", with_header(good, f"3 {n} 1"), "more than two entries"
    yield "hex header", with_header(good, f"0x3 {n}"), "m must be an integer"
    yield "float header", with_header(good, f"3 {n}.0"), "n must be an integer"
    yield "K entry overflows", good.replace(body[1], "1e400" + body[1][body[1].index(" "):], 1), "K of view 1"
    yield "K entry NaN", good.replace(body[1], "nan" + body[1][body[1].index(" "):], 1), "NaN"
    yield "K entry -inf", good.replace(body[1], "-inf" + body[1][body[1].index(" "):], 1), "NaN"
    yield "glued token", good.replace(pts[0], "1.5abc" + pts[0][pts[0].index(" "):], 1), "not a number"
    yield "number then '-'", good.replace(pts[0], "1.5- " + pts[0], 1), "not a number"
    yield "NUL byte", good.replace(pts[0], pts[0][:5] + "\0" + pts[0][5:], 1), "NUL byte"
    yield "huge pixel", good.replace(pts[0], "1e308" + pts[0][pts[0].index(" "):], 1), "beyond 1e50"
    yield "huge translation", good.replace(body[1 + M], " ".join(body[1 + M].split()[:9] + ["1e200"] * 3), 1), \
        "translation too large"
    yield "one point", "\n".join(["3 1"] + body[1:2 * M] + pts[:1]) + "\n", "too few points"
    yield "three points", "\n".join(["3 3"] + body[1:2 * M] + pts[:3]) + "\n", "too few points"
    yield "one view seen per point", "\n".join([f"3 {n}"] + body[1:2 * M] + [
        " ".join(p.split()[:2] + ["-"] * 4) for p in pts]) + "\n", "no point is seen in two"
    yield "each point in two views, 5 < 11 constraints", "\n".join(["3 5"] + body[1:2 * M] + [
        " ".join(p.split()[:4] + ["-", "-"]) for p in pts[:5]]) + "\n", "too few points"
    yield "a very long line", good.replace(pts[0], pts[0] + " 1" * 100000, 1), "expected 6 numbers"
    yield "only comments", "# nothing\n\n# at all\n", "unexpected end of input"
    yield "CRLF line ends", good.replace("\n", "\r\n"), None
    yield "commas and comments", good.replace(pts[1], "# a comment\n" + pts[1], 1).replace(" ", ", "), None
    yield "the sample", good, None
    yield "the sample with gaps", gap_input(), None
    assert head.split() == ["3", str(n)]


def test_reader_good_and_hostile_inputs(asan_solver):
    good = good_input()
    cases = [*hostile_inputs(good), *((what, text, "") for what, text in bad_inputs(good))]
    for what, text, expect in cases:
        proc = run_solver(asan_solver, text)
        outcome = check_run(proc, what)
        if expect is None:
            assert outcome == "ok", (what, proc.stderr)
        else:
            assert outcome == "error" and expect in proc.stderr, (what, proc.stderr)


def mutate(text: str, rng: np.random.Generator) -> str:
    """One random mutation of a valid input."""
    kind = int(rng.integers(7))
    data = bytearray(text.encode())
    if kind == 0:  # byte flips
        for _ in range(int(rng.integers(1, 4))):
            data[int(rng.integers(len(data)))] = int(rng.integers(256))
        return data.decode("latin-1")
    if kind == 1:  # truncation
        return text[: int(rng.integers(len(text)))]
    tokens = text.split(" ")
    i = int(rng.integers(len(tokens)))
    if kind == 2:  # a huge or tiny number
        tokens[i] = str(rng.choice(["1e308", "-1e308", "1e-320", "9" * 400, "1e400", "2147483648", "4e9"]))
    elif kind == 3:  # NaN / inf
        tokens[i] = str(rng.choice(["nan", "NaN", "inf", "-inf", "infinity", "nan(0x1)"]))
    elif kind == 4:  # negative or odd counts
        lines = text.split("\n")
        lines[1] = f"{int(rng.choice([3, -3, 0, 2, 4]))} {int(rng.choice([-1, 0, 1, 2, 5, -2147483648, 30]))}"
        return "\n".join(lines)
    elif kind == 5:  # missing-view tokens
        tokens[i] = str(rng.choice(["-", "- -", "--", "-0", "-e5"]))
    else:  # a line dropped or repeated
        lines = text.split("\n")
        j = int(rng.integers(1, len(lines)))
        lines.insert(j, lines[j]) if rng.random() < 0.5 else lines.pop(j)
        return "\n".join(lines)
    return " ".join(tokens)


def test_reader_fuzz(asan_solver):
    """300 seeded mutations of the sample input, half of them with gaps ('- -'): a valid result
    or one error line, never a crash or a sanitizer report."""
    rng = np.random.default_rng(2026)
    bases = [good_input(), gap_input()]
    outcomes = {"ok": 0, "error": 0}
    for case in range(300):
        text = mutate(bases[case % 2], rng)
        proc = subprocess.run([str(asan_solver)], input=text.encode("latin-1"), capture_output=True, timeout=60)
        proc = subprocess.CompletedProcess(proc.args, proc.returncode, proc.stdout.decode("latin-1"),
                                           proc.stderr.decode("latin-1"))
        outcomes[check_run(proc, f"fuzz case {case}: {text[:200]!r}")] += 1
    assert outcomes["ok"] > 20 and outcomes["error"] > 100, outcomes
