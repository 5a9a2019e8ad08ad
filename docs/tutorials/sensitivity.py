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
# # Sensitivity maps and Sobol indices
#
# Which design values of a controller matter, and where does it stop working? A `[sweep]` runs the
# study's samples at every point of a grid of one or two design values (a map); a `[sobol]` table
# gives Sobol indices of the figures with respect to every randomised input, design values and
# operating conditions alike, each with a bootstrap interval. Both run through the study runner
# (resumable, on local devices or Dask) and are what `jaxwind sweep STUDY --out DIR` runs.

# %%
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

import jaxwind as jw
from jaxwind import sensitivity

pd.set_option("display.width", 120)
SMALL = os.environ.get("JAXWIND_TUTORIAL_SMALL") == "1"  # the tests' setting: small sizes
OUT = Path(os.environ.get("JAXWIND_TUTORIAL_OUT", "tutorial-runs")) / "sensitivity"
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The study
#
# The IBC's gains `kp` and `ki` in full-load turbulence with the benchmark's actuator faults. The
# `[sweep]` puts `kp` and `ki` on a log grid (the study's samples are replicated at every grid point on
# common random numbers); the `[design]` ranges are the ranges the Sobol design draws them from.

# %%
samples, n_grid, base, duration = (4, 2, 8, 60) if SMALL else (16, 4, 64, 200)
study_file = OUT / "study.toml"
study_file.write_text(f"""
[study]
name = "ibc-sensitivity"
samples = {samples}
chunk_size = 256
duration_s = {duration}
eval_start_s = 20
seed = 3
sampling = "lhs"

[[controllers]]
kind = "ibc"

[inputs]
wind_speed = {{dist = "uniform", low = 14, high = 24}}
turbulence = {{dist = "choice", values = ["A", "B", "C"]}}
fault_kind = {{dist = "choice", values = ["none", "PW", "HL", "HAC"]}}
fault_onset_s = 20
fault_duration_s = {duration // 2}

[design]
kp = {{dist = "loguniform", low = 1.0, high = 16.0}}
ki = {{dist = "loguniform", low = 0.25, high = 4.0}}

[loads]
enabled = false

[sweep]
kp = {{low = 1.0, high = 16.0, n = {n_grid}, scale = "log"}}
ki = {{low = 0.25, high = 4.0, n = {n_grid}, scale = "log"}}

[sobol]
base_samples = {base}
figures = ["C1", "C2", "max_overspeed", "gen_speed_rms_error"]
""")
study = jw.load_study(study_file)
print(study.sweep.axis_values())

# %% [markdown]
# ## The map
#
# `run_sweep` returns every run (one row per grid point and sample); `summarize_sweep` the mean and 95th
# percentile of C1-C3 at each grid point and the share of runs that diverged (were flagged).

# %%
runs = sensitivity.run_sweep(study, OUT / "sweep", progress=False)
summary = sensitivity.summarize_sweep(runs, study.sweep.names)
print(summary[["kp", "ki", "n", "diverged_rate", "C1_mean", "C2_mean", "C2_p95"]].round(6).to_string(index=False))

# %%
grid = summary.pivot(index="ki", columns="kp", values="C2_mean")
fig, ax = plt.subplots(figsize=(5, 3.8))
im = ax.pcolormesh(np.arange(grid.shape[1] + 1), np.arange(grid.shape[0] + 1), grid.to_numpy(), cmap="viridis")
ax.set_xticks(np.arange(grid.shape[1]) + 0.5, [f"{v:.3g}" for v in grid.columns])
ax.set_yticks(np.arange(grid.shape[0]) + 0.5, [f"{v:.3g}" for v in grid.index])
ax.set_xlabel("kp (deg/(rad/s))")
ax.set_ylabel("ki (deg/(rad/s)/s)")
fig.colorbar(im, label="mean C2 (rad/s)")
ax.set_title("IBC: mean torsion rate C2 over the gains")
fig.savefig(OUT / "map_c2.png", dpi=90)

# %% [markdown]
# ## Sobol indices
#
# `S1` is the share of a figure's variance due to an input alone (first order), `ST` the share it has a
# part in, interactions included (total order); each comes with a 95 % bootstrap interval over the base
# samples. A design value with `ST` near zero can be left at its default; an interval wider than
# `max_half_width` is warned about, and at small `base_samples` (the small setting here) the indices
# mean little: the point is the table you get.

# %%
sob = sensitivity.run_sobol(study, OUT / "sobol", progress=False)
cols = [c for c in ("output", "input", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high") if c in sob.table]
print(sob.table[cols].round(3).to_string(index=False))
for w in sob.warnings[:3]:
    print("warning:", w)

# %%
tab = sob.table[sob.table.output == "C2"]
fig, ax = plt.subplots(figsize=(5.5, 3.2))
x = np.arange(len(tab))
ax.bar(x - 0.2, tab.S1, 0.4, label="S1 (first order)")
ax.bar(x + 0.2, tab.ST, 0.4, label="ST (total)")
ax.set_xticks(x, tab.input)
ax.set_ylabel("Sobol index of C2")
ax.legend()
fig.savefig(OUT / "sobol_c2.png", dpi=90)
