"""``nec solve TRACKS.json``: motion by the multi-view normalized epipolar constraint."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import load_tracks, write_json_atomic
from nec_casadi.errors import InputError
from nec_casadi.report.text import format_estimate
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import NewtonOptions


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tracks", help="tracks JSON file (see README: JSON formats)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--table", action="store_true", help="print error tables as in Tables 7.1-7.4 (needs a truth)")
    p.add_argument("--out", help="also write the JSON result to this file")
    p.add_argument("--backend", choices=["python", "c"], default="python",
                   help="python: CasADi virtual machine; c: generated C, compiled on first use")
    p.add_argument("--metric", choices=["auto", "pixel", "calibrated"], default="auto",
                   help="noise metric of F_n: pixel (default when K is given) or the paper's calibrated D")
    p.add_argument("--loss", choices=["trivial", "huber", "cauchy"], default="trivial",
                   help="robust loss on the per-point terms of F_n")
    p.add_argument("--loss-scale", type=float, default=None,
                   help="robust loss scale in units of the per-point term (default: from the median term)")
    p.add_argument("--estimator", choices=["fn", "corrected"], default="fn",
                   help="fn: the paper's F_n (4.18); corrected: the constrained optimum (4.3)-(4.4), the "
                   "corrected points eliminated exactly (re-linearized F_n, docs/optimality.md)")
    p.add_argument("--init", help="JSON file with an initial motion {rotations, translations}")
    p.add_argument("--max-iterations", type=int, default=100)
    p.add_argument("--grammian-threshold", type=float, default=1e-9,
                   help="a point whose Grammian (4.14) has reciprocal condition below this keeps a reduced "
                   "independent constraint set (default 1e-9; real tracks: 1e-4, as nec run uses, see "
                   "docs/real_images.md)")


def _load_initial(path: str | None) -> Motion | None:
    if path is None:
        return None
    try:
        obj = json.loads(Path(path).read_text())
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    return Motion.from_json(obj)


def run(args: argparse.Namespace) -> int:
    tracks = load_tracks(args.tracks)
    if args.max_iterations < 1:
        raise InputError("--max-iterations must be at least 1")
    if not 0 <= args.grammian_threshold < 1:
        raise InputError(f"--grammian-threshold must be in [0, 1), got {args.grammian_threshold:g}")
    if args.table and tracks.truth is None:
        raise InputError(f"{args.tracks}: --table needs a truth in the tracks file")
    est = estimate_motion(
        tracks, initial=_load_initial(args.init), metric=args.metric, loss=args.loss,
        loss_scale=args.loss_scale, options=NewtonOptions(max_iterations=args.max_iterations),
        backend=args.backend, grammian_threshold=args.grammian_threshold, estimator=args.estimator,
    )
    out = est.to_json()
    if args.out:
        write_json_atomic(args.out, out)
    if args.json:
        print(json.dumps(out))
    elif args.table:
        from nec_casadi.report.tables import format_error_table

        print(format_error_table(est.errors))
    else:
        print(format_estimate(est))
    return 0
