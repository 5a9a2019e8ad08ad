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
# # A DLC 1.2 load study from TurbSim files
#
# IEC 61400-1's DLC 1.2 is power production in normal turbulence for fatigue: wind bins from cut-in
# to cut-out, several turbulent seeds per bin, each bin's damage-equivalent loads (DELs) weighted by
# the site's wind distribution into lifetime DELs, and the annual energy beside them. `jaxwind dlc`
# does all of it with jaxwind's own turbulence ([load cases](../how-to/load-cases.md)); this tutorial
# does it from a folder of TurbSim `.bts` full-field files instead, as a load engineer who already has
# them would, with jaxwind reading the files, running every seed of every bin in one batch and
# computing the loads with `jaxwind.loads` (pCrunch's conventions).

# %%
import os
import struct
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

import jaxwind as jw
from jaxwind import loads
from jaxwind.wind import load_wind_folder

pd.set_option("display.width", 120)
SMALL = os.environ.get("JAXWIND_TUTORIAL_SMALL") == "1"  # the tests' setting: small sizes
OUT = Path(os.environ.get("JAXWIND_TUTORIAL_OUT", "tutorial-runs")) / "dlc_turbsim"
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## The TurbSim files
#
# With TurbSim at hand, its `.bts` output goes straight into the folder below. So that this tutorial
# runs anywhere, it writes stand-ins in TurbSim's binary layout (`WrBinTURBSIM`): on a 5 x 5 grid of
# 30 m around the 87 m hub, a Kaimal hub-height series of the IEC class B standard deviation
# (`jw.kaimal_psd`, `jw.iec_sigma`) with a power-law shear and a little uncorrelated noise per point.
# The stand-in is coherent over the whole disk, so its rotor average keeps all of the hub's
# turbulence and its loads come out higher than TurbSim's coherent field would give.

# %%
def write_bts(path, time_s, u, z_hub=87.0, dy=30.0, dz=30.0):
    """u of shape (nt, ny, nz) in TurbSim's binary full-field layout (v and w zero)."""
    nt, ny, nz = u.shape
    vel = np.stack([u, np.zeros_like(u), np.zeros_like(u)], axis=-1)
    slopes, offsets = [], []
    for k in range(3):
        lo, hi = vel[..., k].min(), vel[..., k].max() + 1e-3
        slopes.append(65535.0 / (hi - lo))
        offsets.append(-32768.0 - slopes[-1] * lo)
    ints = np.stack([np.clip(np.round(vel[..., k] * slopes[k] + offsets[k]), -32768, 32767)
                     for k in range(3)], axis=-1).astype("<i2")
    desc = b"jaxwind tutorial stand-in for TurbSim"
    with open(path, "wb") as f:
        f.write(struct.pack("<h4l", 7, nz, ny, 0, nt))
        f.write(struct.pack("<6f", dz, dy, time_s[1] - time_s[0], float(u[:, ny // 2, nz // 2].mean()), z_hub,
                            z_hub - dz * (nz // 2)))
        f.write(struct.pack("<6f", *[v for pair in zip(slopes, offsets) for v in pair]))
        f.write(struct.pack("<l", len(desc)) + desc)
        f.write(ints.transpose(0, 2, 1, 3).tobytes())  # per step: component fastest, then y, then z


def kaimal_field(mean, seed, duration_s, dt=0.05, turbulence="B", ny=5, nz=5, z_hub=87.0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s + dt / 2, dt)
    f = np.fft.rfftfreq(t.size, dt)[1:]
    sigma = float(jw.iec_sigma(mean, turbulence))
    amp = np.sqrt(2 * np.asarray(jw.kaimal_psd(f, mean, sigma)) * (f[1] - f[0]))
    hub = mean + (amp[None, :] * np.cos(2 * np.pi * f[None, :] * t[:, None] + rng.uniform(0, 2 * np.pi, f.size))).sum(1)
    z = z_hub + 30.0 * (np.arange(nz) - nz // 2)
    shear = (z / z_hub) ** 0.2
    u = hub[:, None, None] * shear[None, None, :] + rng.normal(0, 0.05 * sigma, (t.size, ny, nz))
    return t, u


bins = [8.0, 12.0, 16.0] if SMALL else [4.0, 8.0, 12.0, 16.0, 20.0, 24.0]
seeds, duration, settle = (2, 90.0, 20.0) if SMALL else (3, 400.0, 60.0)
folder = OUT / "turbsim"
folder.mkdir(exist_ok=True)
for v in bins:
    for s in range(seeds):
        t, u = kaimal_field(v, seed=1000 * int(v) + s, duration_s=duration)
        write_bts(folder / f"dlc12_{int(v):02d}mps_seed{s}.bts", t, u)
print(sorted(p.name for p in folder.glob("*.bts")))

# %% [markdown]
# ## Every seed of every bin in one batch
#
# `load_wind_folder` reads every file of the folder (sorted by name) on one time axis; with
# `rotor_radius_m` each `.bts` gives the mean over the rotor disk, the wind the lumped rotor feels
# (without it, the hub point). One `simulate` call runs all of them as one batch of turbines, recording
# the shaft torque and the tower-base moment at 20 Hz for the DELs.

# %%
params = jw.default_params()
wind, paths = load_wind_folder(folder, rotor_radius_m=float(params.rotor_radius))
bin_of = np.array([float(p.name[6:8]) for p in paths])
result = jw.simulate(
    jw.IBC(), wind, torque=jw.TorqueController(),
    config=jw.SimConfig(duration_s=duration, eval_start_s=settle, dtype="float32", record_every_s=0.05,
                        channels=("shaft_torque", "tower_base_moment")),
    key=0)
print(result.channels["tower_base_moment"].shape, "flagged:", int(np.sum(result.metrics["flagged"])))

# %% [markdown]
# ## Short-term DELs, per bin and over the lifetime
#
# Each run's 1 Hz DEL (Woehler exponent m = 4) over its time after the settling time; a bin's DEL
# combines its seeds as `(mean DEL^m)^(1/m)`, and the lifetime DEL weights the bins by the probability
# of their wind at an IEC class I site (a Rayleigh distribution of mean 10 m/s), as `jaxwind dlc` does.

# %%
m = 4.0
keep = result.time_s >= settle
n_eq = duration - settle  # 1 Hz equivalent cycles over the evaluated window
del_tower = loads.damage_equivalent_loads(np.asarray(result.channels["tower_base_moment"])[:, keep], m, n_eq)
del_shaft = loads.damage_equivalent_loads(np.asarray(result.channels["shaft_torque"])[:, keep], m, n_eq)
runs = pd.DataFrame({"file": [p.name for p in paths], "bin": bin_of, "tower_DEL_MNm": del_tower / 1e6,
                     "shaft_DEL_kNm": del_shaft / 1e3, "mean_power_kW": np.asarray(result.metrics["mean_power"]) / 1e3})
per_bin = runs.groupby("bin").agg(
    seeds=("file", "size"),
    tower_DEL_MNm=("tower_DEL_MNm", lambda d: float(np.mean(d**m) ** (1 / m))),
    shaft_DEL_kNm=("shaft_DEL_kNm", lambda d: float(np.mean(d**m) ** (1 / m))),
    mean_power_kW=("mean_power_kW", "mean"))
per_bin["weight"] = loads.weibull_bin_weights(per_bin.index.to_numpy(), iec_class="I")
print(per_bin.round(4))

# %%
life_tower = loads.lifetime_del(per_bin.tower_DEL_MNm, per_bin.weight, m)
life_shaft = loads.lifetime_del(per_bin.shaft_DEL_kNm, per_bin.weight, m)
aep = loads.annual_energy_kwh(per_bin.mean_power_kW * 1e3, per_bin.weight)
print(f"lifetime 1 Hz DELs: tower base {life_tower:.3g} MN m, shaft {life_shaft:.3g} kN m; "
      f"annual energy {aep / 1e6:.3g} GWh (the bins cover {per_bin.weight.sum():.0%} of the year)")

fig, ax = plt.subplots(1, 2, figsize=(8, 3.2))
ax[0].plot(runs.bin, runs.tower_DEL_MNm, "o", alpha=0.5, label="one seed")
ax[0].plot(per_bin.index, per_bin.tower_DEL_MNm, "s-", label="bin")
ax[0].set_xlabel("wind bin (m/s)")
ax[0].set_ylabel("tower-base DEL, 1 Hz (MN m)")
ax[0].legend()
ax[1].bar(per_bin.index, per_bin.weight * per_bin.tower_DEL_MNm**m / np.sum(per_bin.weight * per_bin.tower_DEL_MNm**m))
ax[1].set_xlabel("wind bin (m/s)")
ax[1].set_ylabel("share of the lifetime tower damage")
fig.tight_layout()
fig.savefig(OUT / "dels.png", dpi=90)
