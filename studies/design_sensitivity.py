"""Design-value sensitivity of the adaptive PID on the credible baseline, with the IBC as a cross-check.

    python studies/design_sensitivity.py --out runs/design_sensitivity   # resumable; about 20 min on 2 cores
    python studies/design_sensitivity.py --out runs/ds --quick           # a smoke run (small sizes)

From ``studies/design_sensitivity.toml`` (the adaptive PID in its variant ``antiwindup+xi-deadzone``,
the paper's fault set randomised (which dynamic change, a bias and an effectiveness loss, in fixed
windows), mean wind 13-25 m/s, IEC A/B/C rotor-effective turbulence, 300 s, criteria from 60 s):

1. three 2-D maps of the adaptive PID's design values, ``lam x sigma0``, ``lam x lD0`` and
   ``sigma1 x xi0``, each grid point on the same sampled turbines (common random numbers): mean and
   95th percentile of C1-C3, the divergence rate and the empirical/theoretical UUB ratio, the
   default marked;
2. Sobol indices (first order and total, 95 % bootstrap intervals) of C1-C3, the over-speed and the
   two DELs with respect to every randomised input and design value, for the adaptive PID and, as a
   cross-check, for the IBC's gains; a convergence figure of each against the base sample size.

Everything runs through the study chunk runner, sharded over one JAX CPU device per core. Writes the
figures and tables into ``--results`` (default ``studies/results/design_sensitivity``) with
``summary.md``: the maps' tables, the indices, the widest bootstrap half-width reached and the wall
times.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd

from _common import fmt, markdown_table, write_runs

HERE = Path(__file__).resolve().parent
#: the maps: (x axis, y axis), each (name, low, high, points) log-spaced, or (name, values); xi0 takes
#: even multiples of pi, where N(xi0) = xi0**2 > 0 (the law's sign at the start)
MAPS = (
    (("lam", 0.1, 3.0, 6), ("sigma0", 0.01, 100.0, 5)),
    (("lam", 0.1, 3.0, 6), ("lD0", 1e-3, 1e-1, 5)),
    (("sigma1", 1e-7, 1e-3, 5), ("xi0", tuple(k * math.pi for k in (10, 20, 30, 60, 120)))),
)


#: the per-run table's columns (runs.parquet): which part, the inputs, the design values, the figures
RUN_COLUMNS = ("part", "controller", "sample", "grid_point", "base_sample", "wind_seed", "wind_speed", "turbulence",
               "fault_kind", "bias_deg", "effectiveness", "lam", "sigma0", "sigma1", "lD0", "xi0", "kp", "ki",
               "C1", "C2", "C3", "max_overspeed", "gen_speed_rms_error", "del_shaft_torque", "del_tower_base_moment",
               "bound_ratio", "flagged", "flag_code")
SOBOL_LABELS = ("adaptive-pid", "ibc")


def map_key(x, y) -> str:
    return f"{x[0]}_x_{y[0]}"


PARTS = tuple(f"map_{map_key(x, y)}" for x, y in MAPS) + tuple(f"sobol_{c}" for c in SOBOL_LABELS)


def _axes(spec):
    if len(spec) == 2:
        return spec[0], tuple(float(v) for v in spec[1])
    name, lo, hi, n = spec
    return name, tuple(float(v) for v in np.geomspace(lo, hi, n))


def _quick(spec):
    return (spec[0], spec[1][:2]) if len(spec) == 2 else (spec[0], spec[1], spec[2], 2)


def run_maps(study, out: Path, results: Path, quick: bool, parts):
    """The maps of ``parts``: ``map_<key>.csv`` and ``.png`` in ``results``; returns {part: runs}, timings."""
    from jaxwind import sensitivity as sens
    from jaxwind.study import SweepSpec

    runs, timings = {}, {}
    for (x, y) in MAPS:
        key = map_key(x, y)
        if f"map_{key}" not in parts:
            continue
        if quick:
            x, y = _quick(x), _quick(y)
        t0 = time.perf_counter()
        s = dataclasses.replace(study, sweep=SweepSpec("adaptive-pid", (_axes(x), _axes(y))))
        res = sens.run_sweep(s, out / key)
        timings[key] = time.perf_counter() - t0
        summ = sens.summarize_sweep(res, [x[0], y[0]])
        summ.to_csv(results / f"map_{key}.csv", index=False)
        shutil.copy(out / key / "sweep.png", results / f"map_{key}.png")
        runs[f"map_{key}"] = res.assign(part=f"map_{key}", controller="adaptive-pid")
        print(f"{key}: {len(res)} runs in {timings[key]:.0f} s")
    return runs, timings


def run_indices(study, out: Path, results: Path, quick: bool, parts, base_samples=None):
    """The Sobol indices of ``parts``: ``<label>_sobol*.csv/png/txt`` in ``results``."""
    from jaxwind import sensitivity as sens

    runs, timings = {}, {}
    for label in SOBOL_LABELS:
        if f"sobol_{label}" not in parts:
            continue
        n = 8 if quick else (base_samples or study.sobol.base_samples)
        sob = dataclasses.replace(study.sobol, controller=label, base_samples=n)
        t0 = time.perf_counter()
        run = sens.run_sobol(dataclasses.replace(study, sobol=sob), out / f"sobol_{label}")
        timings[f"sobol_{label}"] = time.perf_counter() - t0
        for name in ("sobol.csv", "sobol.png", "sobol_convergence.png", "sobol_convergence.csv", "sobol_warnings.txt"):
            shutil.copy(out / f"sobol_{label}" / name, results / f"{label}_{name}")
        runs[f"sobol_{label}"] = run.samples.assign(part=f"sobol_{label}", controller=label)
        print(f"Sobol {label}: {len(run.samples)} runs in {timings[f'sobol_{label}']:.0f} s; "
              f"widest half-width {widest(run.table):.3f}")
    return runs, timings


def widest(table: pd.DataFrame, outputs=None) -> float:
    t = table[~table.input.astype(str).str.contains(":")]
    if outputs is not None:
        t = t[t.output.isin(outputs)]
    return float(np.nanmax(np.concatenate([t.S1_half.to_numpy(), t.ST_half.to_numpy()])))


def store_runs(results: Path, new: dict):
    """Merge the per-run tables of the parts just run into ``runs.parquet`` (the other parts' rows
    kept)."""
    path = results / "runs.parquet"
    old = pd.read_parquet(path) if path.exists() else None
    frames = [] if old is None else [old[~old.part.isin(list(new))]]
    frames += list(new.values())
    t = write_runs(pd.concat(frames, ignore_index=True), path, RUN_COLUMNS)
    print(f"wrote {path}: {len(t)} runs ({', '.join(f'{k} {n}' for k, n in t.part.value_counts(sort=False).items())})")


def _stored(results: Path):
    """The stored tables: {map key: DataFrame}, {label: sobol DataFrame}, {label: warnings}, timings."""
    maps, sob, warn = {}, {}, {}
    for x, y in MAPS:
        f = results / f"map_{map_key(x, y)}.csv"
        if f.exists():
            maps[map_key(x, y)] = pd.read_csv(f)
    for label in SOBOL_LABELS:
        f = results / f"{label}_sobol.csv"
        if f.exists():
            sob[label] = pd.read_csv(f)
            w = results / f"{label}_sobol_warnings.txt"
            warn[label] = [x for x in w.read_text().splitlines() if x.strip()] if w.exists() else []
    timings = json.loads((results / "timings.json").read_text()) if (results / "timings.json").exists() else {}
    return maps, sob, warn, timings


def summary(study, results: Path):
    """``summary.md`` from the stored tables of ``results``."""
    maps, sob, warn, timings = _stored(results)
    spec = study.controllers[0]
    lines = ["# Design-value sensitivity of the adaptive PID (credible baseline)", "",
             f"`python studies/design_sensitivity.py` (`studies/design_sensitivity.toml`): wall times of the stored "
             f"parts: {', '.join(f'{k} {v:.0f} s' for k, v in timings.items())} (the chunk runner sharded over 2 CPU "
             "devices; see `timings.json`). Per-run table: `runs.parquet` (column `part`).", "",
             f"Controller `{spec.label}` ({json.dumps({k: v for k, v in spec.values.items()})}); {study.duration_s:g} s "
             f"runs, criteria from {study.eval_start_s:g} s, the paper's fault set randomised in fixed windows, mean wind "
             "13-25 m/s. Sobol indices: first order by Janon et al. (2014), total by Jansen (1999), 95 % "
             "percentile-bootstrap intervals over base samples; each base sample's A- and B-side runs share a "
             "turbulence seed, so that an index measures its input and not a change of seed.", ""]
    for key, t in maps.items():
        lines += [f"## Map {key.replace('_x_', ' x ')} ({int(t.n.iloc[0])} samples per grid point)", "",
                  markdown_table(t, ".3g"), ""]
    for label, t in sob.items():
        crit = [o for o in t.output.unique() if o != "diverged"]
        lines += [f"## Sobol indices, {label} (N = {int(t.base_samples.iloc[0])}, {int(t.flagged_runs.iloc[0])} "
                  "runs flagged)", "",
                  f"Widest 95 % bootstrap half-width over the figures: {widest(t, crit):.3f} "
                  f"(over all outputs, the divergence included: {widest(t):.3f}).", "",
                  markdown_table(t[["output", "input", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"]], ".3f"), ""]
        if warn.get(label):
            lines += ["Warnings:", ""] + [f"- {w}" for w in warn[label]] + [""]
    (results / "summary.md").write_text("\n".join(lines))


def write_study_meta(study, results: Path):
    """``study.json``: what ``readme_section`` needs of the study file (the design ranges of the Sobol
    runs, the defaults, the sizes), so that it reads only the stored results."""

    design = {k: {"dist": d.kind, "low": float(d.args[0]), "high": float(d.args[1])}
              for k, d in study.design.items() if d.is_random}
    spec = next(c for c in study.controllers if c.label == "adaptive-pid")
    ctrl = spec.cls(**{k: v for k, v in spec.values.items() if k in ("lam", "sigma0", "sigma1", "lD0", "xi0")})
    default = {k: float(np.asarray(getattr(ctrl, k))) for k in ("lam", "sigma0", "sigma1", "lD0", "xi0")}
    from jaxwind.controllers import IBC

    default.update(kp=float(IBC().kp), ki=float(IBC().ki))
    (results / "study.json").write_text(json.dumps(
        {"design": design, "default": default, "samples": study.samples, "duration_s": study.duration_s,
         "variant": "+".join((["antiwindup"] if spec.values.get("antiwindup") else [])
                             + (["xi-deadzone"] if spec.values.get("xi_deadzone") else [])) or "paper",
         "xi_deadzone": spec.values.get("xi_deadzone")}, indent=2))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/design_sensitivity"), help="run folders (resumable)")
    ap.add_argument("--results", type=Path, default=HERE / "results" / "design_sensitivity",
                    help="where the tables and figures go")
    ap.add_argument("--study", type=Path, default=HERE / "design_sensitivity.toml")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--parts", nargs="*", default=list(PARTS), choices=PARTS,
                    help="the parts to (re)run; the stored results of the others are kept (default: all)")
    ap.add_argument("--base-samples", type=int, default=None, help="Sobol base samples N (default: the study's)")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to shard each chunk over (default: one per core)")
    args = ap.parse_args()
    if args.devices > 1:
        import jaxwind

        jaxwind.use_cpu_devices(args.devices)
    from jaxwind import study as st

    study = st.load_study(args.study)
    if args.quick:
        study = dataclasses.replace(study, samples=4, duration_s=60.0, eval_start_s=10.0, chunk_size=32)
    args.results.mkdir(parents=True, exist_ok=True)
    if not args.quick:
        write_study_meta(study, args.results)
    runs, timings = run_maps(study, args.out, args.results, args.quick, args.parts)
    r, t = run_indices(study, args.out, args.results, args.quick, args.parts, args.base_samples)
    runs.update(r)
    timings.update(t)
    tf = args.results / "timings.json"
    stored = json.loads(tf.read_text()) if tf.exists() else {}
    tf.write_text(json.dumps({**stored, **timings}, indent=2))
    if runs:
        store_runs(args.results, runs)
    summary(study, args.results)
    print(f"wrote {args.results / 'summary.md'}")


# --------------------------------------------------------------------------------------------
# The README's text, from the stored files only
# --------------------------------------------------------------------------------------------
def _neighbours(values, default):
    """The grid values within one grid step of ``default`` (log axis): the two that bracket it, or
    it and its two neighbours when it is on the grid."""
    v = np.sort(np.asarray(values, float))
    on = np.isclose(v, default, rtol=1e-6)
    if on.any():
        i = int(np.nonzero(on)[0][0])
        return v[max(i - 1, 0):i + 2]
    i = int(np.searchsorted(v, default))
    return v[max(i - 1, 0):i + 1]


def _range(x, digits=2, scale=1.0):
    lo, hi = float(np.nanmin(x)) * scale, float(np.nanmax(x)) * scale
    return fmt(lo, digits) if fmt(lo, digits) == fmt(hi, digits) else f"{fmt(lo, digits)}-{fmt(hi, digits)}"


def _axis_label(name, v):
    return f"{v / np.pi:.0f} pi" if name == "xi0" else fmt(v, 2)


def _divergence_matrix(t, x, y):
    m = t.pivot(index=x, columns=y, values="diverged_rate") * 100
    df = pd.DataFrame({f"{x} \\ {y}": [_axis_label(x, v) for v in m.index]})
    for c in m.columns:
        df[_axis_label(y, c)] = [f"{v:.0f}" for v in m[c]]
    return markdown_table(df)


NAMES = {"C1": "C1", "C2": "C2", "C3": "C3", "max_overspeed": "the over-speed", "del_shaft_torque": "the shaft DEL",
         "del_tower_base_moment": "the tower DEL"}


def _sobol_text(t, design_names, label):
    """Generated statements of one Sobol table: what dominates, which design values matter (an S1 whose
    interval excludes 0, or an ST above 0.1), the widest half-widths."""
    t = t[(t.output != "diverged") & ~t.input.astype(str).str.contains(":")].copy()
    wind = t[t.input == "wind_speed"].set_index("output")
    dom = [o for o in ("C1", "C2", "C3", "del_shaft_torque") if o in wind.index and wind.loc[o, "S1"] >= 0.5]
    parts = [f"the mean wind dominates {', '.join(NAMES[o] for o in dom)} (S1 {_range(wind.loc[dom, 'S1'])})"
             if dom else "no input has an S1 above 0.5"]
    first = t[t.input.isin(design_names) & (t.S1_low > 0)]
    if len(first):
        parts.append("the design values that matter to first order (S1 with its 95 % interval above zero): " + "; ".join(
            f"`{r.input}` for {NAMES.get(r.output, r.output)} (S1 {r.S1:.3f} [{r.S1_low:.3f}, {r.S1_high:.3f}], "
            f"ST {r.ST:.2f})" for r in first.sort_values("S1", ascending=False).itertuples()))
    else:
        parts.append("no design value has an S1 whose interval excludes zero")
    inter = t[t.input.isin(design_names) & ~t.index.isin(first.index) & (t.ST > 0.1)]
    if len(inter):
        parts.append("through interactions only (ST above 0.1, the interval of S1 includes zero): " + "; ".join(
            f"`{r.input}` for {NAMES.get(r.output, r.output)} (ST {r.ST:.2f})"
            for r in inter.sort_values("ST", ascending=False).itertuples()))
    quiet = [o for o in ("C1", "C3") if t[(t.output == o) & t.input.isin(design_names)].ST.max() < 0.1]
    if quiet:
        parts.append(f"every design value has ST below "
                     f"{fmt(max(t[(t.output == o) & t.input.isin(design_names)].ST.max() for o in quiet), 2)} for "
                     f"{' and '.join(quiet)}")
    s1h = t.S1_half.max()
    wide = t.sort_values("ST_half", ascending=False).head(3)
    half = (f"half-widths: every S1 below {fmt(np.ceil(s1h * 100) / 100, 2)}; the widest ST "
            + ", ".join(f"{r.ST_half:.3f} ({NAMES.get(r.output, r.output)}, `{r.input}`)" for r in wide.itertuples()))
    return "; ".join(parts) + f". {half[0].upper() + half[1:]}."


#: an earlier measurement kept beside the current one: (file, what differed)
EARLIER = {"ibc": ("ibc_sobol_grid025_n4096.csv", "the IBC's gain schedule on its earlier 0.25 deg grid (docs/MODEL.md 4.1 "
                   "now: 0.05 deg)")}


def _earlier(results_dir: Path, label: str, t: pd.DataFrame) -> str:
    """How an earlier stored run of the same indices compares with the current one."""
    if label not in EARLIER or not (results_dir / EARLIER[label][0]).exists():
        return ""
    name, what = EARLIER[label]
    old = pd.read_csv(results_dir / name)
    key = ["output", "input"]
    m = t.merge(old, on=key, suffixes=("", "_old"))
    m = m[(m.output != "diverged") & m.S1.notna() & m.S1_old.notna()]
    inside = ((m.S1_old >= m.S1_low) & (m.S1_old <= m.S1_high)).sum() + ((m.ST_old >= m.ST_low) & (m.ST_old <= m.ST_high)).sum()
    diff = max((m.S1 - m.S1_old).abs().max(), (m.ST - m.ST_old).abs().max())
    return (f" The earlier run at N = {int(old.base_samples.iloc[0]):,} with {what}, stored as `{name}`: "
            f"{int(inside)} of its {2 * len(m)} S1 and ST lie inside this run's 95 % intervals (about 95 % would if "
            f"nothing had changed), the largest difference {diff:.3f}.")


def readme_section(results_dir: Path) -> str:
    """The README's measured paragraph of the design sensitivity, from the stored files only."""
    results_dir = Path(results_dir)
    meta = json.loads((results_dir / "study.json").read_text())
    maps, sob, warn, timings = _stored(results_dir)
    runs = pd.read_parquet(results_dir / "runs.parquet", columns=["part"])
    counts = runs.part.value_counts()
    d = meta["default"]
    lines = [f"Measured with `python studies/design_sensitivity.py` (wall times of the stored parts on the 2-core "
             "machine over two CPU devices in `timings.json`, below; the IBC's Sobol part was rerun on the machine "
             "shared with other studies, so its time is not comparable; the adaptive PID in its variant "
             f"`{meta['variant']}` with the defaults of `studies/design_defaults.py` and the IBC, mean wind 13-25 m/s, "
             "IEC A/B/C rotor-effective turbulence, the paper's fault set (the dynamic change, a bias and an "
             f"effectiveness loss in fixed windows), {meta['duration_s']:g} s, float32; tables and figures in "
             "[studies/results/design_sensitivity/](studies/results/design_sensitivity/summary.md), the per-run table "
             "`runs.parquet` with " + ", ".join(f"{int(counts.get(p, 0)):,} runs of `{p}`" for p in PARTS
                                                if counts.get(p, 0)) + "):", ""]
    # maps
    near_c1, near_c3, near_div, near_n = [], [], [], 0
    descr = []
    for key, t in maps.items():
        x, y = key.split("_x_")
        nx, ny = _neighbours(t[x].unique(), d[x]), _neighbours(t[y].unique(), d[y])
        near = t[t[x].isin(nx) & t[y].isin(ny)]
        near_c1 += list(near.C1_mean)
        near_c3 += list(near.C3_p95)
        near_div += list(near.diverged_rate)
        near_n += len(near)
        descr.append(f"`{x} x {y}` {len(t)} points, {timings.get(key, float('nan')):.0f} s")
    ratio = max(float(t.bound_ratio_p95.max()) for t in maps.values())
    ls = maps["lam_x_sigma0"]
    small = ls[ls.lam == ls.lam.min()].sort_values("sigma0")
    n_per = int(next(iter(maps.values())).n.iloc[0])
    lines += [f"- Maps, {n_per} samples per grid point ({'; '.join(descr)}): the default (lam {fmt(d['lam'])}, "
              f"lD0 {fmt(d['lD0'])}, sigma0 {fmt(d['sigma0'])}, sigma1 {fmt(d['sigma1'])}, xi0 {d['xi0'] / np.pi:.0f} pi) "
              f"sits in a plateau: at the {near_n} grid points within one grid step of it "
              + ("no run diverged" if max(near_div) == 0 else f"at most {100 * max(near_div):.0f} % diverged")
              + f", mean C1 {_range(near_c1)} and C3 p95 {_range(near_c3, 3, 1e-6)} MW. A larger `sigma0` raises C1 and "
              f"C3 at small lam (mean C1 {fmt(small.C1_mean.iloc[0], 2)} to {fmt(small.C1_mean.iloc[-1], 2)} from sigma0 "
              f"{fmt(small.sigma0.iloc[0])} to {fmt(small.sigma0.iloc[-1])} at lam {fmt(ls.lam.min())}). |Z| stays inside "
              f"the proof's ultimate bound everywhere (95th percentile of the ratio at most {fmt(ratio, 2)}). "
              "Divergence (sign reversals of the Nussbaum gain), % of the runs at each grid point:", ""]
    for key, t in maps.items():
        x, y = key.split("_x_")
        lines += [_divergence_matrix(t, x, y), ""]
    # Sobol
    design = meta["design"]

    def span(k):
        lo, hi, c = design[k]["low"], design[k]["high"], d[k]
        f = np.sqrt(hi / lo)
        each = (f"a factor of {f:.0f} each way around the default" if np.isclose(np.sqrt(lo * hi), c, rtol=0.02)
                else "")
        return f"`{k}` {fmt(lo, 2)}-{fmt(hi, 2)}" + (f" ({each})" if each else "")

    ap_names = [k for k in ("lam", "sigma0", "sigma1", "lD0") if k in design]
    ibc_names = [k for k in ("kp", "ki") if k in design]
    for label, names in (("adaptive-pid", ap_names), ("ibc", ibc_names)):
        if label not in sob:
            continue
        t = sob[label]
        n = int(t.base_samples.iloc[0])
        k = t.input.nunique()
        nruns = n * (k + 2)
        who = "the adaptive PID" if label == "adaptive-pid" else "the IBC's gains"
        stored = (f"{int(counts.get(f'sobol_{label}', 0)):,} of them in `runs.parquet`" if counts.get(f"sobol_{label}", 0)
                  else "not in `runs.parquet`: measured before per-run tables were stored")
        lines += [f"- Sobol indices of {who} (N = {n:,}, {nruns:,} runs, {timings.get(f'sobol_{label}', float('nan')):.0f} s, "
                  f"{stored}; log-uniform design ranges {', '.join(span(k) for k in names)}; "
                  f"{int(t.flagged_runs.iloc[0])} runs flagged): " + _sobol_text(t, names, label)
                  + _earlier(results_dir, label, t)]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
