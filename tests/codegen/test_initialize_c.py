"""The linear initialization in the generated C (nec_initialize.c) against the Python one.

``initialize_c`` equals ``linear_initialization`` (rotations and translations, the sign of each
translation included) to 1e-9 on seeded scenes: m = 2, 3, 4, 6, 10; n = 8, 9, 20, 100, 1000;
noise 0, 0.3, 1, 3 px; generic, rectilinear and small-baseline motions (measured: at most about
2e-12, noise-free included; 1e-9 leaves room for the conditioning of the 8-point problem at n = 8).
Every error condition of the Python (7 tracks, NaN, identical points, rank below 8, pure rotation)
makes the C defer (a positive code), and ``initial_motion(backend="c")`` then raises the Python's
error, word for word.  The new C runs clean under ASan/UBSan (a small driver on the committed
M = 3 code).
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from nec_casadi.backends.generated_initialization import (
    FALLBACK_CODES,
    initialize_c,
    initialize_code,
)
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.errors import NecError
from nec_casadi.solvers.estimate import initial_motion
from nec_casadi.solvers.initialization import linear_initialization
from nec_casadi.studies.bench.cases import GENERIC, RECTILINEAR
from tests.codegen.test_reader import SANITIZE, sanitizers_supported
from tests.conftest import REPO

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
TOL = 1e-9


def spec(m: int, n: int, noise: float, seed: int, **kw) -> SceneSpec:
    return SceneSpec(motions=GENERIC[m], points=n, noise_px=noise, seed=seed, rotation_deg=20.0 if m <= 4 else 6.0,
                     **kw)


# 44 seeded scenes: every m with every n (noise cycling through 0, 0.3, 1, 3 px), the noise levels
# at m = 3, n = 100, then rectilinear and small-baseline (T/R ratio 0.01) motions
CASES = [spec(m, n, (0.0, 0.3, 1.0, 3.0)[(i + k) % 4], seed=10 * m + k + 1)
         for i, m in enumerate((2, 3, 4, 6, 10)) for k, n in enumerate((9, 20, 100, 1000))]
CASES += [spec(m, 8, 1.0, seed=s) for m in (2, 3, 4) for s in (1, 2)]
CASES += [spec(3, 100, noise, seed=5) for noise in (0.0, 0.3, 1.0, 3.0)]
CASES += [SceneSpec(motions=RECTILINEAR[m], points=n, noise_px=noise, seed=m + n)
          for m in (3, 4) for n, noise in ((20, 0.0), (100, 1.0), (1000, 0.3))]
CASES += [SceneSpec(motions=GENERIC[m], points=100, noise_px=noise, tr_ratio=0.01, seed=7)
          for m in (2, 3, 4) for noise in (0.0, 0.3)]
CASES += [spec(4, 1000, 0.0, seed=1), spec(10, 8, 3.0, seed=1)]


def max_difference(a, b) -> float:
    return max(float(np.abs(a.rotations - b.rotations).max()), float(np.abs(a.translations - b.translations).max()))


@pytest.mark.parametrize("case", CASES, ids=lambda s: f"{s.motions}_n{s.points}_{s.noise_px:g}px_tr{s.tr_ratio:g}")
def test_c_initialization_equals_python(case):
    x = simulate(case).calibrated()
    py = linear_initialization(x)
    code, c = initialize_code(x)
    assert code == 0, FALLBACK_CODES[code]
    assert max_difference(c, py) < TOL  # the same decomposition: signs of the translations included
    assert np.abs(c.rotations @ np.swapaxes(c.rotations, 1, 2) - np.eye(3)).max() < 1e-12
    assert abs(np.linalg.norm(c.translations) - 1.0) < 1e-14
    np.testing.assert_array_equal(initial_motion(x, np.ones(x.shape[:2], bool), backend="c").rotations, c.rotations)


def test_enough_cases():
    assert len(CASES) >= 40
    assert {s.points for s in CASES} >= {8, 9, 20, 100, 1000}
    assert {s.noise_px for s in CASES} == {0.0, 0.3, 1.0, 3.0}


@pytest.mark.parametrize("case", [spec(6, 8, 1.0, seed=0), spec(4, 9, 1.0, seed=40)], ids=["m6_n8", "m4_n9"])
def test_a_tie_of_the_depth_counts_defers_to_the_python(case):
    """Few tracks: a pair where two candidates have the most points in front (measured: 8 and 8 of
    8 at m = 6; 4 and 4 of 9 at m = 4, where the Python takes the first, an order set by LAPACK's
    signs); the C defers (ambiguous) and initial_motion(backend="c") is the Python's motion."""
    x = simulate(case).calibrated()
    code, c = initialize_code(x)
    assert FALLBACK_CODES[code] == "ambiguous" and c is None
    got = initial_motion(x, np.ones(x.shape[:2], bool), backend="c")
    want = linear_initialization(x)
    np.testing.assert_array_equal(got.rotations, want.rotations)
    np.testing.assert_array_equal(got.translations, want.translations)


def _errors():
    """(name, x, the expected NEC_INIT code name) of each error case of the Python."""
    good = simulate(spec(3, 30, 1.0, seed=3)).calibrated()
    nan = good.copy()
    nan[4, 1, 0] = np.nan
    same = np.repeat(good[:1], 30, axis=0)
    dup = np.concatenate([good[:6], good[:1], good[:1]])  # 8 tracks, 7 distinct: rank 7
    planar = _planar_tracks()
    rotation = simulate(spec(3, 50, 0.0, seed=4, tr_ratio=1e-9)).calibrated()
    return [("7 tracks", good[:7], "few_points"), ("NaN", nan, "non_finite"), ("identical", same, "identical"),
            ("duplicated", dup, "rank"), ("planar", planar, "rank"), ("pure rotation", rotation, "baseline")]


def _planar_tracks() -> np.ndarray:
    """Noise-free points of one plane seen by 3 views (a homography: the design has rank below 8)."""
    rng = np.random.default_rng(11)
    X = np.stack([rng.uniform(-50, 50, 40), rng.uniform(-50, 50, 40), np.full(40, 200.0)], 1)
    motion = simulate(spec(3, 10, 0.0, seed=0)).truth
    q, views = X, [X]
    for R, p in zip(motion.rotations, motion.translations):
        q = q @ R.T + p
        views.append(q)
    return np.stack([v / v[:, 2:3] for v in views], axis=1)


@pytest.mark.parametrize("name,x,code", _errors(), ids=lambda v: v if isinstance(v, str) else "")
def test_every_error_defers_and_raises_the_python_error(name, x, code):
    got_code, motion = initialize_code(x)
    assert FALLBACK_CODES.get(got_code) == code and motion is None
    assert initialize_c(x) is None
    visible = np.ones(x.shape[:2], bool)
    with pytest.raises(NecError) as py:  # InputError or DegenerateGeometryError
        initial_motion(x, visible, backend="python")
    with pytest.raises(type(py.value)) as c:
        initial_motion(x, visible, backend="c")
    assert str(c.value) == str(py.value) and "\n" not in str(c.value)


def test_gaps_stay_python():
    tr = simulate(spec(3, 40, 1.0, seed=2))
    x, visible = tr.calibrated(), np.ones((40, 3), bool)
    visible[::5, 2] = False
    x = np.where(visible[..., None], x, np.nan)
    want = initial_motion(x, visible, backend="python")
    got = initial_motion(x, visible, backend="c")
    np.testing.assert_array_equal(got.rotations, want.rotations)


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "nec_solver.h"
/* reads n, then x (n 3M doubles); runs nec_initialize on it and on four bad inputs made from it */
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb");
    double nd, *x, *bad, R[9 * (NEC_M - 1)], P[3 * (NEC_M - 1)];
    int n, i, rc;
    if (!f || fread(&nd, 8, 1, f) != 1) return 3;
    n = (int)nd;
    x = malloc(sizeof(double) * 3 * NEC_M * n);
    bad = malloc(sizeof(double) * 3 * NEC_M * n);
    if (fread(x, 8, 3 * NEC_M * n, f) != (size_t)(3 * NEC_M * n)) return 3;
    fclose(f);
    rc = nec_initialize(n, x, R, P);
    printf("%d", rc);
    for (i = 0; i < 9 * (NEC_M - 1); ++i) printf(" %.17g", R[i]);
    for (i = 0; i < 3 * (NEC_M - 1); ++i) printf(" %.17g", P[i]);
    printf("\n%d", nec_initialize(7, x, R, P));
    for (i = 0; i < 3 * NEC_M * n; ++i) bad[i] = x[i];
    bad[5] = 0.0 / 0.0;
    printf(" %d", nec_initialize(n, bad, R, P));
    for (i = 0; i < 3 * NEC_M * n; ++i) bad[i] = x[i % (3 * NEC_M)];
    printf(" %d", nec_initialize(n, bad, R, P));
    for (i = 0; i < 3 * NEC_M * n; ++i) bad[i] = x[i % (3 * NEC_M * 7)];
    printf(" %d\n", nec_initialize(n, bad, R, P));
    free(x); free(bad);
    return 0;
}
"""


def test_initialize_c_sanitizers_clean(tmp_path):
    """The committed M = 3 nec_initialize.c with ASan/UBSan: the motion of a 1000-track scene (several QR chunks)
    equals the Python's, and 7 tracks, NaN, identical tracks and 7 distinct tracks give their codes."""
    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    for f in (REPO / "codegen" / "gen" / "m3").iterdir():
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "driver.c").write_text(DRIVER)
    # the two sources nec_initialize needs (nec_linalg.c: its norm and 3x3 helpers), not the whole library
    cmd = ["gcc", *SANITIZE.split(), "-std=c99", "-Wall", f"-I{tmp_path}",
           *(str(tmp_path / f) for f in ("driver.c", "nec_initialize.c", "nec_linalg.c")), "-lm",
           "-o", str(tmp_path / "driver")]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    x = simulate(spec(3, 1000, 1.0, seed=6)).calibrated()
    (tmp_path / "x.bin").write_bytes(np.concatenate([[1000.0], x.ravel()]).astype("<f8").tobytes())
    proc = subprocess.run([str(tmp_path / "driver"), str(tmp_path / "x.bin")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    first, second = proc.stdout.split("\n")[:2]
    vals = first.split()
    assert vals[0] == "0"
    numbers = np.array([float(v) for v in vals[1:]])
    py = linear_initialization(x)
    assert np.abs(numbers[:18] - py.rotations.ravel()).max() < TOL
    assert np.abs(numbers[18:] - py.translations.ravel()).max() < TOL
    codes = {v: k for k, v in FALLBACK_CODES.items()}
    assert second.split() == [str(codes[c]) for c in ("few_points", "non_finite", "identical", "rank")]
