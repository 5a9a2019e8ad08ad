"""Reproduce the study of Habibi et al. (IEEE Access 2018) with jaxwind (docs/MODEL.md section 2),
over ten wind realisations and noise seeds per scenario.

    python studies/paper_reproduction.py --out studies/results/paper_reproduction
    python studies/paper_reproduction.py --findings-only    # findings and verdicts from the stored runs

Three controllers (the IBC, the MFO-PID with the stored gains, the adaptive PID in the paper's form
with its defaults) on the paper's four scenarios -- normal; dynamic change (PW 400-600 s, HL 700-900
s, HAC 1000-1200 s); bias 3 deg with pump wear (400-600 s); effectiveness 0.6 with hydraulic leak
(700-900 s) -- in ``--seeds`` (default 10) full-load turbulent winds (``jaxwind.mfo.study_wind``: IEC
class B Kaimal, rotor-averaged, mean 18 m/s; the first realisations that stay in full load over the
horizon). Each seed is one turbine id: its own wind realisation and its own sensor noise, the same for
every controller and scenario (common random numbers), noise on, 1300 s. In four settings:

- plant "as published": the constant-power torque law on the raw 100 Hz speed sensor at every
  operating point (``TorqueController.as_published()``) and the fixed-gain raw-speed IBC
  (``IBC.paper()``), the plant of the paper's simulations; or the "credible baseline": the default
  torque controller (1 Hz filter, regions) and IBC (1 Hz filter, gain schedule);
- each with the full-load law at constant power (the benchmark's: C1-C3 then mostly measure the
  torque loop, since the power follows the generator speed through ``Tg = P/wg``) or constant torque
  (the power follows the speed, so C1-C3 measure the pitch controller's speed regulation).

Rankings: in every (setting, criterion, scenario) the paired differences between controllers across the
seeds, each with a 95 % percentile-bootstrap interval (a flagged run counts as the worst valid value of
its cell); a controller is "lowest" only where its difference to every other excludes zero, otherwise
the cell is "not distinguishable". Each of the paper's claims gets a verdict (holds / does not hold /
not testable here) by a stated rule, the unknown control direction from ``studies/control_direction.py``,
the robustness to model uncertainty from ``studies/model_uncertainty.py`` and the tuning from
``studies/results/tuning/`` and ``studies/results/design_defaults/`` (their stored files).

Writes into ``--out``: ``runs.parquet`` (one row per run: setting, controller, scenario, seed, wind id
and every figure, the per-step change of ``beta_ref`` included), ``rankings.csv``, ``verdicts.csv``, ``table.md``, ``findings.md``, ``meta.json`` and, per setting, the
figures that correspond to the paper's Figs. 5-7, 15 and 18-20 and the proof's quantities (seed 0) in a
sub-folder. "Pitch difference" is read as beta_ref - beta (command minus actual pitch, deg).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import jaxwind as jw  # noqa: E402
from jaxwind.analysis import bootstrap_mean, small_sample_interval, wilson_interval  # noqa: E402
from jaxwind.controllers import IBC, MFOPID, AdaptivePID, load_mfo_gains, nussbaum_lobe_end  # noqa: E402
from jaxwind.mfo import full_load_wind_ids, study_wind  # noqa: E402

from _common import markdown_table, write_runs  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SCENARIOS = {"normal": "none", "dynamic change": "dynamic-change", "bias + PW": "bias-pw",
             "effectiveness + HL": "effectiveness-hl"}
COLORS = {"IBC": "tab:blue", "MFO-PID": "tab:green", "Adaptive PID": "tab:red"}
WINDOWS = {"dynamic change": [("PW", 400, 600), ("HL", 700, 900), ("HAC", 1000, 1200)],
           "bias + PW": [("bias + PW", 400, 600)], "effectiveness + HL": [("eff. + HL", 700, 900)]}
CRITERIA = ("C1", "C2 (rad/s)", "C3 (W)")
#: the distinct fault windows of the scenarios (s): the criteria are computed inside each of them too
FAULT_WINDOWS = ((400, 600), (700, 900), (1000, 1200))
#: the criteria computed inside a window (from the trajectories at every 0.01 s step)
WINDOW_CRITERIA = ("C1", "C2 (rad/s)", "C3 (W)", "gen speed RMS error (rad/s)")
#: the in-window criteria that the verdict "robust against pitch actuator faults" rests on
FAULT_RULE_CRITERIA = ("C1", "gen speed RMS error (rad/s)")
#: n at or below which an interval over seeds is Student's t (``analysis.small_sample_interval``), not a
#: percentile bootstrap (which undercovers for a few values)
SMALL_N = 10
N_BOOT = 4000
#: "robust against actuator faults": the faults raise the mean C1 by at most this factor (the upper
#: limit of its 95 % interval) and flag no run [choice]
FAULT_RATIO_LIMIT = 1.25

#: The four settings: (the IBC of the plant, its torque controller).
SETTINGS = {
    "as published, constant power": (IBC.paper(), jw.TorqueController.as_published()),
    "as published, constant torque": (IBC.paper(), jw.TorqueController.as_published(law="constant-torque")),
    "baseline, constant power": (IBC(), jw.TorqueController()),
    "baseline, constant torque": (IBC(), jw.TorqueController(law="constant-torque")),
}
PAPER_SETTING = "as published, constant power"
FIG_CHANNELS = ("gen_speed", "gen_power", "torsion_rate", "pitch_ref_deg", "pitch_deg")  # also the window criteria
ADAPTIVE_CHANNELS = ("z", "xi", "a_hat")


def slug(setting):
    return setting.replace(", ", "_").replace(" ", "_")


def controllers(setting):
    return {"IBC": SETTINGS[setting][0], "MFO-PID": MFOPID(), "Adaptive PID": AdaptivePID()}


def run_all(setting, duration, wind_ids, record_every):
    """Every controller on the four scenarios x ``wind_ids``: turbine ``k = seed*4 + scenario``. The
    channels are recorded at every 0.01 s control step (for the per-step change of ``beta_ref``,
    ``step_statistics``, and the criteria inside each fault window, ``window_criteria``), then kept
    every ``record_every`` s for the figures."""
    n_s = len(SCENARIOS)
    faults = jw.stack_faults([jw.paper_faults(s) for s in SCENARIOS.values()] * len(wind_ids))
    torque = SETTINGS[setting][1]
    out, steps = {}, {}
    for name, c in controllers(setting).items():
        chans = FIG_CHANNELS + (ADAPTIVE_CHANNELS if name == "Adaptive PID" else ())
        cfg = jw.SimConfig(duration_s=duration, record_every_s=0.01, noise=True, channels=chans)
        r = jw.simulate(c, study_wind(), torque=torque, faults=faults, config=cfg,
                        turbine_ids=np.repeat(np.asarray(wind_ids), n_s))
        steps[name] = {**step_statistics(r.channels["pitch_ref_deg"]),
                       **window_criteria(r.time_s, r.channels, r.metrics, jw.default_params())}
        every = max(1, int(round(record_every / 0.01)))
        out[name] = r._replace(channels={k: v[:, ::every] for k, v in r.channels.items()}, time_s=r.time_s[::every])
    return out, steps


def step_statistics(pitch_ref):
    """Per run (rows of ``pitch_ref``, deg, one column per 0.01 s step): the largest, 99th-percentile
    and median of ``|beta_ref(k+1) - beta_ref(k)|`` (deg per step)."""
    d = np.abs(np.diff(np.asarray(pitch_ref, float), axis=1))
    return {"max step (deg)": d.max(axis=1), "p99 step (deg)": np.percentile(d, 99, axis=1),
            "median step (deg)": np.median(d, axis=1)}


def window_label(a, b):
    return f"{a:g}-{b:g} s"


def window_columns(crit, a, b):
    """The per-run column of criterion ``crit`` inside the window ``[a, b)`` s."""
    return f"{crit} [{window_label(a, b)}]"


def window_criteria(time_s, channels, metrics, params, windows=FAULT_WINDOWS):
    """Per run (rows of the channels, recorded at every step) C1, C2, C3 and the generator-speed RMS
    error (docs/MODEL.md section 6, as the engine accumulates them) over each window ``[a, b)`` of
    ``windows`` (s): ``C1 = mean|Pg - P_rated|/P_rated``, ``C2 = RMS(torsion rate)``, ``C3 =
    max|Pg - P_rated|``, ``RMS(wg - wg_rated)``; NaN for a run flagged before the window's end (its
    trajectory stops there). Keys ``window_columns(crit, a, b)``."""
    t = np.asarray(time_s, float)
    pg = np.asarray(channels["gen_power"], float)
    tr = np.asarray(channels["torsion_rate"], float)
    wg = np.asarray(channels["gen_speed"], float)
    p_rated, w_rated = params.generator.rated_power, params.generator.rated_gen_speed
    flag_t = np.where(np.asarray(metrics["flagged"], bool), np.asarray(metrics["flag_time_s"], float), np.inf)
    out = {}
    for a, b in windows:
        m = (t >= a) & (t < b)
        cut = flag_t < b
        dp = np.abs(pg[:, m] - p_rated)
        vals = {"C1": dp.mean(axis=1) / p_rated, "C2 (rad/s)": np.sqrt(np.mean(tr[:, m] ** 2, axis=1)),
                "C3 (W)": dp.max(axis=1), "gen speed RMS error (rad/s)": np.sqrt(np.mean((wg[:, m] - w_rated) ** 2, axis=1))}
        for crit, v in vals.items():
            out[window_columns(crit, a, b)] = np.where(cut, np.nan, v)
    return out


def table(setting, results, wind_ids, steps=None):
    """One row per run: setting, controller, scenario, seed, wind id and its figures (with ``steps``,
    the per-step change of ``beta_ref`` of ``step_statistics`` and the criteria in each fault window of
    ``window_criteria``)."""
    rows = []
    n_s = len(SCENARIOS)
    c0 = AdaptivePID()
    for name, r in results.items():
        m = r.metrics
        for k in range(n_s * len(wind_ids)):
            scen = list(SCENARIOS)[k % n_s]
            row = {"setting": setting, "controller": name, "scenario": scen, "seed": k // n_s,
                   "wind_id": int(wind_ids[k // n_s]), "C1": m["C1"][k],
                   "C2 (rad/s)": m["C2"][k], "C3 (W)": m["C3"][k], "gen speed RMS error (rad/s)": m["gen_speed_rms_error"][k],
                   "max overspeed (%)": 100 * m["max_overspeed"][k], "pitch travel (deg)": m["pitch_travel_deg"][k],
                   "time at rate limit (s)": m["time_at_rate_limit_s"][k], "flagged": bool(m["flagged"][k]),
                   "flag": jw.metrics.FLAG_REASONS[int(m["flag_code"][k])] if m["flagged"][k] else "",
                   "torsion-rate RMS onset (s)": limit_cycle_onset(r, k)}
            if steps is not None:
                row.update({key: float(v[k]) for key, v in steps[name].items()})
            if "a_obs_max_abs" in m:
                row.update({"a (observed)": m["a_obs_max_abs"][k], "|Z| bound sqrt(2c2/c1)": m["z_bound_max_abs"][k],
                            "|Z| ultimate": m["z_ultimate"][k], "|e| bound (rad/s)": m["speed_error_bound_max_abs"][k],
                            "|e| ultimate (rad/s)": m["speed_error_ultimate"][k], "xi - xi0": m["xi_final"][k] - c0.xi0,
                            "a_hat max": m["a_hat_max_abs"][k], "drift margin (h)": m["xi_drift_margin_s"][k] / 3600})
            rows.append(row)
    return pd.DataFrame(rows)


def limit_cycle_onset(r, k, threshold=0.01, window_s=10.0):
    """The first time the moving RMS (``window_s``) of turbine ``k``'s torsion rate exceeds ``threshold``
    rad/s (the onset of the torsional limit cycle), NaN if never."""
    x = r.channels["torsion_rate"][k]
    dt = r.time_s[1] - r.time_s[0]
    w = max(1, int(round(window_s / dt)))
    rms = np.sqrt(np.convolve(x**2, np.ones(w) / w, mode="valid"))
    hit = np.nonzero(rms > threshold)[0]
    return float(r.time_s[hit[0] + w - 1]) if hit.size else np.nan


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------
def _shade(ax, scen):
    for label, a, b in WINDOWS.get(scen, []):
        ax.axvspan(a, b, color="0.9", zorder=0)
        ax.text(0.5 * (a + b), 1.0, label, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=7)


def _plot(results, scen, channel, ylabel, path, rated=None, transform=None, title=None):
    """One panel per controller (the paper overlays them; at this noise level they hide each other)."""
    i = list(SCENARIOS).index(scen)
    fig, axes = plt.subplots(len(results), 1, figsize=(9, 6.4), sharex=True, sharey=True)
    for ax, (name, r) in zip(axes, results.items()):
        _shade(ax, scen)
        y = transform(r, i) if transform else r.channels[channel][i]
        ax.plot(r.time_s, y, lw=0.5, color=COLORS[name], label=name)
        if rated is not None:
            ax.axhline(rated, color="k", lw=0.8, label="rated")
        ax.set_ylabel(ylabel, fontsize=8)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(0, results["IBC"].time_s[-1])
    fig.suptitle(title or f"{ylabel}: {scen}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def pitch_difference(r, i):
    return r.channels["pitch_ref_deg"][i] - r.channels["pitch_deg"][i]


def figures(setting, results, out):
    p = jw.default_params()
    t = f" ({setting})"
    _plot(results, "normal", "gen_speed", "generator speed (rad/s)", out / "fig05_gen_speed_normal.png",
          rated=p.generator.rated_gen_speed, title="Fig. 5: generator speed, normal case" + t)
    _plot(results, "normal", "gen_power", "generated power (W)", out / "fig06_power_normal.png",
          rated=p.generator.rated_power, title="Fig. 6: generated power, normal case" + t)
    _plot(results, "normal", "torsion_rate", "torsion angle rate (rad/s)", out / "fig07_torsion_rate_normal.png",
          title="Fig. 7: drivetrain torsion angle rate, normal case" + t)
    fig, axes = plt.subplots(len(results), 2, figsize=(11, 6.4), sharex=True, sharey=True)
    for col, scen in enumerate(("normal", "dynamic change")):
        i = list(SCENARIOS).index(scen)
        for row, (name, r) in enumerate(results.items()):
            ax = axes[row, col]
            _shade(ax, scen)
            ax.plot(r.time_s, pitch_difference(r, i), lw=0.5, color=COLORS[name], label=f"{name}, {scen}")
            ax.legend(loc="upper right", fontsize=7)
            if col == 0:
                ax.set_ylabel("beta_ref - beta (deg)", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("Fig. 15: pitch angle difference, normal case (left) and dynamic change with pump wear "
                 "400-600 s (right)" + t, fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig15_pitch_difference_normal_pw.png", dpi=80)
    plt.close(fig)
    _plot(results, "bias + PW", "gen_power", "generated power (W)", out / "fig18_power_bias_pw.png",
          rated=p.generator.rated_power, title="Fig. 18: generated power, bias 3 deg + pump wear (400-600 s)" + t)
    _plot(results, "effectiveness + HL", "gen_power", "generated power (W)", out / "fig19_power_effectiveness_hl.png",
          rated=p.generator.rated_power, title="Fig. 19: generated power, effectiveness 0.6 + hydraulic leak (700-900 s)" + t)
    _plot(results, "bias + PW", None, "beta_ref - beta (deg)", out / "fig20_pitch_difference_bias_pw.png",
          transform=pitch_difference, title="Fig. 20: pitch angle difference, bias 3 deg + pump wear (400-600 s)" + t)
    r = results["Adaptive PID"]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, scen in enumerate(SCENARIOS):
        axes[0].plot(r.time_s, np.abs(r.channels["z"][i]), lw=0.5, label=scen)
        axes[1].plot(r.time_s, r.channels["xi"][i] - AdaptivePID().xi0, lw=0.8, label=scen)
        axes[2].plot(r.time_s, r.channels["a_hat"][i], lw=0.8, label=scen)
    axes[0].set_ylabel("|Z| (rad/s)")
    axes[0].set_yscale("log")
    axes[1].set_ylabel("xi - xi0")
    axes[1].axhline(nussbaum_lobe_end(AdaptivePID().xi0) - AdaptivePID().xi0, color="k", lw=0.8, ls="--",
                    label="N changes sign")
    axes[2].set_ylabel("a_hat")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.legend(fontsize=7, ncol=5, loc="upper left")
    fig.suptitle("Adaptive PID: filter Z, Nussbaum argument xi and estimate a_hat" + t, fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig_proof_quantities.png", dpi=80)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Analysis of the per-run table (pure functions of the stored tables)
# --------------------------------------------------------------------------------------------
def _fmt(x, nd=4):
    return "n/a" if not np.isfinite(x) else f"{x:.{nd}g}"


def worst_filled(values):
    """The values of one cell (controller -> array over seeds, NaN where the run was flagged) with
    each NaN replaced by the worst (largest) valid value of the cell: a failure is never better."""
    allv = np.concatenate([np.asarray(v, float) for v in values.values()])
    worst = np.nanmax(allv) if np.isfinite(allv).any() else np.nan
    return {c: np.where(np.isfinite(v), v, worst) for c, v in ((c, np.asarray(v, float)) for c, v in values.items())}


def seed_interval(values, n_boot=N_BOOT, rng=None):
    """The mean of ``values`` (one per seed, or per seed and scenario) and its 95 % interval: Student's t
    (``analysis.small_sample_interval``) for at most ``SMALL_N`` values, where a percentile bootstrap
    undercovers, else the percentile bootstrap (``analysis.bootstrap_mean``)."""
    v = np.asarray(values, float)
    if np.isfinite(v).sum() <= SMALL_N:
        return small_sample_interval(v, "t")
    return bootstrap_mean(v, n_boot, np.random.default_rng(0) if rng is None else rng)


def rank_cell(values, n_boot=N_BOOT, rng=None):
    """Rank the controllers of one (setting, criterion, scenario) cell over the seeds (paired).

    ``values``: controller -> array over seeds (NaN = flagged). Returns ``(lowest, tied, diffs)``:
    ``lowest`` the controller whose paired difference to every other has a 95 % interval (``seed_interval``:
    Student's t over at most ``SMALL_N`` seeds)
    entirely below zero (else None); ``tied`` the controllers not distinguishable from the one of
    the lowest mean (its interval includes zero), that one first; ``diffs`` maps (a, b) to
    (mean, low, high) of a - b."""
    rng = np.random.default_rng(0) if rng is None else rng
    v = worst_filled(values)
    names = list(v)
    diffs = {}
    for a in names:
        for b in names:
            if a != b:
                diffs[(a, b)] = seed_interval(v[a] - v[b], n_boot, rng)
    best = min(names, key=lambda c: np.mean(v[c]))
    tied = [best] + [c for c in names if c != best and not diffs[(best, c)][2] < 0]
    return (best if len(tied) == 1 else None), tied, diffs


def rankings(tab, n_boot=N_BOOT, seed=0):
    """Per setting, criterion and scenario: mean per controller (flagged runs as the cell's worst),
    flagged runs, the verdict ("X" lowest, or "not distinguishable (X, Y)") and the adaptive PID's
    paired difference to the best other controller, with its 95 % bootstrap interval."""
    rng = np.random.default_rng(seed)
    rows = []
    ctrls = list(dict.fromkeys(tab.controller))
    for setting in dict.fromkeys(tab.setting):
        for crit in CRITERIA:
            for scen in SCENARIOS:
                cell = tab[(tab.setting == setting) & (tab.scenario == scen)]
                if cell.empty:
                    continue
                vals = {c: cell[cell.controller == c].sort_values("seed")[crit].to_numpy(float) for c in ctrls}
                lowest, tied, diffs = rank_cell(vals, n_boot, rng)
                filled = worst_filled(vals)
                others = [c for c in ctrls if c != "Adaptive PID"]
                best_other = min(others, key=lambda c: np.mean(filled[c]))
                d = diffs[("Adaptive PID", best_other)]
                rows.append({"setting": setting, "criterion": crit, "scenario": scen, "seeds": len(vals[ctrls[0]]),
                             **{f"mean {c}": float(np.mean(filled[c])) for c in ctrls},
                             **{f"flagged {c}": int(np.sum(~np.isfinite(vals[c]))) for c in ctrls},
                             "lowest": lowest if lowest else "not distinguishable (" + ", ".join(tied) + ")",
                             "adaptive is lowest": lowest == "Adaptive PID",
                             "adaptive beaten": bool(d[1] > 0),
                             "best other": best_other, "adaptive - best other": d[0], "diff_low": d[1],
                             "diff_high": d[2]})
    return pd.DataFrame(rows)


def fault_ratios(tab, n_boot=N_BOOT, seed=0):
    """Per setting, controller and faulty scenario: the mean over seeds of C1(fault)/C1(normal) over the
    whole run (paired by seed) with its 95 % interval (``seed_interval``), and the flagged runs under the
    fault."""
    tab = merge_identical(tab)
    rng = np.random.default_rng(seed)
    rows = []
    for (setting, ctrl), g in tab.groupby(["setting", "controller"], sort=False):
        normal = g[g.scenario == "normal"].set_index("seed")["C1"]
        for scen in list(SCENARIOS)[1:]:
            f = g[g.scenario == scen].set_index("seed")
            ratio = (f["C1"] / normal.reindex(f.index)).to_numpy(float)
            m, lo, hi = seed_interval(ratio, n_boot, rng)
            rows.append({"setting": setting, "controller": ctrl, "scenario": scen, "ratio": m, "ci_low": lo,
                         "ci_high": hi, "flagged": int(f.flagged.astype(bool).sum()), "seeds": len(f)})
    return pd.DataFrame(rows)


def window_ratios(tab, n_boot=N_BOOT, seed=0):
    """Per setting, controller, faulty scenario and fault window (``WINDOWS``): each criterion of
    ``WINDOW_CRITERIA`` inside the window under the fault over the same window of the normal case (the
    same seed: wind and noise), the mean ratio over seeds with its 95 % interval (``seed_interval``:
    Student's t over 10 seeds), and the runs flagged before the window's end (no ratio)."""
    tab = merge_identical(tab)
    rng = np.random.default_rng(seed)
    rows = []
    for (setting, ctrl), g in tab.groupby(["setting", "controller"], sort=False):
        normal = g[g.scenario == "normal"].set_index("seed")
        for scen, wins in WINDOWS.items():
            f = g[g.scenario == scen].set_index("seed")
            if f.empty:
                continue
            for label, a, b in wins:
                if window_columns(WINDOW_CRITERIA[0], a, b) not in tab:
                    continue  # runs stored before the in-window criteria
                row = {"setting": setting, "controller": ctrl, "scenario": scen, "window": label,
                       "from (s)": a, "to (s)": b, "seeds": len(f)}
                for crit in WINDOW_CRITERIA:
                    col = window_columns(crit, a, b)
                    ratio = (f[col] / normal[col].reindex(f.index)).to_numpy(float)
                    m, lo, hi = seed_interval(ratio, n_boot, rng)
                    row.update({f"{crit} ratio": m, f"{crit} low": lo, f"{crit} high": hi})
                row["flagged"] = int(np.sum(~np.isfinite(f[window_columns(WINDOW_CRITERIA[0], a, b)].to_numpy(float))))
                rows.append(row)
    cols = ["setting", "controller", "scenario", "window", "from (s)", "to (s)", "seeds"] + [
        f"{c} {k}" for c in WINDOW_CRITERIA for k in ("ratio", "low", "high")] + ["flagged"]
    return pd.DataFrame(rows, columns=cols)


#: the figures compared when two settings' runs of a controller are checked for identity
_IDENTITY_SKIP = ("setting", "controller", "scenario", "seed", "wind_id", "flag")


def identical_settings(tab):
    """Per controller, the groups of settings whose runs are identical (every figure of every scenario and
    seed equal, NaN equal to NaN): ``{controller: [[setting, ...], ...]}`` with only the groups of two or
    more, the settings in the table's order. (The constant-torque law gives the MFO-PID and the adaptive
    PID the same runs whether the plant is "as published" or the baseline: the two differ in the IBC and
    the torque law's speed filter, and the constant-torque law does not read the speed.)"""
    figs = [c for c in tab.columns if c not in _IDENTITY_SKIP]
    out = {}
    for ctrl, g in tab.groupby("controller", sort=False):
        keyed = {s: h.sort_values(["scenario", "seed"])[["scenario", "seed", *figs]].reset_index(drop=True)
                 for s, h in g.groupby("setting", sort=False)}
        groups = []
        for s, h in keyed.items():
            for grp in groups:
                ref = keyed[grp[0]]
                if ref.shape == h.shape and ref[["scenario", "seed"]].equals(h[["scenario", "seed"]]) and all(
                        np.array_equal(ref[c].to_numpy(), h[c].to_numpy(),
                                       equal_nan=ref[c].dtype.kind == "f" and h[c].dtype.kind == "f")
                        for c in figs):
                    grp.append(s)
                    break
            else:
                groups.append([s])
        same = [grp for grp in groups if len(grp) > 1]
        if same:
            out[ctrl] = same
    return out


def identical_note(tab):
    """A sentence naming the settings whose runs are identical for some controllers (``identical_settings``)."""
    same = identical_settings(tab)
    if not same:
        return ""
    groups = {}
    for ctrl, grps in same.items():
        for grp in grps:
            groups.setdefault(tuple(grp), []).append(ctrl)
    return " (" + "; ".join(f"the {' and the '.join(c)} runs of {' and '.join(repr(s) for s in grp)} are identical: "
                            "one set of runs, counted once where a controller is analysed alone"
                            for grp, c in groups.items()) + ")"


def merged_label(settings):
    return " = ".join(settings)


def merge_identical(tab):
    """The per-run table with each controller's identical settings (``identical_settings``) counted
    once: the runs of the first setting of a group, its ``setting`` relabelled ``"A = B"``, the others
    dropped. For the analyses of one controller at a time (fault ratios, the bound, the drift)."""
    same = identical_settings(tab)
    parts = []
    for ctrl, g in tab.groupby("controller", sort=False):
        g = g.copy()
        for grp in same.get(ctrl, []):
            g = g[~g.setting.isin(grp[1:])]
            g.loc[g.setting == grp[0], "setting"] = merged_label(grp)
        parts.append(g)
    return pd.concat(parts, ignore_index=True) if parts else tab


def bound_share(tab):
    """Per setting: the adaptive PID's valid runs whose ultimate |Z| lies inside the proof's bound
    (share, Wilson interval) and the bound's tightness: the largest and the median ratio of the observed
    ultimate |Z| over the bound (1 = tight). Identical settings are counted once (``merge_identical``)."""
    tab = merge_identical(tab)
    rows = []
    for setting, g in tab[tab.controller == "Adaptive PID"].groupby("setting", sort=False):
        ok = g[~g.flagged.astype(bool)]
        ratio = (ok["|Z| ultimate"] / ok["|Z| bound sqrt(2c2/c1)"]).to_numpy(float)
        k, n = int(np.sum(ratio <= 1)), len(ok)
        lo, hi = wilson_interval(k, n)
        rows.append({"setting": setting, "valid runs": n, "inside": k, "ci_low": float(lo), "ci_high": float(hi),
                     "max ratio": float(np.max(ratio)) if n else np.nan,
                     "median ratio": float(np.median(ratio)) if n else np.nan,
                     "median ultimate abs(Z)": float(np.median(ok["|Z| ultimate"])) if n else np.nan,
                     "median bound": float(np.median(ok["|Z| bound sqrt(2c2/c1)"])) if n else np.nan,
                     "xi grew in": int(np.sum(ok["xi - xi0"] > 0)),
                     "drift margin min (h)": float(ok["drift margin (h)"].min()) if n else np.nan,
                     "drift margin median (h)": float(ok["drift margin (h)"].median()) if n else np.nan})
    return pd.DataFrame(rows)


def smoothness_summary(tab, n_boot=N_BOOT, seed=0):
    """Per setting: each controller's mean over its runs of the largest and the 99th-percentile change
    of beta_ref per 0.01 s step, and the adaptive PID's 99th percentile minus the IBC's (paired by seed
    and scenario, 95 % bootstrap interval)."""
    rng = np.random.default_rng(seed)
    rows = []
    key = ["scenario", "seed"]
    for setting, g in tab.groupby("setting", sort=False):
        row = {"setting": setting}
        for c, h in g.groupby("controller", sort=False):
            row[f"max step {c}"] = float(h["max step (deg)"].mean())
            row[f"p99 step {c}"] = float(h["p99 step (deg)"].mean())
        a = g[g.controller == "Adaptive PID"].set_index(key).sort_index()
        b = g[g.controller == "IBC"].set_index(key).sort_index()
        m, lo, hi = bootstrap_mean((a["p99 step (deg)"] - b["p99 step (deg)"].reindex(a.index)).to_numpy(float),
                                   n_boot, rng)
        row.update({"p99 adaptive - IBC": m, "diff_low": lo, "diff_high": hi, "runs": len(a)})
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# The other studies' stored results (for the verdicts)
# --------------------------------------------------------------------------------------------
def _load_study_module(name):
    import importlib.util
    import sys

    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    spec = importlib.util.spec_from_file_location(f"_paper_reproduction_{name}", HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _rel(path):
    """``path`` relative to the repository where it lies inside it."""
    try:
        return Path(path).resolve().relative_to(HERE.parent)
    except ValueError:
        return Path(path)


def direction_evidence(results):
    """(verdict, evidence) of "handles the unknown control direction" from the stored
    ``control_direction`` results: holds when the paper form regulated the reversed direction in
    most runs with the benchmark's 8 deg/s actuator (Wilson lower limit above 50 %)."""
    path = results / "control_direction" / "runs.parquet"
    if not path.exists():
        return "not testable here", f"no stored results ({_rel(path)} missing)"
    cd = _load_study_module("control_direction")
    sh = cd.share_table(pd.read_parquet(path)).set_index(["controller", "direction", "rate limit (deg/s)"])

    def s(ctrl, rate):
        r = sh.loc[(ctrl, "reversed", float(rate))]
        return r, f"{int(r.regulated)} of {int(r.runs)} ({r.share:.0%}, {r.ci_low:.0%}-{r.ci_high:.0%})"

    paper, variant = cd.CONTROLLERS[0], cd.CONTROLLERS[1]
    r8, t8 = s(paper, cd.RATES[0])
    _, tf = s(paper, cd.RATES[-1])
    _, v8 = s(variant, cd.RATES[0])
    _, vf = s(variant, cd.RATES[-1])
    verdict = "holds" if r8.ci_low > 0.5 else "does not hold"
    return verdict, (f"Cp mirrored (dTa/dbeta > 0), turbulent winds 15-22 m/s: the paper form regulated in {t8} runs "
                     f"with the {cd.RATES[0]:g} deg/s actuator and {tf} with a {cd.RATES[-1]:g} deg/s one; the variant "
                     f"in {v8} and {vf} (studies/results/control_direction/)")


def uncertainty_evidence(results):
    """(verdict, evidence) of "robust to model uncertainty" from the stored ``model_uncertainty``
    results: its equivalence test in full load (``equivalence.csv``: two one-sided tests of the paired
    perturbed - nominal failure rate and RMS speed error against the study's stated margins) for the
    paper form: "holds" when both are equivalent, "does not hold" when either lies beyond its margin,
    "not shown" otherwise. The nominal plant's own failures are not part of the rule (they say how
    reliable the controller is, not how sensitive to the plant); they are reported beside."""
    eq_path = results / "model_uncertainty" / "equivalence.csv"
    reg_path = results / "model_uncertainty" / "failure_by_region.csv"
    if not eq_path.exists():
        return "not testable here", f"no stored equivalence test ({_rel(eq_path)} missing)"
    mu = _load_study_module("model_uncertainty")
    eq = pd.read_csv(eq_path).set_index("controller")
    if "adaptive-pid" not in eq.index:
        return "not testable here", "the stored model-uncertainty results hold no run of the paper form"
    reg = pd.read_csv(reg_path).set_index(["controller", "region"]) if reg_path.exists() else None

    def f(ctrl):
        r = eq.loc[ctrl]
        nominal = ""
        if reg is not None and (ctrl, r.region) in reg.index:
            q = reg.loc[(ctrl, r.region)]
            nominal = f"; failed {q.rate:.1%} perturbed, {q['rate nominal']:.1%} nominal"
        return r, (f"{r.robust} (failure difference {100 * r['failure difference']:+.1f} points, 90 % interval "
                   f"{100 * r['failure diff low']:+.1f} to {100 * r['failure diff high']:+.1f}: {r['failure test']}; "
                   f"RMS speed error {r['rms difference']:+.4f} rad/s ({r['rms diff low']:+.4f} to {r['rms diff high']:+.4f}, "
                   f"margin {r['rms margin']:.4f}): {r['rms test']}{nominal})")

    r, t = f("adaptive-pid")
    others = "".join(f"; {name} {f(c)[1]}" for c, name in (("adaptive-pid-antiwindup+xi-deadzone", "the variant"),
                                                            ("ibc", "the IBC")) if c in eq.index)
    measure = (f"full load, paper form: failure difference {100 * r['failure difference']:+.1f} points (90 % "
               f"{100 * r['failure diff low']:+.1f} to {100 * r['failure diff high']:+.1f}; margin +/- "
               f"{100 * mu.FAILURE_MARGIN:.0f}), RMS speed error {r['rms difference']:+.3f} rad/s (90 % "
               f"{r['rms diff low']:+.3f} to {r['rms diff high']:+.3f}; margin +/- {r['rms margin']:.3f})")
    return r.robust, (f"inertias, shaft stiffness and damping, actuator frequency and Cp scale randomised, full load, "
                      f"margins +/- {100 * mu.FAILURE_MARGIN:.0f} points and +/- {100 * mu.RMS_MARGIN:.0f} % of the nominal "
                      f"RMS speed error: the paper form {t}{others} (studies/results/model_uncertainty/)"), measure


def tuning_evidence(results):
    """(verdict, evidence) of "tuning without trial and error" from the stored tuning and design-default
    results. The claim: the adaptive law sets its gains itself, so no trial-and-error tuning is
    needed. It does not hold when the stored held-out comparison shows that tuned design values beat
    the defaults (interval below zero): the design values still matter and had to be searched for."""
    diff_path = results / "tuning" / "adaptive-pid" / "tune_differences.csv"
    dd_path = results / "design_defaults" / "designs.csv"
    if not diff_path.exists():
        return "not testable here", "no stored tuning results (studies/results/tuning/adaptive-pid/tune_differences.csv)"
    d = pd.read_csv(diff_path)
    start = d[d.against.isin(["start", "defaults"])]
    better = start[start.ci_high < 0]
    parts = []
    if len(start):
        parts.append("held-out risk of the tuned designs against the defaults: " + "; ".join(
            f"{r.design} {r.mean_difference:+.3f} ({r.ci_low:+.3f} to {r.ci_high:+.3f})" for r in start.itertuples()))
    if dd_path.exists():
        parts.append(f"the defaults themselves came from a search over {len(pd.read_csv(dd_path))} designs "
                     "(studies/results/design_defaults/)")
    verdict = "does not hold" if len(better) else "holds"
    return verdict, "; ".join(parts) + (" (studies/results/tuning/, stored by the earlier tuning engine: Adam steps, no screen; "
                                   "not rerun with the current one)")


def _window_evidence(wr):
    """The in-window ratios of one controller (rows of ``window_ratios``), per setting."""
    parts = []
    for s, g in wr.groupby("setting", sort=False):
        cells = []
        for _, r in g.iterrows():
            cells.append(f"{r.scenario} {r.window} ({r['from (s)']:g}-{r['to (s)']:g} s): " + ", ".join(
                f"{c.split(' (')[0]} x{r[f'{c} ratio']:.3g} ({r[f'{c} low']:.3g}-{r[f'{c} high']:.3g})"
                for c in FAULT_RULE_CRITERIA) + (f", {int(r.flagged)} flagged" if r.flagged else ""))
        parts.append(f"{s}: " + "; ".join(cells))
    return "; ".join(parts)


def verdicts(tab, results):
    """Each of the paper's claims with its verdict, the rule and the evidence (one row each)."""
    rk = rankings(tab)
    fr = fault_ratios(tab)
    bs = bound_share(tab).set_index("setting")
    sm = smoothness_summary(tab)
    rows = []
    # 1. lowest criteria
    per = []
    for s, g in rk.groupby("setting", sort=False):
        per.append(f"{s}: lowest in {int(g['adaptive is lowest'].sum())} of {len(g)}, significantly above the best other "
                   f"in {int(g['adaptive beaten'].sum())}")
    p = rk[rk.setting == PAPER_SETTING]
    ok = bool(len(p)) and bool(p["adaptive is lowest"].all())
    rows.append({"claim": "the adaptive PID gives the lowest C1, C2 and C3 (Section V)",
                 "verdict": "holds" if ok else "does not hold",
                 "measure": (f"lowest in {int(p['adaptive is lowest'].sum())} of {len(p)} cells of the paper's plant, "
                             f"significantly above the best other in {int(p['adaptive beaten'].sum())}" if len(p) else ""),
                 "rule": "lowest (paired 95 % t interval over the seeds against every other controller below zero) in "
                         "all 12 (criterion, scenario) cells of the paper's plant",
                 "evidence": "; ".join(per) + identical_note(tab)})
    # 2. faults: inside each fault window against the same window of the normal case
    wr = window_ratios(tab)
    aw = wr[wr.controller == "Adaptive PID"]
    pw = aw[aw.setting.str.split(" = ").apply(lambda x: PAPER_SETTING in x)]
    ok = bool(len(pw)) and bool(all((pw[f"{c} high"] <= FAULT_RATIO_LIMIT).all() for c in FAULT_RULE_CRITERIA)
                                and (pw.flagged == 0).all())
    other = aw[~aw.index.isin(pw.index)]
    a = fr[(fr.controller == "Adaptive PID")]
    worst = {c: float(pw[f"{c} ratio"].max()) if len(pw) else np.nan for c in FAULT_RULE_CRITERIA}
    rows.append({"claim": "robust against pitch actuator faults",
                 "verdict": ("holds" if ok else "does not hold") if len(pw) else
                            "not testable here (no in-window criteria stored)",
                 "measure": ("paper's plant: " + "; ".join(f"largest in-window {c.split(' (')[0]} ratio x{worst[c]:.3g}"
                                                           for c in FAULT_RULE_CRITERIA)
                             + ("" if len(other) == 0 else "; the other settings: " + "; ".join(
                                 f"largest {c.split(' (')[0]} ratio x{other[f'{c} ratio'].max():.3g} (upper limit "
                                 f"{other[f'{c} high'].max():.3g})" for c in FAULT_RULE_CRITERIA))) if len(pw) else "",
                 "rule": f"on the paper's plant, inside every fault window, C1 and the speed RMS error over the same "
                         f"window of the normal case (same seed) below {FAULT_RATIO_LIMIT:g} (upper 95 % t limit over "
                         "the seeds), no run flagged",
                 "evidence": "in the fault windows, " + _window_evidence(aw) + "; over the whole run (C1 only, as the earlier "
                             "rule read it): " + "; ".join(
                     f"{s}: " + ", ".join(f"{r.scenario} x{r.ratio:.3g} ({r.ci_low:.3g}-{r.ci_high:.3g})"
                                          for r in g.itertuples())
                     for s, g in a.groupby("setting", sort=False))})
    # 3. UUB
    ok = bool(len(bs)) and bool((bs["inside"] == bs["valid runs"]).all())
    top = float(bs["max ratio"].max()) if len(bs) else np.nan
    rows.append({"claim": "the filter Z is uniformly ultimately bounded within sqrt(2 c2/c1) (Theorem 1)",
                 "verdict": "holds" if ok else "does not hold",
                 "measure": (f"tightness (observed ultimate abs(Z) over the bound): at most {top:.2g}, median "
                             f"{float(bs['median ratio'].median()):.2g}; the bound is {1 / top:.2g} times the largest "
                             "observed value" if np.isfinite(top) and top > 0 else "no valid run"),
                 "rule": "every valid run's ultimate bound of Z (the largest abs(Z) over the last quarter) inside the "
                         "proof's, from the observed a; its tightness reported beside (a bound that is orders of "
                         "magnitude loose holds without constraining the controller)",
                 "evidence": "; ".join(f"{s}: {int(r.inside)} of {int(r['valid runs'])} inside, observed/bound median "
                                       f"{r['median ratio']:.2g}, largest {r['max ratio']:.2g}" for s, r in bs.iterrows())})
    # 4. all signals bounded
    grew = int(bs["xi grew in"].sum()) if len(bs) else 0
    valid = int(bs["valid runs"].sum()) if len(bs) else 0
    rows.append({"claim": "all internal signals are bounded",
                 "verdict": "does not hold" if grew else "holds",
                 "measure": (f"xi grew in {grew} of {valid} valid runs (identical settings counted once); smallest "
                             f"drift margin {float(bs['drift margin min (h)'].min()):.2g} h" if len(bs) else ""),
                 "rule": "xi stops growing (it only grows, dxi >= 0; its gain changes sign after the drift margin)",
                 "evidence": f"xi grew in {grew} of {valid} valid runs; drift margin " + "; ".join(
                     f"{s}: min {r['drift margin min (h)']:.2g} h, median {r['drift margin median (h)']:.2g} h"
                     for s, r in bs.iterrows())})
    # 5. smoothness
    base = sm[sm.setting.str.startswith("baseline")]
    base = base if len(base) else sm  # the paper's plant where the baseline was not run
    ok = bool(len(base)) and bool((base.diff_high <= 0).all())
    rows.append({"claim": "the pitch signal is continuous and smooth",
                 "verdict": "holds" if ok else "does not hold",
                 "measure": "; ".join(f"{r.setting}: p99 adaptive - IBC {r['p99 adaptive - IBC']:+.3g} deg/step"
                                      for _, r in base.iterrows()),
                 "rule": "the adaptive PID's 99th percentile of the change of beta_ref per 0.01 s step not above the IBC's "
                         "(paired, sensor noise on; the credible baseline, or the settings run where it was not)",
                 "evidence": "; ".join(f"{r.setting}: adaptive p99 "
                                       f"{r['p99 step Adaptive PID']:.3g} deg/step against the IBC's {r['p99 step IBC']:.3g} "
                                       f"(difference {r['p99 adaptive - IBC']:+.3g}, {r.diff_low:+.3g} to {r.diff_high:+.3g})"
                                       for _, r in sm.iterrows())})
    # 6-8. from the other studies
    for claim, rule, fn in (
            ("handles the unknown control direction (Nussbaum gain)",
             "the paper form regulates the reversed direction with the benchmark's 8 deg/s actuator in most runs "
             "(Wilson lower limit above 50 %)", direction_evidence),
            ("robust to model uncertainty",
             "in full load, the paper form's paired perturbed - nominal differences equivalent to zero (two one-sided "
             "tests, 90 % intervals): failure rate within +/- 5 points, RMS speed error within +/- 10 % of nominal "
             "(studies/model_uncertainty.py)", uncertainty_evidence),
            ("tuning without trial and error",
             "no tuned design beats the defaults on held-out turbines (paired interval below zero)", tuning_evidence)):
        v, e, *m = fn(results)
        rows.append({"claim": claim, "verdict": v, "measure": m[0] if m else "", "rule": rule, "evidence": e})
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Findings and the README section
# --------------------------------------------------------------------------------------------
def _cell(mean, flagged):
    return _fmt(mean) + (f" ({flagged} flagged)" if flagged else "")


def findings(tab, meta, results):
    rk = rankings(tab)
    fr = fault_ratios(tab)
    bs = bound_share(tab)
    sm = smoothness_summary(tab)
    vd = verdicts(tab, results)
    ctrls = list(COLORS)
    walls = meta.get("setting_wall_s", {})
    walls = " (" + ", ".join(f"{k}: {v / 60:.0f} min" for k, v in walls.items()) + ")" if walls else ""
    lines = [f"# Findings: the paper's claims in this reproduction, over {meta['seeds']} seeds, in "
             f"{len(meta['settings'])} settings", "",
             f"One command (`python studies/paper_reproduction.py`, or `--settings` one setting at a time), "
             f"{meta['wall_s']:.0f} s wall on the shared 2-core machine, summed over the settings{walls}. "
             f"Winds: `jaxwind.mfo.study_wind()` realisations {meta['wind_ids']} (IEC class B, rotor-averaged, "
             f"mean 18 m/s, full load throughout), one per seed, each with its own sensor noise, the same for every "
             f"controller and scenario; {meta['duration_s']:g} s, noise on. Adaptive PID in the paper's form with its "
             "defaults, MFO-PID with the stored gains "
             f"{ {k: round(v, 4) for k, v in load_mfo_gains().items() if k in ('kp', 'ki', 'kd')} } (tuned on the "
             "published plant), the IBC of each plant. A flagged run has no criteria; in a ranking it counts as the "
             "worst valid value of its cell. Intervals over the seeds (paired): 95 % Student's t (10 seeds; "
             "`analysis.small_sample_interval`), a percentile bootstrap over more values.", "",
             "## Verdicts", "", markdown_table(vd[["claim", "verdict", "measure", "rule"]]), ""]
    for r in vd.itertuples():
        lines.append(f"- **{r.claim}: {r.verdict}.** {r.evidence}.")
    lines += ["", "## 1. \"The proposed controller gives the lowest C1, C2 and C3\" (paper, Section V)", ""]
    for s, g in rk.groupby("setting", sort=False):
        show = pd.DataFrame({"criterion": g.criterion, "scenario": g.scenario,
                             **{c: [_cell(m, f) for m, f in zip(g[f"mean {c}"], g[f"flagged {c}"])] for c in ctrls},
                             "lowest": g.lowest,
                             "adaptive - best other (95 % CI)": [f"{d:+.3g} ({lo:+.3g} to {hi:+.3g}) vs {b}" for d, lo, hi, b in
                                                                  zip(g["adaptive - best other"], g.diff_low, g.diff_high,
                                                                      g["best other"])]})
        t = tab[(tab.setting == s) & (tab.scenario == "normal")]
        onset = {c: int(t[t.controller == c]["torsion-rate RMS onset (s)"].notna().sum()) for c in ctrls}
        rate = {c: float(t[t.controller == c]["time at rate limit (s)"].mean()) for c in ctrls}
        lines += [f"### {s}", "", markdown_table(show), "",
                  f"The adaptive PID is lowest in {int(g['adaptive is lowest'].sum())} of {len(g)} cells and significantly "
                  f"above the best other controller in {int(g['adaptive beaten'].sum())}. Mean time at the 8 deg/s rate "
                  "limit in the normal case: " + ", ".join(f"{c} {rate[c]:.0f} s" for c in ctrls) +
                  f" of {meta['duration_s']:g} s; seeds with a torsional limit cycle (10 s RMS of the torsion rate above "
                  "0.01 rad/s) in the normal case: " + ", ".join(f"{c} {onset[c]}" for c in ctrls) +
                  f" of {meta['seeds']}.", ""]
    wr = window_ratios(tab)
    lines += ["## 2. \"Robust against pitch actuator faults\": inside each fault window", "",
              "Each criterion inside each fault window under the fault over the same window of the normal case (the "
              "same seed: wind and noise), computed from the trajectories at every 0.01 s step; mean ratio over the "
              "seeds with its 95 % Student's t interval; identical settings counted once. The verdict rests on C1 and "
              "the speed RMS error in these windows:", "", markdown_table(wr), "",
              "The whole-run C1 over the normal case's (the earlier rule: 1,300 s with 200 s faults inside, so a "
              "fault's effect is diluted about six-fold):", "", markdown_table(fr), ""]
    same = identical_settings(tab)
    if same:
        lines += ["## Identical settings", "",
                  "Settings whose runs are identical for a controller (every figure of every scenario and seed): "
                  + "; ".join(f"{c}: " + ", ".join(merged_label(g) for g in grps) for c, grps in same.items())
                  + ". The published plant and the baseline differ in the IBC and in the torque law's speed filter "
                  "and regions; at constant torque in full load the torque does not depend on the measured speed, "
                  "which is why the other controllers' runs coincide. The rankings keep both settings (the IBC "
                  "differs), the analyses of "
                  "one controller at a time (fault ratios, the bound, the drift) count the identical runs once.", ""]
    lines += ["## 3-4. UUB of |Z| (proof of Theorem 1) and the growth of xi", "",
              f"xi only grows (dxi = (lD0 + lD) Z^2 >= 0); the gain changes sign when xi - xi0 passes "
              f"{_fmt(nussbaum_lobe_end(AdaptivePID().xi0) - AdaptivePID().xi0)}; the drift margin is the time until it "
              "does (measured, or extrapolated from the run's mean drift rate).", "", markdown_table(bs), ""]
    lines += ["## 5. \"The pitch angle controller signal is continuous and smooth\"", "",
              "Change of beta_ref per 0.01 s control step over the whole run (every scenario and seed, sensor noise "
              "on); means over the runs, and the adaptive PID's 99th percentile minus the IBC's (paired by seed and "
              "scenario):", "", markdown_table(sm), ""]
    lines += ["## 6-8. The unknown control direction, model uncertainty and tuning", "",
              "From the stored results of the other studies (see the verdicts above): "
              "`studies/control_direction.py`, `studies/model_uncertainty.py`, `studies/results/tuning/`.", ""]
    return "\n".join(lines) + "\n"


def readme_section(results_dir: Path) -> str:
    """The README's section text, from ``rankings.csv``, ``verdicts.csv``, ``identical_settings.csv``,
    ``window_ratios.csv`` and ``meta.json`` in ``results_dir``."""
    results_dir = Path(results_dir)
    rk = pd.read_csv(results_dir / "rankings.csv")
    vd = pd.read_csv(results_dir / "verdicts.csv", keep_default_na=False)
    meta = json.loads((results_dir / "meta.json").read_text())
    ident = pd.read_csv(results_dir / "identical_settings.csv") if (results_dir / "identical_settings.csv").exists() \
        else pd.DataFrame(columns=["controller", "settings"])
    wr = pd.read_csv(results_dir / "window_ratios.csv")
    same_as = {}  # setting -> the controllers whose runs another setting repeats, and that setting
    for r in ident.itertuples():
        grp = r.settings.split(" = ")
        for later in grp[1:]:
            same_as.setdefault(later, {}).setdefault(grp[0], []).append(r.controller)
    rows = []
    for s, g in rk.groupby("setting", sort=False):
        lows = g.lowest[~g.lowest.str.startswith("not distinguishable")]
        rows.append({"setting": s, "adaptive PID lowest": int(g["adaptive is lowest"].sum()),
                     "adaptive PID significantly above the best other": int(g["adaptive beaten"].sum()),
                     "another controller lowest": int((lows != "Adaptive PID").sum()),
                     "not distinguishable": int(g.lowest.str.startswith("not distinguishable").sum()),
                     "lowest most often": (lows.value_counts().idxmax() if len(lows) else "none"),
                     "runs identical to another setting's": "; ".join(
                         f"{' and '.join(c)}: those of {o!r}" for o, c in same_as.get(s, {}).items()) or "none"})
    merged = "; ".join(f"{r.controller}: {r.settings}" for r in ident.itertuples())
    win = wr[(wr.controller == "Adaptive PID")]
    win_rows = [{"setting": r.setting, "scenario": r.scenario, "window": f"{r.window} ({r['from (s)']:g}-{r['to (s)']:g} s)",
                 **{f"{c.split(' (')[0]} ratio (95 % t)": f"x{r[f'{c} ratio']:.3g} ({r[f'{c} low']:.3g}-{r[f'{c} high']:.3g})"
                    for c in WINDOW_CRITERIA}, "flagged": int(r.flagged)} for _, r in win.iterrows()]
    text = [
        "`python studies/paper_reproduction.py --out studies/results/paper_reproduction` "
        f"({meta['wall_s'] / 60:.0f} min on the shared 2-core machine, summed over the settings"
        + (f", load average {meta['load_average'][0]:.1f} at the start and {meta['load_average'][1]:.1f} at the end"
           if meta.get("load_average") else "") + "; "
        "[findings](studies/results/paper_reproduction/findings.md), per-run table `runs.parquet`) runs the IBC, the "
        "MFO-PID and the adaptive PID with a Nussbaum gain (the paper's law, its defaults) on the paper's scenarios "
        "(normal; PW 400-600 s, HL 700-900 s, HAC 1000-1200 s; bias with PW; effectiveness loss with HL) in "
        f"{meta['seeds']} IEC class B rotor-effective winds (mean 18 m/s, full load throughout), each with its own "
        f"sensor-noise seed, {meta['duration_s']:g} s, in {len(meta['settings'])} settings ("
        + "; ".join(meta["settings"]) + "): the plant as published "
        "(`TorqueController.as_published()`, `IBC.paper()`) or the credible baseline, with the full-load law at "
        "constant power (the benchmark's) or at constant torque"
        + ("" if len(meta["settings"]) == len(SETTINGS) else
           " (the other settings of the script were not run in the time this machine had: "
           + ", ".join(s for s in SETTINGS if s not in meta["settings"]) + ")")
        + ". "
        + (f"**Identical runs, merged:** {merged} (every figure of every scenario and seed equal: at constant torque in "
           "full load the torque does not depend on the measured speed, so of the pitch controllers only the IBC "
           "differs between those settings); the rankings keep both "
           "settings, since their IBCs differ, and every analysis of one controller counts those runs once. "
           if merged else "")
        + f"Every ranking is paired across the seeds with a 95 % Student's t interval ({meta['seeds']} seeds; "
        "`analysis.small_sample_interval`); a controller is *lowest* only where its difference to every other "
        "excludes zero. Of the 12 (criterion C1-C3, scenario) cells per setting:", "",
        markdown_table(pd.DataFrame(rows)), "",
        "The adaptive PID inside each fault window (the criteria computed from the trajectories at every 0.01 s "
        "step), over the same window of the normal case with the same seed; the verdict on actuator faults rests on "
        "C1 and the speed RMS error here, not on whole-run figures that dilute a 200 s fault in 1,300 s:", "",
        markdown_table(pd.DataFrame(win_rows)), "",
        "Each of the paper's claims, answered by a stated rule, with the measure it rests on (the evidence in the "
        "findings):", "",
        markdown_table(vd[["claim", "verdict", "measure", "rule"]]), "",
    ]
    return "\n".join(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=RESULTS / "paper_reproduction")
    ap.add_argument("--duration", type=float, default=1300.0, help="horizon, s (default 1300)")
    ap.add_argument("--seeds", type=int, default=10, help="wind realisations and noise seeds per scenario (default 10)")
    ap.add_argument("--record-every", type=float, default=0.1, help="figure sampling, s (default 0.1)")
    ap.add_argument("--settings", default=None, help="a subset of the settings, separated by \";\" (a smaller test)")
    ap.add_argument("--findings-only", action="store_true",
                    help="rebuild rankings, verdicts and findings from the stored runs (no simulation)")
    ap.add_argument("--results", type=Path, default=RESULTS, help="where the other studies' results are read")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.findings_only:
        t0 = time.time()
        load0 = os.getloadavg()[0]
        wind_ids = [int(i) for i in full_load_wind_ids(args.seeds, skip=0, duration_s=args.duration)]
        # the constant-power settings (the benchmark's law) first
        settings = (sorted(SETTINGS, key=lambda s: s.endswith("constant torque")) if args.settings is None
                    else [s.strip() for s in args.settings.split(";")])
        print(f"wind realisations {wind_ids}; 3 controllers x {len(SCENARIOS)} scenarios x {len(wind_ids)} seeds "
              f"in {len(settings)} settings", flush=True)
        # the settings not rerun keep their stored runs (and wall times)
        stored = args.out / "runs.parquet"
        prev = pd.read_parquet(stored) if stored.exists() else None
        old_meta = json.loads((args.out / "meta.json").read_text()) if (args.out / "meta.json").exists() else {}
        keep = [] if prev is None else [prev[~prev.setting.isin(settings)]]
        if keep and old_meta.get("wind_ids") != wind_ids and not keep[0].empty:
            raise SystemExit(f"the stored runs of {sorted(set(keep[0].setting))} used other winds "
                             f"({old_meta.get('wind_ids')}); rerun them too (or use another --out)")
        walls = {s: w for s, w in old_meta.get("setting_wall_s", {}).items() if s not in settings}
        if keep and not walls and not keep[0].empty and "wall_s" in old_meta:
            walls = {s: old_meta["wall_s"] / keep[0].setting.nunique() for s in dict.fromkeys(keep[0].setting)}
        tabs = []
        for setting in settings:
            t1 = time.time()
            results, steps = run_all(setting, args.duration, wind_ids, args.record_every)
            tabs.append(table(setting, results, wind_ids, steps))
            sub = args.out / slug(setting)
            sub.mkdir(exist_ok=True)
            figures(setting, results, sub)
            del results
            # written after every setting, so an interrupted run keeps the settings it finished
            walls[setting] = time.time() - t1
            tab = pd.concat(keep + tabs, ignore_index=True)
            order = {s: i for i, s in enumerate(SETTINGS)}
            tab = tab.sort_values("setting", key=lambda c: c.map(order), kind="stable").reset_index(drop=True)
            write_runs(tab, args.out / "runs.parquet")
            meta = {"seeds": len(wind_ids), "wind_ids": wind_ids, "duration_s": args.duration,
                    "load_average": [load0, os.getloadavg()[0]],
                    "wall_s": float(sum(walls.values())), "setting_wall_s": walls, "runs": len(tab),
                    "settings": list(dict.fromkeys(tab.setting))}
            (args.out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
            print(f"  {setting}: {time.time() - t1:.0f} s", flush=True)
        for old in ("table.csv", "smoothness.parquet"):  # files of the earlier version
            (args.out / old).unlink(missing_ok=True)
    tab = pd.read_parquet(args.out / "runs.parquet")
    meta = json.loads((args.out / "meta.json").read_text())
    rankings(tab).to_csv(args.out / "rankings.csv", index=False)
    window_ratios(tab).to_csv(args.out / "window_ratios.csv", index=False)
    pd.DataFrame([{"controller": c, "settings": merged_label(g)} for c, grps in identical_settings(tab).items()
                  for g in grps], columns=["controller", "settings"]).to_csv(args.out / "identical_settings.csv",
                                                                              index=False)
    vd = verdicts(tab, args.results)
    vd.to_csv(args.out / "verdicts.csv", index=False)
    cols = ["setting", "controller", "scenario", "seed", "wind_id", "C1", "C2 (rad/s)", "C3 (W)",
            "gen speed RMS error (rad/s)", "max overspeed (%)", "time at rate limit (s)", "flagged"]
    (args.out / "table.md").write_text(
        "# C1-C3 per setting, controller, scenario and seed\n\n"
        f"Full-load turbulent winds (realisations {meta['wind_ids']}, one per seed), {meta['duration_s']:g} s, noise on. "
        "C1 = mean|Pg - P_rated|/P_rated, C2 = RMS torsion-angle rate, C3 = max|Pg - P_rated| (docs/MODEL.md section 6); "
        "a flagged run has none.\n\n" + markdown_table(tab[cols]) + "\n")
    (args.out / "findings.md").write_text(findings(tab, meta, args.results))
    print(markdown_table(vd[["claim", "verdict"]]))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
