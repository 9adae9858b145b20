"""``nec reproduce FIGURE``: regenerate the paper's Figures 6.2, 6.3 and 6.4.

Writes ``DIR/figX_Y.png``, ``DIR/figX_Y_trials.csv`` (one row per trial and
method) and ``DIR/figX_Y_summary.json``; ``--json`` also prints the summary.

References: paper Section 6, Figures 6.2-6.4, Table 6.1.
"""

from __future__ import annotations

import argparse
import sys

from nec_casadi.cli.arg_types import int_in, seed
from nec_casadi.errors import InputError
from nec_casadi.optional import require
from nec_casadi.studies.reproduce import FIGURES, figure_module, reproduce_figure
from nec_casadi.studies.reproduce.executors import default_jobs

MAX_TRIALS = 100_000  # 200 times the paper's 500: a bound, so that a typo does not exhaust memory


def _noise_list(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))  # an empty item ("1,,2") is a ValueError too
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad noise list {text!r} (use e.g. 0.5,1,2)") from None
    if not vals or any(not (v >= 0) for v in vals):
        raise argparse.ArgumentTypeError(f"bad noise list {text!r}: non-negative numbers needed")
    return vals


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("figure", choices=list(FIGURES), help="which figure to reproduce")
    p.add_argument("--trials", type=int_in(None, MAX_TRIALS), default=None,
                   help=f"trials per setting, 1 to {MAX_TRIALS} (default: the paper's, 500 for fig6.2, "
                   "100 otherwise)")
    p.add_argument("--seed", type=seed, default=0, help="base seed, a non-negative integer (default 0)")
    p.add_argument("--out", default=None, help="output directory (default ./reproduce-FIGURE)")
    p.add_argument("--jobs", type=int, default=None,
                   help=f"worker processes (default: all cores, here {default_jobs()})")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the trials on a Dask distributed scheduler (e.g. tcp://host:8786)")
    p.add_argument("--json", action="store_true", help="print the JSON summary on stdout")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--no-plot", action="store_true", help="skip the PNG")
    p.add_argument("--noise", type=_noise_list, default=None,
                   help="fig6.2: noise stds in px (default 0.5,1,2,3,4,5); others: one value (3)")
    p.add_argument("--rectilinear", default="XX-XX",
                   help="fig6.4: the rectilinear motion (XX-XX, YY-YY or ZZ-ZZ; default XX-XX)")
    p.add_argument("--generic", default="XX-YY", help="fig6.4: the generic motion (default XX-YY)")
    p.add_argument("--no-constrained", action="store_true",
                   help="fig6.2: leave out the constrained optimum (Ipopt) curve")


def _options(args) -> dict:
    opts: dict = {}
    if args.figure == "fig6.2":
        if args.noise:
            opts["noise_px"] = args.noise
        if args.no_constrained:
            from nec_casadi.studies.reproduce.figure_6_2 import default_methods

            opts["methods"] = default_methods(constrained=False)
    else:
        if args.noise:
            if len(args.noise) != 1:
                raise InputError(f"{args.figure} takes one noise level (got {len(args.noise)})")
            opts["noise_px"] = args.noise[0]
        if args.figure == "fig6.4":
            opts["rectilinear"] = args.rectilinear
            opts["generic"] = args.generic
    return opts


def run(args) -> int:
    if not args.no_plot:  # optional dependencies first, before any trial
        require("matplotlib", "plots", "nec reproduce (the figure; or pass --no-plot)")
    if args.scheduler:
        require("dask.distributed", "dask", "nec reproduce --scheduler")
    mod = figure_module(args.figure)
    if args.jobs is not None and args.jobs < 1:
        raise InputError(f"--jobs must be at least 1 (got {args.jobs})")
    out = args.out or f"reproduce-{args.figure}"
    from nec_casadi.report.output import json_text
    res = reproduce_figure(args.figure, trials=args.trials, seed=args.seed, out=out, jobs=args.jobs,
                           scheduler=args.scheduler, progress=not args.no_progress,
                           plot=not args.no_plot, **_options(args))
    if args.json:
        print(json_text(res.summary, indent=1))
    n = len(res.results)
    files = ", ".join(str(p) for p in res.files.values())
    print(f"nec reproduce: figure {mod.FIGURE}, {n} trials in {res.wall_seconds:.1f} s "
          f"({res.status}); wrote {files}", file=sys.stderr)
    return 0
