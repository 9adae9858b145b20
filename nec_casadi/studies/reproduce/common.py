"""Shared pieces of the figure reproductions: statistics, the per-trial CSV, atomic writes.

Statistics are taken over trials of the per-trial average over the frame pairs
(for m = 3: the mean of the errors of pairs 1-2 and 2-3), ignoring trials where a
method failed (those are counted in ``status_counts``).

References: paper Section 6.1 (error measures).
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from pathlib import Path

import numpy as np

from nec_casadi.errors import InputError
from nec_casadi.studies.reproduce.trials import TrialResult

STAT_KEYS = ("rotation_deg_mean", "translation_deg_mean", "rotation_deg_std", "translation_deg_std")


def finite_or_none(v: float) -> float | None:
    """JSON has no NaN: missing values become null."""
    return float(v) if v is not None and math.isfinite(v) else None


def method_values(results: list[TrialResult], method: str, what: str) -> np.ndarray:
    """Per-trial values of ``what`` ('rotation', 'translation', 'scale', 'scale_error')."""
    vals = []
    for r in results:
        mr = r.method(method)
        if mr is None:
            vals.append(np.nan)
        elif what == "rotation":
            vals.append(mr.rotation_mean)
        elif what == "translation":
            vals.append(mr.translation_mean)
        else:
            vals.append(getattr(mr, what))
    return np.array(vals, dtype=float)


def mean_std(v: np.ndarray) -> tuple[float | None, float | None]:
    """Mean and (population) std of the finite values; None when there are none."""
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None, None
    return float(np.mean(v)), float(np.std(v))


def error_stats(results: list[TrialResult], method: str) -> dict:
    """Mean and std over trials of the pair-averaged rotation and translation errors (deg)."""
    rm, rs = mean_std(method_values(results, method, "rotation"))
    tm, ts = mean_std(method_values(results, method, "translation"))
    return {"rotation_deg_mean": rm, "translation_deg_mean": tm,
            "rotation_deg_std": rs, "translation_deg_std": ts}


def median(v: np.ndarray) -> float | None:
    """Median of the finite values; None when there are none."""
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else None


def error_medians(results: list[TrialResult], method: str) -> dict:
    """Medians over trials of the pair-averaged rotation and translation errors (deg)."""
    return {"rotation_deg_median": median(method_values(results, method, "rotation")),
            "translation_deg_median": median(method_values(results, method, "translation"))}


def status_counts(results: list[TrialResult], method: str) -> dict[str, int]:
    """How often each solver status occurred (``error: ...`` statuses shortened to their type)."""
    c: Counter = Counter()
    for r in results:
        mr = r.method(method)
        s = r.status if mr is None else mr.status
        c["error: " + s.split(":")[1].strip() if s.startswith("error:") else s] += 1
    return dict(sorted(c.items()))


def by_setting(results: list[TrialResult]) -> dict[int, list[TrialResult]]:
    out: dict[int, list[TrialResult]] = {}
    for r in results:
        out.setdefault(r.spec.setting_index, []).append(r)
    return out


CSV_FIELDS = ("figure", "setting", "setting_index", "trial", "scene_seed", "motions", "noise_px",
              "tr_ratio", "points", "true_scale", "method", "status", "iterations")


def trials_csv(results: list[TrialResult]) -> str:
    """One row per (trial, method) with every pair's errors; text of a CSV file."""
    pairs = max((len(mr.rotation_deg) for r in results for mr in r.methods), default=0)
    fields = list(CSV_FIELDS)
    fields += [f"rotation_deg_{i + 1}{i + 2}" for i in range(pairs)]
    fields += [f"translation_deg_{i + 1}{i + 2}" for i in range(pairs)]
    fields += ["rotation_deg_mean", "translation_deg_mean", "scale", "scale_error", "seconds",
               "cpu_seconds"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(fields)
    for r in results:
        sc = r.spec.scene
        base = [r.spec.figure, r.spec.setting, r.spec.setting_index, r.spec.trial, r.scene_seed,
                sc.motions, sc.noise_px, sc.tr_ratio, sc.points, _num(r.true_scale)]
        if not r.methods:
            w.writerow(base + ["", r.status, 0] + [""] * (len(fields) - len(base) - 3))
        for mr in r.methods:
            rot = [_num(v) for v in mr.rotation_deg] + [""] * (pairs - len(mr.rotation_deg))
            tra = [_num(v) for v in mr.translation_deg] + [""] * (pairs - len(mr.translation_deg))
            w.writerow(base + [mr.method, mr.status, mr.iterations] + rot + tra
                       + [_num(mr.rotation_mean), _num(mr.translation_mean), _num(mr.scale),
                          _num(mr.scale_error), f"{mr.seconds:.4f}", f"{mr.cpu_seconds:.4f}"])
    return buf.getvalue()


def _num(v: float) -> str:
    return repr(float(v)) if math.isfinite(v) else ""


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a failure leaves no truncated file."""
    from nec_casadi.report.output import write_text_atomic as write

    write(path, text)


def write_json(path: Path, obj: dict) -> None:
    from nec_casadi.report.output import json_text

    write_text_atomic(path, json_text(obj, indent=1) + "\n")


def prepare_out(out: str | Path) -> Path:
    """Create the output directory; an unusable path is an :class:`InputError`."""
    p = Path(out)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create output directory {p}: {exc.strerror}") from None
    if not p.is_dir():
        raise InputError(f"output path {p} is not a directory")
    return p
