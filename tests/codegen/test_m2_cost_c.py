"""The M = 2 per-point code of the C cost (point_terms_m2_block on blocks of M2_LANES points, 8 with AVX-512
and 4 else, the last block padded with weight-0 lanes; point_terms_m2 for value-only evaluations;
nec_objective.c) against the CasADi cost, and a point whose Grammian is not positive definite in a block and in
the last, padded one.

The blocks sum the Hessian part 2 W^T G^-1 W in the entries of E lane by lane: the same quantities
as the general per-point code up to rounding.  References: paper eq. 4.18, 5.10-5.15.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nec_casadi.backends.casadi_vm import NormalizedEpipolarCost
from tests.codegen.test_codegen import assert_costs_agree, random_problem

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="the C backend needs gcc")


@pytest.mark.parametrize("n", [3, 4, 23])  # one padded block; one block (4 lanes) or padded (8); a padded 7 or 3
@pytest.mark.parametrize("loss", ["trivial", "huber", "cauchy"])
def test_m2_blocks_match_casadi_cost(n, loss):
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost

    rng = np.random.default_rng(100 + n + len(loss))
    x, D, mask = random_problem(2, n, rng, drop=0.2)
    py = NormalizedEpipolarCost(x, D, mask, loss=loss, loss_scale=0.3)
    cc = CNormalizedEpipolarCost(x, D, mask, loss=loss, loss_scale=0.3)
    for _ in range(3):
        assert_costs_agree(py, cc, py.manifold.random_point(rng))


@pytest.mark.parametrize("bad", [0, 5, 9, 21])  # first block; second (4 lanes) or first (8); second; the last, padded
def test_m2_point_without_grammian_has_nan_term_only(bad):
    from nec_casadi.backends.generated_c import CNormalizedEpipolarCost

    rng = np.random.default_rng(7)
    x, D, mask = random_problem(2, 22, rng, drop=0.0)
    x[bad] = 0.0  # E x = 0: G = 0
    pt = NormalizedEpipolarCost(x, D, mask).manifold.random_point(rng)
    ev = CNormalizedEpipolarCost(x, D, mask).evaluate(pt)
    assert np.isnan(ev.terms[bad]) and np.isnan(ev.value)
    keep = np.arange(22) != bad
    ok = CNormalizedEpipolarCost(x[keep], D, mask[keep]).evaluate(pt)
    np.testing.assert_allclose(ev.terms[keep], ok.terms, rtol=1e-12, atol=0)


def test_m2_solver_is_clean_under_asan_and_ubsan(tmp_path):
    """The committed M = 2 code (blocks of 4 and the tail: 30 points) built with ASan and UBSan solves
    its sample input without a sanitizer report, and with and without an unseen observation."""
    from tests.codegen.test_codegen import build, run_solver
    from tests.codegen.test_reader import SANITIZE, sanitizers_supported
    from tests.conftest import REPO

    if not sanitizers_supported(tmp_path):
        pytest.skip("gcc has no AddressSanitizer / UBSan runtime here")
    for f in (REPO / "codegen" / "gen" / "m2").iterdir():
        shutil.copy(f, tmp_path / f.name)
    proc = build(tmp_path, SANITIZE)
    assert proc.returncode == 0, proc.stderr
    text = (tmp_path / "sample_input.txt").read_text()
    lines = text.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")) + 4  # header, 2 K, R p
    tok = lines[first].split()
    gap = "\n".join(lines[:first] + [" ".join(tok[:2] + ["-", "-"])] + lines[first + 1:]) + "\n"
    for inp in (text, gap):
        run = run_solver(tmp_path / "nec_solve", inp)
        assert "Sanitizer" not in run.stderr and "runtime error" not in run.stderr, run.stderr[-2000:]
        assert run.returncode == 0, run.stderr[-2000:]
