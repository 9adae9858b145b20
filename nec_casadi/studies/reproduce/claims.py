"""Check the paper's three simulation claims against the outputs of ``nec reproduce``.

``python -m nec_casadi.studies.reproduce.claims DIR [--json]`` reads the summaries and
per-trial CSVs that ``nec reproduce fig6.2|fig6.3|fig6.4 --out DIR`` wrote and
prints, claim by claim, the numbers quoted in docs/reproduce.md:

1. multi-view beats two-view beats 8-point (Figure 6.2): the order of the mean
   errors at every noise level, and paired win rates (the share of trials in which
   one method's pair-averaged error is below the other's on the same scene);
2. translation along Z is the hardest (Figure 6.3): errors grouped by translation axis;
3. the relative scale is a statistically stable solution even under rectilinear
   motion (Figure 6.4): centre, spread, share within 10% of the truth, and a
   Shapiro-Wilk normality test of the middle 90% of the estimates.

It also prints the solver side of each figure: the Newton status counts, the
median scale error of the trials that converged and of those that did not
(``stalled_ill_conditioned``, ``max_iterations``, ...), and for Figure 6.2 the
heavy tail (trials whose translation error is far off) and the number of pair
translation errors above 90 deg (a reversed translation).

References: paper Sections 6.2-6.4, Comment 5.
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from collections.abc import Container, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from nec_casadi.data.tracks import parse_json, read_text_file
from nec_casadi.errors import InputError
from nec_casadi.status import CONVERGED


def _load(path: Path):
    """A summary (JSON, by :func:`~nec_casadi.data.tracks.parse_json`) or the rows of a per-trial CSV; an
    unreadable, non-UTF-8 or malformed file is an InputError naming it."""
    try:
        text = read_text_file(path)
    except InputError as exc:
        raise InputError(f"{exc} (run nec reproduce first)") from None
    if path.suffix == ".json":
        return parse_json(text, str(path))
    try:
        return list(csv.DictReader(io.StringIO(text)))
    except csv.Error as exc:
        raise InputError(f"{path}: malformed CSV ({exc})") from None


@contextmanager
def _reading(path: Path, figure: str) -> Iterator[None]:
    """Within it, a missing key or column or a value of the wrong type (KeyError, TypeError, ValueError, ...)
    met in the values :func:`_load` read from path is a one-line InputError naming path."""
    what, key = ("a summary", "key") if path.suffix == ".json" else ("a trial table", "column")
    try:
        yield
    except InputError:
        raise
    except KeyError as exc:
        raise InputError(f"{path}: not {what} of nec reproduce {figure} (no {key} {exc.args[0]!r})") from None
    except (TypeError, ValueError, AttributeError, IndexError) as exc:
        detail = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise InputError(f"{path}: not {what} of nec reproduce {figure} ({detail})") from None


def _is_number(x) -> bool:
    """A JSON number (not a bool) or None (the summaries' value where no trial gave a finite one)."""
    return x is None or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _numbers(v, name: str) -> list:
    """v if it is a list of numbers (or None), else a TypeError naming it."""
    if not isinstance(v, list) or not all(_is_number(x) for x in v):
        raise TypeError(f"{name} is not a list of numbers")
    return v


def _number_fields(e: dict, keys: tuple[str, ...], name: str) -> dict:
    """e if each of its keys holds a number (or None), else a KeyError or TypeError naming the first that does not."""
    for k in keys:
        if not _is_number(e[k]):
            raise TypeError(f"{name}.{k} is not a number")
    return e


def _differences(a: list, b: list) -> list:
    """b - a level by level, None where either is None."""
    return [None if x is None or y is None else y - x for x, y in zip(a, b)]


def _per_trial(rows, method: str, setting: int, what: str) -> dict[int, float]:
    return {int(r["trial"]): float(r[f"{what}_deg_mean"]) for r in rows
            if r["method"] == method and int(r["setting_index"]) == setting and r[f"{what}_deg_mean"]}


# Newton statuses that end at a minimum (``converged_degenerate``: at a minimum with a
# flat Hessian direction); every other status (``stalled_ill_conditioned``,
# ``max_iterations``, ``trust_region_collapsed``, ``non_finite``, ``error: ...``) did not.
CONVERGED_STATUSES = tuple(sorted(s.value for s in CONVERGED))
FAR_OFF_DEG = 45.0  # a trial's pair-averaged translation error above this is "far off"
REVERSED_DEG = 90.0  # a pair's translation error above this: the direction is (nearly) reversed


def _float(v: str) -> float:
    return float(v) if v not in ("", None) else float("nan")


def _median(v) -> float | None:
    v = np.asarray([x for x in v if np.isfinite(x)], dtype=float)
    return float(np.median(v)) if v.size else None


def status_groups(rows, method: str, setting: int) -> dict:
    """Trial count and median scale error of the converged and of the other trials."""
    out = {}
    for name, keep in (("converged", True), ("not_converged", False)):
        g = [r for r in rows if r["method"] == method and int(r["setting_index"]) == setting
             and (r["status"] in CONVERGED_STATUSES) == keep]
        out[name] = {"n": len(g), "scale_error_median": _median([_float(r["scale_error"]) for r in g])}
    return out


def reversed_pairs(rows, method: str, setting: int) -> int:
    """How many pair translation errors of the method exceed :data:`REVERSED_DEG`."""
    keys = [k for k in (rows[0] if rows else {}) if k.startswith("translation_deg_") and k[-1].isdigit()]
    return sum(_float(r[k]) > REVERSED_DEG for r in rows
               if r["method"] == method and int(r["setting_index"]) == setting for k in keys)


def far_off_trials(rows, setting: int, methods: tuple[str, ...]) -> list[dict]:
    """Trials where some method's pair-averaged translation error exceeds :data:`FAR_OFF_DEG`."""
    by_trial: dict[int, dict] = {}
    for r in rows:
        if int(r["setting_index"]) == setting and r["method"] in methods:
            by_trial.setdefault(int(r["trial"]), {})[r["method"]] = _float(r["translation_deg_mean"])
    return [{"trial": t, **{m: e.get(m, float("nan")) for m in methods}}
            for t, e in sorted(by_trial.items())
            if any(v > FAR_OFF_DEG for v in e.values())]


def win_rate(rows, a: str, b: str, setting: int, what: str) -> float:
    """Share of trials (where both succeeded) in which method a's error is below method b's."""
    ea, eb = _per_trial(rows, a, setting, what), _per_trial(rows, b, setting, what)
    common = sorted(set(ea) & set(eb))
    return float(np.mean([ea[t] < eb[t] for t in common])) if common else float("nan")


def summary_fig6_2(s: dict) -> dict:
    """The part of claim 1 read from the summary alone (``win_rates`` left empty for the trials to fill).

    A level where a method has no mean (every trial failed) has an order of None."""
    m = s["methods"]
    out = {"noise_px": _numbers(s["noise_px"], "noise_px"), "trials": s["trials"], "order_holds": {},
           "win_rates": {}}
    for what in ("rotation", "translation"):
        key = f"{what}_deg_mean"
        mv, tv, ep = (_numbers(m[k][key], f"methods.{k}.{key}") for k in ("multi_view", "two_view", "eight_point"))
        out["order_holds"][what] = [None if None in (a, b, c) else a < b < c for a, b, c in zip(mv, tv, ep)]
        if "constrained" in m:
            c = _numbers(m["constrained"][key], f"methods.constrained.{key}")
            out.setdefault("constrained_minus_multi_view", {})[what] = _differences(mv, c)
    med = s.get("medians", {})
    if med:
        out["translation_deg_median"] = {k: v["translation_deg_median"] for k, v in med.items()}
        if "constrained" in med:
            out["constrained_minus_multi_view_median"] = {
                what: _differences(med["multi_view"][f"{what}_deg_median"], med["constrained"][f"{what}_deg_median"])
                for what in ("rotation", "translation")}
    out["status_counts"] = {k: v for k, v in s.get("status_counts", {}).items() if k != "eight_point"}
    return out


def claim_fig6_2(d: Path) -> dict:
    """Claim 1 from fig6_2_summary.json and fig6_2_trials.csv; a malformed one is an InputError naming it."""
    s_path, t_path = d / "fig6_2_summary.json", d / "fig6_2_trials.csv"
    s, rows = _load(s_path), _load(t_path)
    with _reading(s_path, "fig6.2"):
        out = summary_fig6_2(s)
        nonlinear = tuple(k for k in ("two_view", "multi_view", "constrained") if k in s["methods"])
    levels = range(len(out["noise_px"]))
    with _reading(t_path, "fig6.2"):
        for what in ("rotation", "translation"):
            out["win_rates"][what] = {f"{a}<{b}": [win_rate(rows, a, b, k, what) for k in levels]
                                      for a, b in (("multi_view", "two_view"), ("two_view", "eight_point"))}
        out["reversed_pairs"] = {k: [reversed_pairs(rows, k, i) for i in levels] for k in nonlinear}
        out["far_off_trials_at_highest_noise"] = far_off_trials(rows, len(levels) - 1, ("eight_point", *nonlinear))
    return out


def _mean_of(values) -> float | None:
    """The mean of the values that are not None (a combination where every trial failed has None), or None."""
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _largest(d: dict, value) -> str | None:
    """The key of d with the largest value(d[key]) that is not None, or None."""
    keys = [k for k in d if value(d[k]) is not None]
    return max(keys, key=lambda k: value(d[k])) if keys else None


def summary_fig6_3(combos: dict) -> dict:
    """The part of claim 2 read from the summary's combinations alone (a combination whose means are None,
    every trial failed, is left out of the means over combinations)."""
    means = ("translation_deg_mean", "translation_deg_median", "rotation_deg_mean")
    combos = {k: _number_fields(e, means, f"combinations.{k}") for k, e in combos.items()}
    axis = {}
    for a in "XYZ":
        g = [e for k, e in combos.items() if k[0] == a]
        axis[a] = {"translation_deg_mean": _mean_of(e["translation_deg_mean"] for e in g),
                   "translation_deg_median_of_combinations_mean": _mean_of(e["translation_deg_median"] for e in g),
                   "rotation_deg_mean": _mean_of(e["rotation_deg_mean"] for e in g)}
    rect = [e["translation_deg_mean"] for e in combos.values() if e["rectilinear"]]
    gen = [e["translation_deg_mean"] for e in combos.values() if not e["rectilinear"]]
    return {"by_translation_axis": axis,
            "hardest_axis_by_mean": _largest(axis, lambda e: e["translation_deg_mean"]),
            "hardest_axis_by_median": _largest(axis, lambda e: e["translation_deg_median_of_combinations_mean"]),
            "rectilinear_translation_deg_mean": _mean_of(rect),
            "generic_translation_deg_mean": _mean_of(gen),
            "worst_combination": _largest(combos, lambda e: e["translation_deg_mean"]),
            "status_counts": {k: e["status_counts"] for k, e in combos.items()}}


def claim_fig6_3(d: Path) -> dict:
    """Claim 2 from fig6_3_summary.json and fig6_3_trials.csv; a malformed one is an InputError naming it."""
    s_path, t_path = d / "fig6_3_summary.json", d / "fig6_3_trials.csv"
    s, rows = _load(s_path), _load(t_path)
    with _reading(s_path, "fig6.3"):
        combos = s["combinations"]
        out, method = summary_fig6_3(combos), s["method"]
    with _reading(t_path, "fig6.3"):
        out["scale_error_by_status"] = {k: status_groups(rows, method, i) for i, k in enumerate(combos)}
    return out


def jarque_bera_p(v: np.ndarray) -> float:
    """p-value of the Jarque-Bera normality test (no scipy): JB = n/6 (S^2 + (K-3)^2/4).

    S is the sample skewness and K the kurtosis; under normality JB is asymptotically
    chi-square with 2 degrees of freedom, whose survival function is exp(-JB/2).  Applied
    to the middle 90% of a sample (as here) it is a rough indicator: a trimmed normal
    sample has K < 3 and gives small p for large n.
    """
    v = np.asarray(v, float)
    if v.size < 8 or float(np.std(v)) == 0.0:
        return float("nan")
    z = (v - v.mean()) / v.std()
    S, K = float(np.mean(z**3)), float(np.mean(z**4))
    return float(np.exp(-v.size / 6.0 * (S**2 + (K - 3.0) ** 2 / 4.0) / 2.0))


def scale_stats(scales: list, true: float) -> dict:
    v = np.array([x for x in scales if x is not None], dtype=float)
    lo, hi = np.percentile(v, [5, 95])
    mid = v[(v >= lo) & (v <= hi)]
    p = jarque_bera_p(mid)
    return {"n": int(v.size), "min": float(v.min()), "max": float(v.max()),
            "mean": float(v.mean()), "median": float(np.median(v)),
            "std": float(v.std()), "mad": float(np.median(np.abs(v - np.median(v)))),
            "within_10pct": float(np.mean(np.abs(v - true) <= 0.1 * true)),
            "jarque_bera_p_middle_90pct": p}


def summary_fig6_4(s: dict, skip: Container[str]) -> dict[str, tuple[int, dict]]:
    """Per case "name motions" not in skip: its setting index and the part of claim 3 read from the summary."""
    out = {}
    for k, (name, c) in enumerate(s["cases"].items()):
        key = f"{name} {c['motions']}"
        if key not in skip:
            out[key] = (k, {**scale_stats(_numbers(c["scales"], f"cases.{name}.scales"), s["true_scale"]),
                            "status_counts": c["status_counts"]})
    return out


def claim_fig6_4(d: Path) -> dict:
    """Claim 3 from every fig6_4*_summary.json and its trials CSV; a malformed one is an InputError naming it."""
    out = {}
    for s_path in sorted(d.glob("fig6_4*_summary.json")):
        t_path = s_path.with_name(s_path.name.replace("_summary.json", "_trials.csv"))
        s, rows = _load(s_path), _load(t_path)
        with _reading(s_path, "fig6.4"):
            cases, method = summary_fig6_4(s, out), s["method"]
        with _reading(t_path, "fig6.4"):
            for key, (k, stats) in cases.items():
                out[key] = {**stats, "scale_error_by_status": status_groups(rows, method, k)}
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
    p = argparse.ArgumentParser(prog="python -m nec_casadi.studies.reproduce.claims", description=__doc__)
    p.add_argument("dir", help="the --out directory of nec reproduce (e.g. docs/figures)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        res = claims(args.dir)
    except InputError as exc:
        print(f"claims: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        from nec_casadi.report.output import json_text

        print(json_text(res, indent=1))
        return 0
    for fig, r in res.items():
        print(f"== {fig}")
        for k, v in r.items():
            if isinstance(v, dict) and v and any(isinstance(x, (dict, list)) for x in v.values()):
                print(f"  {k}:")
                for kk, vv in v.items():
                    print(f"    {kk}: {_fmt(vv)}")
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
                print(f"  {k}:")
                for vv in v:
                    print(f"    {_fmt(vv)}")
            else:
                print(f"  {k}: {_fmt(v)}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
