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
# # Figure 6.3 (Simulation 2): axis-dependency profile
#
# Ma, Vidal, Hsu, Sastry (2001), Section 6.3: the three-view normalized
# epipolar constraint (4.18) for all nine combinations of translation and
# rotation axis, the same for both consecutive motions (XX-XX, XY-XY, ...,
# ZZ-ZZ), 3 px noise, T/R 1, 100 trials each. XX-XX, YY-YY and ZZ-ZZ are
# rectilinear (collinear camera centres), a case the bilinear constraints
# cannot fully determine.
#
# Environment: `NEC_TRIALS` (default 100), `NEC_JOBS`, `NEC_SEED`, `NEC_OUT`.
# Shell: `nec reproduce fig6.3 --trials 100 --seed 0 --out DIR`.

# %%
import os
import tempfile

from IPython.display import Image, display

from nec_casadi.studies.reproduce import reproduce_figure

TRIALS = int(os.environ.get("NEC_TRIALS", "100"))
JOBS = int(os.environ["NEC_JOBS"]) if os.environ.get("NEC_JOBS") else None
SEED = int(os.environ.get("NEC_SEED", "0"))
OUT = os.environ.get("NEC_OUT") or tempfile.mkdtemp(prefix="nec-fig6_3-")

run = reproduce_figure("fig6.3", trials=TRIALS, seed=SEED, out=OUT, jobs=JOBS, progress=False)
summary = run.summary
print(f"{len(run.results)} trials in {run.wall_seconds:.1f} s ({run.status})")

# %%
print("motions  rect  rotation (deg)      translation (deg)   scale error   statuses")
for motions, e in summary["combinations"].items():
    print(
        f"{motions}    {'*' if e['rectilinear'] else ' '}   "
        f"{e['rotation_deg_mean']:6.3f} +- {e['rotation_deg_std']:6.3f}   "
        f"{e['translation_deg_mean']:6.3f} +- {e['translation_deg_std']:6.3f}   "
        f"{100 * e['scale_error_mean']:6.2f}%     {e['status_counts']}"
    )

# %% [markdown]
# The paper's claims: rectilinear cases are comparable to generic ones, and the
# error is larger when the translation is along Z.

# %%
combos = summary["combinations"]
by_axis = {
    a: sum(e["translation_deg_mean"] for k, e in combos.items() if k[0] == a) / 3 for a in "XYZ"
}
print("mean translation error by translation axis (deg):", by_axis)
print("Z hardest:", max(by_axis, key=by_axis.get) == "Z")

# %%
display(Image(filename=str(run.files["png"])))
