"""PNG plots of the reproduced Figures 6.2-6.4 (matplotlib, Agg backend), from the summaries.

``make_figure(figure, summary)`` builds the matplotlib Figure from the JSON
summary of a figure; ``save_plot`` writes it as a PNG atomically (temporary
file + rename).

References: paper Figures 6.2, 6.3, 6.4.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nec_casadi.errors import InputError

LABELS = {
    "eight_point": "8-point linear (two views)",
    "two_view": "normalized epipolar, two views",
    "multi_view": "normalized epipolar, three views",
    "constrained": "constrained optimum (Ipopt)",
}
MARKERS = {"eight_point": "s", "two_view": "^", "multi_view": "o", "constrained": "x"}


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise InputError("plots need matplotlib (pip install 'nec-casadi[plots]')") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    from nec_casadi.report.output import write_text_atomic

    path = Path(path)
    write_text_atomic(path, writer=lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))
    return path


def _arr(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def figure_6_2(summary: dict):
    """Mean error (line) and +-1 std (band) against noise, rotation and translation panels."""
    plt = _pyplot()
    noise = np.array(summary["noise_px"], dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, what, title in ((axes[0], "rotation", "Rotation error"),
                            (axes[1], "translation", "Translation error")):
        for m, st in summary["methods"].items():
            mean, std = _arr(st[f"{what}_deg_mean"]), _arr(st[f"{what}_deg_std"])
            line, = ax.plot(noise, mean, marker=MARKERS.get(m, "."), label=LABELS.get(m, m))
            ax.fill_between(noise, np.maximum(mean - std, 0), mean + std, color=line.get_color(),
                            alpha=0.08)
        ax.set_xlabel("noise std (pixels)")
        ax.set_ylabel("mean error (degrees)")
        ax.set_title(title)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Figure 6.2 reproduced: {summary['motions']}, T/R {summary['tr_ratio']:g}, "
                 f"{summary['points']} points, {summary['trials']} trials per noise level "
                 f"(seed {summary['seed']}; band: +-1 std)", fontsize=9)
    return fig


def figure_6_3(summary: dict):
    """Bars of mean rotation and translation error per axis combination; rectilinear hatched."""
    plt = _pyplot()
    combos = list(summary["combinations"])
    entries = [summary["combinations"][c] for c in combos]
    x = np.arange(len(combos))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, what, title in ((axes[0], "rotation", "Rotation error"),
                            (axes[1], "translation", "Translation error")):
        mean = _arr([e[f"{what}_deg_mean"] for e in entries])
        std = _arr([e[f"{what}_deg_std"] for e in entries])
        med = _arr([e.get(f"{what}_deg_median") for e in entries])
        yerr = np.vstack([np.minimum(std, mean), std])
        bars = ax.bar(x, mean, yerr=yerr, capsize=3, color="tab:blue", alpha=0.8)
        ax.plot(x, med, "kD", ms=4)
        for b, e in zip(bars, entries):
            if e["rectilinear"]:
                b.set_color("tab:orange")
                b.set_hatch("//")
        ax.set_xticks(x)
        ax.set_xticklabels([c + (" *" if e["rectilinear"] else "") for c, e in zip(combos, entries)],
                           rotation=45, fontsize=8)
        ax.set_ylabel("error (degrees); bar: mean, whisker: +1 std")
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
        ax.set_ylim(bottom=0)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    axes[0].legend(handles=[Patch(color="tab:blue", alpha=0.8, label="mean, generic"),
                            Patch(facecolor="tab:orange", hatch="//", label="mean, rectilinear"),
                            Line2D([], [], color="k", marker="D", ls="", ms=4, label="median")],
                   fontsize=8)
    fig.suptitle(f"Figure 6.3 reproduced: three-view normalized epipolar constraint, "
                 f"{summary['noise_px']:g} px, T/R {summary['tr_ratio']:g}, {summary['trials']} "
                 f"trials each (* hatched: rectilinear; seed {summary['seed']})", fontsize=9)
    return fig


def figure_6_4(summary: dict):
    """Histograms of the estimated relative scale, rectilinear and generic, with the true scale."""
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator
    cases = summary["cases"]
    true = summary["true_scale"]
    fig, axes = plt.subplots(1, len(cases), figsize=(11, 4.2), sharex=True)
    axes = np.atleast_1d(axes)
    allv = np.concatenate([_arr(c["scales"]) for c in cases.values()])
    allv = allv[np.isfinite(allv)]
    lo, hi = (np.percentile(allv, 1), np.percentile(allv, 99)) if allv.size else (0.0, 2 * true)
    lo, hi = min(lo, 0.5 * true), max(hi, 1.5 * true)
    bins = np.linspace(lo, hi, 31)
    for ax, (name, c) in zip(axes, cases.items()):
        v = _arr(c["scales"])
        v = v[np.isfinite(v)]
        outside = int(np.sum((v < lo) | (v > hi)))
        ax.hist(np.clip(v, lo, hi), bins=bins, color="tab:green" if name == "generic" else "tab:orange",
                alpha=0.8)
        ax.axvline(true, color="k", ls="--", label=f"true scale {true:g}")
        if c["mean"] is not None:
            ax.axvline(c["mean"], color="tab:red", label=f"mean {c['mean']:.3f}")
        ax.set_title(f"{name} motion {c['motions']}: median {c['median']:.3f}, std {c['std']:.3f}"
                     if c["mean"] is not None else name, fontsize=9)
        if outside:
            ax.text(0.02, 0.97, f"{outside} outside the axis\n(drawn at its ends)", fontsize=8,
                    transform=ax.transAxes, va="top")
        ax.set_xlabel("estimated relative scale |p2| / |p1|")
        ax.set_ylabel("trials")
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: no 17.5 trials
        ax.legend(fontsize=8)
    fig.suptitle(f"Figure 6.4 reproduced: {summary['noise_px']:g} px, T/R {summary['tr_ratio']:g}, "
                 f"{summary['trials']} trials per case (seed {summary['seed']})", fontsize=9)
    return fig


BUILDERS = {"6.2": figure_6_2, "6.3": figure_6_3, "6.4": figure_6_4}


def make_figure(figure: str, summary: dict):
    """The matplotlib Figure of ``figure`` ("6.2", "6.3" or "6.4") from its summary."""
    return BUILDERS[figure](summary)


def save_plot(figure: str, summary: dict, path: Path) -> Path:
    """Write the PNG of ``figure`` from its summary (atomically) and return the path."""
    plt = _pyplot()
    fig = make_figure(figure, summary)
    try:
        return _save(fig, path)
    finally:
        plt.close(fig)
