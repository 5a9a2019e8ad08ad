"""Tuning the IBC's kp and ki against IEC DLC 1.2 by gradients through the whole DLC batch.

    python studies/tune_dlc.py --out runs/tune_dlc     # = jaxwind tune studies/tune_dlc.toml --out runs/tune_dlc,
                                                       #   then the stored results in studies/results/tune_dlc/

Runs ``studies/tune_dlc.toml`` through ``jaxwind.dlc_tuning.tune_dlc`` (objective and barriers in that
module's docstring): the gradient on the training batch (every bin x 2 seeds), the screen, then the
held-out DLC (other seeds) of the untuned and the tuned design with the DLC's true rainflow DELs. Stores in
``--results``: ``tuned.json``, ``tune_dlc_history.csv`` (one row per gradient evaluation), the held-out
DLC's ``dlc_bins.csv``, ``dlc_lifetime.csv``, ``dlc_paired.csv``, ``dlc.json``, ``per_bin.csv`` (paired
per-bin differences with bootstrap intervals over seeds), the per-run table ``runs.parquet`` (held-out
runs of both designs, and the training runs of both with the objective's DELs) and ``run.json`` (wall
time). ``readme_section`` writes the README's subsection from these files only.
"""

from __future__ import annotations

import argparse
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
FILES = ("dlc_bins.csv", "dlc_lifetime.csv", "dlc_paired.csv", "dlc.json")
RUN_COLUMNS = ("phase", "controller", "design", "kp", "ki", "dlc_bin", "dlc_seed", "wind_seed", "wind_speed",
               "mean_power", "max_overspeed", "C1", "C2", "pitch_travel_deg", "del_tower_base_moment",
               "del_shaft_torque", "del_tower_base_moment_objective", "flagged", "flag_code")


def per_bin_differences(runs: pd.DataFrame, ref: str, other: str, m: float, n_boot: int, seed: int) -> pd.DataFrame:
    """Per bin, paired on the same seeds: the bin DEL ``(mean_j DEL_j**m)**(1/m)`` of the tower of
    both designs and its relative difference, the mean power and the largest over-speed, with 95 %
    percentile-bootstrap intervals over the bin's seeds (the same resampled seeds for both designs)."""
    rng = np.random.default_rng(seed)
    out = []
    for b, g in runs.groupby("dlc_bin"):
        a = g[g.controller == ref].sort_values("dlc_seed")
        t = g[g.controller == other].sort_values("dlc_seed")
        ok = (~a.flagged.to_numpy(bool)) & (~t.flagged.to_numpy(bool))
        da, dt = a.del_tower_base_moment.to_numpy(float)[ok], t.del_tower_base_moment.to_numpy(float)[ok]
        pa, pt = a.mean_power.to_numpy(float)[ok], t.mean_power.to_numpy(float)[ok]
        oa, ot = a.max_overspeed.to_numpy(float)[ok], t.max_overspeed.to_numpy(float)[ok]
        idx = rng.integers(0, len(da), size=(n_boot, len(da)))
        bd = lambda x: np.mean(x**m, axis=-1) ** (1 / m)  # noqa: E731
        rel = bd(dt[idx]) / bd(da[idx]) - 1.0
        dp = (pt[idx] - pa[idx]).mean(axis=1)
        out.append({"wind_speed": float(a.wind_speed.iloc[0]), "seeds": int(ok.sum()),
                    "tower_del_untuned": float(bd(da)), "tower_del_tuned": float(bd(dt)),
                    "tower_del_relative": float(bd(dt) / bd(da) - 1.0),
                    "tower_del_relative_low": float(np.percentile(rel, 2.5)),
                    "tower_del_relative_high": float(np.percentile(rel, 97.5)),
                    "power_untuned_w": float(pa.mean()), "power_difference_w": float((pt - pa).mean()),
                    "power_difference_low_w": float(np.percentile(dp, 2.5)),
                    "power_difference_high_w": float(np.percentile(dp, 97.5)),
                    "max_overspeed_untuned": float(oa.max()), "max_overspeed_tuned": float(ot.max())})
    return pd.DataFrame(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/tune_dlc"), help="run folder")
    ap.add_argument("--study", type=Path, default=HERE / "tune_dlc.toml")
    ap.add_argument("--results", type=Path, default=HERE / "results" / "tune_dlc")
    args = ap.parse_args(argv)
    from jaxwind import study as st
    from jaxwind.dlc_tuning import tune_dlc

    study = st.load_study(args.study)
    t0, c0 = time.perf_counter(), os.times()
    res = tune_dlc(study, study.tune, args.out)
    wall = time.perf_counter() - t0
    c1 = os.times()
    cpu = (c1.user - c0.user) + (c1.system - c0.system) + (c1.children_user - c0.children_user) + (
        c1.children_system - c0.children_system)
    args.results.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        if (args.out / "holdout" / name).exists():
            shutil.copy(args.out / "holdout" / name, args.results / name)
    for name in ("tuned.json", "tune_dlc_history.csv"):
        shutil.copy(args.out / name, args.results / name)
    hold = res["holdout"]
    label = res["controller"]
    runs = hold.runs.copy()
    runs.insert(0, "phase", "holdout")
    runs["design"] = np.where(runs.controller == label, "untuned", "tuned")
    for n in res["parameters"]:
        runs[n] = np.where(runs.design == "untuned", res["start"][n], res["tuned"][n])
    train = res["train_runs"].copy()
    train.insert(0, "phase", "train")
    train["controller"] = np.where(train.design == "untuned", label, f"{label}-tuned")
    train["flagged"] = train.flag_code > 0
    for n in res["parameters"]:
        train[n] = np.where(train.design == "untuned", res["start"][n], res["tuned"][n])
    write_runs(pd.concat([runs, train], ignore_index=True), args.results / "runs.parquet", RUN_COLUMNS)
    per_bin = per_bin_differences(hold.runs, label, f"{label}-tuned", study.woehler_tower, study.dlc.bootstrap,
                                  study.seed)
    (args.results / "per_bin.csv").write_text(per_bin.to_csv(index=False))
    (args.results / "run.json").write_text(json.dumps(
        {"wall_s": wall, "cpu_s": cpu, "stages_s": res["wall_s"], "command": "python studies/tune_dlc.py",
         "machine": "the shared 2-core session machine (loaded by parallel work)"}, indent=2))
    print(f"stored {args.results}: tuned {res['tuned']} in {wall:.0f} s ({cpu:.0f} CPU s)")


def _iv(v, lo, hi, scale=1.0, d=1, sign=True):
    f = f"{{:{'+' if sign else ''}.{d}f}}"
    return f"{f.format(v * scale)} ({f.format(lo * scale)} to {f.format(hi * scale)})"


def readme_section(results_dir: Path) -> str:
    """The README's subsection "Tuning against a load case (DLC 1.2)", from the stored files only."""
    results_dir = Path(results_dir)
    tuned = json.loads((results_dir / "tuned.json").read_text())
    hist = pd.read_csv(results_dir / "tune_dlc_history.csv")
    life = pd.read_csv(results_dir / "dlc_lifetime.csv").set_index("controller")
    paired = pd.read_csv(results_dir / "dlc_paired.csv").set_index("figure")
    per_bin = pd.read_csv(results_dir / "per_bin.csv")
    runs = pd.read_parquet(results_dir / "runs.parquet")
    run = json.loads((results_dir / "run.json").read_text())
    s = tuned["settings"]
    chk = tuned["holdout_checks"]
    names = tuned["parameters"]
    ref, other = list(life.index)[:2]
    hold = runs[runs.phase == "holdout"]
    train = runs[runs.phase == "train"]
    n_bins = hold.dlc_bin.nunique()
    winds = sorted(hold.wind_speed.unique())
    best = hist[hist.accepted.astype(bool) & np.isfinite(hist.J)].sort_values("J").iloc[0] if len(hist) else None
    acc = int(hist.accepted.astype(bool).sum())
    tw = paired.loc["del_tower_base_moment_life_1hz"]
    sh = paired.loc["del_shaft_torque_life_1hz"] if "del_shaft_torque_life_1hz" in paired.index else None
    aep = paired.loc["aep_mwh"]
    scr = tuned["screen"]

    def design(d):
        return ", ".join(f"{n} = {fmt(d[n], 3)}" for n in names)

    if tw.relative_high < 0:
        verdict = (f"On the held-out seeds the tuned design lowers the lifetime tower DEL by "
                   f"{-100 * tw.relative:.1f} % (interval below zero).")
    elif tw.relative_low > 0:
        verdict = (f"On the held-out seeds the tuned design RAISES the lifetime tower DEL by {100 * tw.relative:.1f} % "
                   "(interval above zero): the training gain does not generalise.")
    else:
        verdict = (f"On the held-out seeds the tuned design's lifetime tower DEL differs by {100 * tw.relative:+.1f} %, "
                   "an interval that includes zero: no held-out gain is shown.")
    n_inf = int((~np.isfinite(hist.J)).sum())
    same = [r.wind_speed for r in per_bin.itertuples() if r.tower_del_untuned == r.tower_del_tuned
            and r.power_difference_w == 0 and r.max_overspeed_untuned == r.max_overspeed_tuned]
    ret = hist.loc[(hist[names] - pd.Series(tuned["tuned"])).abs().max(axis=1).idxmin()]
    near = []
    if ret.aep_loss > 0.5 * s["aep_loss_max"]:
        near.append(f"the AEP loss ({100 * ret.aep_loss:.3f} %) past half its bound")
    if ret.max_overspeed > 0.5 * s["overspeed_max"]:
        near.append(f"the over-speed ({100 * ret.max_overspeed:.2f} %) past half its limit")
    active = ("; at the returned design " + " and ".join(near)) if near else (
        f"; at the returned design neither barrier is near its bound (AEP loss {100 * ret.aep_loss:.3f} %, "
        f"over-speed {100 * ret.max_overspeed:.2f} %)")
    first = results_dir / "first_run_2_seeds"
    first_line = []
    if (first / "tuned.json").exists():
        t1 = json.loads((first / "tuned.json").read_text())
        p1 = pd.read_csv(first / "dlc_paired.csv").set_index("figure").loc["del_tower_base_moment_life_1hz"]
        h1 = pd.read_csv(first / "tune_dlc_history.csv")
        b1 = h1[np.isfinite(h1.J)].sort_values("J").iloc[0]
        s1 = t1["settings"]
        f1 = h1[np.isfinite(h1.J)].reset_index(drop=True)
        lv = np.log(f1[names].to_numpy(float))
        jump, near = 0.0, 0.0
        for a in range(len(f1)):
            for b in range(a + 1, len(f1)):
                dx = float(np.max(np.abs(lv[a] - lv[b])))
                if dx <= 0.07 and abs(f1.J[a] - f1.J[b]) > jump:
                    jump, near = abs(f1.J[a] - f1.J[b]), dx
        first_line = ["", f"A first run with {s1['train_seeds']} training seeds of {s1['horizon_s']:g} s (settle "
                      f"{s1['settle_s']:g} s; stored in `studies/results/tune_dlc/first_run_2_seeds/`, the same script "
                      f"and study otherwise) returned {design(t1['tuned'])}: training tower DEL "
                      f"{100 * (b1.L_tower_base_moment_ratio - 1):+.1f} %, but on its {s1['holdout_seeds']} held-out "
                      f"seeds {_iv(p1.relative, p1.relative_low, p1.relative_high, 100)} %: the training gain lies "
                      f"outside the held-out interval. With m = 4 a bin's DEL is set by its largest cycles, which "
                      f"few seeds sample poorly: its training objective changed by up to {jump:.2f} (in units of "
                      f"the untuned design's DEL) between designs within {100 * (math.exp(near) - 1):.0f} % of each "
                      "other in every value, so the gradient fitted the two seeds. The run above trains on more "
                      "seeds for that reason."]

    lines = [
        f"Measured with `python studies/tune_dlc.py` (the same as `jaxwind tune studies/tune_dlc.toml`; "
        f"{run['wall_s'] / 60:.1f} min wall, {run['cpu_s'] / 60:.1f} CPU min on {run['machine']}; results and the "
        f"per-run table in `studies/results/tune_dlc/`). The objective (`jaxwind/dlc_tuning.py`): minimise the "
        f"lifetime tower-base DEL (1 Hz, m = 4, over the untuned design's) of a training DLC 1.2 batch, "
        f"{n_bins} bins from {winds[0]:g} to {winds[-1]:g} m/s x {s['train_seeds']} seeds ({s['train_runs']} runs "
        f"in one simulation, {s['horizon_s']:g} s each, the first {s['settle_s']:g} s left out), subject to an "
        f"annual-energy loss of at most {100 * s['aep_loss_max']:g} % and an over-speed of at most "
        f"{100 * s['overspeed_max']:g} % of rated, both as interior log barriers (weight {s['barrier_weight']:g}; "
        f"the over-speed as a smooth maximum over the batch), by {s['iterations']} gradient evaluations of the "
        f"trust region (`{s['step_rule']}`, first radius {s['trust_radius']:g} in log units). The DEL in the "
        f"objective is the rainflow DEL itself, its gradient the exact one of the damage sum with the cycles' "
        f"pairing held fixed (`{s['del_gradient']}`; no surrogate); every figure below is the DLC's own rainflow "
        f"DEL (`fatpack`, as `jaxwind dlc`) on a held-out DLC of {s['holdout_seeds']} other seeds per bin "
        f"({s['holdout_duration_s']:g} s, the same settle), both designs on the same winds and noise.",
        "",
        f"From the start ({design(tuned['start'])}) the gradient ran {len(hist)} evaluations, {acc} accepted; "
        f"the best training design ({design(tuned['tuned_unscreened'])}) has a training tower DEL "
        f"{100 * (best['L_tower_base_moment_ratio'] - 1):+.1f} %, AEP loss {best['aep_loss_pct']:+.4f} % and "
        f"over-speed {100 * best['max_overspeed']:.2f} % (start {100 * hist.iloc[0]['max_overspeed']:.2f} %). "
        + (f"The screen (closed-loop modes damped at every bin centre) {'passed it' if scr['returned'] == 'tuned' else 'returned: ' + scr['returned']}"
           f" (least damping ratio {scr['min_damping_ratio']:.3f}, {scr['least_damped_mode']} at "
           f"{scr['least_damped_wind_m_s']:g} m/s; the start's {scr['start_min_damping_ratio']:.3f}). "
           if scr.get("passed") is not None else "")
        + f"Returned: {design(tuned['tuned'])}.",
        "",
        markdown_table(pd.DataFrame({
            "held-out DLC": [ref, other, "paired difference"],
            "lifetime tower DEL (MN m)": [
                f"{fmt(life.loc[ref, 'del_tower_base_moment_life_1hz'] / 1e6, 4)}",
                f"{fmt(life.loc[other, 'del_tower_base_moment_life_1hz'] / 1e6, 4)}",
                _iv(tw.relative, tw.relative_low, tw.relative_high, 100) + " %"],
            "lifetime shaft DEL (MN m)": ([f"{fmt(life.loc[c, 'del_shaft_torque_life_1hz'] / 1e6, 4)}" for c in (ref, other)]
                                          + [_iv(sh.relative, sh.relative_low, sh.relative_high, 100) + " %"]
                                          if sh is not None else ["-"] * 3),
            "AEP (GWh)": [f"{fmt(life.loc[ref, 'aep_mwh'] / 1e3, 6)}", f"{fmt(life.loc[other, 'aep_mwh'] / 1e3, 6)}",
                          _iv(aep.relative, aep.relative_low, aep.relative_high, 100, 4) + " %"],
            "max over-speed (% of rated)": [f"{100 * chk['max_overspeed'][ref]:.2f}", f"{100 * chk['max_overspeed'][other]:.2f}",
                                            f"{100 * (chk['max_overspeed'][other] - chk['max_overspeed'][ref]):+.2f} pp"],
            "runs flagged": [str(chk["flagged"][ref]), str(chk["flagged"][other]), "-"],
        })),
        "",
        f"Intervals: 95 % bootstrap over seeds ({int(life.loc[ref, 'bootstrap'])} replicates; each bin's seeds "
        f"resampled, the same for both designs). {verdict} Constraints on the held-out seeds: the AEP loss is "
        f"{100 * chk['aep_loss']:+.4f} % ({100 * chk['aep_loss_low']:+.4f} to {100 * chk['aep_loss_high']:+.4f} %) against the "
        f"bound {100 * chk['aep_loss_max']:g} % ({'met' if chk['aep_interval_within'] else 'NOT met'} by the whole interval); "
        f"the largest over-speed of {len(hold[hold.controller == other])} held-out runs is "
        f"{100 * chk['max_overspeed'][other]:.2f} % against the limit {100 * chk['overspeed_max_allowed']:g} % "
        f"({'met' if chk['overspeed_within'] else 'NOT met'}; {chk['runs_above_limit'][other]} runs above it). "
        f"On the training batch {n_inf} of {len(hist)} evaluations fell outside a constraint or flagged a run "
        f"(J = inf, rejected){active}. The pitch gains barely move the annual energy of this turbine (above rated "
        f"the torque law holds rated power whatever the pitch does).",
        "",
        "Per bin (held-out, paired on the same seeds; tower DEL of the bin, 1 Hz"
        + (f"; at {', '.join(f'{v:g}' for v in same)} m/s the two designs' runs are identical: below rated the "
           "pitch stays at its fine limit and the gains do not act" if same else "") + "):",
        "",
        markdown_table(pd.DataFrame({
            "wind (m/s)": [f"{v:g}" for v in per_bin.wind_speed],
            "seeds": per_bin.seeds,
            "tower DEL untuned (MN m)": [fmt(v / 1e6, 3) for v in per_bin.tower_del_untuned],
            "tuned - untuned": [_iv(r.tower_del_relative, r.tower_del_relative_low, r.tower_del_relative_high, 100) + " %"
                                for r in per_bin.itertuples()],
            "power difference (kW)": [_iv(r.power_difference_w, r.power_difference_low_w, r.power_difference_high_w,
                                          1e-3, 2) for r in per_bin.itertuples()],
            "max speed over rated, untuned / tuned (%)": [f"{100 * r.max_overspeed_untuned:.2f} / {100 * r.max_overspeed_tuned:.2f}"
                                                   for r in per_bin.itertuples()],
        })),
        "",
        "The training batch (objective DELs, exact rainflow on the recorded samples): "
        f"{len(train[train.design == 'untuned'])} runs per design, none flagged"
        if int(train.flagged.sum()) == 0 else f"{int(train.flagged.sum())} training runs flagged",
    ]
    lines[-1] += "."
    lines += first_line
    return "\n".join(lines)


if __name__ == "__main__":
    main()
