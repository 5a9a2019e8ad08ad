"""Reproduce the study of Habibi et al. (IEEE Access 2018) with jaxwind (docs/MODEL.md section 2).

    python studies/paper_reproduction.py --out studies/results/paper_reproduction

Three controllers (the IBC, the MFO-PID with the stored gains, the adaptive PID in the paper's form
with its defaults) on the paper's four scenarios -- normal; dynamic change (PW 400-600 s, HL 700-900
s, HAC 1000-1200 s); bias 3 deg with pump wear (400-600 s); effectiveness 0.6 with hydraulic leak
(700-900 s) -- in one full-load turbulent wind (``jaxwind.mfo.study_wind``: IEC class B Kaimal,
rotor-averaged, mean 18 m/s, the first realisation that stays in full load; the same wind and
sensor noise for every controller and scenario), noise on, 1300 s. In four settings:

- plant "as published": the constant-power torque law on the raw 100 Hz speed sensor at every
  operating point (``TorqueController.as_published()``) and the fixed-gain raw-speed IBC
  (``IBC.paper()``), the plant of the paper's simulations; or the "credible baseline": the default
  torque controller (1 Hz filter, regions) and IBC (1 Hz filter, gain schedule);
- each with the full-load law at constant power (the benchmark's: C1-C3 then mostly measure the
  torque loop, since the power follows the generator speed through ``Tg = P/wg``) or constant torque
  (the power follows the speed, so C1-C3 measure the pitch controller's speed regulation).

Writes into ``--out``: ``table.md``/``table.csv`` (C1-C3 and more per setting, controller and
scenario), ``findings.md`` (each of the paper's claims answered in each setting, with numbers, as
they fall) and, per setting, the figures that correspond to the paper's Figs. 5-7, 15 and 18-20 and
one of the proof's quantities in a sub-folder. "Pitch difference" is read as beta_ref - beta
(command minus actual pitch, deg).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import jaxwind as jw  # noqa: E402
from jaxwind.aerodynamics import cp_formula, make_table_rotor  # noqa: E402
from jaxwind.controllers import IBC, MFOPID, AdaptivePID, load_mfo_gains, nussbaum, nussbaum_lobe_end  # noqa: E402
from jaxwind.mfo import full_load_wind_ids, study_wind  # noqa: E402

from _common import markdown_table  # noqa: E402

SCENARIOS = {"normal": "none", "dynamic change": "dynamic-change", "bias + PW": "bias-pw",
             "effectiveness + HL": "effectiveness-hl"}
COLORS = {"IBC": "tab:blue", "MFO-PID": "tab:green", "Adaptive PID": "tab:red"}
WINDOWS = {"dynamic change": [("PW", 400, 600), ("HL", 700, 900), ("HAC", 1000, 1200)],
           "bias + PW": [("bias + PW", 400, 600)], "effectiveness + HL": [("eff. + HL", 700, 900)]}

#: The four settings: (the IBC of the plant, its torque controller).
SETTINGS = {
    "as published, constant power": (IBC.paper(), jw.TorqueController.as_published()),
    "as published, constant torque": (IBC.paper(), jw.TorqueController.as_published(law="constant-torque")),
    "baseline, constant power": (IBC(), jw.TorqueController()),
    "baseline, constant torque": (IBC(), jw.TorqueController(law="constant-torque")),
}


def slug(setting):
    return setting.replace(", ", "_").replace(" ", "_")


def controllers(setting):
    return {"IBC": SETTINGS[setting][0], "MFO-PID": MFOPID(), "Adaptive PID": AdaptivePID()}


def run_all(setting, duration, wind_id, record_every):
    faults = jw.stack_faults([jw.paper_faults(s) for s in SCENARIOS.values()])
    cfg = jw.SimConfig(duration_s=duration, record_every_s=record_every, noise=True)
    torque = SETTINGS[setting][1]
    out = {}
    for name, c in controllers(setting).items():
        out[name] = jw.simulate(c, study_wind(), torque=torque, faults=faults, config=cfg,
                                turbine_ids=np.full(len(SCENARIOS), wind_id))
    return out


def short_scenarios():
    """The four scenarios with their windows moved into 200 s (for per-step recording)."""
    pw, hl, hac = ({"kind": k, "start_s": s, "end_s": e} for k, s, e in
                   (("PW", 30.0, 70.0), ("HL", 80.0, 120.0), ("HAC", 130.0, 170.0)))
    return jw.stack_faults([
        jw.no_faults(), jw.make_faults([pw, hl, hac]),
        jw.make_faults([{"kind": "PW", "start_s": 30.0, "end_s": 120.0}], bias_deg=3.0, bias_window=(30.0, 120.0)),
        jw.make_faults([{"kind": "HL", "start_s": 30.0, "end_s": 120.0}], effectiveness=0.6,
                       effectiveness_window=(30.0, 120.0))])


def smoothness(setting, wind_id, duration=200.0):
    """Largest and 99th-percentile change of beta_ref per control step (deg per 0.01 s), the four
    scenarios with their fault windows moved into the first 200 s (PW 30-70, HL 80-120, HAC 130-170 s;
    bias + PW and effectiveness + HL 30-120 s), with and without sensor noise."""
    rows = []
    for noise in (True, False):
        cfg = jw.SimConfig(duration_s=duration, record_every_s=0.01, noise=noise)
        for name, c in controllers(setting).items():
            r = jw.simulate(c, study_wind(), torque=SETTINGS[setting][1], faults=short_scenarios(), config=cfg,
                            turbine_ids=np.full(4, wind_id))
            d = np.abs(np.diff(r.channels["pitch_ref_deg"], axis=1))
            for i, scen in enumerate(SCENARIOS):
                rows.append({"setting": setting, "controller": name, "noise": noise, "scenario (short)": scen,
                             "max_step_deg": d[i].max(), "p99_step_deg": np.percentile(d[i], 99),
                             "median_step_deg": np.median(d[i]), "flagged": bool(r.metrics["flagged"][i])})
    return pd.DataFrame(rows)


def reversed_direction(setting, duration=200.0):
    """The control direction reversed (Cp mirrored about the trim pitch: Ta rises with pitch). The
    direction is unknown here, so a sign change of the Nussbaum gain is the search, not a failure
    (``flag_sign_reversal=False``)."""
    p = jw.default_params()
    tr = jw.trim_rated(p, np.array([18.0]))
    b0 = float(tr.pitch_deg[0])
    tsr = np.linspace(2.0, 14.0, 121)
    pitch = np.linspace(-2.0, 40.0, 211)
    lam, beta = np.meshgrid(tsr, pitch, indexing="ij")
    rev = p._replace(rotor=make_table_rotor(tsr, pitch, np.maximum(cp_formula(lam, np.clip(2 * b0 - beta, 0, 90), np), 0)))
    wind = jw.step_wind([0.0, 20.0], [18.0, 18.5])
    xs = 10 * np.pi
    designs = {"Adaptive PID (defaults)": AdaptivePID(flag_sign_reversal=False),
               "Adaptive PID (fast search: xi0 = 10 pi, kd0 = 200, lam = 0.25, sigma1 = 1e-3)":
                   AdaptivePID(xi0=xs, lD0=200.0 / nussbaum(xs), lam=0.25, sigma0=1.0, sigma1=1e-3,
                               filter_tau_s=0.0, accel_filter_tau_s=0.0, flag_sign_reversal=False),
               "IBC": IBC.paper()}  # the reversed rotor has no gain schedule (dTa/dbeta > 0)
    rows = []
    for rate in (8.0, 100.0):
        params = jw.replace_params(rev, {"pitch.rate_max_deg": rate})
        for name, c in designs.items():
            r = jw.simulate(c, wind, torque=SETTINGS[setting][1], params=params,
                            config=jw.SimConfig(duration_s=duration), initial_state=tr.state)
            m = r.metrics
            row = {"setting": setting, "controller": name, "pitch rate limit (deg/s)": rate,
                   "flagged": bool(m["flagged"][0]),
                   "final rotor speed error (rad/s)": r.final_state.rotor_speed[0] - p.rated_rotor_speed,
                   "max overspeed": m["max_overspeed"][0]}
            if "xi_final" in m:
                row["xi - xi0"] = m["xi_final"][0] - c.xi0
                row["N(xi) final"] = m["nussbaum_gain_final"][0]
                row["ultimate |e| (rad/s)"] = m["speed_error_ultimate"][0]
            rows.append(row)
    return pd.DataFrame(rows)


def table(setting, results):
    rows = []
    for name, r in results.items():
        m = r.metrics
        for i, scen in enumerate(SCENARIOS):
            row = {"setting": setting, "controller": name, "scenario": scen, "C1": m["C1"][i],
                   "C2 (rad/s)": m["C2"][i], "C3 (W)": m["C3"][i], "gen speed RMS error (rad/s)": m["gen_speed_rms_error"][i],
                   "max overspeed (%)": 100 * m["max_overspeed"][i], "pitch travel (deg)": m["pitch_travel_deg"][i],
                   "time at rate limit (s)": m["time_at_rate_limit_s"][i], "flagged": bool(m["flagged"][i]),
                   "flag": jw.metrics.FLAG_REASONS[int(m["flag_code"][i])] if m["flagged"][i] else ""}
            if "a_obs_max_abs" in m:
                c = AdaptivePID()
                row.update({"a (observed)": m["a_obs_max_abs"][i], "|Z| bound sqrt(2c2/c1)": m["z_bound_max_abs"][i],
                            "|Z| ultimate": m["z_ultimate"][i], "|e| bound (rad/s)": m["speed_error_bound_max_abs"][i],
                            "|e| ultimate (rad/s)": m["speed_error_ultimate"][i], "xi - xi0": m["xi_final"][i] - c.xi0,
                            "a_hat max": m["a_hat_max_abs"][i], "drift margin (h)": m["xi_drift_margin_s"][i] / 3600})
            rows.append(row)
    return pd.DataFrame(rows)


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
# Findings
# --------------------------------------------------------------------------------------------
def _fmt(x, nd=4):
    return "n/a (flagged)" if not np.isfinite(x) else f"{x:.{nd}g}"


def limit_cycle_onsets(results, threshold=0.01, window_s=10.0):
    """Per controller, normal case: the first time the moving RMS (``window_s``) of the torsion
    rate exceeds ``threshold`` rad/s (the onset of the torsional limit cycle), or None."""
    out = {}
    for name, r in results.items():
        x = r.channels["torsion_rate"][0]
        dt = r.time_s[1] - r.time_s[0]
        w = max(1, int(round(window_s / dt)))
        rms = np.sqrt(np.convolve(x**2, np.ones(w) / w, mode="valid"))
        hit = np.nonzero(rms > threshold)[0]
        out[name] = float(r.time_s[hit[0] + w - 1]) if hit.size else None
    return out


def _criteria_table(t, setting):
    rows, wins, total = [], 0, 0
    ctrl = list(COLORS)
    for crit in ("C1", "C2 (rad/s)", "C3 (W)"):
        for scen in SCENARIOS:
            vals = {c: t.loc[(setting, c, scen), crit] for c in ctrl}
            finite = {c: v for c, v in vals.items() if np.isfinite(v)}
            best = min(finite, key=finite.get) if finite else None
            total += 1
            wins += best == "Adaptive PID"
            rows.append({"criterion": crit, "scenario": scen, **{c: _fmt(v) for c, v in vals.items()},
                         "the adaptive PID is lowest": "yes" if best == "Adaptive PID" else f"no ({best})"})
    return pd.DataFrame(rows), wins, total


def findings(tab, smooth, rev, wall, wind_id, duration, onsets):
    t = tab.set_index(["setting", "controller", "scenario"])
    lines = ["# Findings: the paper's claims in this reproduction, in four settings", "",
             f"One command (`python studies/paper_reproduction.py`), {wall:.0f} s wall on this machine. "
             f"Wind: `jaxwind.mfo.study_wind()` realisation {wind_id} (IEC class B, rotor-averaged, mean 18 m/s, "
             f"full load throughout), {duration:g} s, sensor noise on; the same wind and noise for all runs. "
             "Adaptive PID in the paper's form with its defaults (studies/design_defaults.py), MFO-PID with the "
             f"stored gains { {k: round(v, 4) for k, v in load_mfo_gains().items() if k in ('kp', 'ki', 'kd')} } "
             "(tuned on the published plant), the IBC of each plant. The settings: the plant as published (raw-speed "
             "constant-power law, fixed-gain raw-speed IBC) or the credible baseline (filtered torque law with "
             "regions, filtered and scheduled IBC), each with the full-load law at constant power (the "
             "benchmark's; the power then follows the speed through Tg = P/wg, so C1-C3 mostly measure the torque "
             "loop) or at constant torque (the power follows the speed, so C1-C3 measure the pitch controller's "
             "speed regulation).", ""]
    settings = list(dict.fromkeys(tab.setting))
    # 1. criteria
    lines += ["## 1. \"The proposed controller gives the lowest C1, C2 and C3\" (paper, Section V)", ""]
    summary = []
    for s in settings:
        ct, wins, total = _criteria_table(t, s)
        summary.append(f"{s}: {wins} of {total}")
        lines += [f"### {s}", "", markdown_table(ct), "", f"The adaptive PID is lowest in {wins} of {total} "
                  "(criterion, scenario) pairs. Time at the 8 deg/s rate limit in the normal case: " + ", ".join(
                      f"{c} {t.loc[(s, c, 'normal'), 'time at rate limit (s)']:.0f} s" for c in COLORS) + " of "
                  f"{duration:g} s; onset of a torsional limit cycle (10 s RMS of the torsion rate above 0.01 rad/s): "
                  + ", ".join(f"{k} {'never' if v is None else f'at {v:.0f} s'}" for k, v in onsets[s].items()) + ".", ""]
        flagged = tab[(tab.setting == s) & tab.flagged]
        if len(flagged):
            lines += ["Flagged runs (no criteria): " + "; ".join(
                f"{a} / {b}: {f}" for a, b, f in zip(flagged.controller, flagged.scenario, flagged.flag)) + ".", ""]
    lines += ["In short: the adaptive PID is lowest in " + "; ".join(summary) + ".", ""]
    # 2. fault tolerance
    lines += ["## 2. \"Robust against pitch actuator faults\": C1 in each faulty scenario relative to the normal case", ""]
    for s in settings:
        lines.append(f"- {s}: " + "; ".join(
            f"{c} " + ", ".join(f"{sc} x{t.loc[(s, c, sc), 'C1'] / t.loc[(s, c, 'normal'), 'C1']:.3g}"
                                for sc in SCENARIOS if sc != "normal") for c in COLORS) + ".")
    lines.append("")
    # 3. UUB
    lines += ["## 3. UUB: |Z| converges to |Z| < sqrt(2 c2/c1) (proof of Theorem 1)", ""]
    for s in settings:
        a = tab[(tab.setting == s) & (tab.controller == "Adaptive PID")].set_index("scenario")
        parts = []
        for sc in SCENARIOS:
            r = a.loc[sc]
            ok = r["|Z| ultimate"] <= r["|Z| bound sqrt(2c2/c1)"]
            parts.append(f"{sc}: ultimate |Z| {_fmt(r['|Z| ultimate'])} against the bound {_fmt(r['|Z| bound sqrt(2c2/c1)'])} "
                         f"({'within' if ok else 'OUTSIDE'})")
        lines.append(f"- {s}: " + "; ".join(parts) + ".")
    lines += ["", "Where it holds, the bound is loose by orders of magnitude: c1 = min(sigma0, 2 lD0) is small and "
              "a >= max(2 lam, lam^2) by construction, so it says little about the regulation quality.", ""]
    # 4. xi and a_hat
    end = nussbaum_lobe_end(AdaptivePID().xi0) - AdaptivePID().xi0
    lines += ["## 4. \"All internal signals are UUB\": xi, a_hat and the drift margin", "",
              f"xi only grows (dxi = (lD0 + lD) Z^2 >= 0); the gain changes sign when xi - xi0 passes {_fmt(end)}. "
              "The drift margin is the time from the start until it does (measured, or extrapolated from the "
              "run's mean drift rate).", ""]
    for s in settings:
        a = tab[(tab.setting == s) & (tab.controller == "Adaptive PID")].set_index("scenario")
        lines.append(f"- {s}: " + "; ".join(
            f"{sc}: xi - xi0 {_fmt(a.loc[sc, 'xi - xi0'])}, a_hat max {_fmt(a.loc[sc, 'a_hat max'])}, drift margin "
            f"{_fmt(a.loc[sc, 'drift margin (h)'], 3)} h" for sc in SCENARIOS) + ".")
    lines += ["", "Bounded, then, only for runs shorter than the drift margin: in full load the steady pitch needs "
              "Z != 0, so xi never stops growing under the paper's law.", ""]
    # 5. smoothness
    lines += ["## 5. \"The pitch angle controller signal is continuous and smooth\"", "",
              "Change of beta_ref per 0.01 s control step over 200 s, the scenarios with their fault windows moved "
              "into that horizon (PW 30-70 s, HL 80-120 s, HAC 130-170 s; bias + PW and effectiveness + HL 30-120 s):",
              "", markdown_table(smooth), ""]
    for s in sorted(set(smooth.setting)):
        sm = smooth[smooth.setting == s].set_index(["controller", "noise", "scenario (short)"]).sort_index()
        lines.append(f"- {s}: with noise the adaptive PID's reference moves by up to "
                     f"{_fmt(sm.loc[('Adaptive PID', True, 'normal'), 'max_step_deg'])} deg per step in the normal case "
                     f"(IBC {_fmt(sm.loc[('IBC', True, 'normal'), 'max_step_deg'])}, MFO-PID "
                     f"{_fmt(sm.loc[('MFO-PID', True, 'normal'), 'max_step_deg'])}); without noise "
                     f"{_fmt(sm.loc[('Adaptive PID', False, 'normal'), 'max_step_deg'])} (IBC "
                     f"{_fmt(sm.loc[('IBC', False, 'normal'), 'max_step_deg'])}). The law (19) is continuous in its "
                     "inputs, but its proportional and derivative gains pass the sensor noise straight through.")
    lines.append("")
    # 6. unknown direction
    lines += ["## 6. \"Handles the unknown control direction\" (Nussbaum gain)", "",
              "Cp mirrored about the 18 m/s trim pitch (dTa/dbeta > 0), wind 18 -> 18.5 m/s at 20 s, 200 s, noise on "
              "(a sign change of N is the search here, not a failure):", "", markdown_table(rev), ""]
    def outcome(row):
        err = row["final rotor speed error (rad/s)"]
        if row["flagged"]:
            return f"is flagged (the rotor ends {err:+.3g} rad/s from rated)"
        if abs(err) < 0.01:
            return f"regulates (final speed error {err:+.2g} rad/s)"
        return f"does not regulate (final speed error {err:+.3g} rad/s)"

    for s in sorted(set(rev.setting)):
        g = rev[rev.setting == s]
        fast = g[g.controller.str.startswith("Adaptive PID (fast")].set_index("pitch rate limit (deg/s)")
        dflt = g[g.controller == "Adaptive PID (defaults)"].set_index("pitch rate limit (deg/s)")
        ibc = g[g.controller == "IBC"].set_index("pitch rate limit (deg/s)")
        lines.append(f"- {s}: with the benchmark's 8 deg/s actuator the fast-search design {outcome(fast.loc[8.0])}, "
                     f"the defaults {outcome(dflt.loc[8.0])}; with a 100 deg/s actuator the fast-search design "
                     f"{outcome(fast.loc[100.0])} with N(xi) {_fmt(fast.loc[100.0, 'N(xi) final'])} < 0 (it found the "
                     f"reversed sign), the defaults {outcome(dflt.loc[100.0])}; the IBC {outcome(ibc.loc[8.0])} "
                     f"(8 deg/s) and {outcome(ibc.loc[100.0])} (100 deg/s).")
    lines.append("")
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("studies/results/paper_reproduction"))
    ap.add_argument("--duration", type=float, default=1300.0, help="horizon, s (default 1300)")
    ap.add_argument("--record-every", type=float, default=0.1, help="figure sampling, s (default 0.1)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    wind_id = int(full_load_wind_ids(1, skip=0, duration_s=args.duration)[0])
    print(f"wind realisation {wind_id}; 3 controllers x {len(SCENARIOS)} scenarios in {len(SETTINGS)} settings")
    tabs, onsets = [], {}
    for setting in SETTINGS:
        t1 = time.time()
        results = run_all(setting, args.duration, wind_id, args.record_every)
        tabs.append(table(setting, results))
        onsets[setting] = limit_cycle_onsets(results)
        sub = args.out / slug(setting)
        sub.mkdir(exist_ok=True)
        figures(setting, results, sub)
        print(f"  {setting}: {time.time() - t1:.0f} s")
    tab = pd.concat(tabs, ignore_index=True)
    tab.to_csv(args.out / "table.csv", index=False)
    cols = ["setting", "controller", "scenario", "C1", "C2 (rad/s)", "C3 (W)", "gen speed RMS error (rad/s)",
            "max overspeed (%)", "time at rate limit (s)", "flagged"]
    proof = ["setting", "scenario", "a (observed)", "|Z| bound sqrt(2c2/c1)", "|Z| ultimate", "|e| bound (rad/s)",
             "|e| ultimate (rad/s)", "xi - xi0", "a_hat max", "drift margin (h)"]
    (args.out / "table.md").write_text(
        "# C1-C3 per setting, controller and scenario\n\n"
        f"Full-load turbulent wind (realisation {wind_id}), {args.duration:g} s, noise on. C1 = mean|Pg - P_rated|/P_rated, "
        "C2 = RMS torsion-angle rate, C3 = max|Pg - P_rated| (docs/MODEL.md section 6); a flagged run has none.\n\n"
        + markdown_table(tab[cols]) + "\n\nThe adaptive PID's proof quantities:\n\n"
        + markdown_table(tab[tab.controller == "Adaptive PID"][proof]) + "\n")
    print(markdown_table(tab[cols]))
    print("smoothness and reversed-direction checks")
    constant_power = [s for s in SETTINGS if s.endswith("constant power")]
    smooth = pd.concat([smoothness(s, wind_id) for s in constant_power], ignore_index=True)
    rev = pd.concat([reversed_direction(s) for s in constant_power], ignore_index=True)
    wall = time.time() - t0
    (args.out / "findings.md").write_text(findings(tab, smooth, rev, wall, wind_id, args.duration, onsets))
    print(f"wrote {args.out} in {wall:.0f} s")


if __name__ == "__main__":
    main()
