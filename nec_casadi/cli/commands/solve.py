"""``nec solve TRACKS.json``: motion by the multi-view normalized epipolar constraint.

Exit status per solver status (the JSON is written in every case): 0 for a
converged status (``converged_decrement``, ``converged_step``,
``converged_degenerate``), 3 when the solver stopped without converging
(``max_iterations``, ``trust_region_collapsed``, ``stalled_ill_conditioned``,
``non_finite``; a one-line warning on stderr), 2 for bad input (cli.main).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nec_casadi.cli.arg_types import int_in
from nec_casadi.data.motion import Motion
from nec_casadi.data.tracks import load_tracks, parse_json
from nec_casadi.errors import InputError
from nec_casadi.objective.losses import check_scale
from nec_casadi.report.output import check_output_file, json_text, write_json_atomic
from nec_casadi.report.text import format_estimate
from nec_casadi.solvers.corrected import ESTIMATORS
from nec_casadi.solvers.estimate import estimate_motion
from nec_casadi.solvers.newton import MAX_ITERATIONS, NewtonOptions
from nec_casadi.status import Status

EXIT_NOT_CONVERGED = 3  # the solver stopped without converging (the JSON is still written)


def add_estimator_argument(p: argparse.ArgumentParser) -> None:
    """--estimator of nec solve and nec run (nec_casadi.solvers.estimate.choose_estimator)."""
    p.add_argument("--estimator", choices=list(ESTIMATORS), default=ESTIMATORS[0],
                   help="corrected: the constrained optimum (4.3)-(4.4), the corrected points eliminated exactly "
                   "(docs/optimality.md); fn: the paper's F_n (4.18)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tracks", help="tracks JSON file (see README: JSON formats)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--table", action="store_true", help="print error tables as in Tables 7.1-7.4 (needs a truth)")
    p.add_argument("--out", help="also write the JSON result to this file")
    p.add_argument("--backend", choices=["python", "c"], default="python",
                   help="python: CasADi virtual machine; c: generated C, compiled on first use")
    p.add_argument("--metric", choices=["auto", "pixel", "calibrated"], default="auto",
                   help="noise metric of F_n: pixel or the paper's calibrated D; auto is pixel when K is "
                   "given, else calibrated")
    p.add_argument("--loss", choices=["trivial", "huber", "cauchy"], default="trivial",
                   help="robust loss on the per-point terms of F_n")
    p.add_argument("--loss-scale", type=float, default=None,
                   help="robust loss scale in units of the per-point term (default: 9 median(L) x the per-dof "
                   "level of the terms at the plain F_n minimum, objective.losses.robust_scale)")
    add_estimator_argument(p)
    p.add_argument("--init", help="JSON file with an initial motion {rotations, translations}")
    p.add_argument("--robust", action="store_true",
                   help="two-stage robust pass for tracks from any matcher (as nec run): Cauchy start, "
                   "chi-square rejection of tracks by their F_n terms, final --loss estimate on the kept "
                   "tracks; the rejected track indices are in the JSON (rejected_tracks)")
    p.add_argument("--max-iterations", type=int_in(None, MAX_ITERATIONS), default=100,
                   help=f"Newton iteration limit, in [1, {MAX_ITERATIONS}] (default 100)")
    p.add_argument("--colmap", metavar="DIR", help="also write the motion and triangulated points as a "
                   "COLMAP text model in DIR (created)")
    p.add_argument("--grammian-threshold", type=float, default=None,
                   help="a point whose Grammian (4.14) has reciprocal condition below this keeps a reduced "
                   "independent constraint set (default 1e-9, 1e-4 with --robust as nec run uses: real "
                   "tracks, see docs/real_images.md)")


def load_initial(path: str | None) -> Motion | None:
    """The initial motion of ``--init`` (None without it); bad files raise InputError."""
    if path is None:
        return None
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a UTF-8 text file") from None
    return Motion.from_json(parse_json(text, path), f"--init {path}")


def run(args: argparse.Namespace) -> int:
    check_output_file(args.out)
    if args.colmap:  # every output path before any work (issue 14)
        from nec_casadi.data.colmap_write import check_model_folder

        check_model_folder(args.colmap)
    if args.loss_scale is not None:
        check_scale(args.loss_scale, "--loss-scale")  # the API's range, before the tracks are read
    tracks = load_tracks(args.tracks)
    if args.max_iterations < 1:
        raise InputError("--max-iterations must be at least 1")
    if args.grammian_threshold is not None and not 0 <= args.grammian_threshold < 1:
        raise InputError(f"--grammian-threshold must be in [0, 1), got {args.grammian_threshold:g}")
    if args.table and tracks.truth is None:
        raise InputError(f"{args.tracks}: --table needs a truth in the tracks file")
    names = None
    if args.colmap:  # the model's image names, checked before the work
        from nec_casadi.data.colmap_write import image_names_of, model_names

        names = model_names(image_names_of(args.tracks, tracks.m), tracks.m)
    est = estimate_motion(
        tracks, initial=load_initial(args.init), metric=args.metric, loss=args.loss,
        loss_scale=args.loss_scale, options=NewtonOptions(max_iterations=args.max_iterations),
        backend=args.backend, grammian_threshold=args.grammian_threshold, robust=args.robust,
        estimator=args.estimator,
    )
    out = est.to_json()
    if args.out:
        write_json_atomic(args.out, out)
    if args.colmap:
        from nec_casadi.data.colmap_write import write_estimate_model

        write_estimate_model(args.colmap, tracks, est.motion, names)
    if args.json:
        print(json_text(out))
    elif args.table:
        from nec_casadi.report.tables import format_error_table

        print(format_error_table(est.errors))
    else:
        print(format_estimate(est))
    return exit_status(est.status)


def exit_status(status: str) -> int:
    """0 for a converged status, 3 otherwise (with a one-line warning on stderr)."""
    if Status(status).converged:
        return 0
    print(f"nec solve: warning: the solver did not converge (status {status}); the result is written "
          "but is not a minimum (see the notes)", file=sys.stderr)
    return EXIT_NOT_CONVERGED
