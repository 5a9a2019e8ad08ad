"""The 10,000-turbine study on the credible baseline, with the adaptive law's failure modes mapped.

    python studies/mc_10k.py --out runs/mc_10k               # runs (or resumes) studies/mc_10k.toml
    python studies/mc_10k.py --out runs/mc_10k --tables-only  # the tables of a finished run

The turbines of a chunk are sharded over one JAX CPU device per core (``--devices``, README
"Scaling out"); the rows do not depend on it.

``studies/mc_10k.toml``: 10,000 sampled turbines x 4 controllers (the baseline IBC, the MFO-PID, the
adaptive PID in the paper's form and in its best variant of ``studies/design_defaults.py``), 1,400 s
each, float32, mean wind uniform from 4 to 25 m/s (cut-in 3.36 m/s to cut-out), IEC class A, B or
C rotor-effective turbulence, the paper's fault set randomised (which dynamic change, its onset and
duration, a bias and an effectiveness loss), the adaptive controllers' ``lam`` log-uniform in
[0.25, 2]; DELs from 10 Hz load histories. Every controller sees the same samples (common random
numbers).

Writes into ``--tables`` (default ``studies/results/mc_10k``): ``summary.md`` and CSVs of the flag
rates (Wilson intervals) by controller, cause, mean-wind bin, fault kind and ``lam`` bin; the paired
differences against the IBC (bootstrap intervals, on the pairs where both stayed valid); the share
of runs inside the proof's ultimate bound; the adaptive controllers' drift margins; ``runs.parquet``
(one row per run: the inputs and figures the tables use) and ``run.json`` (the wall time end to end,
the machine, its load, the commit, the CPU and the numerical packages' versions); a ``baseline_run.json``
beside it (the ``run.json`` of the code before, run the same way) is quoted in the README block.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd

from jaxwind import analysis
from jaxwind import study as st

from _common import markdown_table, write_runs

HERE = Path(__file__).resolve().parent
WIND_BINS = (4, 7, 10, 13, 16, 19, 22, 25)
LAM_BINS = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0)
#: the per-run table's columns (``runs.parquet``): what the tables read
RUN_COLUMNS = ("controller", "sample", "wind_speed", "turbulence", "ti", "fault_kind", "fault_onset_s",
               "fault_duration_s", "bias_deg", "effectiveness", "lam", "C1", "C2", "C3", "gen_speed_rms_error",
               "max_overspeed", "time_at_rate_limit_s", "mean_power", "del_shaft_torque", "del_tower_base_moment",
               "flag_code", "flagged", "flag_time_s", "xi_drift_margin_s", "z_ultimate", "z_bound_max_abs")


def tables(results: Path, dest: Path, wall: float | None):
    df = pd.read_parquet(results)
    dest.mkdir(parents=True, exist_ok=True)
    labels = list(dict.fromkeys(df.controller))
    df["controller"] = pd.Categorical(df.controller, labels, ordered=True)
    df["all"] = "all"
    kinds = [k for k in ("none", "PW", "HL", "HAC") if k in set(df.fault_kind)]
    df["fault_kind"] = pd.Categorical(df.fault_kind, kinds + sorted(set(df.fault_kind) - set(kinds)), ordered=True)
    df["mean wind (m/s)"] = pd.cut(df.wind_speed, WIND_BINS, include_lowest=True)
    adaptive = df[df.lam.notna() & df.controller.astype(str).str.startswith("adaptive")].copy()
    adaptive["lam bin"] = pd.cut(adaptive.lam, LAM_BINS, include_lowest=True)
    t = {
        "by controller": analysis.flag_counts(df, "all"),
        "by mean wind": analysis.flag_counts(df, "mean wind (m/s)"),
        "by fault kind": analysis.flag_counts(df, "fault_kind"),
        "adaptive controllers by lam": analysis.flag_counts(adaptive, "lam bin"),
    }
    df["controller"] = df.controller.astype(str)
    df["fault_kind"] = df.fault_kind.astype(str)
    pairs = analysis.paired_differences(df, ["C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed",
                                             "time_at_rate_limit_s", "del_shaft_torque", "del_tower_base_moment"],
                                        baseline="ibc")
    t["paired differences against the IBC (valid pairs; 95 % bootstrap intervals)"] = pairs[pairs.fault_kind == "all"]
    t["inside the proof's ultimate bound"] = analysis.bound_statistics(df)
    margins = []
    for ctrl, g in adaptive.groupby("controller", observed=True):
        m = g.xi_drift_margin_s.to_numpy(float) / 3600.0
        ok = ~g.flagged.to_numpy(bool)
        finite = m[ok & np.isfinite(m)]
        margins.append({"controller": ctrl, "valid runs": int(ok.sum()),
                        "margin infinite (xi did not grow)": int(np.sum(ok & np.isinf(m))),
                        "margin p5 (h)": np.percentile(finite, 5) if finite.size else np.nan,
                        "margin p50 (h)": np.percentile(finite, 50) if finite.size else np.nan,
                        "share of valid runs under 24 h": float(np.mean(m[ok] < 24.0)) if ok.any() else np.nan})
    t["drift margins of the adaptive controllers (valid runs)"] = pd.DataFrame(margins)
    lines = ["# The 10,000-turbine study on the credible baseline", ""]
    if wall is not None:
        lines += [f"`python studies/mc_10k.py` (the study `studies/mc_10k.toml`): {wall:.0f} s on the 2-core machine.", ""]
    lines += [f"{df['sample'].nunique():,} samples x {len(labels)} controllers ({', '.join(labels)}), "
              f"{len(df):,} runs. A flagged run has no criteria; the paired differences use the pairs where both "
              "stayed valid.", ""]
    for name, tab in t.items():
        lines += [f"## {name[0].upper() + name[1:]}", "", markdown_table(tab, ".4g"), ""]
        tab.to_csv(dest / (name.split(" (")[0].replace(" ", "_").replace("'", "") + ".csv"), index=False)
    (dest / "summary.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/mc_10k"), help="study folder (resumable)")
    ap.add_argument("--tables", type=Path, default=HERE / "results" / "mc_10k", help="where the tables go")
    ap.add_argument("--study", type=Path, default=HERE / "mc_10k.toml")
    ap.add_argument("--tables-only", action="store_true", help="only the tables of a finished run")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to shard each chunk over (default: one per core)")
    ap.add_argument("--compare-with", type=Path, default=None, metavar="RUNS_PARQUET",
                    help="an earlier run's runs.parquet: write rerun_comparison.json (rows identical, columns that differ)")
    ap.add_argument("--compare-label", default="", help="what the earlier run was (its commit), for the comparison")
    ap.add_argument("--compare-note", default="", help="what explains the rows that differ, as checked (stored with it)")
    ap.add_argument("--compare-only", action="store_true", help="only the comparison of --tables' runs.parquet")
    args = ap.parse_args(argv)
    if args.compare_only:
        if args.compare_with is None:
            ap.error("--compare-only needs --compare-with")
        compare_runs(args.compare_with, args.tables / "runs.parquet", args.tables, args.compare_label, args.compare_note)
        return
    if args.devices > 1 and not args.tables_only:
        import jaxwind

        jaxwind.use_cpu_devices(args.devices)
    wall = None
    if not args.tables_only:
        study = st.load_study(args.study)
        load0, t0 = os.getloadavg(), time.time()
        path = st.run_study(study, args.out, progress=True)
        wall = time.time() - t0
        print(f"study done in {wall:.0f} s: {path}")
        try:
            commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                    cwd=HERE).stdout.strip()
        except OSError:
            commit = ""
        import jax

        steps = study.samples * len(study.controllers) * study.duration_s / 0.01
        args.tables.mkdir(parents=True, exist_ok=True)
        (args.tables / "run.json").write_text(json.dumps({
            "wall_s": wall, "turbine_steps": steps, "turbine_steps_per_s": steps / wall,
            "samples": study.samples, "controllers": [c.label for c in study.controllers],
            "duration_s": study.duration_s, "chunk_size": study.chunk_size, "devices": args.devices,
            "machine": f"{platform.machine()}, {os.cpu_count()} cores", "jax": jax.__version__,
            **environment(),
            "load_average_before": list(load0), "load_average_after": list(os.getloadavg()),
            "commit": commit, "source": "python studies/mc_10k.py --out " + str(args.out)}, indent=2))
    df = pd.read_parquet(args.out / "results.parquet")
    write_runs(df, args.tables / "runs.parquet", RUN_COLUMNS)
    tables(args.out / "results.parquet", args.tables, wall)
    if args.compare_with is not None:
        compare_runs(args.compare_with, args.tables / "runs.parquet", args.tables, args.compare_label, args.compare_note)


def environment() -> dict:
    """What else decides the rows' last bits: the CPU (its model and the tag of its instruction-set
    flags, as the compilation cache keys it) and the versions of the numerical packages."""
    from importlib.metadata import PackageNotFoundError, version

    from jaxwind.study.cluster import host_tag

    model = ""
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), "")
    except OSError:
        pass
    packages = {}
    for name in ("jaxlib", "numpy", "scipy", "pandas", "fatpack", "numba", "pyarrow"):
        try:
            packages[name] = version(name)
        except PackageNotFoundError:
            packages[name] = None
    return {"cpu": {"model": model or platform.processor(), "host_tag": host_tag()}, "packages": packages}


def compare_runs(old_path: Path, new_path: Path, dest: Path, label: str = "", note: str = "") -> dict:
    """Row by row (matched on controller and sample), the per-run table ``new_path`` against an
    earlier one ``old_path``: how many rows are identical in every column (NaN equal to NaN), and
    for each column that differs, in how many rows and by how much (the largest relative
    difference), with ``note``, what explains them as checked. Written to ``dest/rerun_comparison.json``."""
    old, new = pd.read_parquet(old_path), pd.read_parquet(new_path)
    key = ["controller", "sample"]
    old = old.assign(controller=old.controller.astype(str)).sort_values(key).reset_index(drop=True)
    new = new.assign(controller=new.controller.astype(str)).sort_values(key).reset_index(drop=True)
    if len(old) != len(new) or not (old[key].values == new[key].values).all():
        raise ValueError(f"{old_path} and {new_path} do not hold the same runs")
    same_row = np.ones(len(new), bool)
    columns = {}
    for c in new.columns:
        a, b = old[c].to_numpy(), new[c].to_numpy()
        if a.dtype.kind == "f" or b.dtype.kind == "f":
            a, b = a.astype(float), b.astype(float)
            eq = (a == b) | (np.isnan(a) & np.isnan(b))
        else:
            eq = a.astype(str) == b.astype(str)
        same_row &= eq
        if not eq.all():
            info = {"rows": int((~eq).sum()), "controllers": sorted(set(new.controller[~eq]))}
            if a.dtype.kind == "f":
                with np.errstate(divide="ignore", invalid="ignore"):
                    rel = np.abs(b[~eq] - a[~eq]) / np.abs(a[~eq])
                info["max_relative_difference"] = float(np.nanmax(rel))
            columns[c] = info
    out = {"against": label or str(old_path), "rows": int(len(new)), "identical_rows": int(same_row.sum()),
           "columns_differing": columns}
    if note:
        out["note"] = note
    (Path(dest) / "rerun_comparison.json").write_text(json.dumps(out, indent=2) + "\n")
    return out


def readme_section(results_dir: Path) -> str:
    """The README's figures of the 10,000-turbine study, from its stored files only (``run.json``,
    ``by_controller.csv``, ``paired_differences_against_the_IBC.csv``)."""
    results_dir = Path(results_dir)
    run = json.loads((results_dir / "run.json").read_text())
    flags = pd.read_csv(results_dir / "by_controller.csv")
    pairs = pd.read_csv(results_dir / "paired_differences_against_the_IBC.csv")
    lo, hi = run["load_average_before"][0], run["load_average_after"][0]
    lines = [f"`python studies/mc_10k.py` ({run['samples']:,} turbines x {len(run['controllers'])} controllers x "
             f"{run['duration_s']:,g} s = {run['turbine_steps']:.2g} turbine-steps, chunks of {run['chunk_size']:,} "
             f"turbines sharded over {run['devices']} CPU devices, float32, DELs from 10 Hz load histories): "
             f"**{run['wall_s']:.0f} s ({run['wall_s'] / 60:.1f} min) end to end** on {run['machine']} (jax "
             f"{run['jax']}, commit {run['commit']}, load average {lo:.1f} before and {hi:.1f} after), "
             f"{run['turbine_steps_per_s'] / 1e6:.2f} M turbine-steps/s. Tables in "
             "[studies/results/mc_10k/summary.md](studies/results/mc_10k/summary.md), one row per run in "
             "`studies/results/mc_10k/runs.parquet`.", "",
             "| controller | runs | flagged (share, 95 % interval) | C1 against the IBC | max over-speed against "
             "the IBC | tower-base DEL against the IBC (N m) |", "|---|---:|---|---|---|---|"]
    for _, r in flags.iterrows():
        cells = []
        for fig, fmt in (("C1", ".2e"), ("max_overspeed", "+.4f"), ("del_tower_base_moment", "+.3g")):
            q = pairs[(pairs.controller == r.controller) & (pairs.figure == fig)]
            cells.append(("the baseline" if r.controller == "ibc" else "-") if q.empty else
                         f"{q.mean_difference.iloc[0]:{fmt}} [{q.ci_low.iloc[0]:{fmt}}, "
                         f"{q.ci_high.iloc[0]:{fmt}}] ({int(q.n_pairs.iloc[0]):,} pairs)")
        lines.append(f"| {r.controller} | {int(r.n):,} | {int(r.flagged):,} ({r.share:.4f}, {r.ci_low:.4f}-"
                     f"{r.ci_high:.4f}) | " + " | ".join(cells) + " |")
    lines += ["", "Paired differences are on the pairs where both runs stayed valid (95 % bootstrap intervals); "
              "a flagged run has no criteria and is counted in its own column, not dropped."]
    base_path = results_dir / "baseline_run.json"
    if base_path.exists():
        b = json.loads(base_path.read_text())
        same = (b.get("cpu", {}).get("host_tag") == run.get("cpu", {}).get("host_tag")
                and b.get("packages") == {k: v for k, v in run.get("packages", {}).items() if k in b.get("packages", {})})
        where = "on the same machine (the same CPU and package versions)" if same else "on another machine or packages"
        lines += ["", f"The code of commit {b['commit']}, run the same way {where} "
                  f"(`baseline_run.json`; load average {b['load_average_before'][0]:.1f} before and "
                  f"{b['load_average_after'][0]:.1f} after): {b['wall_s']:.0f} s, "
                  f"{b['turbine_steps_per_s'] / 1e6:.2f} M turbine-steps/s ({b['wall_s'] / run['wall_s']:.2f}x this run's time)."]
    cmp_path = results_dir / "rerun_comparison.json"
    if cmp_path.exists():
        c = json.loads(cmp_path.read_text())
        diffs = "; ".join(f"`{col}` in {d['rows']:,} rows of {', '.join(d['controllers'])}"
                          + (f" (at most {d['max_relative_difference']:.1e} relative)"
                             if "max_relative_difference" in d else "")
                          for col, d in c["columns_differing"].items())
        lines += ["", f"Against {c['against']} (`rerun_comparison.json`): {c['identical_rows']:,} "
                  f"of {c['rows']:,} rows identical in every column" + (f"; the others differ in {diffs}." if diffs
                                                                         else ".")]
        if c.get("note"):
            lines[-1] += " " + c["note"]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
