"""Plots of a benchmark document: median time per solve against n (m = 4) and
against m (n = 100), one line per method (log scale).

References: issue 8 (plot of time against n and against m).
"""

from __future__ import annotations

import re
from pathlib import Path

CASE = re.compile(r"^m(\d+)_n(\d+)_1px$")


def _series(doc: dict, fixed: str, value: int) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for r in doc["results"]:
        mt = CASE.match(r["case"])
        if not mt or r.get("status") != "ok" or r.get("time_s_median") is None:
            continue
        m, n = int(mt.group(1)), int(mt.group(2))
        if (fixed == "m" and m == value) or (fixed == "n" and n == value):
            out.setdefault(r["method"], []).append((n if fixed == "m" else m, r["time_s_median"]))
    return {k: sorted(v) for k, v in out.items() if len(v) >= 2}


def write_plots(doc: dict, folder: str | Path) -> list[Path]:
    """bench_time_vs_n.png (m = 4) and bench_time_vs_m.png (n = 100) into ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for fixed, value, xlabel, fname in (("m", 4, "n (points), m = 4 views", "bench_time_vs_n.png"),
                                        ("n", 100, "m (views), n = 100 points", "bench_time_vs_m.png")):
        series = _series(doc, fixed, value)
        fig, ax = plt.subplots(figsize=(8.0, 4.2))
        for i, (name, pts) in enumerate(sorted(series.items())):
            xs, ys = zip(*pts)
            ours = name.startswith("nec_")
            # markers cycle too: more methods than the 10 default colours
            ax.plot(xs, [y * 1e3 for y in ys], marker="os^Dvp*"[i % 7], label=name, lw=2.4 if ours else 1.2,
                    ls="-" if ours or name.startswith("ipopt_") else "--")
        ax.set_yscale("log")
        if fixed == "m":
            ax.set_xscale("log")
        else:
            ax.set_xticks(sorted({x for pts in series.values() for x, _ in pts}))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("median time per solve (ms)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # outside: no line hidden
        ax.set_title("1 px noise, Table 6.1 scenes")
        fig.tight_layout()
        path = folder / fname
        tmp = path.with_name(path.stem + ".tmp.png")
        fig.savefig(tmp, dpi=110)
        plt.close(fig)
        tmp.replace(path)
        paths.append(path)
    return paths
