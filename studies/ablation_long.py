"""The adaptive law taken apart at the time scale of its failure: 1,400 s and 3,600 s, the failure endpoint,
time-to-failure curves, exact paired tests, and arms that separate adaptation from a higher or scheduled gain.

    python studies/ablation_long.py --out runs/ablation_long                # runs (or resumes) both studies, then the tables
    python studies/ablation_long.py --out runs/ablation_long --tables-only  # the tables of the finished chunks

``studies/ablation_long.toml`` (3,000 samples, 1,400 s) and ``studies/ablation_3600.toml`` (the inputs of its
first 1,000 samples, 3,600 s, with the five controllers of ``LONG_CONTROLLERS``: the 2x2 of the adaptive law and
the IBC): the scenario set of ``studies/mc_10k.toml`` with the faults at their real
durations, ``lam`` around the default 0.5 (a grid of 0.35-0.7 with a quarter of the samples at 0.5 itself),
ten controllers on the same samples (common random numbers): the paper form, anti-windup only, dead-zone
only and both (the variant): a 2x2; the variant with ``a_hat``, ``xi`` or both frozen (``matched-pid``, the
PID of the initial gains); ``adapted-gain-pid``, a fixed PID at the derivative gain ``a_hat`` reaches (the
median ``kd_eff`` of the variant in full load, 137.5 against 100 deg/(rad/s^2)); ``scheduled-pid``, the
gain statically scheduled on ``phi`` as ``a_hat`` raises it (``a_hat`` frozen at its median); the IBC.

Every run is judged by the one failure endpoint of ``jaxwind.analysis.failure_endpoint``: a flag, an
over-speed above 10 % of rated, or, in full load, the speed held below 90 % of rated for more than 60 s;
its time is stored per run. Writes into ``--tables`` (default ``studies/results/ablation_long``):

- ``runs.parquet``: one row per run (both horizons; ``horizon_s``), with the endpoint's columns;
- ``endpoint.csv``: per horizon, controller and region the runs failed (with Wilson intervals) and their causes;
- ``survival.csv`` and ``fig_survival.png``: Kaplan-Meier share failed by 600, 1,400, 2,400 and 3,600 s per
  controller and region, each sample counted once (samples 0-999 by their 3,600 s run, the rest censored
  at 1,400 s);
- ``mcnemar.csv``: exact McNemar tests of the paired failures against the variant and against the IBC,
  per horizon and region, with the conditional exact interval of the difference;
- ``paired_1400_vs_variant.csv``, ``paired_1400_vs_ibc.csv``: failure-aware paired differences
  (``analysis.failure_aware_differences``: a failed run counts as the worst value) at 1,400 s;
- ``drift_check.csv``: the drift margin of each 1,400 s run against what its 3,600 s twin (the same
  inputs) did;
- ``gains.csv``: the effective derivative gain of the adaptive arms in full load;
- ``meta.json`` (wall times) and ``summary.md``. ``readme_section`` builds the README's section from them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
RESULTS = HERE / "results" / "ablation_long"
STUDIES = {1400: HERE / "ablation_long.toml", 3600: HERE / "ablation_3600.toml"}
N_BOOT = 1000
SURVIVAL_TIMES = (600.0, 1400.0, 2400.0, 3600.0)

#: The controllers in the order of the tables, and what each one is.
ROLES = {
    "paper": "the adaptive PID, paper form",
    "antiwindup": "anti-windup only",
    "xi-deadzone": "the xi dead-zone only",
    "variant": "both (antiwindup+xi-deadzone)",
    "variant-frozen-a_hat": "the variant with a_hat frozen at 0",
    "variant-frozen-xi": "the variant with xi frozen (N = N(xi0))",
    "matched-pid": "both frozen: the fixed PID of the initial gains (KD = 100)",
    "adapted-gain-pid": "a fixed PID at the gain a_hat reaches (KD = 137.5)",
    "scheduled-pid": "the gain statically scheduled on phi as a_hat raises it",
    "ibc": "the baseline IBC",
}
#: the controllers of the 3,600 s study: those whose xi drifts, and two fixed references
LONG_CONTROLLERS = ("paper", "antiwindup", "xi-deadzone", "variant", "ibc")
#: the adaptive arms whose xi drifts (a drift margin to check)
DRIFTING = ("paper", "antiwindup", "xi-deadzone", "variant")
FIGURES = ("C1", "mean_power", "gen_speed_rms_error", "max_overspeed", "C2", "pitch_travel_deg",
           "del_shaft_torque", "del_tower_base_moment")
RUN_COLUMNS = ("controller", "sample", "horizon_s", "wind_speed", "turbulence", "wind_seed", "fault_kind",
               "fault_onset_s", "fault_duration_s", "bias_deg", "effectiveness", "lam", "C1", "C2", "C3",
               "gen_speed_rms_error", "max_overspeed", "min_speed_ratio", "pitch_travel_deg", "mean_power",
               "del_shaft_torque", "del_tower_base_moment", "xi_drift_final", "a_hat_final", "kd_eff_final",
               "kd_eff_max_abs", "xi_drift_margin_s", "flag_code", "flagged", "flag_time_s", "overspeed_time_s",
               "low_speed_time_s", "failed", "failure_time_s", "failure_cause", "observed_s")
FULL = "full load (>= 15 m/s)"


def run(out: Path, progress: bool = True) -> None:
    """Both studies, each in blocks of 1,000 samples (``ablation.run``: resumable, wall times in
    ``block_wall_s.json``)."""
    import ablation

    for horizon, path in STUDIES.items():
        ablation.run(path, out / str(horizon), progress=progress,
                     controllers=LONG_CONTROLLERS if horizon == 3600 else None)


def load_runs(out: Path) -> pd.DataFrame:
    """The finished chunks of both horizons, with the failure endpoint of every run and ``horizon_s``;
    only the samples that every controller ran at that horizon."""
    import ablation
    from jaxwind import analysis

    parts = []
    for horizon in STUDIES:
        df = pd.read_parquet(ablation.join(out / str(horizon)))
        per = df.groupby("sample").controller.nunique()
        df = df[df["sample"].isin(per.index[per == df.controller.nunique()])].copy()
        df = analysis.failure_endpoint(df, duration_s=float(horizon))
        df["horizon_s"] = float(horizon)
        parts.append(df)
    df = pd.concat(parts, ignore_index=True)
    order = [c for c in ROLES if c in set(df.controller)] + sorted(set(df.controller) - set(ROLES))
    df["controller"] = pd.Categorical(df.controller.astype(str), order, ordered=True)
    df = df.sort_values(["horizon_s", "controller", "sample"]).reset_index(drop=True)
    df["controller"] = df.controller.astype(str)
    df["fault_kind"] = df.fault_kind.astype(str)
    return df[[c for c in RUN_COLUMNS if c in df.columns]]


def _regions(df):
    from jaxwind import analysis

    return ["all"] + analysis.region_labels(df)


def _in(df, region):
    from jaxwind import analysis

    return np.ones(len(df), bool) if region == "all" else analysis.operating_region(df.wind_speed.to_numpy(float)) == region


def endpoint_table(df: pd.DataFrame) -> pd.DataFrame:
    from jaxwind import analysis

    rows = []
    for h, g in df.groupby("horizon_s", sort=True):
        for c in dict.fromkeys(g.controller):
            gc = g[g.controller == c]
            for r in _regions(gc):
                x = gc[_in(gc, r)]
                k, n = int(x.failed.sum()), len(x)
                lo, hi = analysis.wilson_interval(k, n)
                causes = x.failure_cause.value_counts()
                rows.append({"horizon_s": h, "controller": c, "region": r, "n": n, "failed": k, "share": k / n,
                             "ci_low": float(lo), "ci_high": float(hi),
                             **{f"cause_{cause}": int(causes.get(cause, 0)) for cause in analysis.ENDPOINT_CAUSES},
                             "sign_reversals": int((x.flag_code == 6).sum())})
    return pd.DataFrame(rows)


def survival_runs(df: pd.DataFrame) -> pd.DataFrame:
    """Each sample once: its 3,600 s run where it has one, else its 1,400 s run (censored at 1,400 s)."""
    long = df[df.horizon_s == 3600.0]
    short = df[(df.horizon_s == 1400.0) & ~df["sample"].isin(set(long["sample"]))]
    return pd.concat([long, short], ignore_index=True)


def mcnemar_table(df: pd.DataFrame) -> pd.DataFrame:
    from jaxwind import analysis

    rows = []
    for h, g in df.groupby("horizon_s", sort=True):
        for base in ("variant", "ibc"):
            b = g[g.controller == base].set_index("sample")
            for c in dict.fromkeys(g.controller):
                if c == base:
                    continue
                o = g[g.controller == c].set_index("sample").loc[b.index]
                for r in _regions(b):
                    m = _in(b, r)
                    t = analysis.paired_failure_test(o.failed.to_numpy(bool)[m], b.failed.to_numpy(bool)[m])
                    rows.append({"horizon_s": h, "controller": c, "baseline": base, "region": r,
                                 "rate": float(o.failed.to_numpy(bool)[m].mean()),
                                 "rate_baseline": float(b.failed.to_numpy(bool)[m].mean()), **t})
    return pd.DataFrame(rows)


def drift_check(df: pd.DataFrame) -> pd.DataFrame:
    """For the drifting arms, each 1,400 s run that did not reverse by 1,400 s beside its 3,600 s twin (the
    same sample's inputs): was a reversal by 3,600 s predicted (drift margin below 3,600 s) and did one
    happen (flag 6 in the twin)? Counts per region, and the median ratio predicted/observed time."""
    rows = []
    short, long = df[df.horizon_s == 1400.0], df[df.horizon_s == 3600.0]
    for c in DRIFTING:
        s = short[short.controller == c].set_index("sample")
        lg = long[long.controller == c].set_index("sample")
        common = s.index.intersection(lg.index)
        s, lg = s.loc[common], lg.loc[common]
        alive = s.flag_code.to_numpy() != 6
        pred = s.xi_drift_margin_s.to_numpy(float) < 3600.0
        obs = lg.flag_code.to_numpy() == 6
        t_obs = np.where(obs, lg.flag_time_s.to_numpy(float), np.nan)
        for r in _regions(s):
            m = _in(s, r) & alive
            both = m & pred & obs
            ratio = s.xi_drift_margin_s.to_numpy(float)[both] / t_obs[both]
            rows.append({"controller": c, "region": r, "n": int(m.sum()),
                         "predicted_reversed": int((m & pred).sum()), "reversed": int((m & obs).sum()),
                         "predicted_and_reversed": int(both.sum()),
                         "predicted_not_reversed": int((m & pred & ~obs).sum()),
                         "reversed_not_predicted": int((m & ~pred & obs).sum()),
                         "median_predicted_over_observed": float(np.median(ratio)) if ratio.size else np.nan})
    return pd.DataFrame(rows)


def gains_table(df: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for (h, c), g in df[df.controller.isin(list(ROLES)[:9])].groupby(["horizon_s", "controller"], sort=False):
        x = g[_in(g, FULL) & ~g.flagged.to_numpy(bool)]
        k = x.kd_eff_final.to_numpy(float)
        rows.append({"horizon_s": h, "controller": c, "n_valid_full_load": len(x),
                     "kd_eff_final_median": float(np.median(k)) if k.size else np.nan,
                     "kd_eff_final_p90": float(np.percentile(k, 90)) if k.size else np.nan,
                     "kd_eff_max_median": float(np.median(x.kd_eff_max_abs)) if k.size else np.nan})
    return pd.DataFrame(rows)


def identical_pairs(df: pd.DataFrame) -> list:
    """``(a, b, horizon_s, n)`` for every two controllers whose runs are the same in every figure at a
    horizon (``b`` the later one of ``ROLES``): such arms are one arm, not two."""
    cols = [c for c in ("C1", "C2", "gen_speed_rms_error", "max_overspeed", "pitch_travel_deg", "failed", "flag_code")
            if c in df]
    out = []
    for h, g in df.groupby("horizon_s", sort=True):
        tabs = {c: x.sort_values("sample")[cols].reset_index(drop=True) for c, x in g.groupby("controller", sort=False)}
        names = [c for c in ROLES if c in tabs]
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                if tabs[a].equals(tabs[b]):
                    out.append((a, b, float(h), len(tabs[a])))
    return out


def survival_figure(km_curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    regions = list(km_curves)
    fig, axes = plt.subplots(1, len(regions), figsize=(4.2 * len(regions), 3.6), sharey=True)
    for ax, r in zip(np.atleast_1d(axes), regions):
        for c, km in km_curves[r].items():
            km = km[km.at_risk > 0]  # the estimate ends where the last run's follow-up does
            ax.step(km.time_s, 100 * km.failed_share, where="post", label=c, lw=1.2)
            ax.fill_between(km.time_s, 100 * km.failed_share_low, 100 * km.failed_share_high, step="post", alpha=0.12)
        ax.axvline(1400, color="0.6", lw=0.8, ls=":")
        ax.set_title(r, fontsize=9)
        ax.set_xlabel("time (s)")
        ax.set_xlim(0, 3600)
    np.atleast_1d(axes)[0].set_ylabel("runs failed (%), Kaplan-Meier, 95 % band")
    np.atleast_1d(axes)[-1].legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def tables(df: pd.DataFrame, dest: Path, walls=None) -> dict:
    """Every stored file from the per-run table ``df`` (``load_runs``)."""
    from _common import markdown_table, write_runs
    from jaxwind import _io, analysis

    dest.mkdir(parents=True, exist_ok=True)
    runs = write_runs(df, dest / "runs.parquet", RUN_COLUMNS)
    df = pd.read_parquet(dest / "runs.parquet")  # the tables from what is stored
    for c in df.columns:
        if df[c].dtype == np.float32:
            df[c] = df[c].astype(np.float64)
    t = {"endpoint": endpoint_table(df), "mcnemar": mcnemar_table(df), "drift_check": drift_check(df),
         "gains": gains_table(df)}
    surv = survival_runs(df)
    t["survival"] = analysis.survival_table(surv, SURVIVAL_TIMES)
    curves = {}
    for r in [x[0] for x in analysis.OPERATING_REGIONS]:
        m = _in(surv, r)
        sub = surv[m]
        curves[r] = {c: analysis.survival_curve(g.observed_s.to_numpy(float), g.failed.to_numpy(bool),
                                                np.linspace(0, 3600, 361))
                     for c in dict.fromkeys(df.controller) for g in [sub[sub.controller == c]] if len(g)}
    survival_figure(curves, dest / "fig_survival.png")
    d14 = df[df.horizon_s == 1400.0].drop(columns=["horizon_s"])
    for base in ("variant", "ibc"):
        t[f"paired_1400_vs_{base}"] = analysis.failure_aware_differences(d14, FIGURES, baseline=base, by_fault=False,
                                                                         n_boot=N_BOOT)
    for name, tab in t.items():
        _io.write_text(dest / f"{name}.csv", tab.to_csv(index=False))
    meta = {"samples": {str(int(h)): int(g["sample"].nunique()) for h, g in df.groupby("horizon_s")},
            "controllers": list(dict.fromkeys(df.controller)), "runs": int(len(runs)),
            "wall_s": walls or {}, "studies": {str(h): str(p.relative_to(HERE.parent)) for h, p in STUDIES.items()}}
    old = dest / "meta.json"
    if not walls and old.is_file():
        meta["wall_s"] = json.loads(old.read_text()).get("wall_s", {})
    _io.write_text(dest / "meta.json", json.dumps(meta, indent=2))
    lines = ["# The ablation at 1,400 s and 3,600 s", "", readme_section(dest), "", "## Stored tables", "",
             ", ".join(f"`{n}.csv`" for n in t) + "; one row per run: `runs.parquet`.", "",
             "## Failures by the endpoint", "", markdown_table(t["endpoint"], ".4g"), "",
             "## Exact McNemar tests", "", markdown_table(t["mcnemar"], ".4g"), "",
             "## The drift margin against the 3,600 s runs", "", markdown_table(t["drift_check"], ".4g"), ""]
    _io.write_text(dest / "summary.md", "\n".join(lines))
    return t


# ---- the README's section, from the stored files only ---------------------------------------------------
def _pct(x, lo, hi):
    return f"{100 * x:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _p(p):
    return "p < 0.001" if p < 0.001 else f"p = {p:.3g}"


def readme_section(results_dir: Path) -> str:
    """The README's text on the long-horizon ablation, from the stored files only."""
    d = Path(results_dir)
    meta = json.loads((d / "meta.json").read_text())
    ep = pd.read_csv(d / "endpoint.csv")
    mc = pd.read_csv(d / "mcnemar.csv")
    sv = pd.read_csv(d / "survival.csv")
    dc = pd.read_csv(d / "drift_check.csv")
    gains = pd.read_csv(d / "gains.csv")
    pv = pd.read_csv(d / "paired_1400_vs_variant.csv")
    ctrls = meta["controllers"]
    regions = [r for r in dict.fromkeys(ep.region) if r != "all"]
    walls = meta.get("wall_s", {})
    wall = (" Wall time on the 2-core machine, shared with three to four other agents' studies and tests (load "
            "average 4-13 while it ran): "
            + ", ".join(f"{h} s study {float(v) / 60:.0f} min" for h, v in walls.items()) + ".") if walls else ""
    L = [f"`python studies/ablation_long.py --out runs/ablation_long` runs `studies/ablation_long.toml` "
         f"({meta['samples'].get('1400', 0):,} samples x {len(ctrls)} controllers, 1,400 s) and "
         f"`studies/ablation_3600.toml` (the inputs of the first {meta['samples'].get('3600', 0):,} samples, 3,600 s): "
         "the scenario set of `studies/mc_10k.toml` with the faults at their real durations, `lam` on a grid of "
         "0.35-0.7 around the default 0.5 with a quarter of the samples at 0.5 itself, float32, criteria from 100 s, "
         f"{meta['runs']:,} runs in all; tables in "
         "[studies/results/ablation_long/summary.md](studies/results/ablation_long/summary.md), one row per run in "
         f"`runs.parquet`.{wall} The controllers: " + "; ".join(f"`{c}`, {ROLES.get(c, c)}" for c in ctrls) + ".",
         "",
         "Every run is judged by one failure endpoint (`jaxwind.analysis.failure_endpoint`): a flag (a sign "
         "reversal of N, a runaway, a stall), an over-speed above 10 % of rated, or, in full load, the speed held "
         "below 90 % of rated for more than 60 s; the engine stores the time of each per run. Runs failed, with "
         "95 % Wilson intervals:", ""]
    L += ["| controller | " + " | ".join(f"{r.split(' (')[0]}, 1,400 s | 3,600 s" for r in regions) + " |",
          "|---|" + "---|---|" * len(regions)]
    for c in ctrls:
        cells = []
        for r in regions:
            for h in (1400.0, 3600.0):
                q = ep[(ep.controller == c) & (ep.region == r) & (ep.horizon_s == h)]
                cells.append("" if q.empty else _pct(q.share.iloc[0], q.ci_low.iloc[0], q.ci_high.iloc[0]))
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    # Kaplan-Meier at 3,600 s in full load
    full = sv[(sv.region == FULL) & (sv.time_s == 3600.0)].set_index("controller")
    followed = [c for c in ctrls if c in full.index and full.loc[c, "at_risk"] > 0]
    L += ["", "![Time to failure](studies/results/ablation_long/fig_survival.png)", "",
          "Kaplan-Meier share failed by 3,600 s in full load (each sample once: its 3,600 s run, or its 1,400 s run "
          "censored there; log-log 95 % intervals): " + "; ".join(
              f"{c} {_pct(full.loc[c, 'failed_share'], full.loc[c, 'failed_share_low'], full.loc[c, 'failed_share_high'])}"
              for c in followed) + (f" (the others were followed to 1,400 s only: "
                                     + ", ".join(c for c in ctrls if c not in followed) + ")"
                                     if len(followed) < len(ctrls) else "") + ".", ""]
    same = identical_pairs(pd.read_parquet(d / "runs.parquet"))
    if same:
        L += ["Identical rows, not counted twice in the words below: " + "; ".join(
            f"`{a}` and `{b}` ran every one of their {n:,} runs alike at {h:,.0f} s (in full load the variant's `xi` "
            "never leaves its dead zone, so freezing it changes nothing)" if "xi" in a + b else
            f"`{a}` and `{b}` ran every one of their {n:,} runs alike at {h:,.0f} s" for a, b, h, n in same) + ".", ""]
    # exact paired tests against the variant
    L += ["Exact McNemar tests of the paired failures against the variant, full load (`a_only`: runs only the "
          "controller failed, `b_only`: only the variant), with the exact 95 % interval of the difference of the "
          "failure rates conditional on the discordant pairs (it cannot pass the observed difference when every "
          "discordant pair goes one way):", "",
          "| controller | horizon | a_only | b_only | difference (points) | p (exact) |", "|---|---|---|---|---|---|"]
    q = mc[(mc.baseline == "variant") & (mc.region == FULL)]
    for _, x in q.iterrows():
        L.append(f"| {x.controller} | {x.horizon_s:,.0f} s | {int(x.a_only)} | {int(x.b_only)} | "
                 f"{100 * x.difference:+.1f} [{100 * x.ci_low:+.1f}, {100 * x.ci_high:+.1f}] | {_p(x.p_exact)} |")
    # what adaptation adds
    L += ["", "What adaptation adds over a gain that is simply higher or scheduled, full load at 1,400 s, paired "
          "against the variant (mean difference with its 95 % bootstrap interval; a failed run counts as the "
          "worst value of the region):", "",
          "| controller | RMS speed error (rad/s) | over-speed (% of rated) | pitch travel (deg) | tower DEL (MN m) |",
          "|---|---|---|---|---|"]
    show = {"gen_speed_rms_error": 1.0, "max_overspeed": 100.0, "pitch_travel_deg": 1.0, "del_tower_base_moment": 1e-6}
    verdicts = []
    for c in ("variant-frozen-a_hat", "matched-pid", "adapted-gain-pid", "scheduled-pid", "ibc"):
        cells = []
        for f, sc in show.items():
            x = pv[(pv.controller == c) & (pv.region == FULL) & (pv.figure == f)]
            if x.empty:
                cells.append("")
                continue
            x = x.iloc[0]
            cells.append(f"{sc * x.worst_mean_difference:+.3g} [{sc * x.worst_ci_low:+.3g}, {sc * x.worst_ci_high:+.3g}]")
            if f == "gen_speed_rms_error":
                verdicts.append((c, x.worst_ci_low, x.worst_ci_high))
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    words = []
    for c, lo, hi in verdicts:
        words.append(f"`{c}` regulates the speed {'worse than' if lo > 0 else 'better than' if hi < 0 else 'as well as'} "
                     "the variant")
    g14 = gains[(gains.horizon_s == 1400.0) & (gains.controller == "variant")]
    kd = float(g14.kd_eff_final_median.iloc[0]) if not g14.empty else np.nan
    travel = pv[(pv.controller == "matched-pid") & (pv.region == FULL) & (pv.figure == "pitch_travel_deg")]
    cost = (f" The variant pays for it in pitch activity: {-travel.mean_difference.iloc[0]:,.0f} deg more pitch travel "
            "per run than the matched PID on the valid pairs.") if not travel.empty else ""
    v = {c: (lo, hi) for c, lo, hi in verdicts}
    m = pv[(pv.region == FULL) & (pv.figure == "gen_speed_rms_error")].set_index("controller").worst_mean_difference
    higher = [c for c in ("adapted-gain-pid", "scheduled-pid") if c in v]
    if higher and "matched-pid" in m and all(v[c][0] > 0 and m[c] < m["matched-pid"] for c in higher):
        part = (": a fixed PID at that gain, or one scheduled on `phi` as `a_hat` raises it, recovers part of what "
                "adaptation gives over the initial gains, not all of it")
    elif higher and all(v[c][1] >= 0 and v[c][0] <= 0 for c in higher):
        part = ": a fixed PID at that gain, or one scheduled on `phi`, regulates as well as adaptation"
    else:
        part = ""
    L += ["", "In full load at 1,400 s " + "; ".join(words) + f" (RMS speed error, failures counted). The variant's "
          f"median effective derivative gain at the end of its valid full-load runs is {kd:.1f} deg/(rad/s^2) here "
          "(the fixed and scheduled arms were set from the 400 s ablation's 137.5)" + part + "." + cost, ""]
    # the drift margin check
    dv = dc[(dc.region == "all") & (dc.n > 0)]
    L += ["The drift margin (the time until `xi` leaves its lobe, extrapolated from each 1,400 s run's mean drift) "
          "against the 3,600 s run of the same inputs, for the runs that had not reversed by 1,400 s: "
          + "; ".join(f"{x.controller}: {int(x.predicted_reversed)} predicted to reverse by 3,600 s, "
                      f"{int(x.reversed)} did ({int(x.predicted_and_reversed)} of them predicted, "
                      f"{int(x.reversed_not_predicted)} not)"
                      + (f", median predicted/observed time {x.median_predicted_over_observed:.2f}"
                         if np.isfinite(x.median_predicted_over_observed) else "")
                      for x in dv.itertuples()) + ". Where the margin and the run disagree the margin is late: the "
          "drift is not steady (a predicted/observed time above 1 means the reversal came sooner than the mean "
          "drift rate of the first 1,400 s said)."]
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/ablation_long"), help="study folders (resumable)")
    ap.add_argument("--tables", type=Path, default=RESULTS, help="where the tables go")
    ap.add_argument("--tables-only", action="store_true", help="only the tables of the chunks that finished")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to shard each chunk over (default: one per core)")
    args = ap.parse_args(argv)
    if not args.tables_only:
        import jax

        jax.config.update("jax_compilation_cache_dir", str(args.out.resolve() / ".jax_cache"))
        if args.devices > 1:
            import jaxwind

            jaxwind.use_cpu_devices(args.devices)
        run(args.out)
    tables(load_runs(args.out), args.tables, wall_times(args.out))


def wall_times(out: Path) -> dict:
    """The wall time (s) of each horizon's study: the sum over its blocks and groups of controllers
    (``block_wall_s.json`` of ``ablation.run``; a resume adds its time), with the blocks' count."""
    walls = {}
    for horizon in STUDIES:
        path = out / str(horizon) / "block_wall_s.json"
        if path.is_file():
            w = json.loads(path.read_text())
            walls[str(horizon)] = float(sum(w.values()))
    return walls


if __name__ == "__main__":
    main()
