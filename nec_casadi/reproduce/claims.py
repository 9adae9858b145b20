"""Check the paper's three simulation claims against the outputs of ``nec reproduce``.

``python -m nec_casadi.reproduce.claims DIR [--json]`` reads the summaries and
per-trial CSVs that ``nec reproduce fig6.2|fig6.3|fig6.4 --out DIR`` wrote and
prints, claim by claim, the numbers quoted in docs/reproduce.md:

1. multi-view beats two-view beats 8-point (Figure 6.2): the order of the mean
   errors at every noise level, and paired win rates (the share of trials in which
   one method's pair-averaged error is below the other's on the same scene);
2. translation along Z is the hardest (Figure 6.3): errors grouped by translation axis;
3. the relative scale is a statistically stable solution even under rectilinear
   motion (Figure 6.4): centre, spread, share within 10% of the truth, and a
   Shapiro-Wilk normality test of the middle 90% of the estimates.

References: paper Sections 6.2-6.4, Comment 5.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError


def _load(path: Path):
    try:
        return json.loads(path.read_text()) if path.suffix == ".json" else \
            list(csv.DictReader(path.open()))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror} (run nec reproduce first)") from None


def _per_trial(rows, method: str, setting: int, what: str) -> dict[int, float]:
    return {int(r["trial"]): float(r[f"{what}_deg_mean"]) for r in rows
            if r["method"] == method and int(r["setting_index"]) == setting and r[f"{what}_deg_mean"]}


def win_rate(rows, a: str, b: str, setting: int, what: str) -> float:
    """Share of trials (where both succeeded) in which method a's error is below method b's."""
    ea, eb = _per_trial(rows, a, setting, what), _per_trial(rows, b, setting, what)
    common = sorted(set(ea) & set(eb))
    return float(np.mean([ea[t] < eb[t] for t in common])) if common else float("nan")


def claim_fig6_2(d: Path) -> dict:
    s = _load(d / "fig6_2_summary.json")
    rows = _load(d / "fig6_2_trials.csv")
    m = s["methods"]
    out = {"noise_px": s["noise_px"], "trials": s["trials"], "order_holds": {}, "win_rates": {}}
    for what in ("rotation", "translation"):
        mv, tv, ep = (m[k][f"{what}_deg_mean"] for k in ("multi_view", "two_view", "eight_point"))
        out["order_holds"][what] = [a < b < c for a, b, c in zip(mv, tv, ep)]
        out["win_rates"][what] = {
            "multi_view<two_view": [win_rate(rows, "multi_view", "two_view", k, what)
                                    for k in range(len(s["noise_px"]))],
            "two_view<eight_point": [win_rate(rows, "two_view", "eight_point", k, what)
                                     for k in range(len(s["noise_px"]))],
        }
        if "constrained" in m:
            c = m["constrained"][f"{what}_deg_mean"]
            out.setdefault("constrained_minus_multi_view", {})[what] = [
                None if a is None or b is None else b - a for a, b in zip(mv, c)]
    return out


def claim_fig6_3(d: Path) -> dict:
    s = _load(d / "fig6_3_summary.json")
    combos = s["combinations"]
    axis = {}
    for a in "XYZ":
        g = [e for k, e in combos.items() if k[0] == a]
        axis[a] = {"translation_deg_mean": float(np.mean([e["translation_deg_mean"] for e in g])),
                   "translation_deg_median_of_combinations_mean": float(np.mean([e["translation_deg_median"] for e in g])),
                   "rotation_deg_mean": float(np.mean([e["rotation_deg_mean"] for e in g]))}
    rect = [e["translation_deg_mean"] for e in combos.values() if e["rectilinear"]]
    gen = [e["translation_deg_mean"] for e in combos.values() if not e["rectilinear"]]
    worst = max(combos, key=lambda k: combos[k]["translation_deg_mean"])
    return {"by_translation_axis": axis,
            "hardest_axis_by_mean": max(axis, key=lambda a: axis[a]["translation_deg_mean"]),
            "hardest_axis_by_median": max(axis, key=lambda a: axis[a]["translation_deg_median_of_combinations_mean"]),
            "rectilinear_translation_deg_mean": float(np.mean(rect)),
            "generic_translation_deg_mean": float(np.mean(gen)),
            "worst_combination": worst}


def scale_stats(scales: list, true: float) -> dict:
    v = np.array([x for x in scales if x is not None], dtype=float)
    lo, hi = np.percentile(v, [5, 95])
    mid = v[(v >= lo) & (v <= hi)]
    try:
        from scipy.stats import shapiro

        p = float(shapiro(mid).pvalue) if mid.size >= 3 else float("nan")
    except ImportError:  # pragma: no cover - scipy is optional
        p = float("nan")
    return {"n": int(v.size), "mean": float(v.mean()), "median": float(np.median(v)),
            "std": float(v.std()), "mad": float(np.median(np.abs(v - np.median(v)))),
            "within_10pct": float(np.mean(np.abs(v - true) <= 0.1 * true)),
            "shapiro_p_middle_90pct": p}


def claim_fig6_4(d: Path) -> dict:
    out = {}
    for path in sorted(d.glob("fig6_4*_summary.json")):
        s = _load(path)
        for name, c in s["cases"].items():
            key = f"{name} {c['motions']}"
            if key in out:
                continue
            out[key] = scale_stats(c["scales"], s["true_scale"])
            out[key]["status_counts"] = c["status_counts"]
    return out


def claims(d: str | Path) -> dict:
    d = Path(d)
    return {"fig6.2": claim_fig6_2(d), "fig6.3": claim_fig6_3(d), "fig6.4": claim_fig6_4(d)}


def _fmt(x) -> str:
    if isinstance(x, float):
        return f"{x:.3f}"
    if isinstance(x, list):
        return "[" + ", ".join(_fmt(v) for v in x) + "]"
    if isinstance(x, dict):
        return "{" + ", ".join(f"{k}: {_fmt(v)}" for k, v in x.items()) + "}"
    return str(x)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m nec_casadi.reproduce.claims", description=__doc__)
    p.add_argument("dir", help="the --out directory of nec reproduce (e.g. docs/figures)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        res = claims(args.dir)
    except InputError as exc:
        print(f"claims: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    for fig, r in res.items():
        print(f"== {fig}")
        for k, v in r.items():
            print(f"  {k}: {_fmt(v)}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
