"""``nec calibrate IMAGES... --board 9x6 --square 0.025 --out calib.json``: Zhang calibration.

References: paper Section 7.1.6.
"""

from __future__ import annotations

import argparse
import sys

from nec_casadi.images.calibration import calibrate, parse_board
from nec_casadi.report.output import check_output_file, json_text, write_json_atomic


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", help="chessboard images")
    p.add_argument("--board", default="9x6", help="inner corners, columns x rows (default 9x6)")
    p.add_argument("--square", type=float, default=0.025, help="square size (default 0.025, metres)")
    p.add_argument("--out", required=True, help="calibration JSON to write")
    p.add_argument("--fix-aspect", action="store_true", help="fx = fy (OpenCV CALIB_FIX_ASPECT_RATIO)")
    p.add_argument("--skip-failures", action="store_true", help="skip images without a board instead of failing")
    p.add_argument("--json", action="store_true", help="print the calibration JSON on stdout")


def run(args: argparse.Namespace) -> int:
    check_output_file(args.out)
    cal = calibrate(args.images, parse_board(args.board), args.square, args.fix_aspect, args.skip_failures)
    obj = cal.to_json()
    write_json_atomic(args.out, obj)
    if args.json:
        print(json_text(obj))
    else:
        K = cal.K
        print(f"fx {K[0, 0]:.3f}  fy {K[1, 1]:.3f}  cx {K[0, 2]:.3f}  cy {K[1, 2]:.3f}  skew {K[0, 1]:.3g}")
        print("dist (k1 k2 p1 p2 k3): " + " ".join(f"{d:.5f}" for d in cal.dist))
        print(f"rms reprojection error {cal.rms_px:.3f} px over {len(cal.images_used)} images -> {args.out}")
    for w in cal.warnings:
        print(f"nec calibrate: warning: {w}", file=sys.stderr)
    return 0
