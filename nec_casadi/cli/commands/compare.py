"""``nec compare TRACKS.json [--json]``: normalized (Newton and Ipopt) vs corrected vs constrained vs bundle.

References: paper eq. 4.3-4.4, 4.18, Comment 1, Section 5.
"""

from __future__ import annotations

import argparse
import math
import sys
from contextlib import nullcontext, redirect_stdout

from nec_casadi.cli.arg_types import int_in
from nec_casadi.cli.commands.solve import load_initial
from nec_casadi.comparisons.compare import METHODS, Comparison, compare_methods
from nec_casadi.comparisons.constrained import MAX_ITER, IpoptOptions
from nec_casadi.data.tracks import load_tracks
from nec_casadi.errors import InputError
from nec_casadi.report.output import check_output_file, json_text, write_json_atomic


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tracks", help="tracks JSON file (see README: JSON formats)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--out", help="also write the JSON result to this file")
    p.add_argument("--metric", choices=["auto", "pixel", "calibrated"], default="auto",
                   help="noise metric of every method: pixel or calibrated; auto is pixel when K is given, "
                   "else calibrated")
    p.add_argument("--init", help="JSON file with an initial motion {rotations, translations}")
    p.add_argument("--ipopt-max-iter", type=int_in(None, MAX_ITER), default=200,
                   help=f"Ipopt iteration cap, 1 to {MAX_ITER}")
    p.add_argument("--methods", default=",".join(METHODS),
                   help="comma-separated subset of " + ",".join(METHODS) + " (normalized always runs)")


def _fmt(v, spec=".4g") -> str:
    """A table cell: "-" for a missing or non-finite value (a failed method's)."""
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return format(v, spec) if math.isfinite(v) else "-"


def _error_cell(r, key: str, i: int) -> str:
    return "-" if r.errors is None else _fmt(r.errors[key][i], ".5f")


def format_comparison(c: Comparison) -> str:
    """Side-by-side table of the methods, then agreement and diagnostics."""
    names = list(c.methods)
    rows = [("objective", lambda r: _fmt(r.objective, ".6g")),
            (f"reproj. RMS ({c.units})", lambda r: _fmt(r.reprojection_rms_px, ".5f")),
            ("iterations", lambda r: str(r.iterations)),
            ("time (s)", lambda r: _fmt(r.time_s, ".3f")),
            ("status", lambda r: r.status)]
    m = next(iter(c.methods.values())).motion.views
    if any(r.errors is not None for r in c.methods.values()):  # a truth (failed methods: "-")
        for i in range(m - 1):
            rows.append((f"rot. error {i + 1}-{i + 2} (deg)", lambda r, i=i: _error_cell(r, "rotation_deg", i)))
            rows.append((f"tra. error {i + 1}-{i + 2} (deg)", lambda r, i=i: _error_cell(r, "translation_deg", i)))
    w = max(18, *(len(n) + 2 for n in names), *(len(r.status) + 2 for r in c.methods.values()))
    lines = ["".ljust(26) + "".join(n.ljust(w) for n in names)]
    for label, fn in rows:
        lines.append(label.ljust(26) + "".join(fn(c.methods[n]).ljust(w) for n in names))
    lines.append("")
    lines.append("agreement (max over pairs, deg)   rotation     translation")
    for a in c.agreement:
        lines.append(f"  {a['methods'][0]} vs {a['methods'][1]}".ljust(36)
                     + f"{a['rotation_deg']:.3e}    {a['translation_deg']:.3e}")
    g = c.grammian
    lines.append("")
    lines.append(f"grammian     {g.status}; median lambda_min/lambda_max {g.median_inverse_condition:.3g} "
                 f"(degenerate below {g.configuration_threshold:g}), point threshold {g.threshold:g}")
    if g.baseline_angles_deg:
        lines.append("             angle between consecutive baselines (deg) "
                     + " ".join(f"{a:.2f}" for a in g.baseline_angles_deg))
    if g.unobservable:
        lines.append(f"             unobservable points {list(g.unobservable)}")
        for r in g.reasons:
            lines.append(f"             point {r['point']}: {r['angle_deg']:.3f} deg from the {r['kind']} "
                         + ", ".join(str(v) for v in r["views"]))
    s = c.sensitivity
    lines.append(f"sensitivity  {s.status}; sigma {s.sigma:.4g} {c.units} (from the residual, {s.dof} dof); "
                 f"Hessian eigenvalues {s.eigenvalues[0]:.3g} .. {s.eigenvalues[-1]:.3g}")
    for d in s.near_null:
        lines.append(f"             near-null direction: {d}")
    lines.append("             predicted std: rotation (deg) " + " ".join(f"{v:.4f}" for v in s.rotation_deg)
                 + "; translation (deg) " + " ".join(f"{v:.4f}" for v in s.translation_deg)
                 + ("; relative scale " + " ".join(f"{100 * v:.2f}%" for v in s.scale) if s.scale.size else ""))
    for note in c.notes:
        lines.append(f"note         {note}")
    lines.append(f"status       {c.status}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """``nec compare``: 0 with the table or JSON, InputError (status 2) for bad input."""
    check_output_file(args.out)
    tracks = load_tracks(args.tracks)
    if args.ipopt_max_iter < 1:
        raise InputError("--ipopt-max-iter must be at least 1")
    methods = tuple(s.strip() for s in args.methods.split(",") if s.strip())
    bad = [s for s in methods if s not in METHODS]
    if bad:
        raise InputError(f"unknown method(s) {', '.join(bad)} (use {', '.join(METHODS)})")
    options, initial = IpoptOptions(max_iter=args.ipopt_max_iter), load_initial(args.init)
    # with --json stdout holds the one JSON object: anything printed on the way goes to stderr
    with redirect_stdout(sys.stderr) if args.json else nullcontext():
        c = compare_methods(tracks, metric=args.metric, options=options, initial=initial, methods=methods)
    out = c.to_json()
    if args.out:
        write_json_atomic(args.out, out)
    if args.json:
        print(json_text(out))
    else:
        print(format_comparison(c))
    return 0

