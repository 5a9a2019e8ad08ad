"""The adaptive law taken apart: what the Nussbaum gain (xi), the adaptive gain (a_hat) and the PID core contribute.

    python studies/ablation.py --out runs/ablation                 # runs (or resumes) studies/ablation.toml
    python studies/ablation.py --out runs/ablation --tables-only   # the tables of a finished run

``studies/ablation.toml``: the scenario set of ``studies/mc_10k.toml`` (mean wind U(4, 25) m/s, IEC A-C
turbulence, the paper's fault set randomised, ``lam`` log-uniform in [0.25, 2]) with its own seed, on
a 400 s horizon (criteria from 60 s; fault onsets U(100, 250) s, the fault windows shortened to end
inside the run), 4,000 samples x 8 controllers: the adaptive PID in its
paper form (``paper``), the variant ``antiwindup+xi-deadzone`` (``variant``), the variant with
``a_hat`` frozen (``variant-frozen-a_hat``), with ``xi`` frozen (``variant-frozen-xi``), with both
(``matched-pid``: the fixed-gain PID of the law's initial gains, ``AdaptivePID.matched_pid_gains``), the
IBC, the MFO-PID and the gain-scheduled PI of ``examples/gain_scheduled_pi/`` (``gs-pi``, a plugin).
Every controller sees the same samples (common random numbers).

The samples run in blocks of 1,000, each block its own resumable study folder
``--out/<group>/block<k>`` with the rows of the whole table (the random draws of a row follow its
``wind_seed``, not its block); ``--controllers`` and ``--blocks`` let several processes share the work
(a block another process holds is skipped), and the tables join every finished chunk
(``--out/results.parquet``), keeping the samples that every controller ran.

Writes into ``--tables`` (default ``studies/results/ablation``): ``runs.parquet`` (one row per run,
float32), CSVs of the failure rates and of the failure-aware paired differences per operating region
and fault kind (against the variant and against the IBC; ``jaxwind.analysis``), site-weighted
summaries (the Rayleigh weights of the DLC's wind bins, ``analysis.site_weights``), ``summary.md``
and ``meta.json`` (wall time). ``readme_section`` builds the README's section from those files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "ablation"
BLOCK = 1000
N_BOOT = 1000  # bootstrap resamples of every interval


def run(study_path: Path, out: Path, block: int = BLOCK, progress: bool = True, controllers=None,
        blocks=None) -> None:
    """Run the study in blocks of ``block`` samples (resumable), each block a study folder
    ``out/<group>/block<k>``; ``controllers`` (labels) runs only those, in the group folder named after
    them, so that two processes can share the work (``join`` collects every group's chunks)."""
    from jaxwind import study as st

    study = st.load_study(study_path)
    table = st.sample_inputs(study)
    specs = [c for c in study.controllers if controllers is None or c.label in controllers]
    if not specs:
        raise SystemExit(f"no controller of {study_path} among {controllers}")
    group = "all" if controllers is None else "+".join(c.label for c in specs)
    study = dataclasses.replace(study, controllers=tuple(specs))
    folder = out / group
    folder.mkdir(parents=True, exist_ok=True)
    starts = list(range(0, study.samples, block))
    for b in (range(len(starts)) if blocks is None else blocks):
        start = starts[b]
        rows = table.iloc[start:start + block].copy()
        rows["sample"] = np.arange(len(rows))
        sub = dataclasses.replace(study, samples=len(rows), chunk_size=min(study.chunk_size, len(rows)))
        t0 = time.time()
        try:
            st.run_study(sub, folder / f"block{b}", table=rows.reset_index(drop=True), progress=progress,
                         desc=f"{study.name} {group} block {b}")
        except ValueError as exc:
            if "another jaxwind process" not in str(exc):
                raise
            print(f"{group} block {b}: another process is on it; skipped", flush=True)
            continue
        took = time.time() - t0
        print(f"{group} block {b} ({len(rows)} samples) done in {took:.0f} s", flush=True)
        wpath = out / "block_wall_s.json"
        walls = json.loads(wpath.read_text()) if wpath.is_file() else {}
        walls[f"{group}/block{b}"] = walls.get(f"{group}/block{b}", 0.0) + took  # a resume adds its time
        wpath.write_text(json.dumps(walls, indent=1))


def join(out: Path, block: int = BLOCK) -> Path:
    """Every finished chunk of every group and block under ``out`` (``<group>/block<k>/chunks/*.parquet``,
    written atomically and checked by the runner) joined into ``out/results.parquet``, the block's
    samples renumbered to the whole table's; one row per (controller, sample)."""
    from jaxwind import _io

    parts = []
    for path in sorted(out.glob("**/block*/chunks/*.parquet")):
        b = int(path.parent.parent.name.removeprefix("block"))
        part = pd.read_parquet(path)
        part["sample"] = part["sample"] + b * block
        parts.append(part)
    if not parts:
        raise SystemExit(f"no finished chunk under {out}")
    df = pd.concat(parts, ignore_index=True).drop_duplicates(["controller", "sample"])
    _io.write_parquet(out / "results.parquet", df)
    return out / "results.parquet"


#: The controllers in the order of the tables, and what each one is.
ROLES = {
    "paper": "the adaptive PID, paper form",
    "variant": "the variant antiwindup+xi-deadzone",
    "variant-frozen-a_hat": "the variant with a_hat frozen (at a_hat0 = 0)",
    "variant-frozen-xi": "the variant with xi frozen (N = N(xi0))",
    "matched-pid": "both frozen: the fixed-gain PID of the initial gains",
    "ibc": "the baseline IBC",
    "mfo-pid": "the MFO-tuned fixed PID",
    "gs-pi": "the gain-scheduled PI of examples/gain_scheduled_pi/",
}
#: per-run columns kept in runs.parquet (inputs, figures, the adaptive law's states, flags)
RUN_COLUMNS = ("controller", "sample", "wind_speed", "turbulence", "wind_seed", "fault_kind", "fault_onset_s",
               "fault_duration_s", "bias_deg", "bias_onset_s", "effectiveness", "effectiveness_onset_s", "lam",
               "C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "min_speed_ratio", "pitch_travel_deg",
               "max_pitch_rate_deg_s", "time_at_rate_limit_s", "mean_power", "mean_pitch_deg",
               "del_shaft_torque", "del_tower_base_moment", "xi_drift_final", "a_hat_max_abs", "a_hat_final",
               "kd_eff_max_abs", "kd_eff_final", "xi_drift_margin_s", "flag_code", "flagged", "flag_time_s")
#: the figures compared, per region (jaxwind.analysis.REGION_FIGURES) and pooled
FIGURES = ("C1", "mean_power", "C3", "gen_speed_rms_error", "max_overspeed", "C2", "pitch_travel_deg",
           "max_pitch_rate_deg_s", "time_at_rate_limit_s", "del_shaft_torque", "del_tower_base_moment")
#: the figures of the README's tables, per region (short names: those of analysis.OPERATING_REGIONS)
README_FIGURES = {"below rated": ("mean_power", "C1", "C3"),
                  "near rated": ("gen_speed_rms_error", "max_overspeed", "C2", "pitch_travel_deg",
                                 "del_tower_base_moment"),
                  "full load": ("gen_speed_rms_error", "max_overspeed", "C2", "pitch_travel_deg",
                                "max_pitch_rate_deg_s", "del_shaft_torque", "del_tower_base_moment")}
#: display scale and label (with unit) of each figure in the README
SHOW = {"C1": (1e3, "C1 (1e-3)"), "mean_power": (1e-3, "mean power (kW)"), "C3": (1e-3, "C3 (kW)"),
        "gen_speed_rms_error": (1.0, "RMS speed error (rad/s)"), "max_overspeed": (100.0, "over-speed (% of rated)"),
        "C2": (1e3, "C2 (mrad/s)"), "pitch_travel_deg": (1.0, "pitch travel (deg)"),
        "max_pitch_rate_deg_s": (1.0, "max pitch rate (deg/s)"), "time_at_rate_limit_s": (1.0, "time at rate limit (s)"),
        "del_shaft_torque": (1e-3, "shaft DEL (kN m)"), "del_tower_base_moment": (1e-6, "tower DEL (MN m)")}
WOEHLER = {"del_shaft_torque": 4.0, "del_tower_base_moment": 4.0}


def _short(region: str) -> str:
    return region.split(" (")[0]


def runs_table(df: pd.DataFrame) -> pd.DataFrame:
    """The per-run table: the useful columns, float32 where precision allows, names as categories."""
    out = df[[c for c in RUN_COLUMNS if c in df]].copy()
    for c in out.columns:
        if out[c].dtype == np.float64:
            out[c] = out[c].astype(np.float32)
    for c in ("controller", "fault_kind", "turbulence"):
        if c in out:
            out[c] = out[c].astype(str).astype("category")
    out["sample"] = out["sample"].astype(np.int32)
    return out


def site_summary(df: pd.DataFrame) -> pd.DataFrame:
    """Per controller, weighted by the site's wind (``analysis.site_weights``: the Rayleigh of IEC class I
    over the DLC 1.2 bins 4, 6, ..., 24 m/s): the failure rate, the mean power, C1, and the lifetime
    DELs ``(sum w*DEL**m)**(1/m)`` of the valid runs (weights renormalised over them)."""
    from jaxwind import analysis

    rows = []
    for c, g in df.groupby("controller", sort=False, observed=True):
        w = analysis.site_weights(g.wind_speed.to_numpy(float))
        ok = ~g.flagged.to_numpy(bool)
        row = {"controller": c, "site-weighted failure rate (-)": float(np.sum(w * ~ok))}
        wv = np.where(ok, w, 0.0)
        wv = wv / wv.sum() if wv.sum() > 0 else wv
        for f, head in (("mean_power", "mean power (kW)"), ("C1", "C1 (-)")):
            x = np.nan_to_num(g[f].to_numpy(float))
            row[head] = float(np.sum(wv * x)) * (1e-3 if f == "mean_power" else 1.0)
        for f, head in (("del_shaft_torque", "shaft DEL (kN m)"), ("del_tower_base_moment", "tower DEL (MN m)")):
            x = np.nan_to_num(g[f].to_numpy(float))
            m = WOEHLER[f]
            row[head] = float(np.sum(wv * x**m)) ** (1 / m) * (1e-3 if f == "del_shaft_torque" else 1e-6)
        rows.append(row)
    return pd.DataFrame(rows)


def tables(results: Path, dest: Path, out: Path | None = None, study=None):
    """Every stored file of the study from its ``results.parquet`` (its folder ``out``: the wall times;
    ``study``: the horizon and seed recorded in ``meta.json``)."""
    from jaxwind import _io, analysis
    from _common import markdown_table

    df = pd.read_parquet(results)
    dest.mkdir(parents=True, exist_ok=True)
    labels = [c for c in ROLES if c in set(df.controller)] + sorted(set(df.controller) - set(ROLES))
    # only the samples that every controller ran (a run stopped early): the comparisons stay paired
    per = df.groupby("sample").controller.nunique()
    complete = per.index[per == len(labels)]
    df = df[df["sample"].isin(complete)]
    df["controller"] = pd.Categorical(df.controller.astype(str), labels, ordered=True)
    df = df.sort_values(["controller", "sample"]).reset_index(drop=True)
    df["controller"] = df.controller.astype(str)
    df["fault_kind"] = df.fault_kind.astype(str)
    runs = runs_table(df)
    _io.write_parquet(dest / "runs.parquet", runs)  # zstd
    df = runs.astype({"controller": str, "fault_kind": str}).copy()  # the tables from what is stored
    for c in df.columns:
        if df[c].dtype == np.float32:
            df[c] = df[c].astype(np.float64)
    t = {"flags_by_region": analysis.flag_counts_by_region(df),
         "flags_by_fault_kind": analysis.flag_counts(df)}
    for base in ("variant", "ibc"):
        if base not in labels:
            continue
        t[f"failure_rates_vs_{base}"] = analysis.failure_rate_differences(df, baseline=base, n_boot=N_BOOT)
        t[f"paired_vs_{base}"] = analysis.failure_aware_differences(df, FIGURES, baseline=base, n_boot=N_BOOT)
        b = df[df.controller == base].set_index("sample")
        w = pd.Series(analysis.site_weights(b.wind_speed.to_numpy(float)), index=b.index)
        t[f"site_weighted_paired_vs_{base}"] = analysis.failure_aware_differences(
            df, FIGURES, baseline=base, by_fault=False, weights=w, n_boot=N_BOOT)
    t["site_weighted"] = site_summary(df)
    summ = analysis.summarize_by_region(df, FIGURES)
    t["summary_by_region"] = summ
    for name, tab in t.items():
        _io.write_text(dest / f"{name}.csv", tab.to_csv(index=False))
    walls, written = {}, []
    if out is not None and (out / "block_wall_s.json").is_file():
        walls = json.loads((out / "block_wall_s.json").read_text())
    if out is not None:
        import datetime

        written = sorted(p.stat().st_mtime for p in out.glob("**/block*/chunks/*.parquet"))
        written = [datetime.datetime.fromtimestamp(t, datetime.timezone.utc).strftime("%H:%M") for t in
                   (written[0], written[-1])] if written else []
    meta = {"samples": int(df["sample"].nunique()), "controllers": labels, "runs": int(len(df)),
            "block_wall_s": walls, "chunks_written_utc": written}
    if study is not None:
        meta.update(planned_samples=study.samples, duration_s=study.duration_s, eval_start_s=study.eval_start_s, seed=study.seed,
                    dtype=study.dtype, loads_sample_s=study.loads_sample_s,
                    inputs={k: [d.kind, *[a if isinstance(a, (int, float, str)) else list(a) for a in d.args]]
                            for k, d in study.inputs.items()})
    _io.write_text(dest / "meta.json", json.dumps(meta, indent=2))
    lines = ["# The adaptive law taken apart (ablation)", "", readme_section(dest), "",
             "## Stored tables", "", "Every table in full, per region and fault kind (CSV beside this file): "
             + ", ".join(f"`{name}.csv`" for name in t) + "; one row per run: `runs.parquet`.", "",
             "## Flags by operating region and fault kind", "", markdown_table(t["flags_by_region"], ".4g"), "",
             "## Site-weighted paired differences against the variant", "",
             markdown_table(t["site_weighted_paired_vs_variant"].drop(columns=["fault_kind"]), ".4g"), ""]
    _io.write_text(dest / "summary.md", "\n".join(lines))
    return t


def _num(x, scale=1.0, digits=3, sign=False):
    if x is None or not np.isfinite(x):
        return "n/a"
    v = scale * x
    if v == 0:
        return "0"
    return format(v, f"+.{digits}g" if sign else f".{digits}g")


def _ci(mean, lo, hi, scale=1.0, digits=3):
    return f"{_num(mean, scale, digits, True)} [{_num(lo, scale, digits, True)}, {_num(hi, scale, digits, True)}]"


def _sure(lo, hi) -> str:
    return "lower" if hi < 0 else "higher" if lo > 0 else "no difference"


def _unit(f):
    return SHOW[f][1].rsplit("(", 1)[1].rstrip(")")


def _group(key: str) -> str:
    """A short name of a group/block key of ``block_wall_s.json``."""
    group, _, blk = key.rpartition("/")
    names = {"variant+variant-frozen-a_hat+variant-frozen-xi+matched-pid+ibc": "the variant's four forms and the IBC",
             "mfo-pid+gs-pi": "MFO-PID and GS-PI", "paper": "paper form", "all": "all"}
    return f"{names.get(group, group)} {blk.replace('block', 'block ')}"


def _windows(meta) -> str:
    """The fault windows of the study's inputs, in words (mc_10k: onsets U(200, 1000) s, the dynamic change
    U(100, 300) s long, the bias and the effectiveness loss 200 s)."""
    inp = meta.get("inputs", {})

    def d(k):
        v = inp.get(k)
        if v is None:
            return "?"
        return f"U({v[1]:g}, {v[2]:g}) s" if v[0] == "uniform" else f"{v[1]:g} s"

    return (f"fault, bias and effectiveness onsets {d('fault_onset_s')} instead of U(200, 1000) s, the dynamic "
            f"change lasting {d('fault_duration_s')} instead of U(100, 300) s, the bias {d('bias_duration_s')} and "
            f"the effectiveness loss {d('effectiveness_duration_s')} instead of 200 s")


class _Tables:
    """The stored tables of the study, with look-ups of one row."""

    def __init__(self, d: Path):
        self.meta = json.loads((d / "meta.json").read_text())
        self.flags = pd.read_csv(d / "flags_by_region.csv")
        self.rates = {b: pd.read_csv(d / f"failure_rates_vs_{b}.csv") for b in ("variant", "ibc")}
        self.pairs = {b: pd.read_csv(d / f"paired_vs_{b}.csv") for b in ("variant", "ibc")}
        self.site_pairs = {b: pd.read_csv(d / f"site_weighted_paired_vs_{b}.csv") for b in ("variant", "ibc")}
        self.site = pd.read_csv(d / "site_weighted.csv")
        self.summary = pd.read_csv(d / "summary_by_region.csv")

    def pair(self, base, c, r, f, kind="all", site=False):
        t = (self.site_pairs if site else self.pairs)[base]
        q = t[(t.controller == c) & (t.region == r) & (t.fault_kind == kind) & (t.figure == f)]
        return None if q.empty else q.iloc[0]

    def rate(self, base, c, r, kind="all"):
        t = self.rates[base]
        q = t[(t.controller == c) & (t.region == r) & (t.fault_kind == kind)]
        return None if q.empty else q.iloc[0]

    def mean(self, c, r, f):
        t = self.summary
        q = t[(t.controller == c) & (t.region == r) & (t.fault_kind == "all") & (t.figure == f)]
        return np.nan if q.empty else float(q["mean"].iloc[0])

    def cell(self, base, c, r, f, kind="all"):
        """valid-pair difference [CI], and beside it the failure-as-worst one when pairs were dropped"""
        x = self.pair(base, c, r, f, kind)
        if x is None:
            return ""
        sc = SHOW[f][0]
        out = _ci(x.mean_difference, x.ci_low, x.ci_high, sc) if x.n_valid_pairs > 0 else "no valid pair"
        if x.n_dropped > 0:
            out += " / " + _ci(x.worst_mean_difference, x.worst_ci_low, x.worst_ci_high, sc)
        return out

    def say(self, base, c, r, f, worst=False, site=False):
        x = self.pair(base, c, r, f, site=site)
        if x is None:
            return "n/a"
        sc = SHOW[f][0]
        if worst:
            return f"{_ci(x.worst_mean_difference, x.worst_ci_low, x.worst_ci_high, sc)} {_unit(f)}"
        return f"{_ci(x.mean_difference, x.ci_low, x.ci_high, sc)} {_unit(f)}"

    def verdict(self, base, c, r, f, worst=False):
        x = self.pair(base, c, r, f)
        if x is None:
            return "no data"
        return _sure(x.worst_ci_low, x.worst_ci_high) if worst else _sure(x.ci_low, x.ci_high)

    def rsay(self, base, c, r, kind="all"):
        x = self.rate(base, c, r, kind)
        return "n/a" if x is None else f"{_ci(x.rate_difference, x.ci_low, x.ci_high, 100)} %"

    def rverdict(self, base, c, r):
        x = self.rate(base, c, r)
        return "no data" if x is None else _sure(x.ci_low, x.ci_high)


def readme_section(results_dir: Path) -> str:
    """The README's text on the ablation (the "Scale, measured" paragraph of "Monte Carlo studies" and
    the section "What the adaptive law contributes (ablation)"), from the stored files only."""
    from jaxwind import analysis

    T = _Tables(Path(results_dir))
    meta = T.meta
    regions = [r[0] for r in analysis.OPERATING_REGIONS if r[0] in set(T.pairs["variant"].region)]
    ctrls = meta["controllers"]
    n, runs = meta["samples"], meta["runs"]
    walls = meta.get("block_wall_s", {})
    written = meta.get("chunks_written_utc", [])
    if walls:
        wall_txt = ("On the shared 2-core machine, while the other studies and tests of the session ran beside it, "
                    "it ran in four processes at once (groups of controllers and blocks of 1,000 samples; each "
                    "block's wall time, in s: " + ", ".join(f"{_group(k)} {float(v):,.0f}" for k, v in sorted(walls.items()))
                    + (f"; the chunks were written between {written[0]} and {written[1]} UTC" if written else "") + ")")
    else:
        wall_txt = "Its wall time was not recorded"
    planned = meta.get("planned_samples", n)
    if n < planned:
        wall_txt += (f". The run was stopped at the deadline of this session with {n:,} of the planned {planned:,} "
                     "samples run by every controller (those are the tables); `python studies/ablation.py --out "
                     "runs/ablation` runs the rest")
    L = []
    L += [f"**Scale, measured:** `python studies/ablation.py --out runs/ablation` (the study "
          "`studies/ablation.toml`; tables in [studies/results/ablation/summary.md](studies/results/ablation/summary.md), "
          f"one row per run in `studies/results/ablation/runs.parquet`): {n:,} samples x {len(ctrls)} controllers = "
          f"{runs:,} runs of {meta['duration_s']:g} s (criteria from {meta['eval_start_s']:g} s), {meta['dtype']}, "
          "1,000 turbines per compiled chunk sharded over two JAX CPU devices, DELs from "
          f"{1 / meta['loads_sample_s']:g} Hz load histories. {wall_txt}. It is the scenario set of "
          "`studies/mc_10k.toml` (mean wind U(4, 25) m/s, IEC class A-C turbulence, the paper's fault set "
          "randomised, the adaptive controllers' `lam` log-uniform in [0.25, 2]) with its own seed, on a "
          f"{meta['duration_s']:g} s horizon instead of 1,400 s, with the fault windows moved inside it (" + _windows(meta)
          + "): the 2-core machine was shared with the other studies and tests of this session, so the horizon "
          "was shortened rather than the sample count. The 10,000-turbine study itself (`studies/mc_10k.py`, 1,400 s) "
          "is on [its own page](docs/results/mc-10k.md), with its time end to end and its main figures.", ""]
    L += ["## What the adaptive law contributes (ablation)", ""]
    L += ["The adaptive PID's command is `beta_ref = (lD0 + a_hat*phi**2)*N(xi)*Z` with the PID filter "
          "`Z = de + 2*lam*e + lam**2*integral(e)`: a PID core whose gains are scaled by the Nussbaum gain `N(xi)` "
          "(`xi` grows with `Z**2`) and raised by the adaptive estimate `a_hat` (a low-pass of "
          "`sigma1*phi**2*Z**2`). The switches `freeze_xi` and `freeze_a_hat` of `AdaptivePID` (also in a study's "
          "`[[controllers]]` table and as `--set freeze_xi=true`) take it apart; with both, the law is the "
          "fixed-gain PID of its initial gains (`KD = lD0*N(xi0)` = 100 deg/(rad/s^2), `KP = 2*lam*KD`, "
          "`KI = lam**2*KD`, rotor side; `AdaptivePID.matched_pid_gains`), equal to an explicit PID to round-off "
          "(`tests/test_adaptive_ablation.py`). The study's controllers (the same samples for all): "
          + "; ".join(f"`{c}`, {ROLES.get(c, c)}" for c in ctrls) + ".", ""]
    L += [f"Failure rate (a flagged run: sign reversal of N, runaway, over-speed or stall), share of the runs with "
          "its 95 % Wilson interval, by operating region of the mean wind:", ""]
    counts = {r: int(T.flags[(T.flags.region == r) & (T.flags.controller == ctrls[0]) & (T.flags.fault_kind == "all")]
                     .n.iloc[0]) for r in regions}
    L += ["| controller | " + " | ".join(f"{_short(r)} (n = {counts[r]:,})" for r in regions) + " |",
          "|---|" + "---|" * len(regions)]
    for c in ctrls:
        cells = []
        for r in regions:
            q = T.flags[(T.flags.region == r) & (T.flags.controller == c) & (T.flags.fault_kind == "all")]
            cells.append("" if q.empty else
                         f"{100 * q.share.iloc[0]:.1f} % [{100 * q.ci_low.iloc[0]:.1f}, {100 * q.ci_high.iloc[0]:.1f}]")
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    L += ["", "Paired differences, controller minus baseline on the same samples (mean with its 95 % bootstrap "
          "interval), per operating region on the figures that matter there. A cell is the difference over the "
          "valid pairs (both runs unflagged); where pairs were dropped (`drop`: pairs with a flagged run) it is "
          "followed by `/` and the difference over all pairs with a flagged run counted as the worst valid value "
          "of that figure in the region. The failure-rate difference (%) is paired too. The first row of each "
          "table is the baseline's own mean over its valid runs. The same tables per fault kind are in "
          "`paired_vs_variant.csv` and `paired_vs_ibc.csv`.", ""]
    for base, others in (("variant", ("variant-frozen-a_hat", "variant-frozen-xi", "matched-pid", "paper")),
                         ("ibc", ("variant", "matched-pid", "mfo-pid", "gs-pi", "paper"))):
        others = [c for c in others if c in ctrls]
        for r in regions:
            figs = README_FIGURES[_short(r)]
            L += [f"Against `{base}`, {r}:", "",
                  "| controller | failure rate (%) | drop | " + " | ".join(SHOW[f][1] for f in figs) + " |",
                  "|---|---|---|" + "---|" * len(figs)]
            L.append(f"| {base} (mean) | | | " + " | ".join(_num(T.mean(base, r, f), SHOW[f][0], 4) for f in figs) + " |")
            for c in others:
                x = T.pair(base, c, r, figs[0])
                L.append(f"| {c} | {T.rsay(base, c, r)[:-2]} | {'' if x is None else int(x.n_dropped)} | "
                         + " | ".join(T.cell(base, c, r, f) for f in figs) + " |")
            L += [""]
    full = next((r for r in regions if r.startswith("full")), None)
    if full is not None:
        kinds = [k for k in ("none", "PW", "HL", "HAC") if k in set(T.pairs["variant"].fault_kind)]
        L += [f"Per fault kind, {full} (the same paired differences):", "",
              "| fault kind | a_hat frozen - variant: RMS speed error (rad/s) | a_hat frozen - variant: over-speed "
              "(% of rated) | matched PID - IBC: RMS speed error (rad/s) | variant - IBC: failure rate (%) | "
              "paper - variant: failure rate (%) |", "|---|---|---|---|---|---|"]
        for k in kinds:
            L.append(f"| {k} | {T.cell('variant', 'variant-frozen-a_hat', full, 'gen_speed_rms_error', k)} | "
                     f"{T.cell('variant', 'variant-frozen-a_hat', full, 'max_overspeed', k)} | "
                     f"{T.cell('ibc', 'matched-pid', full, 'gen_speed_rms_error', k)} | "
                     f"{T.rsay('ibc', 'variant', full, k)[:-2]} | {T.rsay('variant', 'paper', full, k)[:-2]} |")
        L += [""]
    L += ["Site-weighted (the Rayleigh wind of IEC class I, mean 10 m/s, over the DLC 1.2 bins 4, 6, ..., 24 m/s: "
          "`analysis.site_weights`, the bin masses of `jaxwind.loads.weibull_bin_weights` shared by the runs in a bin): "
          "the failure rate over all runs, and over the runs that stayed valid the mean power, C1 and the "
          "lifetime-equivalent 1 Hz DELs `(sum w*DEL**4)**(1/4)`; a controller that fails where the wind is low "
          "keeps only its high-wind runs there, so read its figures with its failure rate:", ""]
    cols = list(T.site.columns)
    L += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in T.site.itertuples(index=False):
        L.append("| " + " | ".join(v if isinstance(v, str) else (f"{100 * v:.2f} %" if "failure" in k else _num(v, 1, 4))
                                   for k, v in zip(cols, row)) + " |")
    L += [""] + _conclusions(T, regions, ctrls)
    return "\n".join(L).rstrip("\n") + "\n"


def _conclusions(T: _Tables, regions, ctrls):
    """Plain words on what each mechanism contributes, each from a paired difference with its interval."""
    full = next((r for r in regions if r.startswith("full")), None)
    near = next((r for r in regions if r.startswith("near")), None)
    below = next((r for r in regions if r.startswith("below")), None)
    L = ["What each mechanism contributes and where (each clause a paired difference of the tables above with its "
         "95 % interval; \"lower\"/\"higher\" only where the interval excludes 0):", ""]
    if full is None:
        return L + ["- (the study has no full-load runs)", ""]
    e, o = "gen_speed_rms_error", "max_overspeed"
    if "variant-frozen-xi" in ctrls:
        rates = ", ".join(f"{T.rsay('variant', 'variant-frozen-xi', r)} {_short(r)}" for r in regions)
        ve = T.verdict("variant", "variant-frozen-xi", full, e)

        def small(f):  # under 1 % of the variant's own mean: no effect worth the name
            x = T.pair("variant", "variant-frozen-xi", full, f)
            return x is not None and abs(x.mean_difference) < 0.01 * abs(T.mean("variant", full, f))

        inert = small(e) and small(o)
        fewer = T.rverdict("variant", "variant-frozen-xi", full) == "lower"
        L.append("- **The Nussbaum gain (`xi`, N(xi))**: freezing `xi` in the variant (N fixed at N(xi0)) changes the "
                 f"failure rate by {rates}, and in full load the RMS speed error by {T.say('variant', 'variant-frozen-xi', full, e)} "
                 f"({ve}) and the over-speed by {T.say('variant', 'variant-frozen-xi', full, o)}. "
                 + ("Both changes are under 1 % of the variant's mean, so in the variant the Nussbaum gain "
                    "contributes nothing worth the name to regulation"
                    + (" and its only measurable effect is the sign reversals it causes: with the benchmark's known "
                       "control direction it is a liability." if fewer else "." ) if inert else
                    "So the Nussbaum gain does change the regulation in full load (see the sign)."))
    if "paper" in ctrls:
        L.append("- **Anti-windup and the dead-zone on `xi`** (the paper's form against the variant): failure rate "
                 + ", ".join(f"{T.rsay('variant', 'paper', r)} {_short(r)}" for r in regions)
                 + f". On the full-load pairs where the paper's form survives its RMS speed error differs by "
                 f"{T.say('variant', 'paper', full, e)}, and by {T.say('variant', 'paper', full, e, worst=True)} with its "
                 "failures counted as the worst value"
                 + (": what keeps the variant running below and near rated is the anti-windup and the dead-zone, "
                    "not the adaptation." if all(T.rverdict("variant", "paper", r) == "higher" for r in (below, near) if r)
                    else "."))
    if "variant-frozen-a_hat" in ctrls:
        parts = []
        for r in [x for x in (near, full) if x]:
            parts.append(f"{_short(r)}, RMS speed error {T.say('variant', 'variant-frozen-a_hat', r, e)} "
                         f"({T.verdict('variant', 'variant-frozen-a_hat', r, e)}), over-speed "
                         f"{T.say('variant', 'variant-frozen-a_hat', r, o)} ({T.verdict('variant', 'variant-frozen-a_hat', r, o)}), "
                         f"C2 {T.say('variant', 'variant-frozen-a_hat', r, 'C2')}, pitch travel "
                         f"{T.say('variant', 'variant-frozen-a_hat', r, 'pitch_travel_deg')}, tower DEL "
                         f"{T.say('variant', 'variant-frozen-a_hat', r, 'del_tower_base_moment')}")
        ve = T.verdict("variant", "variant-frozen-a_hat", full, e)
        what = {"higher": "`a_hat` is the part of the law that improves the speed regulation in full load: raising "
                          "the derivative gain with `phi` (which grows with the pitch and the speed) raises the loop "
                          "gain where the rotor's pitch sensitivity grows",
                "lower": "`a_hat` makes the full-load speed regulation worse",
                "no difference": "`a_hat` has no measurable effect on the full-load speed regulation"}.get(ve, "")
        bel = (f"; below rated the mean power differs by {T.say('variant', 'variant-frozen-a_hat', below, 'mean_power')}"
               f" ({T.verdict('variant', 'variant-frozen-a_hat', below, 'mean_power')}), the pitch loop being idle there"
               if below else "")
        costs = [name for f, name in (("C2", "torsion rate C2"), ("pitch_travel_deg", "pitch travel"),
                                      ("del_tower_base_moment", "tower DEL"))
                 if T.verdict("variant", "variant-frozen-a_hat", full, f) == "lower"]
        cost = (", at the cost of a higher " + (", ".join(costs[:-1]) + " and " if len(costs) > 1 else "") + costs[-1]
                + " in full load" if costs else "")
        fails = T.rverdict("variant", "variant-frozen-a_hat", full)
        ftxt = {"lower": f"; with `a_hat` frozen the variant's full-load failures (sign reversals) vanish "
                         f"({T.rsay('variant', 'variant-frozen-a_hat', full)}; `xi` grows with the gain "
                         "`lD0 + a_hat*phi**2` of eq. (20), which `a_hat` raises)",
                "higher": f"; with `a_hat` frozen the full-load failure rate rises ({T.rsay('variant', 'variant-frozen-a_hat', full)})"
                }.get(fails, "")
        L.append("- **The adaptive gain (`a_hat`)**: freezing `a_hat` in the variant (a fixed derivative gain instead "
                 "of one raised with `phi`), against the variant: " + "; ".join(parts) + bel + ftxt
                 + f". So {what}{cost}.")
    if "matched-pid" in ctrls and "ibc" in ctrls:
        ve = T.verdict("ibc", "matched-pid", full, e)
        L.append("- **The PID core** (the matched fixed PID, both states frozen, against the IBC): in full load RMS "
                 f"speed error {T.say('ibc', 'matched-pid', full, e)} ({ve}), over-speed {T.say('ibc', 'matched-pid', full, o)} "
                 f"({T.verdict('ibc', 'matched-pid', full, o)}), C2 {T.say('ibc', 'matched-pid', full, 'C2')} "
                 f"({T.verdict('ibc', 'matched-pid', full, 'C2')}), pitch travel {T.say('ibc', 'matched-pid', full, 'pitch_travel_deg')}, "
                 f"tower DEL {T.say('ibc', 'matched-pid', full, 'del_tower_base_moment')} "
                 f"({T.verdict('ibc', 'matched-pid', full, 'del_tower_base_moment')})"
                 + (f"; near rated RMS speed error {T.say('ibc', 'matched-pid', near, e)}, tower DEL "
                    f"{T.say('ibc', 'matched-pid', near, 'del_tower_base_moment')} "
                    f"({T.verdict('ibc', 'matched-pid', near, 'del_tower_base_moment')})" if near else "")
                 + (f"; below rated mean power {T.say('ibc', 'matched-pid', below, 'mean_power')}" if below else "")
                 + ". The core differs from the IBC's PI by its derivative term on the measured rotor acceleration, "
                 "its 0.05 s speed filter (the IBC's is 1 Hz) and no gain schedule.")
    if "variant" in ctrls and "ibc" in ctrls:
        L.append("- **The variant against the IBC**, all mechanisms together: in full load RMS speed error "
                 f"{T.say('ibc', 'variant', full, e)} (failures as the worst value: {T.say('ibc', 'variant', full, e, worst=True)}), "
                 f"over-speed {T.say('ibc', 'variant', full, o)}, failure rate "
                 + ", ".join(f"{T.rsay('ibc', 'variant', r)} {_short(r)}" for r in regions)
                 + (": its lower speed error on the valid pairs does not survive counting its failures as the worst "
                    "value." if T.verdict("ibc", "variant", full, e) == "lower"
                    and T.verdict("ibc", "variant", full, e, worst=True) != "lower" else "."))
    if "variant-frozen-a_hat" in ctrls:
        L.append("- Weighted by the site's wind (IEC class I), freezing `a_hat` changes the over-speed by "
                 f"{T.say('variant', 'variant-frozen-a_hat', 'all', o, site=True)}, the tower DEL by "
                 f"{T.say('variant', 'variant-frozen-a_hat', 'all', 'del_tower_base_moment', site=True)} and the shaft DEL by "
                 f"{T.say('variant', 'variant-frozen-a_hat', 'all', 'del_shaft_torque', site=True)} (valid pairs): "
                 "most of a site's hours are below rated, where the pitch loop is idle and the mechanisms of the law "
                 "have nothing to act on.")
    return L + [""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/ablation"), help="study folder (resumable)")
    ap.add_argument("--tables", type=Path, default=RESULTS, help="where the tables go")
    ap.add_argument("--study", type=Path, default=HERE / "ablation.toml")
    ap.add_argument("--tables-only", action="store_true", help="only the tables of the chunks that finished")
    ap.add_argument("--run-only", action="store_true", help="only the run, no tables")
    ap.add_argument("--controllers", nargs="+", default=None, metavar="LABEL",
                    help="run only these controllers (a second process may run the others)")
    ap.add_argument("--blocks", nargs="+", type=int, default=None, metavar="K",
                    help="run only these blocks of 1,000 samples, in this order (default: all)")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to shard each chunk over (default: one per core)")
    args = ap.parse_args(argv)
    if not args.tables_only:
        import jax

        jax.config.update("jax_compilation_cache_dir", str(args.out.resolve() / ".jax_cache"))  # a resume compiles less
        if args.devices > 1:
            import jaxwind

            jaxwind.use_cpu_devices(args.devices)
        t0 = time.time()
        run(args.study, args.out, controllers=args.controllers, blocks=args.blocks)
        print(f"study done in {time.time() - t0:.0f} s", flush=True)
    if not args.run_only:
        from jaxwind import study as st

        tables(join(args.out), args.tables, args.out, st.load_study(args.study))


if __name__ == "__main__":
    main()
