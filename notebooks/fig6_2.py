# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Figure 6.2 (Simulation 1): multi-view vs two-view vs 8-point
#
# Ma, Vidal, Hsu, Sastry (2001), Section 6.2: rotation and translation errors
# (Section 6.1 measures, degrees) against the image noise for XX-YY motions,
# T/R ratio 1, 20 points, 3 views, 500 trials per noise level. Methods: the
# linear 8-point algorithm on each consecutive pair, the two-view normalized
# epipolar constraint (4.17) on each pair alone, the three-view normalized
# epipolar constraint (4.18), and (when `nec_casadi.comparisons.constrained` is installed)
# the constrained optimum (4.3)-(4.4) by Ipopt.
#
# Environment: `NEC_TRIALS` (trials per noise level, default the paper's 500),
# `NEC_JOBS` (worker processes, default all cores), `NEC_SEED` (default 0),
# `NEC_OUT` (output directory, default a temporary one).
# The same run from the shell: `nec reproduce fig6.2 --trials 500 --seed 0 --out DIR`.

# %%
import os
import tempfile

from IPython.display import Image, display

from nec_casadi.studies.reproduce import reproduce_figure

TRIALS = int(os.environ.get("NEC_TRIALS", "500"))
JOBS = int(os.environ["NEC_JOBS"]) if os.environ.get("NEC_JOBS") else None
SEED = int(os.environ.get("NEC_SEED", "0"))
OUT = os.environ.get("NEC_OUT") or tempfile.mkdtemp(prefix="nec-fig6_2-")

run = reproduce_figure("fig6.2", trials=TRIALS, seed=SEED, out=OUT, jobs=JOBS, progress=False)
summary = run.summary
print(f"{len(run.results)} trials in {run.wall_seconds:.1f} s ({run.status}); files: {run.files}")

# %% [markdown]
# Mean (and std) over the trials of the error averaged over the frame pairs 1-2 and 2-3.

# %%
noise = summary["noise_px"]
for what in ("rotation", "translation"):
    print(f"\n{what} error (deg), mean +- std over {summary['trials']} trials")
    print("method".ljust(14) + "".join(f"{n:>14g} px" for n in noise))
    for method, st in summary["methods"].items():
        cells = [
            "n/a" if m is None else f"{m:.3f} +- {s:.3f}"
            for m, s in zip(st[f"{what}_deg_mean"], st[f"{what}_deg_std"])
        ]
        print(method.ljust(14) + "".join(c.rjust(17) for c in cells))

# %% [markdown]
# The paper's claim: normalization among multiple images does better than
# normalization among pairs, which does better than the 8-point algorithm.

# %%
means = {m: summary["methods"][m]["translation_deg_mean"] for m in summary["methods"]}
order_holds = [
    mv <= tv <= ev
    for mv, tv, ev in zip(means["multi_view"], means["two_view"], means["eight_point"])
]
print("translation: multi_view <= two_view <= eight_point at each noise level:", order_holds)

# %%
display(Image(filename=str(run.files["png"])))
