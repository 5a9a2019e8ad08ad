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
# # A ROSCO DISCON.IN on its turbine
#
# A ROSCO user has a `DISCON.IN` tuned for a turbine. jaxwind runs ROSCO 2.10's collective pitch
# controller and its torque controller from that file as the Fortran source computes them
# ([ROSCO](../how-to/rosco.md)), on the turbine the file was made for. This tutorial runs ROSCO's
# NREL-5MW example file (shipped in the tests' data) on the NREL 5-MW reference turbine
# (`jw.turbine("nrel5mw")`), in turbulence at three mean winds, all in one batch; then shows what
# happens with a mode jaxwind does not model.

# %%
import os
import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import jaxwind as jw
from jaxwind.rosco import ROSCOTorque, read_discon, rosco_controller

SMALL = os.environ.get("JAXWIND_TUTORIAL_SMALL") == "1"  # the tests' setting: small sizes
OUT = Path(os.environ.get("JAXWIND_TUTORIAL_OUT", "tutorial-runs")) / "rosco"
OUT.mkdir(parents=True, exist_ok=True)
DISCON = Path("tests/data/rosco/NREL-5MW/DISCON.IN")  # ROSCO's NREL-5MW example, with its Cp_Ct_Cq file

# %% [markdown]
# ## The file and the turbine
#
# `read_discon` gives the file's values by name; `rosco_controller` builds the pitch controller,
# checking every mode of the file (a mode that changes the pitch or torque and that jaxwind does not
# model is refused), and `ROSCOTorque.from_discon` the torque controller of the same file
# (`VS_ControlMode = 2`: tip-speed-ratio tracking on the wind-speed estimate).

# %%
d = read_discon(DISCON)
print({k: d[k] for k in ("PC_ControlMode", "VS_ControlMode", "SS_Mode", "PS_Mode", "WE_Mode", "PC_RefSpd", "VS_RtPwr")})
params = jw.turbine("nrel5mw")
pitch = rosco_controller(DISCON, params=params)
torque = ROSCOTorque.from_discon(DISCON)
print(f"rated generator speed of the turbine {float(params.generator.rated_gen_speed):.1f} rad/s, "
      f"PC_RefSpd of the file {float(pitch.ref_gen_speed):.1f} rad/s")

# %% [markdown]
# ## Three turbulent winds in one batch
#
# A per-turbine mean wind makes a batch: here 10, 14 and 18 m/s with IEC class B turbulence (the
# rotor-effective wind), float32, every 0.1 s recorded (float64 needs `jax.config.update("jax_enable_x64", True)` first).

# %%
duration = 120.0 if SMALL else 600.0
means = np.array([10.0, 14.0, 18.0])
result = jw.simulate(
    pitch, jw.turbulent_wind(means, turbulence="B", rotor_average=True, rotor_radius=float(params.rotor_radius),
                             hub_height=float(params.tower.hub_height)),
    torque=torque, params=params,
    config=jw.SimConfig(duration_s=duration, eval_start_s=30.0, dtype="float32", record_every_s=0.1), key=4)
m = result.metrics_frame()
m.insert(0, "wind_speed", means)
print(m[["wind_speed", "flagged", "gen_speed_rms_error", "max_overspeed", "mean_power", "gen_power_std",
         "mean_pitch_deg", "pitch_travel_deg"]].round(3).to_string(index=False))

# %%
fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
for j, v in enumerate(means):
    tr = result.trajectory(j)
    axes[0].plot(tr.time_s, tr.gen_speed, label=f"{v:g} m/s")
    axes[1].plot(tr.time_s, tr.pitch_deg)
    axes[2].plot(tr.time_s, tr.gen_power / 1e6)
axes[0].axhline(float(pitch.ref_gen_speed), color="k", lw=0.8, ls="--")
axes[0].set_ylabel("gen. speed (rad/s)")
axes[1].set_ylabel("pitch (deg)")
axes[2].set_ylabel("power (MW)")
axes[2].set_xlabel("time (s)")
axes[0].legend(ncol=3)
fig.tight_layout()
fig.savefig(OUT / "rosco_nrel5mw.png", dpi=90)

# %% [markdown]
# ## A mode jaxwind does not model
#
# Switch on ROSCO's tower damper (`TD_Mode = 1`) in a copy of the file: jaxwind refuses it and says
# how to run without it. With `ignore_modes` (`--rosco-ignore TD_Mode` on the command line) it runs
# without that mode and records that it did.

# %%
copy = OUT / "DISCON_td.IN"
text = DISCON.read_text().replace("0                   ! TD_Mode", "1                   ! TD_Mode")
copy.write_text(text)
shutil.copy(DISCON.parent / d["PerfFileName"].strip('"'), OUT / d["PerfFileName"].strip('"'))
try:
    rosco_controller(copy, params=params)
except ValueError as err:
    print("refused:", str(err)[:300])
relaxed = rosco_controller(copy, params=params, ignore_modes=("TD_Mode",))
print("runs without:", relaxed.ignored_modes)
