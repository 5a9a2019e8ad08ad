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
from ..loads import HOURS_PER_YEAR, annual_energy_kwh, lifetime_del, weibull_bin_weights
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


#: a bin's wind seeds are ``bin * SEED_STRIDE + j``: adding seeds to a bin keeps its earlier seeds
SEED_STRIDE = 1000


def dlc_table(study: Study) -> pd.DataFrame:
    """The rows of the study's ``[dlc]``: every (bin, seed) with ``spec.seed_counts()`` seeds per bin,
    the other inputs as the study fixes them; row ``i`` is sample ``i``, seed ``j`` of bin ``b`` has the
    wind seed ``b * SEED_STRIDE + j`` (the same for every controller: paired comparisons)."""
    spec = study.dlc
    counts = np.asarray(spec.seed_counts(), int)
    base = sample_inputs(dataclasses.replace(study, samples=1, design={}, turbine_inputs={}))
    b = np.repeat(np.arange(len(spec.wind_speeds)), counts)
    j = np.concatenate([np.arange(n) for n in counts])
    rows = pd.concat([base] * len(b), ignore_index=True)
    rows["sample"] = np.arange(len(b))
    rows["wind_seed"] = b * SEED_STRIDE + j
    rows["wind_speed"] = np.asarray(spec.wind_speeds, float)[b]
    rows["turbulence"] = spec.turbulence
    rows["ti"] = np.nan
    rows.insert(1, "dlc_bin", b)
    rows.insert(2, "dlc_seed", j)
    for k, d in study.design.items():
        rows[k] = d.sample(np.zeros(len(b)))
    return rows


class DLCResult(NamedTuple):
    bins: pd.DataFrame  # one row per (controller, bin)
    lifetime: pd.DataFrame  # one row per controller: lifetime DELs and annual energy, with intervals
    runs: pd.DataFrame  # every (controller, bin, seed)
    warnings: list
    paired: Optional[pd.DataFrame] = None  # paired differences against the first controller


def _bin_del(x: np.ndarray, m: float) -> float:
    """The seeds of a bin combined (equal time in each: ``lifetime_del`` with normalised weights);
    NaN when no seed is valid."""
    x = x[np.isfinite(x)]
    return lifetime_del(x, np.ones(len(x)), m, normalize=True) if len(x) else np.nan


# --------------------------------------------------------------------------------------------
# Bootstrap intervals over seeds
# --------------------------------------------------------------------------------------------
def bootstrap_indices(counts, n_boot: int, seed: int) -> list:
    """One ``(n_boot, n_b)`` array of resampled seed positions per bin (with replacement, each bin on
    its own): the same for every controller, so that differences are paired."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, n, size=(n_boot, n)) for n in counts]


def _per_bin(runs: pd.DataFrame, label: str, col: str, n_bins: int):
    """The values of ``col`` and the validity of each seed of each bin (ordered by ``dlc_seed``)."""
    g = runs[runs.controller == label]
    out = []
    for b in range(n_bins):
        gb = g[g.dlc_bin == b].sort_values("dlc_seed")
        x = gb[col].to_numpy(float) if col in gb else np.full(len(gb), np.nan)
        out.append((x, ~gb.flagged.to_numpy(bool) & np.isfinite(x)))
    return out


def _resampled_bin_means(x, valid, idx, power: float = 1.0):
    """The mean of ``x**power`` over the valid seeds of every replicate (rows of ``idx``); NaN where a
    replicate drew no valid seed."""
    xs = np.where(valid, x, 0.0)[idx] ** power
    vs = valid[idx]
    n = vs.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, (xs * vs).sum(axis=1) / np.maximum(n, 1), np.nan)


def _figure_replicates(spec, data, idx, weights, figure: str, m: Optional[float], valid_mask=None):
    """Replicates (one per row of each bin's ``idx``) of a lifetime figure: ``aep_mwh`` from the bins'
    mean power (``loads.annual_energy_kwh``), or ``<del>_life_1hz`` / ``_life_1e7`` from the bins' DELs
    (``loads.lifetime_del``: the seeds of a bin as ``mean(DEL**m)``, the bins weighted by ``weights``)."""
    total = 0.0
    for b, ((x, valid), ib) in enumerate(zip(data, idx)):
        v = valid if valid_mask is None else valid & valid_mask[b]
        total = total + weights[b] * _resampled_bin_means(x, v, ib, 1.0 if m is None else m)
    if m is None:
        return HOURS_PER_YEAR * spec.availability * total / 1e6
    kw = dict(lifetime_years=spec.lifetime_years, availability=spec.availability)
    if figure.endswith("_1e7"):
        kw["n_eq_life"] = 1e7
    scale = lifetime_del([1.0], [1.0], m, **kw)  # (T_life/N_life * availability)**(1/m)
    return scale * total ** (1.0 / m)


def _figures(study: Study, runs: pd.DataFrame):
    """The lifetime figures of a DLC and their source: {figure: (column of runs, Woehler exponent or
    None for the energy)}."""
    figs = {"aep_mwh": ("mean_power", None)}
    for col, wfield in DEL_CHANNELS.items():
        if col in runs:
            m = getattr(study, wfield)
            figs[f"{col}_life_1hz"] = (col, m)
            figs[f"{col}_life_1e7"] = (col, m)
    return figs


def lifetime_intervals(study: Study, runs: pd.DataFrame, n_boot: Optional[int] = None, seed: Optional[int] = None,
                       level: float = 0.95) -> pd.DataFrame:
    """Percentile-bootstrap intervals over seeds of every controller's lifetime DELs and annual
    energy: each bin's seeds resampled with replacement (flagged seeds left out, as in the point
    estimate), then the Rayleigh/Weibull-weighted sum of the bins. One row per controller with
    ``<figure>_low`` and ``<figure>_high``."""
    spec = study.dlc
    n_boot = spec.bootstrap if n_boot is None else int(n_boot)
    seed = study.seed if seed is None else seed
    weights = bin_weights(spec)
    n_bins = len(spec.wind_speeds)
    counts = runs[runs.controller == runs.controller.iloc[0]].groupby("dlc_bin").size().reindex(range(n_bins))
    idx = bootstrap_indices(counts.to_numpy(int), n_boot, seed)
    q = 100 * np.array([(1 - level) / 2, (1 + level) / 2])
    rows = []
    for label in runs.controller.unique():
        row = {"controller": label}
        for fig, (col, m) in _figures(study, runs).items():
            rep = _figure_replicates(spec, _per_bin(runs, label, col, n_bins), idx, weights, fig, m)
            ok = np.isfinite(rep)
            row[f"{fig}_low"], row[f"{fig}_high"] = (np.percentile(rep[ok], q) if ok.mean() >= 0.99
                                                     else (np.nan, np.nan))
        rows.append(row)
    return pd.DataFrame(rows)


def paired_differences(study: Study, runs: pd.DataFrame, reference: Optional[str] = None,
                       n_boot: Optional[int] = None, seed: Optional[int] = None, level: float = 0.95) -> pd.DataFrame:
    """Paired differences of every controller's lifetime figures against ``reference`` (default the
    first controller): both on the same seeds (the same winds and noise), the seeds of a bin resampled
    together, the point estimate and every replicate on the seeds valid for both (a seed flagged for
    either is dropped from the pair, and counted in ``pairs_dropped``). ``difference = value -
    reference_value``, ``relative = value/reference_value - 1``, each with a percentile-bootstrap
    interval. A controller against itself gives exactly zero."""
    spec = study.dlc
    n_boot = spec.bootstrap if n_boot is None else int(n_boot)
    seed = study.seed if seed is None else seed
    labels = list(runs.controller.unique())
    reference = labels[0] if reference is None else reference
    weights = bin_weights(spec)
    n_bins = len(spec.wind_speeds)
    q = 100 * np.array([(1 - level) / 2, (1 + level) / 2])
    rows = []
    for label in labels:
        if label == reference and len(labels) > 1:
            continue
        for fig, (col, m) in _figures(study, runs).items():
            a = _per_bin(runs, label, col, n_bins)
            r = _per_bin(runs, reference, col, n_bins)
            if [len(x) for x, _ in a] != [len(x) for x, _ in r]:
                raise ValueError(f"dlc: {label} and {reference} ran different seeds; no paired comparison")
            both = [va & vr for (_, va), (_, vr) in zip(a, r)]
            ident = [np.arange(len(x))[None, :] for x, _ in a]
            idx = bootstrap_indices([len(x) for x, _ in a], n_boot, seed)
            val, ref = (_figure_replicates(spec, d, ident, weights, fig, m, both)[0] for d in (a, r))
            ra, rr = (_figure_replicates(spec, d, idx, weights, fig, m, both) for d in (a, r))
            diff, rel = ra - rr, ra / rr - 1.0
            ok = np.isfinite(diff)
            lo, hi = np.percentile(diff[ok], q) if ok.mean() >= 0.99 else (np.nan, np.nan)
            rlo, rhi = np.percentile(rel[ok], q) if ok.mean() >= 0.99 else (np.nan, np.nan)
            rows.append({"controller": label, "reference": reference, "figure": fig, "value": val,
                         "reference_value": ref, "difference": val - ref, "difference_low": lo,
                         "difference_high": hi, "relative": val / ref - 1.0, "relative_low": rlo,
                         "relative_high": rhi, "pairs": int(sum(int(x.sum()) for x in both)),
                         "pairs_dropped": int(sum(int((~x).sum()) for x in both))})
    return pd.DataFrame(rows)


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
    life = pd.DataFrame(life)
    life.insert(1, "seeds", [int((runs.controller == c).sum()) for c in life.controller])
    life["bootstrap"] = spec.bootstrap
    intervals = lifetime_intervals(study, runs)
    life = life.merge(intervals, on="controller", how="left")
    order = ["controller", "seeds", "lifetime_years", "availability", "weight_covered", "bootstrap"]
    for fig in _figures(study, runs):
        order += [fig, f"{fig}_low", f"{fig}_high"]
    life = life[[c for c in order if c in life] + [c for c in life if c not in order]]
    paired = paired_differences(study, runs) if runs.controller.nunique() > 1 else None
    return DLCResult(bins, life, runs, notes, paired)


def run_dlc(study: Study, out, *, progress: bool = True, dask=None, max_chunks: Optional[int] = None
            ) -> Optional[DLCResult]:
    """Run the study's ``[dlc]`` for every controller (run folder ``out/dlc_run``), and write
    ``dlc_bins.csv``, ``dlc_lifetime.csv`` (with bootstrap intervals over seeds), ``dlc_paired.csv``
    (paired differences against the first controller, with two or more), ``dlc.json`` and ``dlc.png``
    to ``out``."""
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
    if res.paired is not None:
        _io.write_text(out / "dlc_paired.csv", res.paired.to_csv(index=False))
    _io.write_text(out / "dlc.json", json.dumps(
        {"dlc": dataclasses.asdict(study.dlc), "seeds_per_bin": list(study.dlc.seed_counts()),
         "woehler": {col: getattr(study, wfield) for col, wfield in DEL_CHANNELS.items()},
         "duration_s": study.duration_s, "eval_start_s": study.eval_start_s,
         "interval": f"95 % percentile bootstrap over seeds ({study.dlc.bootstrap} replicates; each bin's seeds "
                     "resampled, then the weighted sum of the bins; paired: the same resampled seeds for both)",
         "warnings": res.warnings, "lifetime": res.lifetime.to_dict(orient="records"),
         "paired": [] if res.paired is None else res.paired.to_dict(orient="records")},
        indent=2, default=float))
    counts = sorted(set(study.dlc.seed_counts()))
    seeds = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"
    plot_dlc(res.bins, out / "dlc.png", f"{study.name}: DLC {study.dlc.kind}, {seeds} seeds per bin")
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
