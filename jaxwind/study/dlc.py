"""IEC 61400-1 power-production load cases (DLC 1.2 fatigue, 1.1-style extremes) on the normal
turbulence model: wind-speed bins x seeds through the chunk runner, per-bin results, lifetime DELs
weighted by the hub-height wind distribution, and the annual energy.

The bins' DELs follow pCrunch's aggregation: the seeds of a bin combine as ``(mean_j DEL_j**m)**(1/m)``
(equal time in each seed), the bins as ``loads.lifetime_del`` (``(sum_i w_i DEL_i**m)**(1/m)`` for
1 Hz DELs over the lifetime, ``w_i`` the bin's probability from ``loads.weibull_bin_weights``), and
the annual energy as ``loads.annual_energy_kwh`` of the bins' mean power.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Dict, NamedTuple, Optional

import numpy as np
import pandas as pd

from .. import _io
from ..loads import annual_energy_kwh, lifetime_del, weibull_bin_weights
from .runner import run_study
from .sampling import sample_inputs
from .schema import DLCSpec, Study

#: the DEL columns of a study's results and the study field with the Woehler exponent of each
DEL_CHANNELS = {"del_shaft_torque": "woehler_shaft", "del_tower_base_moment": "woehler_tower"}


def bin_weights(spec: DLCSpec) -> np.ndarray:
    """Probability of each bin of ``spec`` under its hub-height wind distribution."""
    v = np.asarray(spec.wind_speeds, float)
    if spec.weibull_scale is not None:
        return weibull_bin_weights(v, k=spec.weibull_shape, scale=spec.weibull_scale)
    if spec.mean_wind_speed is not None:
        return weibull_bin_weights(v, spec.mean_wind_speed, k=spec.weibull_shape)
    return weibull_bin_weights(v, iec_class=spec.turbine_class)


def dlc_table(study: Study) -> pd.DataFrame:
    """The rows of the study's ``[dlc]``: every (bin, seed), the other inputs as the study fixes them;
    row ``i`` has sample and wind seed ``i``."""
    spec = study.dlc
    base = sample_inputs(dataclasses.replace(study, samples=1, design={}, turbine_inputs={}))
    v = np.repeat(np.asarray(spec.wind_speeds, float), spec.seeds)
    rows = pd.concat([base] * len(v), ignore_index=True)
    rows["sample"] = np.arange(len(v))
    rows["wind_seed"] = np.arange(len(v))
    rows["wind_speed"] = v
    rows["turbulence"] = spec.turbulence
    rows["ti"] = np.nan
    rows.insert(1, "dlc_bin", np.repeat(np.arange(len(spec.wind_speeds)), spec.seeds))
    rows.insert(2, "dlc_seed", np.tile(np.arange(spec.seeds), len(spec.wind_speeds)))
    for k, d in study.design.items():
        rows[k] = d.sample(np.zeros(len(v)))
    return rows


class DLCResult(NamedTuple):
    bins: pd.DataFrame  # one row per (controller, bin)
    lifetime: pd.DataFrame  # one row per controller: lifetime DELs and annual energy
    runs: pd.DataFrame  # every (controller, bin, seed)
    warnings: list


def _bin_del(x: np.ndarray, m: float) -> float:
    """The seeds of a bin combined (equal time in each: ``lifetime_del`` with normalised weights);
    NaN when no seed is valid."""
    x = x[np.isfinite(x)]
    return lifetime_del(x, np.ones(len(x)), m, normalize=True) if len(x) else np.nan


def summarize_dlc(study: Study, runs: pd.DataFrame) -> DLCResult:
    """Per-bin figures and the lifetime aggregation (module docstring) of a finished DLC run."""
    spec = study.dlc
    weights = bin_weights(spec)
    notes = []
    bins = []
    for (label, b), g in runs.groupby(["controller", "dlc_bin"], sort=False):
        ok = g[~g.flagged.astype(bool)]
        row = {"controller": label, "wind_speed": spec.wind_speeds[b], "weight": weights[b], "seeds": len(g),
               "flagged": int(g.flagged.sum()), "mean_power_w": ok.mean_power.mean(),
               "C1_mean": ok.C1.mean(), "C2_mean": ok.C2.mean(), "C3_max_w": ok.C3.max(),
               "max_overspeed": ok.max_overspeed.max(), "pitch_travel_deg_mean": ok.pitch_travel_deg.mean()}
        for col, wfield in DEL_CHANNELS.items():
            if col in g:
                row[col] = _bin_del(ok[col].to_numpy(float), getattr(study, wfield))
                row[f"{col}_seed_max"] = ok[col].max()
        if row["flagged"]:
            notes.append(f"{label}: {row['flagged']} of {len(g)} seeds at {row['wind_speed']:g} m/s were flagged "
                         "(left out of the bin's figures)")
        bins.append(row)
    bins = pd.DataFrame(bins)
    life = []
    for label, g in bins.groupby("controller", sort=False):
        row = {"controller": label, "lifetime_years": spec.lifetime_years, "availability": spec.availability,
               "weight_covered": float(g.weight.sum())}
        ok = g.mean_power_w.notna()
        row["aep_mwh"] = (annual_energy_kwh(g.mean_power_w[ok], g.weight[ok], spec.availability) / 1e3
                          if ok.all() else np.nan)
        for col, wfield in DEL_CHANNELS.items():
            if col not in g:
                continue
            m = getattr(study, wfield)
            if g[col].notna().all():
                kw = dict(lifetime_years=spec.lifetime_years, availability=spec.availability)
                row[f"{col}_life_1hz"] = lifetime_del(g[col], g.weight, m, **kw)
                row[f"{col}_life_1e7"] = lifetime_del(g[col], g.weight, m, n_eq_life=1e7, **kw)
            else:
                row[f"{col}_life_1hz"] = row[f"{col}_life_1e7"] = np.nan
                notes.append(f"{label}: a bin has no valid seed, so there is no lifetime {col}")
        life.append(row)
    return DLCResult(bins, pd.DataFrame(life), runs, notes)


def run_dlc(study: Study, out, *, progress: bool = True, dask=None, max_chunks: Optional[int] = None
            ) -> Optional[DLCResult]:
    """Run the study's ``[dlc]`` for every controller (run folder ``out/dlc_run``), and write
    ``dlc_bins.csv``, ``dlc_lifetime.csv``, ``dlc.json`` and ``dlc.png`` to ``out``."""
    if study.dlc is None:
        raise ValueError(f"{study.name}: a [dlc] table is required for a load-case run")
    if not study.loads:
        raise ValueError(f"{study.name}: a DLC run needs loads (set [loads] enabled = true)")
    out = Path(out)
    path = run_study(study, out / "dlc_run", table=dlc_table(study), kind=f"dlc-{study.dlc.kind}",
                     progress=progress, dask=dask, max_chunks=max_chunks, desc=f"{study.name}: DLC {study.dlc.kind}")
    if path is None:
        return None
    res = summarize_dlc(study, pd.read_parquet(path))
    _io.write_text(out / "dlc_bins.csv", res.bins.to_csv(index=False))
    _io.write_text(out / "dlc_lifetime.csv", res.lifetime.to_csv(index=False))
    _io.write_text(out / "dlc.json", json.dumps({"dlc": dataclasses.asdict(study.dlc), "warnings": res.warnings,
                                                 "lifetime": res.lifetime.to_dict(orient="records")},
                                                indent=2, default=float))
    plot_dlc(res.bins, out / "dlc.png", f"{study.name}: DLC {study.dlc.kind}, {study.dlc.seeds} seeds per bin")
    return res


def plot_dlc(bins: pd.DataFrame, path, title: str = "") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels: Dict[str, str] = {"mean_power_w": "mean power (MW)", "C2_mean": "C2, RMS torsion rate (rad/s)",
                              "max_overspeed": "max over-speed (fraction of rated)",
                              "del_shaft_torque": "shaft-torque DEL, 1 Hz (MN m)",
                              "del_tower_base_moment": "tower-base DEL, 1 Hz (MN m)", "weight": "bin probability (-)"}
    panels = {k: v for k, v in panels.items() if k in bins}
    scale = {"mean_power_w": 1e-6, "del_shaft_torque": 1e-6, "del_tower_base_moment": 1e-6}
    fig, axes = plt.subplots(1, len(panels), figsize=(3.6 * len(panels), 3.2), squeeze=False)
    for ax, (col, label) in zip(axes[0], panels.items()):
        for ctrl, g in bins.groupby("controller", sort=False):
            ax.plot(g.wind_speed, g[col] * scale.get(col, 1.0), "o-", ms=3, label=ctrl)
        ax.set_xlabel("hub-height mean wind (m/s)")
        ax.set_ylabel(label, fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    _io.save_figure(fig, path, dpi=100)
    plt.close(fig)
    return Path(path)
