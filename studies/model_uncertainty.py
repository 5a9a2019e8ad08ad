"""Robustness to model uncertainty: every controller on plants that differ from the one it was designed on.

    python studies/model_uncertainty.py --out runs/model_uncertainty     # runs (or resumes) both studies
    python studies/model_uncertainty.py --out runs/model_uncertainty --tables-only

``studies/model_uncertainty.toml``: the IBC, the MFO-PID, the adaptive PID in its paper form and in its
variant ``antiwindup+xi-deadzone``, and the user-written gain-scheduled PI of ``examples/gain_scheduled_pi/``
(through ``plugins``), on turbines whose rotor and generator inertias, shaft stiffness and damping, pitch
actuator natural frequency and Cp scale (``TurbineParams.cp_scale``) are drawn per turbine over the
ranges the study file states and explains; mean winds from 12 to 25 m/s (near rated and full load,
where the pitch loop acts), IEC class A-C rotor-effective turbulence, no actuator fault, 300 s,
float32; ``N_PLANTS`` (48) plants drawn by a Latin hypercube over the six parameters, each met by
``samples/N_PLANTS`` (6) winds of the study's own Latin hypercube (``sample_table``).

The study file runs twice on one sample table (the same winds and sensor noise, ``wind_seed`` = sample):
as drawn ("perturbed") and with every turbine parameter at its nominal value ("nominal"), so each
perturbed run has a nominal twin and the effect of the plant is a paired difference. A run **failed**
when it was flagged (any cause: a sign reversal of the Nussbaum gain, over-speed beyond 2x, stall, ...)
or its generator over-speed exceeded ``OVERSPEED_LIMIT`` (10 % of rated, the studies' design limit)
in the window from 60 s.

Writes into ``--tables`` (default ``studies/results/model_uncertainty``): ``runs.parquet`` (one row per
run, both plants: every input and figure), ``failure_by_region.csv``, ``binned.csv`` (failure rate and
figures per fifth of each parameter, with intervals), ``fig_failure_vs_parameters.png``,
``fig_speed_error_vs_parameters.png``, ``fig_c2_vs_parameters.png``, ``summary.md``, ``meta.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from jaxwind.analysis import bootstrap_mean, wilson_interval

from _common import markdown_table, write_runs

HERE = Path(__file__).resolve().parent
STUDY = HERE / "model_uncertainty.toml"
RESULTS = HERE / "results" / "model_uncertainty"
OVERSPEED_LIMIT = 0.10
#: the randomised parameters: column -> (short name, unit, the benchmark's value)
PARAMETERS = {
    "turbine.drivetrain.rotor_inertia": ("rotor inertia", "kg m^2", 55e6),
    "turbine.drivetrain.gen_inertia": ("generator inertia", "kg m^2", 390.0),
    "turbine.drivetrain.shaft_stiffness": ("shaft stiffness", "N m/rad", 2.7e9),
    "turbine.drivetrain.shaft_damping": ("shaft damping", "N m s/rad", 775.49),
    "turbine.pitch.wn_nominal": ("actuator natural frequency", "rad/s", 11.11),
    "turbine.cp_scale": ("Cp scale", "-", 1.0),
}
LOG_PARAMETERS = ("turbine.drivetrain.shaft_stiffness", "turbine.drivetrain.shaft_damping")
REGIONS = (("near rated (12-15 m/s)", 12.0, 15.0), ("full load (15-25 m/s)", 15.0, 25.0))
FIGURES = ("C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "min_speed_ratio", "pitch_travel_deg",
           "max_pitch_rate_deg_s", "time_at_rate_limit_s", "flagged", "flag_code", "flag_time_s")
N_BINS = 5
N_PLANTS = 48  # distinct plants; the samples share them in turn (``sample_table``)
N_BOOT = 2000


def failed(df):
    """A run failed: flagged, or its over-speed above ``OVERSPEED_LIMIT`` (fraction of rated)."""
    over = df["max_overspeed"].to_numpy(float)
    with np.errstate(invalid="ignore"):
        return df["flagged"].astype(bool).to_numpy() | (over > OVERSPEED_LIMIT)


def region_of(wind_speed):
    """The operating region's label of each mean wind (``REGIONS``)."""
    v = np.asarray(wind_speed, float)
    out = np.full(v.shape, "", dtype=object)
    for label, lo, hi in REGIONS:
        out[(v >= lo) & (v <= hi) & (out == "")] = label
    return out


def sample_table(study, n_plants=None):
    """The study's sample table (winds, turbulence, seeds) with ``n_plants`` plants drawn by their own
    Latin hypercube over the ``[turbine]`` ranges and assigned to the samples in turn (sample ``i``
    gets plant ``i % n_plants``): each plant meets ``samples/n_plants`` winds, and the runs need only
    ``n_plants`` per-plant trims (a trim costs seconds per distinct plant)."""
    import dataclasses

    from jaxwind import study as st

    n_plants = N_PLANTS if n_plants is None else n_plants
    table = st.sample_inputs(study)
    plants = st.sample_inputs(dataclasses.replace(study, samples=n_plants))
    j = table["sample"].to_numpy() % n_plants
    for col in plants.columns:
        if col.startswith("turbine."):
            table[col] = plants[col].to_numpy()[j]
    return table


def nominal_table(table):
    """The sample table with every randomised turbine parameter at the benchmark's value."""
    out = table.copy()
    for col, (_, _, value) in PARAMETERS.items():
        if col in out:
            out[col] = value
    return out


def paired(df):
    """Perturbed rows with their nominal twin's figures (``<figure>_nominal``) and ``failed``/``failed_nominal``."""
    df = df.assign(failed=failed(df))
    pert = df[df.plant == "perturbed"]
    nom = df[df.plant == "nominal"][["controller", "sample", "failed", "gen_speed_rms_error", "C2", "max_overspeed",
                                      "pitch_travel_deg"]]
    return pert.merge(nom, on=["controller", "sample"], suffixes=("", "_nominal"), validate="one_to_one")


def _rate(x):
    k, n = int(np.sum(x)), len(x)
    if n == 0:
        return 0, 0, np.nan, np.nan, np.nan
    lo, hi = wilson_interval(k, n)
    return k, n, (k / n if n else np.nan), float(lo), float(hi)


def failure_by_region(df, seed=0):
    """Per controller and region (and all): failures on the perturbed and the nominal plants (Wilson
    intervals) and the paired difference of the failure indicator, perturbed - nominal (mean and 95 %
    bootstrap interval over samples)."""
    rng = np.random.default_rng(seed)
    p = paired(df)
    p = p.assign(region=region_of(p.wind_speed))
    rows = []
    for ctrl, g in p.groupby("controller", sort=False):
        for label, sub in [("all", g)] + [(r, g[g.region == r]) for r, _, _ in REGIONS]:
            if sub.empty:
                continue
            k, n, rate, lo, hi = _rate(sub.failed.to_numpy())
            kn, _, rate_n, lo_n, hi_n = _rate(sub.failed_nominal.to_numpy())
            d, dlo, dhi = bootstrap_mean(sub.failed.to_numpy(float) - sub.failed_nominal.to_numpy(float), N_BOOT, rng)
            rows.append({"controller": ctrl, "region": label, "runs": n, "failed": k, "rate": rate, "ci_low": lo,
                         "ci_high": hi, "failed nominal": kn, "rate nominal": rate_n, "ci_low nominal": lo_n,
                         "ci_high nominal": hi_n, "difference": d, "diff_low": dlo, "diff_high": dhi})
    return pd.DataFrame(rows)


def bin_edges(x, n_bins=N_BINS):
    """Quantile edges of ``x`` (equal counts; a Latin hypercube fills each fifth equally)."""
    return np.quantile(np.asarray(x, float), np.linspace(0, 1, n_bins + 1))


def binned(df, n_bins=N_BINS, seed=0):
    """Per controller, parameter and ``n_bins`` quantile bins of the parameter (perturbed runs):
    the failure rate with its Wilson interval, and for the speed RMS error, C2 and the over-speed
    the mean over valid runs and the paired difference to the nominal twin on the pairs where both
    stayed valid (each with a 95 % bootstrap interval; ``pairs`` counts them)."""
    rng = np.random.default_rng(seed)
    p = paired(df)
    rows = []
    for col in PARAMETERS:
        edges = bin_edges(p[col], n_bins)
        idx = np.clip(np.searchsorted(edges, p[col].to_numpy(float), side="right") - 1, 0, n_bins - 1)
        for ctrl, g in p.assign(_bin=idx).groupby("controller", sort=False):
            for b in range(n_bins):
                sub = g[g._bin == b]
                k, n, rate, lo, hi = _rate(sub.failed.to_numpy())
                row = {"controller": ctrl, "parameter": col, "bin": b, "low": edges[b], "high": edges[b + 1],
                       "centre": float(np.median(sub[col])) if n else np.nan, "runs": n, "failed": k,
                       "rate": rate, "ci_low": lo, "ci_high": hi}
                valid = ~sub.failed.to_numpy()
                both = valid & ~sub.failed_nominal.to_numpy()
                for f in ("gen_speed_rms_error", "C2", "max_overspeed"):
                    m, mlo, mhi = bootstrap_mean(sub[f].to_numpy(float)[valid], N_BOOT, rng)
                    d = sub[f].to_numpy(float)[both] - sub[f + "_nominal"].to_numpy(float)[both]
                    dm, dlo, dhi = bootstrap_mean(d, N_BOOT, rng)
                    row.update({f: m, f + "_low": mlo, f + "_high": mhi, f + "_diff": dm, f + "_diff_low": dlo,
                                f + "_diff_high": dhi})
                row["pairs"] = int(both.sum())
                rows.append(row)
    return pd.DataFrame(rows)


def figure(bins, value, lo, hi, ylabel, path, scale=1.0):
    """One panel per parameter: ``value`` with its interval per bin, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5), sharey=True)
    for ax, (col, (name, unit, nominal)) in zip(axes.ravel(), PARAMETERS.items()):
        for i, (ctrl, g) in enumerate(bins[bins.parameter == col].groupby("controller", sort=False)):
            x = g.centre.to_numpy(float) * (1 + 0.01 * (i - 2))  # a small offset keeps the bars apart
            y = g[value].to_numpy(float) * scale
            yerr = np.abs(np.vstack([y - g[lo].to_numpy(float) * scale, g[hi].to_numpy(float) * scale - y]))
            ax.errorbar(x, y, yerr=yerr, marker="o", ms=3, lw=1, capsize=2, label=ctrl)
        ax.axvline(nominal, color="k", lw=0.6, ls="--")
        if col in LOG_PARAMETERS:
            ax.set_xscale("log")
        ax.set_xlabel(f"{name} ({unit})", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel(ylabel, fontsize=8)
    axes[0, 0].legend(fontsize=6)
    fig.suptitle(f"{ylabel} against each plant parameter (fifths of its range; 95 % intervals; dashed: nominal)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _table(df):
    return df.drop(columns=[c for c in df.columns if c.startswith("turbine.")], errors="ignore")


def load_runs(perturbed: Path, nominal: Path):
    """The per-run table of both plants from the two study folders' ``results.parquet``."""
    cols = ["controller", "sample", "wind_speed", "turbulence", "wind_seed", *PARAMETERS, *FIGURES]
    parts = []
    for plant, path in (("perturbed", perturbed), ("nominal", nominal)):
        d = pd.read_parquet(path)
        parts.append(d[[c for c in cols if c in d.columns]].assign(plant=plant))
    df = pd.concat(parts, ignore_index=True)
    df["flag_code"] = df["flag_code"].astype(np.int16)
    df["failed"] = failed(df)
    return df


def tables(df, dest: Path, meta: dict):
    dest.mkdir(parents=True, exist_ok=True)
    write_runs(df, dest / "runs.parquet")
    (dest / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    reg = failure_by_region(df)
    reg.to_csv(dest / "failure_by_region.csv", index=False)
    b = binned(df)
    b.to_csv(dest / "binned.csv", index=False)
    figure(b, "rate", "ci_low", "ci_high", "failure rate", dest / "fig_failure_vs_parameters.png")
    figure(b, "gen_speed_rms_error_diff", "gen_speed_rms_error_diff_low", "gen_speed_rms_error_diff_high",
           "speed RMS error, perturbed - nominal (rad/s)", dest / "fig_speed_error_vs_parameters.png")
    figure(b, "C2", "C2_low", "C2_high", "C2 (rad/s)", dest / "fig_c2_vs_parameters.png")
    text = ["# Robustness to model uncertainty", "", readme_section(dest), "", "## Failures by region", "",
            markdown_table(reg), "", "## Against each parameter (fifths of its range)", "", markdown_table(b), ""]
    (dest / "summary.md").write_text("\n".join(text))
    return reg, b


def readme_section(results_dir: Path) -> str:
    """The README's section text, from ``runs.parquet`` and ``meta.json`` in ``results_dir`` only."""
    results_dir = Path(results_dir)
    df = pd.read_parquet(results_dir / "runs.parquet")
    meta = json.loads((results_dir / "meta.json").read_text())
    reg = failure_by_region(df).set_index(["controller", "region"])
    b = binned(df)
    ctrls = list(dict.fromkeys(df.controller))
    n = int(df["sample"].nunique())

    def pct(r, a="rate", lo="ci_low", hi="ci_high"):
        return f"{r[a]:.1%} ({r[lo]:.1%}-{r[hi]:.1%})"

    def diff(r):
        return f"{100 * r.difference:+.1f} ({100 * r.diff_low:+.1f} to {100 * r.diff_high:+.1f})"

    rows = []
    for c in ctrls:
        row = {"controller": c}
        for region in ["all"] + [r for r, _, _ in REGIONS]:
            if (c, region) not in reg.index:
                continue
            r = reg.loc[(c, region)]
            short = region.split(" (")[0]
            row[f"{short}: perturbed"] = pct(r)
            row[f"{short}: nominal"] = pct(r, "rate nominal", "ci_low nominal", "ci_high nominal")
            row[f"{short}: difference (points)"] = diff(r)
        rows.append(row)
    ext = []
    for c in ctrls:
        row = {"controller": c}
        for col, (name, _, _) in PARAMETERS.items():
            g = b[(b.controller == c) & (b.parameter == col)].sort_values("bin")
            row[name] = f"{g.rate.iloc[0]:.0%} / {g.rate.iloc[-1]:.0%}"
        ext.append(row)
    # the largest paired change of the speed error by a fifth of a parameter, per controller
    moves = []
    for c in ctrls:
        g = b[(b.controller == c) & b.gen_speed_rms_error_diff.notna()]
        if g.empty:
            continue
        i = g.gen_speed_rms_error_diff.abs().idxmax()
        r = g.loc[i]
        sig = "" if (r.gen_speed_rms_error_diff_low > 0 or r.gen_speed_rms_error_diff_high < 0) else ", interval includes 0"
        moves.append(f"{c} {r.gen_speed_rms_error_diff:+.3f} rad/s ({r.gen_speed_rms_error_diff_low:+.3f} to "
                     f"{r.gen_speed_rms_error_diff_high:+.3f}{sig}) at {PARAMETERS[r.parameter][0]} "
                     f"{r.low:.3g}-{r.high:.3g}")
    ranges = "; ".join(f"{name} {df[col][df.plant == 'perturbed'].min():.3g}-{df[col][df.plant == 'perturbed'].max():.3g} "
                       f"{unit} (nominal {nom:.4g})" for col, (name, unit, nom) in PARAMETERS.items())
    missing = meta.get("not_run") or []
    text = [
        "`python studies/model_uncertainty.py --out runs/model_uncertainty` (the study "
        "`studies/model_uncertainty.toml`, run twice on one sample table; "
        f"{meta['wall_s'] / 60:.0f} min on the shared 2-core machine; tables and figures in "
        "[studies/results/model_uncertainty/](studies/results/model_uncertainty/summary.md), per-run table "
        f"`runs.parquet`): {n} turbines x {len(ctrls)} controllers ({', '.join(ctrls)}; `gs-pi` is the "
        "gain-scheduled PI of `examples/gain_scheduled_pi/`, loaded through `plugins`"
        + (f"; not run in the time this machine had: {', '.join(missing)}" if missing else "") + "), "
        f"{meta['duration_s']:g} s, mean wind 12-25 m/s, IEC A-C turbulence, no actuator fault; {meta['plants']} plants drawn "
        f"by a Latin hypercube, each met by {n // meta['plants']} of the winds: {ranges} (the study file says why these "
        "ranges). Every run has a twin on the "
        "nominal plant with the same wind and noise. A run *failed* when it was flagged or its over-speed exceeded "
        f"{OVERSPEED_LIMIT:.0%}. Failure rate (95 % Wilson interval) on the perturbed and on the nominal plants, and "
        "their paired difference in percentage points (95 % bootstrap interval):", "",
        markdown_table(pd.DataFrame(rows)), "",
        "Failure rate in the lowest / highest fifth of each parameter's range (perturbed plants; about "
        f"{n // N_BINS} runs in each fifth; intervals in `binned.csv` and `fig_failure_vs_parameters.png`):", "",
        markdown_table(pd.DataFrame(ext)), "",
        "The largest paired change of the generator-speed RMS error against the nominal twin in any fifth of a "
        "parameter's range (valid pairs): " + "; ".join(moves) + ".",
    ]
    return "\n".join(text) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/model_uncertainty"), help="study folders (resumable)")
    ap.add_argument("--tables", type=Path, default=RESULTS, help="where the tables go")
    ap.add_argument("--study", type=Path, default=STUDY)
    ap.add_argument("--samples", type=int, default=None, help="override study.samples (a smaller test)")
    ap.add_argument("--duration", type=float, default=None, help="override study.duration_s (a smaller test)")
    ap.add_argument("--tables-only", action="store_true", help="only the tables of finished runs")
    ap.add_argument("--devices", type=int, default=1, help="JAX CPU devices to shard each chunk over")
    args = ap.parse_args(argv)
    import dataclasses

    from jaxwind import study as st

    study = st.load_study(args.study)
    over = {k: v for k, v in (("samples", args.samples), ("duration_s", args.duration)) if v is not None}
    if over:
        study = dataclasses.replace(study, **over, chunk_size=min(study.chunk_size, over.get("samples", study.samples)))
    meta_path = args.out / "wall.json"
    if not args.tables_only:
        if args.devices > 1:
            import jaxwind

            jaxwind.use_cpu_devices(args.devices)
        t0 = time.time()
        table = sample_table(study)
        # one controller at a time, its perturbed and its nominal runs together: an interrupted run keeps
        # complete pairs for the controllers it finished (each folder resumes)
        for spec in study.controllers:
            one = dataclasses.replace(study, controllers=(spec,) if isinstance(study.controllers, tuple) else [spec])
            st.run_study(one, args.out / spec.label / "perturbed", table=table, kind="perturbed", desc=f"{spec.label} perturbed")
            st.run_study(one, args.out / spec.label / "nominal", table=nominal_table(table), kind="nominal",
                         desc=f"{spec.label} nominal")
            args.out.mkdir(parents=True, exist_ok=True)
            meta_path.write_text(json.dumps({"wall_s": time.time() - t0}))
    wall = json.loads(meta_path.read_text())["wall_s"]
    done = [s.label for s in study.controllers if (args.out / s.label / "nominal" / "results.parquet").exists()]
    if not done:
        raise SystemExit(f"no controller has finished both plants in {args.out}")
    df = pd.concat([load_runs(args.out / c / "perturbed" / "results.parquet", args.out / c / "nominal" / "results.parquet")
                    for c in done], ignore_index=True)
    meta = {"samples": int(df["sample"].nunique()), "plants": N_PLANTS, "duration_s": study.duration_s, "wall_s": wall,
            "controllers": done, "not_run": [s.label for s in study.controllers if s.label not in done],
            "runs": len(df), "overspeed_limit": OVERSPEED_LIMIT, "study": "studies/model_uncertainty.toml"}
    reg, _ = tables(df, args.tables, meta)
    print(markdown_table(reg))
    print(readme_section(args.tables))


if __name__ == "__main__":
    main()
