"""Benchmark cases: Table 6.1 scenes and the VGG Model House.

A case is a named family of trials (seeded scenes, or one real sequence).  Every
method of a trial sees the same pixel tracks, and every refinement method starts
from the same initialization: the linear 8-point algorithm per consecutive pair
with scales by triangulation (paper Section 6.1).

Names: ``m{M}_n{N}_{NOISE}px`` for generic motions, with ``_rect`` for a
rectilinear (collinear camera centres) sequence; ``house_m{M}`` for the first M
views of the VGG Model House (the tracks seen in all M views).

References: paper Table 6.1, Section 6.1 (setup, initialization), Section 6.4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nec_casadi.data.motion import Motion
from nec_casadi.data.scenes import SceneSpec, simulate
from nec_casadi.data.tracks import Tracks
from nec_casadi.errors import InputError
from nec_casadi.solvers.initialization import linear_initialization

GENERIC = {2: "XY", 3: "XX-YY", 4: "XX-YY-XY", 6: "XX-YY-ZX-YZ-XX", 8: "XX-YY-ZX-YZ-XX-YY-ZX",
           10: "XX-YY-ZX-YZ-XX-YY-ZX-YZ-XX"}
RECTILINEAR = {3: "XX-XX", 4: "XX-XX-XX"}


@dataclass(frozen=True)
class Trial:
    """One data set of a case: complete pixel tracks, calibrated points, shared start."""

    tracks: Tracks
    x: np.ndarray  # (n, m, 3) calibrated homogeneous coordinates
    initial: Motion
    focal: float  # mean focal length (px), to state pixel thresholds to the peers
    seed: int


@dataclass(frozen=True)
class BenchCase:
    """A named family of trials."""

    name: str
    m: int
    n: int
    noise_px: float
    motions: str
    trials: int
    kind: str = "simulated"  # or "vgg_house"

    def describe(self) -> dict:
        return {
            "case": self.name, "m": self.m, "n": self.n, "noise_px": self.noise_px,
            "motions": self.motions, "trials": self.trials, "kind": self.kind,
        }


def noise_label(noise: float) -> str:
    return f"{noise:g}px"


def simulated_case(m: int, n: int, noise: float, trials: int, rectilinear: bool = False) -> BenchCase:
    """A Table 6.1 scene family (T/R ratio 1, 20 deg per motion, 90 deg field of view)."""
    table = RECTILINEAR if rectilinear else GENERIC
    if m not in table:
        raise InputError(f"no {'rectilinear' if rectilinear else 'generic'} motion defined for m = {m}")
    name = f"m{m}_n{n}_{noise_label(noise)}" + ("_rect" if rectilinear else "")
    return BenchCase(name, m, n, noise, table[m], trials)


def house_case(m: int) -> BenchCase:
    """The first m views of the VGG Model House, tracks seen in all of them."""
    return BenchCase(f"house_m{m}", m, 0, float("nan"), "vgg_model_house", 1, "vgg_house")


def quick_cases() -> list[BenchCase]:
    """The CI set of ``nec bench --quick``."""
    return [simulated_case(2, 100, 1.0, 3), simulated_case(4, 50, 1.0, 3)]


def full_cases(trials: int = 10) -> list[BenchCase]:
    """The documented full run: time against n and m, noise 0.5-3 px, rectilinear, real data."""
    cases = [simulated_case(m, 100, 1.0, trials) for m in (2, 3, 4, 6)]
    cases += [simulated_case(m, n, 1.0, trials) for m in (2, 4) for n in (20, 1000)]
    cases += [simulated_case(3, 20, 1.0, trials), simulated_case(4, 50, 1.0, trials)]
    cases += [simulated_case(4, 100, s, trials) for s in (0.5, 2.0, 3.0)]
    cases += [simulated_case(4, 100, 1.0, trials, rectilinear=True)]
    cases += [house_case(m) for m in (2, 3, 5)]
    return cases + optimality_cases(trials)


def cases_by_name(trials: int = 10) -> dict[str, BenchCase]:
    """Every named case (the quick and the full set, the full one's where a name is in both), ``trials`` each."""
    return {c.name: c for c in quick_cases() + full_cases(trials)}


def optimality_cases(trials: int = 10) -> list[BenchCase]:
    """Issue 13's long sequences: m = 8 and 10 generic motions (every point in every view)."""
    return [simulated_case(8, 100, 1.0, trials), simulated_case(10, 100, 1.0, trials),
            simulated_case(10, 1000, 1.0, trials)]


def case_trials(case: BenchCase) -> list[Trial]:
    """The seeded trials of a case (raises InputError when real data are missing)."""
    if case.kind == "vgg_house":
        return [_trial(_house_tracks(case.m), 0)]
    out = []
    for seed in range(case.trials):
        spec = SceneSpec(motions=case.motions, points=case.n, noise_px=case.noise_px, seed=seed)
        out.append(_trial(simulate(spec), seed))
    return out


def _trial(tracks: Tracks, seed: int) -> Trial:
    tracks = tracks.complete()
    x = tracks.calibrated()
    K = tracks.K if tracks.K is not None else np.eye(3)[None].repeat(tracks.m, 0)
    focal = float(np.mean([0.5 * (k[0, 0] + k[1, 1]) for k in K]))
    return Trial(tracks, x, linear_initialization(x), focal, seed)


def _house_tracks(m: int) -> Tracks:
    try:
        from nec_casadi.data.datasets import data_dir, vgg_model_house
    except ImportError as exc:  # pragma: no cover - depends on another module
        raise InputError(f"VGG Model House loader unavailable ({exc})") from None
    root = data_dir() / "vgg_model_house"
    if not root.is_dir():
        raise InputError(f"VGG Model House not found at {root} (set NEC_DATA_DIR)")
    return vgg_model_house(root, views=tuple(range(m)), min_views=m)
