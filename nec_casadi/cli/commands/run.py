"""``nec run IMAGES... --calib FILE [--truth FILE] --out DIR``: images to motion and structure.

Writes DIR/tracks.json, DIR/motion.json, DIR/tables.md (with a truth),
DIR/points.ply, DIR/correspondences.png and DIR/reconstruction.png.
References: paper Section 7 (7.1 tracking, 7.2 structure, Tables 7.1-7.4).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from nec_casadi.cli.commands.solve import add_estimator_argument
from nec_casadi.cli.commands.track import add_tracking_arguments, options, tracking_inputs
from nec_casadi.data.tracks import Tracks
from nec_casadi.diagnostics.uncertainty import SUSPECT
from nec_casadi.errors import InputError
from nec_casadi.images.tracking import track_images
from nec_casadi.pipeline import (
    error_tables,
    plot_correspondences,
    plot_reconstruction,
    reconstruct,
    solve,
    write_ply,
)
from nec_casadi.report.output import (
    check_output_dir,
    json_text,
    write_json_atomic,
    write_text_atomic,
)
from nec_casadi.status import Status


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_tracking_arguments(p)
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--loss", choices=["trivial", "huber", "cauchy"], default="trivial",
                   help="loss on the per-point terms of F_n in the final estimate (default: trivial, the paper's)")
    p.add_argument("--no-reject", action="store_true",
                   help="no robust pass: keep every track (no chi-square rejection by F_n terms)")
    add_estimator_argument(p)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print the motion JSON on stdout")
    p.add_argument("--colmap", metavar="DIR", help="also write the motion and the kept tracks' points as a "
                   "COLMAP text model in DIR (created)")


def _warnings(est, rec, kept) -> list[str]:
    """Hints that the estimate may be wrong (the statuses are the evidence; nothing is hidden)."""
    out = []
    if not est.converged:
        out.append(f"the solver did not converge (status {est.status})")
    elif est.status == Status.CONVERGED_DEGENERATE:
        out.append("the Hessian has flat directions at the solution: " + "; ".join(est.degenerate_directions))
    out.extend(n for n in est.notes if n.startswith(SUSPECT))  # a wrong minimum or conflicting constraints
    if rec.status != "ok":
        out.append("more than 10% of the triangulated points are behind camera 1")
    if kept.mean() < 0.7:
        out.append(f"{int((~kept).sum())} of {kept.size} tracks were rejected by their F_n term")
    return out


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    if not args.no_figures:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise InputError("the figures need matplotlib (pip install 'nec-casadi[plots]'), "
                             "or pass --no-figures") from None
    out = Path(check_output_dir(args.out))  # checked before the work (issue 14)
    if args.colmap:  # with the other output path, before any work
        from nec_casadi.data.colmap_write import check_model_folder

        check_model_folder(args.colmap)
    K, dist, truth, keep = tracking_inputs(args)
    res = track_images(args.images, K, dist, options(args), keep, args.min_views)
    if res.tracks.n < 8:
        raise InputError(f"only {res.tracks.n} tracks (need at least 8)")
    tracks = Tracks(res.tracks.points, res.tracks.K, truth)
    t_track = time.perf_counter() - t0
    est, kept = solve(tracks, loss=args.loss, reject=not args.no_reject, estimator=args.estimator)
    rec = reconstruct(tracks, est.motion)
    t_est = time.perf_counter() - t0 - t_track
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "tracks.json", tracks.to_json())
    obj = est.to_json()
    obj["tracking"] = res.summary
    obj["tracks_rejected_by_terms"] = int((~kept).sum())
    obj["reconstruction_status"] = rec.status
    obj["warnings"] = _warnings(est, rec, kept)
    if est.errors is not None:
        write_text_atomic(out / "tables.md", error_tables(est.errors))
    write_ply(out / "points.ply", rec.points[kept], rec.centres)
    if args.colmap:
        from nec_casadi.data.colmap_write import write_colmap_text

        names = [Path(f).name for f in (args.images if keep is None else [args.images[k] for k in keep])]
        write_colmap_text(args.colmap, Tracks(tracks.points[kept], tracks.K), est.motion, rec.points[kept], names)
    if not args.no_figures:
        from nec_casadi.images.tracking import load_images

        sel = args.images if keep is None else [args.images[k] for k in keep]
        plot_correspondences(load_images(sel), Tracks(tracks.points[kept], tracks.K), out / "correspondences.png")
        plot_reconstruction(type(rec)(rec.points[kept], rec.centres, rec.rotations, rec.status),
                            out / "reconstruction.png")
    obj["seconds"] = {"tracking": round(t_track, 3), "estimation": round(t_est, 3),
                      "total": round(time.perf_counter() - t0, 3)}
    write_json_atomic(out / "motion.json", obj)
    for w in obj["warnings"]:
        print(f"nec run: warning: {w}", file=sys.stderr)
    if args.json:
        print(json_text(obj))
    else:
        s = res.summary
        print(f"{s['tracks']} tracks ({obj['tracks_rejected_by_terms']} rejected by their F_n term), "
              f"mean epipolar distance {s['mean_epipolar_distance_px']:.3f} px")
        from nec_casadi.report.text import objective_label

        print(f"status {est.status}, {est.iterations} iterations, {objective_label(est.estimator)} = "
              f"{est.objective:.6g}")
        if est.errors is not None:
            print(error_tables(est.errors))
        print(f"wrote {out}/ (motion.json, tracks.json, points.ply"
              + (", tables.md" if est.errors is not None else "")
              + ("" if args.no_figures else ", correspondences.png, reconstruction.png")
              + f") in {obj['seconds']['total']:.2f} s")
    return 0
