"""``nec codegen --views M --out DIR``: write the standalone C solver for M views.

DIR gets the CasADi kernels, the C99 Riemannian Newton solver, its header, a
Makefile (``make`` builds ``libnec.a`` and ``nec_solve``) and
``sample_input.txt``; ``--make`` also runs make.  See docs/codegen.md.

References: paper eq. 4.18, 5.10, 5.15; Section 5.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import time

from nec_casadi.cli.arg_types import int_in
from nec_casadi.errors import InputError, SolverError

MAX_SAMPLE_POINTS = 100_000  # a sample file, not a data set


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--views", type=int, required=True, help="number of views M (2 or more)")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--make", action="store_true", help="also build with make (needs make and a C compiler)")
    p.add_argument("--sample-points", type=int_in(None, MAX_SAMPLE_POINTS), default=30,
                   help=f"points in sample_input.txt (1 to {MAX_SAMPLE_POINTS})")


def run(args) -> int:
    from nec_casadi.codegen.generate import generate
    from nec_casadi.report.output import check_output_dir

    check_output_dir(args.out)
    if args.sample_points < 1:
        raise InputError("--sample-points must be at least 1")
    res = generate(args.views, args.out, sample_points=args.sample_points)
    print(f"wrote {len(res.files)} files for M = {res.views} views to {res.out_dir} "
          f"in {res.seconds:.2f} s: {', '.join(res.files)}")
    if args.make:
        if not shutil.which("make"):
            raise SolverError("--make needs the make program on PATH")
        t0 = time.perf_counter()
        proc = subprocess.run(["make", "-C", str(res.out_dir)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise SolverError(f"make failed: {proc.stderr.strip()[-400:]}")
        print(f"built {res.out_dir}/libnec.a and {res.out_dir}/nec_solve in {time.perf_counter() - t0:.2f} s")
    return 0
