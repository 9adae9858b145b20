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
# # Figure 6.4 (Simulation 3): the relative scale under rectilinear motion
#
# Ma, Vidal, Hsu, Sastry (2001), Section 6.4 and Comment 5: histograms of the
# relative scale |p2| / |p1| (true value 2) estimated by the three-view
# normalized epipolar constraint, 3 px, T/R 1, 100 trials, for rectilinear
# motion (XX-XX; set `NEC_RECTILINEAR=ZZ-ZZ` for another) and generic motion
# (XX-YY). The paper: both histograms look Gaussian, centred at the true scale.
#
# Environment: `NEC_TRIALS` (default 100), `NEC_JOBS`, `NEC_SEED`, `NEC_OUT`,
# `NEC_RECTILINEAR`. Shell: `nec reproduce fig6.4 --trials 100 --rectilinear XX-XX --out DIR`.

# %%
import os
import tempfile

import numpy as np
from IPython.display import Image, display

from nec_casadi.studies.reproduce import reproduce_figure

TRIALS = int(os.environ.get("NEC_TRIALS", "100"))
JOBS = int(os.environ["NEC_JOBS"]) if os.environ.get("NEC_JOBS") else None
SEED = int(os.environ.get("NEC_SEED", "0"))
RECTILINEAR = os.environ.get("NEC_RECTILINEAR", "XX-XX")
OUT = os.environ.get("NEC_OUT") or tempfile.mkdtemp(prefix="nec-fig6_4-")

run = reproduce_figure(
    "fig6.4", trials=TRIALS, seed=SEED, out=OUT, jobs=JOBS, progress=False, rectilinear=RECTILINEAR
)
summary = run.summary
print(f"{len(run.results)} trials in {run.wall_seconds:.1f} s ({run.status})")

# %%
for name, c in summary["cases"].items():
    s = np.array([np.nan if v is None else v for v in c["scales"]])
    s = s[np.isfinite(s)]
    within = np.mean(np.abs(s - summary["true_scale"]) <= 0.1 * summary["true_scale"])
    print(
        f"{name:12s} {c['motions']}: mean {c['mean']:.3f}, median {c['median']:.3f}, "
        f"std {c['std']:.3f}; within 10% of the truth: {100 * within:.0f}% of {s.size}; "
        f"statuses {c['status_counts']}"
    )

# %%
display(Image(filename=str(run.files["png"])))
