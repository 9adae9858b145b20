"""``nec simulate``: write a Table 6.1 scene as a tracks file with its truth."""

from __future__ import annotations

import argparse

from nec_casadi.cli.arg_types import int_in, seed
from nec_casadi.data.scenes import MAX_POINTS, SceneSpec, simulate
from nec_casadi.errors import InputError


def parse_scales(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(s) for s in text.split(","))
    except ValueError:
        raise InputError(f"--scales must be comma-separated numbers (got {text!r})") from None
    if any(not (v > 0) for v in vals):
        raise InputError("--scales must be positive")
    return vals


def unsigned_zero(text: str) -> float:
    """A float with -0 read as 0 (numpy's normal refuses the scale -0.0; the range is check_spec's)."""
    return float(text) + 0.0


unsigned_zero.__name__ = "float"  # argparse names the type in its messages


def add_scene_arguments(p: argparse.ArgumentParser, points: int = 20, scales: str | None = None) -> None:
    p.add_argument("--motions", default="XX-YY", help="e.g. XY-YY: translation axis then rotation axis per motion")
    p.add_argument("--points", type=int_in(None, MAX_POINTS), default=points,
                   help=f"number of points (at most {MAX_POINTS})")
    p.add_argument("--noise-px", type=unsigned_zero, default=1.0, help="image noise std in pixels")
    p.add_argument("--tr-ratio", type=float, default=1.0, help="T/R ratio at the centre of the cloud")
    p.add_argument("--rotation-deg", type=float, default=20.0, help="rotation angle of each motion in degrees")
    p.add_argument("--scales", default=scales, help="relative scales of consecutive translations, e.g. 1,2"
                   + (" (default: all 1)" if scales is None else ""))
    p.add_argument("--seed", type=seed, default=0, help="random seed (a non-negative integer)")


def spec_from_args(args) -> SceneSpec:
    return SceneSpec(
        motions=args.motions, points=args.points, noise_px=args.noise_px, tr_ratio=args.tr_ratio,
        rotation_deg=args.rotation_deg, scales=parse_scales(args.scales), seed=args.seed,
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument("--out", required=True, help="tracks JSON file to write")


def run(args: argparse.Namespace) -> int:
    from nec_casadi.report.output import check_output_file

    check_output_file(args.out)
    tracks = simulate(spec_from_args(args))
    tracks.save(args.out)
    print(f"wrote {args.out}: {tracks.n} tracks through {tracks.m} views ({args.motions}, {args.noise_px} px)")
    return 0
