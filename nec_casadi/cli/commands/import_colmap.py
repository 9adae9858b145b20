"""``nec import-colmap MODEL_DIR --out TRACKS.json``: a COLMAP sparse model as tracks.

The output path is checked first (:func:`~nec_casadi.report.output.check_output_file`, as in
``nec solve``: a missing folder is an error, never created), the model is read and checked
(:mod:`nec_casadi.data.colmap`), and the tracks file is written atomically only when every
check passed, so a refused model leaves no file.

References: paper eq. 2.7 (K), 5.1 (motion); nec_casadi.data.colmap.
"""

from __future__ import annotations

import argparse
import json

from nec_casadi.data.colmap import import_colmap
from nec_casadi.errors import InputError
from nec_casadi.report.output import check_output_file, write_json_atomic


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", metavar="MODEL_DIR",
                   help="COLMAP model folder: cameras.txt, images.txt, points3D.txt (or the .bin files, "
                   "with pycolmap installed)")
    p.add_argument("--out", required=True, metavar="TRACKS.json", help="tracks file to write")
    p.add_argument("--images", metavar="NAME,NAME,...", default=None,
                   help="comma-separated image names, in the order of the views "
                   "(default: all registered images, sorted by name)")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def run(args: argparse.Namespace) -> int:
    out = check_output_file(args.out)  # as every command: before any work, the folder not created
    names = None
    if args.images is not None:
        names = [n.strip() for n in args.images.split(",") if n.strip()]
        if len(names) < 2:
            raise InputError("--images needs at least 2 comma-separated names")
    res = import_colmap(args.model, names)
    obj = res.tracks.to_json()
    obj["images"] = list(res.names)
    write_json_atomic(out, obj)
    summary = {"out": str(out), "images": list(res.names), "tracks": res.tracks.n,
               "dropped_points": res.dropped_points, "not_undistorted": res.not_undistorted, "repeated_observations": res.repeated}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{res.tracks.n} tracks through {res.tracks.m} views ({', '.join(res.names)}) -> {out}")
        if res.dropped_points:
            print(f"{res.dropped_points} points seen in fewer than 2 of these views left out")
        if res.repeated:
            print(f"{res.repeated} repeated observations of a point in one image: the first kept")
        if res.not_undistorted:
            print(f"{res.not_undistorted} observations outside the invertible range of the lens "
                  "distortion left out")
    return 0
