# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---


# %% [markdown]
# # Gradient tuning and its held-out table
#
# `jaxwind tune` tunes a controller's declared design values (`tunable`) on a batch of training
# turbines, by gradients through the whole simulation and by derivative-free methods of the same
# budget, and then judges every result on *held-out* turbines: other winds, faults and noise. This
# tutorial tunes the IBC's `kp` and `ki` from a deliberately poor start and reads the held-out table.
# Every option of `[tune]` is in [tuning the design values](../how-to/tuning.md).

# %%
import json
import os
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

import jaxwind as jw
from jaxwind.tuning import tune

pd.set_option("display.width", 120)
SMALL = os.environ.get("JAXWIND_TUTORIAL_SMALL") == "1"  # the tests' setting: small sizes
OUT = Path(os.environ.get("JAXWIND_TUTORIAL_OUT", "tutorial-runs")) / "tuning"
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The study and its `[tune]` table
#
# The start is the IBC with `kp = 0.8`, `ki = 0.15`: too soft, so the rotor over-speeds in gusts.
# `train_samples` turbines make the training risk each method minimises; `holdout_samples` other
# turbines judge the results. `iterations` is the gradient's budget; every other method gets the same
# budget in forward-equivalents (a gradient evaluation costs one forward run plus the backward pass's
# measured cost).

# %%
train, holdout, iters, duration = (4, 4, 1, 30) if SMALL else (16, 48, 8, 150)
study_file = OUT / "study.toml"
study_file.write_text(f"""
[study]
name = "ibc-tuning"
samples = {holdout}
duration_s = {duration}
eval_start_s = {duration // 4}
seed = 5

[[controllers]]
kind = "ibc"
kp = 0.8
ki = 0.15

[inputs]
wind_speed = {{dist = "uniform", low = 14, high = 24}}
turbulence = "B"

[loads]
enabled = false

[tune]
parameters = ["kp", "ki"]
methods = ["gradient", "random"]
iterations = {iters}
train_samples = {train}
holdout_samples = {holdout}
screen = false
""")
study = jw.load_study(study_file)
print(study.tune.methods, study.tune.parameters, study.tune.iterations)

# %%
res = tune(study, study.tune, OUT / "run", progress=False)
print("tuned:", res["tuned"])

# %% [markdown]
# ## The held-out table
#
# `tune_evaluation.csv` has one row per design on the held-out turbines: the `start`, and each
# method's incumbent at half (`@50`) and all (`@100`) of its budget. `risk` is the tuning objective
# (each turbine's C1, C2, C3 over the start's on the same turbine, saturated, plus a barrier against
# over-speed and stall; about 3 at the start by construction), `flagged` the held-out runs that failed,
# then the criteria themselves and the design values.

# %%
ev = pd.read_csv(OUT / "run" / "tune_evaluation.csv")
print(ev.round(4).to_string(index=False))

# %% [markdown]
# `tune_differences.csv` is how to read it: each final design against the start (and against the
# other methods), the mean paired difference of the held-out risk over the same held-out turbines with
# its 95 % bootstrap interval. A design is *better* only where the whole interval lies below zero: a
# lower training risk alone can be the training batch's noise.

# %%
d = pd.read_csv(OUT / "run" / "tune_differences.csv")
print(d.round(4).to_string(index=False))

# %%
tuned = json.loads((OUT / "run" / "tuned.json").read_text())
print({k: tuned[k] for k in ("tuned", "start") if k in tuned})
hist = pd.read_csv(OUT / "run" / "tune_history.csv")
fig, ax = plt.subplots(figsize=(5.5, 3.2))
for method, g in hist.groupby("method"):  # one row per evaluation: its cost and training risk
    ax.plot(g.forward_equivalents, g.risk.cummin(), marker=".", label=method)
ax.set_xlabel("budget spent (forward-equivalents)")
ax.set_ylabel("best training risk so far")
ax.legend()
fig.savefig(OUT / "convergence.png", dpi=90)

# %% [markdown]
# ## What to make of it
#
# Read the verdicts from `tune_differences.csv`, not from the training risk: a method is better than
# the start only where its whole interval is below zero, and better than another method only where the
# interval of their paired difference is. From a poor start with a handful of training turbines, a
# derivative-free method of the same budget can beat the gradient, whose steps follow one small batch's
# objective; the [tuning benchmark](../results/tuning-benchmark.md) measured when each wins (the number
# of training turbines mattered more than any option of the gradient) and why the full gradient over
# long horizons can point the wrong way (`segment_s`, `turbine_clip`, `smoothing`). The returned design
# (`tuned.json`) also passes the screen by default (`screen = true`: closed-loop modes damped, no
# held-out run flagged); this tutorial switched it off to stay short.
