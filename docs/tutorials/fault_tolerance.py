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
# # A fault-tolerance study of your own controller
#
# You have a pitch controller of your own and want to know how it copes with the pitch-actuator
# faults of the FDI/FTC benchmark, next to the baseline IBC, over many winds. This tutorial writes a
# controller outside the package, registers it, runs a Monte Carlo study of both controllers on the
# same sampled winds and faults (common random numbers), writes the report and reads the results in
# pandas.

# %%
import os
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import matplotlib.pyplot as plt
import pandas as pd

pd.set_option("display.width", 120)

import jaxwind as jw
from jaxwind.analysis import write_report

SMALL = os.environ.get("JAXWIND_TUTORIAL_SMALL") == "1"  # the tests' setting: small sizes
OUT = Path(os.environ.get("JAXWIND_TUTORIAL_OUT", "tutorial-runs")) / "fault_tolerance"
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The controller
#
# A controller is a `@jw.pytree_dataclass`: its numeric fields are leaves (so a field may hold one
# value per turbine), options are `jw.static_field`s. It follows the protocol `jw.Controller`:
# `trim` gives the operating point it starts from, `init` its state, and `step` maps the state and
# the measurements to the next state and the pitch command (deg). Here: a PI on the low-passed
# generator speed whose integral is clamped to the pitch limits (anti-windup).

# %%
class ClampedPIState(NamedTuple):
    integral_deg: object  # the integral term, deg
    speed_filtered: object  # low-passed generator speed, rad/s


@jw.pytree_dataclass
class ClampedPI:
    kp: float = 3.0  # deg/(rad/s)
    ki: float = 0.8  # deg/(rad/s)/s
    filter_hz: float = 1.0  # low-pass corner on the measured generator speed, Hz
    name: str = jw.static_field("clamped-pi")

    measured = ("gen_speed",)  # the channels it reads (only these get sensor noise drawn)
    design_ranges = {"kp": (0.0, 100.0), "ki": (0.0, 100.0)}  # what a study may randomise
    tunable = {"kp": (0.3, 30.0), "ki": (0.08, 8.0)}  # what `jaxwind tune` may change

    def validate(self):
        pass

    def trim(self, params, wind_speed, torque):
        return jw.operating_point(params, wind_speed, torque)

    def init(self, trim, params):
        beta = jnp.clip(jnp.asarray(trim.pitch_deg), params.pitch.min_deg, params.pitch.max_deg)
        return ClampedPIState(beta, jnp.asarray(trim.state.gen_speed))

    def step(self, state, meas, params, dt):
        p = params.pitch
        a = 1.0 - jnp.exp(-2.0 * jnp.pi * self.filter_hz * dt)
        wf = state.speed_filtered + a * (meas.gen_speed - state.speed_filtered)
        e = wf - params.generator.rated_gen_speed
        out = jnp.clip(self.kp * e + state.integral_deg, p.min_deg, p.max_deg)
        integral = jnp.clip(state.integral_deg + dt * self.ki * e, p.min_deg, p.max_deg)
        return ClampedPIState(integral, wf), out, {}


jw.register_controller("clamped-pi", ClampedPI, replace=True)
print(jw.controller_kinds())

# %% [markdown]
# ## The study
#
# A study file names the controllers and a distribution for every randomised input. The winds are
# full-load turbulent winds of IEC classes A-C; each turbine gets one of the benchmark's actuator
# faults (or none) at a random onset, and a pitch bias. Every controller runs on every sample. In a
# study of your own, the controller lives in a module that the study names in `plugins`
# (see [the plugins guide](../how-to/plugins.md)); here it is registered in this process already.

# %%
samples, duration = (8, 90) if SMALL else (96, 400)
study_file = OUT / "study.toml"
study_file.write_text(f"""
[study]
name = "fault-tolerance"
samples = {samples}
chunk_size = {samples}
duration_s = {duration}
eval_start_s = 30
sampling = "lhs"
seed = 11

[[controllers]]
kind = "ibc"

[[controllers]]
kind = "clamped-pi"

[inputs]
wind_speed = {{dist = "uniform", low = 13, high = 24}}
turbulence = {{dist = "choice", values = ["A", "B", "C"]}}
fault_kind = {{dist = "choice", values = ["none", "PW", "HL", "HAC"]}}
fault_onset_s = {{dist = "uniform", low = 40, high = {duration // 2}}}
fault_duration_s = {{dist = "uniform", low = 20, high = {duration // 3}}}
bias_deg = {{dist = "uniform", low = -2, high = 2}}
bias_onset_s = 50

[thresholds]
max_overspeed = 0.10

[loads]
enabled = false
""")
study = jw.load_study(study_file)  # every key is checked here, before anything runs
print(study.samples, "samples x", [c.label for c in study.controllers])

# %%
results_path = jw.run_study(study, OUT / "run", progress=False)
report = write_report(OUT / "run")
print(results_path, report)

# %% [markdown]
# `run/results.parquet` has one row per (controller, sample): every sampled input and every figure.
# `report.md` and `report.html` beside it hold the statistics and figures of the whole study. Rerunning
# the same `run_study` resumes (finished chunks are kept); a different study in the same folder is refused.
#
# ## Reading the results

# %%
df = pd.read_parquet(results_path)
print(df[["controller", "sample", "wind_speed", "fault_kind", "C1", "C2", "max_overspeed", "flagged"]].head())

# %% [markdown]
# A *flagged* run is one that left the model's valid range or whose controller failed; it has no
# criteria (NaN), so a failure rate is read from `flagged`, and the criteria from the valid runs only
# ([failure flags](../concepts/failure-flags.md)).

# %%
summary = df.groupby(["fault_kind", "controller"]).agg(
    runs=("flagged", "size"), flagged=("flagged", "sum"),
    mean_C1=("C1", "mean"), p95_overspeed=("max_overspeed", lambda s: s.quantile(0.95)))
print(summary.round(5))

# %% [markdown]
# Because both controllers ran on the same samples, the comparison is pair by pair: the difference
# of a figure on each sample, then its mean.

# %%
wide = df.pivot(index="sample", columns="controller", values="C1")
paired = (wide["clamped-pi"] - wide["ibc"]).dropna()
print(f"C1, clamped-pi minus ibc over {paired.size} pairs: mean {paired.mean():+.2e}, "
      f"share of samples where clamped-pi is lower {float((paired < 0).mean()):.0%}")

fig, ax = plt.subplots(figsize=(6, 3.5))
for label, g in df.groupby("controller"):
    ax.scatter(g.wind_speed, g.C1, s=12, label=label)
ax.set_xlabel("mean wind speed (m/s)")
ax.set_ylabel("C1 (-)")
ax.set_yscale("log")
ax.legend()
ax.set_title("C1 of every run, by controller")
fig.savefig(OUT / "c1_vs_wind.png", dpi=90)
