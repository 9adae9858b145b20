"""``nec bench``: our estimators against OpenCV, PoseLib and pycolmap on the same data.

``--quick`` (m2_n100_1px and m4_n50_1px, 3 trials, 3 repeats) is the CI run;
without it the full documented run (docs/benchmarks.md).  A method whose
dependency is missing is reported with status "unavailable" and the reason.

References: paper Table 6.1, Section 6.1; issue 8.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nec_casadi.cli.arg_types import int_in
from nec_casadi.errors import InputError
from nec_casadi.optional import MissingDependencyError, require
from nec_casadi.report.output import write_json_atomic

MAX_TRIALS = 10_000  # bounds no benchmark needs (the documented run: 10 trials, 3 repeats)
MAX_REPEATS = 1_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="the CI set: m2_n100_1px and m4_n50_1px")
    p.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    p.add_argument("--out", help="also write the JSON document to this file")
    p.add_argument("--trials", type=int_in(None, MAX_TRIALS),
                   help=f"trials per simulated case, 1 to {MAX_TRIALS} (default 3 quick, 10 full)")
    p.add_argument("--repeats", type=int_in(None, MAX_REPEATS),
                   help=f"timed repeats per trial, 1 to {MAX_REPEATS} (default 3)")
    p.add_argument("--cases", help="comma-separated case names to keep, e.g. m2_n100_1px,house_m3")
    p.add_argument("--methods", help="comma-separated method names to run (default all)")
    p.add_argument("--plots", help="folder to write time-vs-n and time-vs-m plots into")


def _select(items, text, key, what):
    if not text:
        return list(items)
    want = [s.strip() for s in text.split(",") if s.strip()]
    known = {key(i): i for i in items}
    bad = [w for w in want if w not in known]
    if bad:
        raise InputError(f"unknown {what} {', '.join(bad)} (known: {', '.join(known)})")
    return [known[w] for w in want]


def run(args: argparse.Namespace) -> int:
    from nec_casadi.studies.bench import METHODS, full_cases, quick_cases, run_benchmark
    from nec_casadi.studies.bench.cases import BenchCase, cases_by_name

    if args.plots:  # optional dependencies first, before any trial
        require("matplotlib", "plots", "nec bench --plots")
    if args.out and not Path(args.out).resolve().parent.is_dir():
        raise InputError(f"--out {args.out}: folder {Path(args.out).resolve().parent} does not exist")
    if args.trials is not None and args.trials < 1:
        raise InputError("--trials must be at least 1")
    if args.repeats is not None and args.repeats < 1:
        raise InputError("--repeats must be at least 1")
    from nec_casadi.report.output import check_output_file, json_text

    check_output_file(args.out)  # writable, not a folder, not under /proc (issue 14)
    cases = quick_cases() if args.quick else full_cases(args.trials or 10)
    if args.quick and args.trials:
        cases = [BenchCase(c.name, c.m, c.n, c.noise_px, c.motions, args.trials, c.kind) for c in cases]
    if args.cases:
        pool = cases_by_name(args.trials or 10)
        cases = _select(pool.values(), args.cases, lambda c: c.name, "case")
    methods = _select(METHODS, args.methods, lambda m: m.name, "method")
    if args.methods:  # asked for by name: a missing peer is an error, not an 'unavailable' row
        for m in methods:
            if (why := m.unavailable()) is not None:
                raise MissingDependencyError(f"--methods {m.name}: {why}")
    log = None if args.json else (lambda s: print(s, file=sys.stderr, flush=True))
    doc = run_benchmark(cases, methods, repeats=args.repeats or 3, log=log)
    if args.out:
        try:
            write_json_atomic(args.out, doc)
        except OSError as exc:
            raise InputError(f"cannot write {args.out}: {exc.strerror}") from None
    if args.plots:
        from nec_casadi.studies.bench.plots import write_plots

        for path in write_plots(doc, args.plots):
            print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json_text(doc, indent=1))
    else:
        from nec_casadi.studies.bench.table import markdown_table

        print(markdown_table(doc))
    return 0
