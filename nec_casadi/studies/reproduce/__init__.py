"""Reproduction of the paper's simulations (Section 6): Figures 6.2, 6.3 and 6.4.

``reproduce_figure("fig6.2", trials=500, seed=0, out="dir")`` builds the seeded
trial specs of the figure, runs them (serially, on a process pool or on a Dask
cluster), summarizes them into the JSON of issue 6 and writes the PNG, the CSV
of every trial and the JSON summary.  ``nec reproduce`` is its command line.

References: paper Section 6, Table 6.1, Figures 6.2-6.4.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from nec_casadi.data.scenes import SIMULATE_OPTIONS, check_spec
from nec_casadi.errors import InputError
from nec_casadi.report.output import check_output_file
from nec_casadi.studies.reproduce import figure_6_2, figure_6_3, figure_6_4
from nec_casadi.studies.reproduce.common import (
    prepare_out,
    trials_csv,
    write_json,
    write_text_atomic,
)
from nec_casadi.studies.reproduce.executors import default_jobs, executor_name, run_trials
from nec_casadi.studies.reproduce.progress import Progress
from nec_casadi.studies.reproduce.trials import TrialResult, TrialSpec

FIGURES = {"fig6.2": figure_6_2, "fig6.3": figure_6_3, "fig6.4": figure_6_4}


@dataclass(frozen=True)
class FigureRun:
    """Outcome of :func:`reproduce_figure`; ``files`` maps kind (png, csv, json) to path."""

    figure: str
    summary: dict
    results: tuple[TrialResult, ...]
    files: dict
    wall_seconds: float
    status: str  # "ok", or "failures" when some trial of some method failed
    info: dict  # timing and machine facts of this run (also written as figX_Y_run.json)


def figure_module(name: str):
    """The module of ``fig6.2`` / ``6.2`` / ``fig6_2``; InputError otherwise."""
    key = "fig" + name.lower().removeprefix("fig").replace("_", ".")
    if key not in FIGURES:
        raise InputError(f"unknown figure {name!r} (use {', '.join(FIGURES)})")
    return FIGURES[key]


REPRODUCE_OPTIONS = {**SIMULATE_OPTIONS, "noise_px": "--noise"}  # the scene fields' options here


def figure_specs(name: str, trials: int | None = None, seed: int = 0, **options) -> list[TrialSpec]:
    """The trial specs of a figure (default trial count: the paper's)."""
    mod = figure_module(name)
    trials = mod.DEFAULT_TRIALS if trials is None else int(trials)
    if trials < 1:
        raise InputError(f"--trials must be at least 1 (got {trials})")
    specs = mod.specs(trials=trials, seed=seed, **options)
    for scene in {id(s.scene): s.scene for s in specs}.values():  # --noise inf: an error before any output
        check_spec(scene, REPRODUCE_OPTIONS)
    return specs


def reproduce_figure(name: str, trials: int | None = None, seed: int = 0, out: str | Path | None = None,
                     jobs: int | None = None, scheduler=None, progress: bool = True,
                     plot: bool = True, **options) -> FigureRun:
    """Run, summarize and (when ``out`` is given) write one figure's reproduction."""
    mod = figure_module(name)
    specs = figure_specs(name, trials, seed, **options)
    out_dir = prepare_out(out) if out is not None else None
    stem = getattr(mod, "output_stem", lambda **_: "fig" + mod.FIGURE.replace(".", "_"))(**options)
    if out_dir is not None:  # every output path checked before the trials run
        for suffix in ("_trials.csv", "_summary.json", "_run.json") + ((".png",) if plot else ()):
            check_output_file(out_dir / f"{stem}{suffix}")
    bar = Progress(len(specs), f"fig{mod.FIGURE}", enabled=progress)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    results = run_trials(specs, jobs=jobs, scheduler=scheduler, progress=bar)
    bar.close()
    wall = time.perf_counter() - t0
    info = run_info(results, wall, jobs, scheduler, load0)
    summary = mod.summarize(results)
    failed = any(r.status != "ok" or any(mr.status.startswith("error") for mr in r.methods)
                 for r in results)
    files = {}
    if out_dir is not None:
        files["csv"] = out_dir / f"{stem}_trials.csv"
        write_text_atomic(files["csv"], trials_csv(results))
        files["json"] = out_dir / f"{stem}_summary.json"
        write_json(files["json"], summary)
        files["run"] = out_dir / f"{stem}_run.json"
        write_json(files["run"], info)
        if plot:
            from nec_casadi.studies.reproduce.plots import save_plot

            files["png"] = save_plot(mod.FIGURE, summary, out_dir / f"{stem}.png")
    return FigureRun(mod.FIGURE, summary, tuple(results), files, wall,
                     "failures" if failed else "ok", info)


def run_info(results: list[TrialResult], wall: float, jobs: int | None, scheduler,
             load_start: tuple[float, float, float]) -> dict:
    """Wall time, summed per-method CPU time, executor and load average of a run."""
    cpu: dict[str, float] = {}
    for r in results:
        for mr in r.methods:
            cpu[mr.method] = cpu.get(mr.method, 0.0) + mr.cpu_seconds
    return {
        "trials": len(results),
        "wall_seconds": round(wall, 3),
        "cpu_seconds_by_method": {k: round(v, 3) for k, v in cpu.items()},
        "cpu_seconds_total": round(sum(cpu.values()), 3),
        "executor": executor_name(len(results), jobs, scheduler),
        "jobs": None if scheduler is not None else (jobs or default_jobs()),
        "cores": os.cpu_count(),
        "load_average_start": [round(v, 2) for v in load_start],
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
    }


__all__ = ["FIGURES", "FigureRun", "figure_module", "figure_specs", "reproduce_figure"]
