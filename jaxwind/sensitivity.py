"""Design-parameter sweeps and global (Sobol) sensitivity of the per-turbine figures.

- ``run_sweep``: one- or two-dimensional grids over design values of one controller, with the study's
  Monte Carlo samples replicated at every grid point on common random numbers (the same inputs,
  winds and noise at every point), so differences between points are the design's alone.
- ``run_sobol``: first-order, total (and second-order) Sobol indices with bootstrap intervals
  (``jaxwind.sobol``) of the figures with respect to the study's randomised inputs, design values
  and turbine parameters, on an extendable design.

Both run their rows through the study's chunk runner: resumable, on local devices or a Dask
cluster, with identical rows either way.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import warnings
from pathlib import Path
from typing import Dict, List, NamedTuple, Optional

import numpy as np
import pandas as pd

from . import _io
from .analysis import panel_grid
from .study import Distribution, SobolSpec, Study, run_study, sample_inputs

# --------------------------------------------------------------------------------------------
# Evaluation of an arbitrary table of rows, through the study's chunk runner
# --------------------------------------------------------------------------------------------
def evaluate_rows(study: Study, rows: pd.DataFrame, spec, out, kind: str, progress: bool = False,
                  dask=None, max_chunks=None) -> Optional[pd.DataFrame]:
    """Simulate every row (inputs and design values as columns) with controller ``spec`` through the
    study's chunk runner into the run folder ``out`` (resumable, on a Dask cluster with ``dask``, the
    same rows either way); returns the rows plus their figures, or ``None`` when stopped by
    ``max_chunks`` before the end."""
    # the design values to apply are the rows' design columns (the distributions are unused)
    design = {k: Distribution("fixed", (float("nan"),)) for k in rows.columns if k in _design_names(spec)}
    run = dataclasses.replace(study, controllers=(spec,), design=design)
    rows = rows.reset_index(drop=True)
    rows["sample"] = np.arange(len(rows))
    path = run_study(run, out, table=rows, kind=kind, progress=progress, dask=dask, max_chunks=max_chunks,
                     desc=f"{study.name}: {kind} of {spec.label}")
    if path is None:
        return None
    res = pd.read_parquet(path)
    if "z_ultimate" in res and "z_bound_max_abs" in res:
        res["bound_ratio"] = res["z_ultimate"] / res["z_bound_max_abs"].where(res["z_bound_max_abs"] > 0)
    res["diverged"] = res["flagged"].astype(float)
    return res


def _design_names(spec):
    from .registry import design_ranges

    return set(design_ranges(spec.cls))


# --------------------------------------------------------------------------------------------
# Sweeps
# --------------------------------------------------------------------------------------------
def sweep_table(study: Study, axes: Dict[str, np.ndarray]) -> pd.DataFrame:
    """Every grid point of ``axes`` on the study's samples (``base_sample`` and its wind seed kept, so
    every point sees the same inputs, winds and noise: common random numbers)."""
    base = sample_inputs(dataclasses.replace(study, design={}))
    names = list(axes)
    rows = []
    for gi, pt in enumerate(itertools.product(*[axes[n] for n in names])):
        r = base.copy()
        r.insert(1, "grid_point", gi)
        r.insert(2, "base_sample", base["sample"].to_numpy())
        for n, v in zip(names, pt):
            r[n] = v
        rows.append(r)
    return pd.concat(rows, ignore_index=True)


def run_sweep(study: Study, out, progress=True, dask=None, max_chunks=None) -> Optional[pd.DataFrame]:
    """The study's ``[sweep]``: every grid point on the same samples, through the chunk runner (run
    folder ``out/sweep_run``); writes ``sweep.parquet``, a summary table and heat maps (2-D) or
    curves (1-D) with the controller's default marked."""
    if study.sweep is None:
        raise ValueError(f"{study.name}: a [sweep] table is required for a sweep")
    spec = next(s for s in study.controllers if s.label == study.sweep.controller)
    axes = study.sweep.axis_values()
    names = list(axes)
    out = Path(out)
    res = evaluate_rows(study, sweep_table(study, axes), spec, out / "sweep_run", "sweep", progress=progress,
                        dask=dask, max_chunks=max_chunks)
    if res is None:
        return None
    _io.write_parquet(out / "sweep.parquet", res)
    summ = summarize_sweep(res, names)
    _io.write_text(out / "sweep_summary.csv", summ.to_csv(index=False))
    default = {n: float(getattr(spec.cls(), n)) for n in names}
    default.update({n: v for n, v in spec.values.items() if n in names})
    plot_sweep(summ, names, default, out, title=f"{spec.label}: {study.samples} samples per grid point")
    _io.write_text(out / "sweep.json", json.dumps({"controller": spec.label, "axes": {n: list(map(float, axes[n])) for n in names},
                                               "default": default, "samples": study.samples}, indent=2))
    return res


def summarize_sweep(res: pd.DataFrame, names: List[str]) -> pd.DataFrame:
    """Mean and 95th percentile of each figure at each grid point (diverged runs left out of the
    figures and counted in ``diverged``)."""
    rows = []
    for key, g in res.groupby(names, sort=True):
        key = key if isinstance(key, tuple) else (key,)
        ok = g[~g.flagged.astype(bool)]
        row = dict(zip(names, key))
        row["n"] = len(g)
        row["diverged_rate"] = float(g.flagged.mean())
        for f in ("C1", "C2", "C3", "bound_ratio"):
            if f in g:
                x = ok[f].to_numpy(float)
                x = x[np.isfinite(x)]
                row[f"{f}_mean"] = float(np.mean(x)) if len(x) else np.nan
                row[f"{f}_p95"] = float(np.percentile(x, 95)) if len(x) else np.nan
        rows.append(row)
    return pd.DataFrame(rows)


_PANEL_LABELS = {"bound_ratio": ("empirical/theoretical UUB of |Z|", "-"), "diverged_rate": ("share of runs diverged", "-")}


def _panel_title(column: str) -> str:
    """A sweep panel's heading with its unit: ``C1_p95`` -> ``C1, ... (-), 95th percentile``."""
    from .analysis import describe_name

    for suffix, stat in (("_mean", "mean"), ("_p95", "95th percentile")):
        if column.endswith(suffix):
            base = column[:-len(suffix)]
            label, unit = _PANEL_LABELS.get(base) or describe_name(base)
            return f"{label} ({unit}), {stat}"
    label, unit = _PANEL_LABELS.get(column) or describe_name(column)
    return f"{label} ({unit})"


def plot_sweep(summ: pd.DataFrame, names, default, out: Path, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [c for c in summ.columns if c.endswith("_mean") or c.endswith("_p95")] + ["diverged_rate"]
    panels = [p for p in panels if summ[p].notna().any()]
    fig, axes = panel_grid(plt, len(panels), 4, (4.2, 3.4))
    for ax, p in zip(axes, panels):
        if len(names) == 1:
            x = summ[names[0]].to_numpy()
            ax.plot(x, summ[p], "o-")
            ax.axvline(default[names[0]], color="k", ls="--", lw=0.8, label="default")
            ax.set_xscale("log" if np.all(x > 0) and x.max() / x.min() > 20 else "linear")
            ax.set_xlabel(names[0])
        else:
            xs = np.sort(summ[names[0]].unique())
            ys = np.sort(summ[names[1]].unique())
            z = summ.pivot(index=names[1], columns=names[0], values=p).loc[ys, xs].to_numpy()
            mesh = ax.pcolormesh(np.arange(len(xs)), np.arange(len(ys)), z, shading="nearest")
            if np.isfinite(z).sum() > 3 and np.nanmax(z) > np.nanmin(z):
                ax.contour(np.arange(len(xs)), np.arange(len(ys)), z, colors="w", linewidths=0.6)
            fig.colorbar(mesh, ax=ax)
            ax.set_xticks(range(len(xs)), [f"{v:.3g}" for v in xs], rotation=45, fontsize=7)
            ax.set_yticks(range(len(ys)), [f"{v:.3g}" for v in ys], fontsize=7)
            dx = np.interp(np.log(default[names[0]]), np.log(xs), np.arange(len(xs))) if np.all(xs > 0) else 0
            dy = np.interp(np.log(default[names[1]]), np.log(ys), np.arange(len(ys))) if np.all(ys > 0) else 0
            ax.plot(dx, dy, "r*", ms=12, label="default")
            ax.set_xlabel(names[0])
            ax.set_ylabel(names[1])
        ax.set_title(_panel_title(p), fontsize=8)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    _io.save_figure(fig, out / "sweep.png", dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Sobol indices
# --------------------------------------------------------------------------------------------
class SobolRun(NamedTuple):
    """A finished Sobol run: the indices table (one row per output and input, with bootstrap
    intervals), the ``sobol.SobolResult``, its warnings and the simulated rows."""

    table: pd.DataFrame
    result: object
    warnings: List[str]
    samples: pd.DataFrame


def sobol_inputs(study: Study, spec=None) -> Dict[str, object]:
    """The inputs of the indices: every randomised input and turbine parameter of the study and every
    randomised design value of controller ``spec`` (sample-table column -> its distribution)."""
    from .study.schema import TURBINE_PREFIX

    design = _design_names(spec) if spec is not None else set(study.design)
    return {**{k: d for k, d in study.inputs.items() if d.is_random},
            **{k: d for k, d in study.design.items() if d.is_random and k in design},
            **{TURBINE_PREFIX + k: d for k, d in study.turbine_inputs.items() if d.is_random}}


def sobol_table(study: Study, design, spec=None) -> pd.DataFrame:
    """The rows of a Sobol design: the study's fixed inputs, the design's points mapped through each
    input's inverse CDF. Row ``i`` is sample ``i``. The turbulence and noise realisation (the wind
    seed) is an input that is never swapped: each base sample ``k`` has one seed for its A-side rows
    (``A`` and every ``AB_i``, which differ from ``A`` in input ``i`` only) and one for its B-side rows
    (``B``, ``BA_i``), so an index measures the input's effect, not a change of seed; the seeds are a
    function of ``k``, so a grown design keeps its rows."""
    dists = sobol_inputs(study, spec)
    u = design.matrix()
    base = sample_inputs(dataclasses.replace(study, samples=1, design={}, turbine_inputs={}))
    rows = pd.concat([base] * len(u), ignore_index=True)
    rows["sample"] = np.arange(len(u))
    d, block = design.d, design.block
    pos = np.arange(len(u)) % block  # A, AB_1..AB_d, [BA_1..BA_d,] B
    b_side = pos > d
    rows["wind_seed"] = 2 * (np.arange(len(u)) // block) + b_side
    for j, k in enumerate(design.names):
        rows[k] = dists[k].sample(u[:, j])
    for k, d in study.design.items():
        if k not in dists:
            rows[k] = d.sample(np.zeros(len(u)))
    return rows


def run_sobol(study: Study, out, *, base_samples: Optional[int] = None, progress=True, dask=None,
              max_chunks=None) -> Optional[SobolRun]:
    """Sobol indices (first order by Janon et al. 2014, total by Jansen 1999 and, with
    ``sobol.second_order``, second order, each with a bootstrap interval) of the study's ``[sobol]`` figures and of ``diverged`` (flagged or not) with
    respect to ``sobol_inputs``, for the ``[sobol]`` controller. A flagged run's figures count as the
    worst valid value of each (censored at analysis, ``flagged_runs`` says how many). The rows run
    through the chunk runner in ``out/sobol_run``: a run grown to a larger ``base_samples`` in the
    same folder reuses every finished chunk of the smaller one (a Sobol design at N is the first
    rows of the design at 2N). Writes ``sobol.csv``, ``sobol_samples.parquet``, ``sobol_design.json``,
    ``sobol_convergence.csv``, ``sobol.png`` and ``sobol_convergence.png``; warns (and lists in
    ``sobol_warnings.txt``) when an interval is wider than ``sobol.max_half_width`` or N is small."""
    from . import sobol

    spec_s = study.sobol if study.sobol is not None else SobolSpec()
    n = spec_s.base_samples if base_samples is None else int(base_samples)
    spec = next((s for s in study.controllers if spec_s.controller in (None, s.label)), None)
    if n < 2 or n & (n - 1):
        raise ValueError(f"sobol: base_samples must be a power of 2 >= 2 (a Sobol design's balance), got {n}")
    dists = sobol_inputs(study, spec)
    if not dists:
        raise ValueError("sobol: the study randomises no input, design value or turbine parameter")
    design = sobol.SobolDesign(list(dists), n, second_order=spec_s.second_order, seed=study.seed)
    out = Path(out)
    res = evaluate_rows(study, sobol_table(study, design, spec), spec, out / "sobol_run", "sobol", progress=progress,
                        dask=dask, max_chunks=max_chunks)
    if res is None:
        return None
    figures = list(spec_s.figures)
    y = res[figures].copy()
    y["diverged"] = res["flagged"].astype(float)
    kw = dict(nonfinite="max", n_boot=spec_s.bootstrap, seed=study.seed, max_half_width=spec_s.max_half_width,
              first_order="janon")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sobol.SobolWarning)  # they are in the result's warnings
        result = sobol.indices(design, y, **kw)
        conv = sobol.convergence(design, y, **kw)
    table = result.table()
    table.insert(0, "controller", spec.label)
    table["base_samples"] = n
    table["flagged_runs"] = int(res["flagged"].sum())
    notes = list(result.warnings)
    _io.write_text(out / "sobol.csv", table.to_csv(index=False))
    _io.write_text(out / "sobol_convergence.csv", conv.to_csv(index=False))
    _io.write_parquet(out / "sobol_samples.parquet", res)
    _io.write_text(out / "sobol_design.json", json.dumps({**design.to_dict(), "controller": spec.label,
                                                      "figures": figures}, indent=2))
    _io.write_text(out / "sobol_warnings.txt", "\n".join(notes) + ("\n" if notes else ""))
    _plot_sobol(table, out / "sobol.png", f"{spec.label}: Sobol indices, N = {n} "
                                           f"({len(res)} runs, {int(res.flagged.sum())} flagged)")
    sobol.plot_convergence(conv, out / "sobol_convergence.png", title=f"{spec.label}: convergence of the indices")
    return SobolRun(table, result, notes, res)


def _plot_sobol(table, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = table[~table["input"].astype(str).str.contains(":")]  # first order and total only
    outputs = list(dict.fromkeys(table.output))
    fig, axes = plt.subplots(1, len(outputs), figsize=(4.2 * len(outputs), 3.8), squeeze=False)
    for ax, o in zip(axes[0], outputs):
        t = table[table.output == o]
        x = np.arange(len(t))
        for off, key, label in ((-0.2, "S1", "first order"), (0.2, "ST", "total")):
            err = np.vstack([t[key] - t[f"{key}_low"], t[f"{key}_high"] - t[key]]).clip(min=0)
            ax.bar(x + off, t[key], 0.4, yerr=err, capsize=2, label=label)
        ax.set_xticks(x, t.input, rotation=60, fontsize=7)
        ax.set_ylabel("Sobol index (-), 95 % bootstrap interval")
        ax.set_title(str(o))
        ax.axhline(0, color="k", lw=0.5)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    _io.save_figure(fig, path, dpi=100)
    plt.close(fig)
