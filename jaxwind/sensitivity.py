"""Design-parameter sweeps and global (Sobol) sensitivity of the per-turbine figures.

- ``run_sweep``: one- or two-dimensional grids over design values of one controller, with the study's
  Monte Carlo samples replicated at every grid point on common random numbers (the same inputs,
  winds and noise at every point), so differences between points are the design's alone.
- ``sobol_indices``: first-order and total Sobol indices (Saltelli sampling and Jansen/Saltelli
  estimators from SALib) with bootstrap intervals, of any function of the unit hypercube;
  ``run_sobol`` applies it to the study's randomised inputs and design values.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import pandas as pd

from . import montecarlo as mc

SWEEP_FIGURES = ("C1", "C2", "C3", "bound_ratio", "diverged")


# --------------------------------------------------------------------------------------------
# Evaluation of an arbitrary table of rows
# --------------------------------------------------------------------------------------------
def evaluate_rows(study, rows: pd.DataFrame, spec, progress: bool = False) -> pd.DataFrame:
    """Simulate every row (inputs and design values as columns) with controller ``spec``, in chunks
    of ``study.chunk_size`` padded to one compiled shape (the Monte Carlo chunk runner, without
    loads); returns the rows plus their figures."""
    # the design values to apply are the design columns of the rows (their distributions are unused)
    design_study = dataclasses.replace(study, loads=False,
                                       design={k: None for k in rows.columns if k in mc.DESIGN})
    config = mc.sim_config(design_study)
    rows = rows.reset_index(drop=True)
    iterator = range(math.ceil(len(rows) / study.chunk_size))
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, unit="chunk")
    out = pd.concat([mc.simulate_chunk(design_study, rows, spec, i, config)[0] for i in iterator],
                    ignore_index=True)
    if "z_ultimate" in out and "z_bound_max_abs" in out:
        out["bound_ratio"] = out["z_ultimate"] / out["z_bound_max_abs"].where(out["z_bound_max_abs"] > 0)
    out["diverged"] = out["flagged"].astype(float)
    return out


# --------------------------------------------------------------------------------------------
# Sweeps
# --------------------------------------------------------------------------------------------
def _grid_axis(name, spec):
    if isinstance(spec, list):
        spec = {"values": spec}
    if not isinstance(spec, dict):
        raise ValueError(f"sweep.{name} must be a list of values or a table {{low, high, n[, scale]}}")
    if "values" in spec:
        extra = set(spec) - {"values"}
        vals = spec["values"]
        if extra or not isinstance(vals, list) or not vals:
            raise ValueError(f"sweep.{name}: 'values' must be a non-empty list (and alone)")
        vals = np.array(vals, dtype=float)
    else:
        extra = set(spec) - {"low", "high", "n", "scale"}
        if extra or not {"low", "high", "n"} <= set(spec):
            raise ValueError(f"sweep.{name} needs low, high, n (and optionally scale = 'linear'|'log')")
        lo, hi, n, scale = float(spec["low"]), float(spec["high"]), int(spec["n"]), spec.get("scale", "linear")
        if not lo < hi or n < 2:
            raise ValueError(f"sweep.{name}: needs low < high and n >= 2")
        if scale == "log":
            if lo <= 0:
                raise ValueError(f"sweep.{name}: a log scale needs low > 0")
            vals = np.geomspace(lo, hi, n)
        elif scale == "linear":
            vals = np.linspace(lo, hi, n)
        else:
            raise ValueError(f"sweep.{name}.scale must be 'linear' or 'log', got {scale!r}")
    lo_ok, hi_ok = mc.DESIGN[name]
    if np.any(vals < lo_ok) or np.any(vals > hi_ok) or not np.all(np.isfinite(vals)):
        raise ValueError(f"sweep.{name}: values must lie in [{lo_ok}, {hi_ok}], got {vals}")
    return vals


def parse_sweep(doc: dict, study, source="study"):
    """The ``[sweep]`` section: ``controller`` (a label) and one or two design-value axes."""
    section = dict(doc.get("sweep", {}))
    if not section:
        raise ValueError(f"{source}: a [sweep] section is required for `jaxwind sweep`")
    label = section.pop("controller", study.controllers[0].label)
    spec = next((s for s in study.controllers if s.label == label), None)
    if spec is None:
        raise ValueError(f"{source}: sweep.controller {label!r} is not among {[s.label for s in study.controllers]}")
    from .controllers import CONTROLLERS

    fields = {f.name for f in dataclasses.fields(CONTROLLERS[spec.kind])}
    axes = {}
    for name, ax in section.items():
        if name not in mc.DESIGN or name not in fields:
            raise ValueError(f"{source}: sweep.{name} is not a design value of {spec.kind}; "
                             f"allowed: {sorted(set(mc.DESIGN) & fields)}")
        axes[name] = _grid_axis(name, ax)
    if not 1 <= len(axes) <= 2:
        raise ValueError(f"{source}: a sweep takes one or two design values, got {list(axes)}")
    return spec, axes


def run_sweep(study, spec, axes: Dict[str, np.ndarray], out, progress=True) -> pd.DataFrame:
    """Evaluate every grid point on the same samples; write ``sweep.parquet``, a summary table and
    heat maps (2-D) or curves (1-D) with the controller's default marked."""
    from .controllers import CONTROLLERS

    base = mc.sample_inputs(dataclasses.replace(study, design={}))
    names = list(axes)
    points = list(itertools.product(*[axes[n] for n in names]))
    rows = []
    for gi, pt in enumerate(points):
        r = base.copy()
        r.insert(1, "grid_point", gi)
        for n, v in zip(names, pt):
            r[n] = v
        rows.append(r)
    table = pd.concat(rows, ignore_index=True)
    res = evaluate_rows(study, table, spec, progress=progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    res.to_parquet(out / "sweep.parquet", index=False)
    summ = summarize_sweep(res, names)
    summ.to_csv(out / "sweep_summary.csv", index=False)
    default = {n: float(getattr(CONTROLLERS[spec.kind](), n)) for n in names}
    default.update({n: v for n, v in spec.values.items() if n in names})
    plot_sweep(summ, names, default, out, title=f"{spec.label}: {study.samples} samples per grid point")
    (out / "sweep.json").write_text(json.dumps({"controller": spec.label, "axes": {n: list(map(float, axes[n])) for n in names},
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


def plot_sweep(summ: pd.DataFrame, names, default, out: Path, title=""):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [c for c in summ.columns if c.endswith("_mean") or c.endswith("_p95")] + ["diverged_rate"]
    panels = [p for p in panels if summ[p].notna().any()]
    ncol = 4
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    for ax, p in zip(axes.flat, panels):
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
        ax.set_title(p, fontsize=9)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out / "sweep.png", dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Sobol indices
# --------------------------------------------------------------------------------------------
def sobol_indices(func: Callable[[np.ndarray], np.ndarray], names: Sequence[str], base_samples: int = 512,
                  seed: int = 0, n_boot: int = 200) -> pd.DataFrame:
    """First-order and total Sobol indices of ``func`` (unit hypercube ``(m, d)`` -> ``(m,)`` or
    ``(m, k)`` outputs) by Saltelli sampling; 95 % bootstrap intervals from SALib.

    Returns one row per (output, input): ``S1, S1_conf, ST, ST_conf`` (conf = half-width).
    """
    try:
        from SALib.analyze import sobol as sobol_analyze
        from SALib.sample import sobol as sobol_sample
    except ImportError:  # pragma: no cover
        raise ValueError("Sobol indices need SALib: pip install 'jaxwind[sensitivity]'") from None
    problem = {"num_vars": len(names), "names": list(names), "bounds": [[0.0, 1.0]] * len(names)}
    u = sobol_sample.sample(problem, base_samples, calc_second_order=False, seed=seed)
    u = np.clip(u, 0.0, np.nextafter(1.0, 0.0))
    y = np.asarray(func(u), dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    rows = []
    for j in range(y.shape[1]):
        res = sobol_analyze.analyze(problem, y[:, j], calc_second_order=False, num_resamples=n_boot,
                                    seed=seed, print_to_console=False)
        for i, name in enumerate(names):
            rows.append({"output": j, "input": name, "S1": res["S1"][i], "S1_conf": res["S1_conf"][i],
                         "ST": res["ST"][i], "ST_conf": res["ST_conf"][i]})
    return pd.DataFrame(rows)


def run_sobol(study, label: Optional[str], base_samples: int, out, figures=("C1", "C2", "C3"),
              progress=True) -> pd.DataFrame:
    """Sobol indices of ``figures`` and of ``diverged`` (flagged or not) with respect to the study's
    randomised inputs and design values, for controller ``label``; a flagged run's figures count as
    the worst valid value of each (``flagged_runs`` says how many). Writes ``sobol.csv``,
    ``sobol_samples.parquet`` and ``sobol.png``."""
    spec = next((s for s in study.controllers if label in (None, s.label)), None)
    if spec is None:
        raise ValueError(f"sobol: controller {label!r} is not among {[s.label for s in study.controllers]}")
    dists = {**{k: d for k, d in study.inputs.items() if d.is_random},
             **{k: d for k, d in study.design.items() if d.is_random}}
    if not dists:
        raise ValueError("sobol: the study randomises no input or design value")
    names = list(dists)
    base = mc.sample_inputs(dataclasses.replace(study, samples=1, design={}))
    store = {}

    def evaluate(u):
        rows = pd.concat([base] * len(u), ignore_index=True)
        rows["sample"] = np.arange(len(u))
        rows["wind_seed"] = np.arange(len(u))
        for j, k in enumerate(names):
            rows[k] = dists[k].sample(u[:, j])
        for k, d in study.design.items():
            if k not in dists:
                rows[k] = d.sample(np.zeros(len(u)))
        res = evaluate_rows(study, rows, spec, progress=progress)
        store["res"] = res
        y = res[list(figures)].to_numpy(float)
        # a flagged run has no criteria (NaN); Saltelli's estimators need every sample, so it counts as
        # the worst valid value of its figure (censored), and the share flagged has indices of its own
        for j in range(y.shape[1]):
            bad = ~np.isfinite(y[:, j])
            if bad.any():
                y[bad, j] = np.nanmax(y[:, j]) if (~bad).any() else 0.0
        store["imputed"] = int(res["flagged"].sum())
        return np.column_stack([y, res["flagged"].to_numpy(float)])

    figures = tuple(figures)
    table = sobol_indices(evaluate, names, base_samples=base_samples, seed=study.seed)
    table["output"] = [(figures + ("diverged",))[j] for j in table["output"]]
    table["flagged_runs"] = store["imputed"]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "sobol.csv", index=False)
    store["res"].to_parquet(out / "sobol_samples.parquet", index=False)
    _plot_sobol(table, out / "sobol.png", f"{spec.label}: Sobol indices, N = {base_samples}")
    return table


def _plot_sobol(table, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outputs = list(dict.fromkeys(table.output))
    fig, axes = plt.subplots(1, len(outputs), figsize=(4.5 * len(outputs), 3.6), squeeze=False)
    for ax, o in zip(axes[0], outputs):
        t = table[table.output == o]
        x = np.arange(len(t))
        ax.bar(x - 0.2, t.S1, 0.4, yerr=t.S1_conf, label="first order")
        ax.bar(x + 0.2, t.ST, 0.4, yerr=t.ST_conf, label="total")
        ax.set_xticks(x, t.input, rotation=60, fontsize=7)
        ax.set_title(str(o))
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
