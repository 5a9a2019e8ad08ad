"""Is the baseline turbine healthy? The credible-baseline check of the IBC over the operating range.

    python studies/baseline_check.py                 # prints the tables of the README
    python studies/baseline_check.py --out DIR       # and writes baseline.md, baseline.csv, modes.csv

The IBC with the package defaults (1 Hz speed filter and gain schedule; the torque controller with
its 1 Hz filter, region 1 ``Kopt*w**2`` and constant power), IEC 61400-1 class B rotor-effective
turbulence, sensor noise on, 600 s (criteria from 60 s), float32, 12 seeds per wind at 16, 18, 20
and 24 m/s and 24 seeds at 6, 9, 12, 14 and 16 m/s; every figure beside the same runs of the paper's
plant (``IBC.paper()`` with ``TorqueController.as_published()``, which cannot start below rated).
Then the closed-loop modes of both at 13-25 m/s (``jaxwind.modes``).

Targets (the credible-baseline issue): mean C2 below 2e-4 rad/s, the pitch at its rate limit less
than 1 % of the time, power standard deviation below 10 kW at 18-24 m/s, RMS generator-speed error
below 1 rad/s at 18 m/s and above, no flagged run at 6-16 m/s, a positive tower-mode damping of
the scheduled IBC at 13 and 14 m/s.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

import jaxwind as jw  # noqa: E402
from jaxwind.modes import mode_of, modes  # noqa: E402

from _common import fmt, markdown_table, write_runs  # noqa: E402

FULL_LOAD = (16.0, 18.0, 20.0, 24.0)
RANGE = (6.0, 9.0, 12.0, 14.0, 16.0)
PLANTS = {
    "baseline": (jw.IBC(), jw.TorqueController()),
    "as published": (jw.IBC.paper(), jw.TorqueController.as_published()),
}
#: the per-run table (runs.parquet): one row per plant, table, wind and seed
RUN_COLUMNS = ("plant", "table", "wind_speed", "seed", "C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed",
               "gen_power_std", "mean_power", "pitch_travel_deg", "time_at_rate_limit_s", "eval_time_s",
               "rate_limit_share", "region_switches", "flagged", "flag_code")
RUNS: list = []


def batch(controller, torque, winds, seeds, duration, key):
    v = np.repeat(np.asarray(winds, float), seeds)
    wind = jw.turbulent_wind(v, turbulence="B", rotor_average=True)
    cfg = jw.SimConfig(duration_s=duration, eval_start_s=60.0, dtype="float32")
    t0 = time.perf_counter()
    try:
        r = jw.simulate(controller, wind, torque=torque, config=cfg, key=key)
    except ValueError as exc:  # the paper's plant has no trim below rated
        return None, str(exc).split(";")[0], time.perf_counter() - t0
    m = r.metrics_frame()
    m["wind_speed"] = v
    m["rate_limit_share"] = m.time_at_rate_limit_s / m.eval_time_s
    return m, None, time.perf_counter() - t0


def full_load_table(duration, seeds, key):
    rows = []
    for plant, (ctrl, torque) in PLANTS.items():
        m, err, wall = batch(ctrl, torque, FULL_LOAD, seeds, duration, key)
        RUNS.append(m.assign(plant=plant, table="full load", seed=np.tile(np.arange(seeds), len(FULL_LOAD))))
        g = m.groupby("wind_speed")
        for w, d in g:
            rows.append({"plant": plant, "wind (m/s)": w, "mean C2 (rad/s)": d.C2.mean(),
                         "rate-limit share (%)": 100 * d.rate_limit_share.mean(),
                         "power std (kW)": d.gen_power_std.mean() / 1e3,
                         "RMS gen-speed error (rad/s)": d.gen_speed_rms_error.mean(),
                         "mean C1": d.C1.mean(), "flagged": int(d.flagged.sum()), "runs": len(d)})
        print(f"  full load, {plant}: {wall:.0f} s")
    return pd.DataFrame(rows)


def range_table(duration, seeds, key):
    rows = []
    for plant, (ctrl, torque) in PLANTS.items():
        for w in RANGE:
            m, err, wall = batch(ctrl, torque, [w], seeds, duration, key)
            if m is None:
                rows.append({"plant": plant, "wind (m/s)": w, "flagged": "cannot start", "runs": seeds,
                             "flag causes": err, "region switches (mean, max)": "", "mean power (MW)": np.nan})
                continue
            RUNS.append(m.assign(plant=plant, table="operating range", seed=np.arange(seeds)))
            causes = m[m.flagged].flag_code.value_counts().to_dict()
            rows.append({"plant": plant, "wind (m/s)": w, "flagged": int(m.flagged.sum()), "runs": len(m),
                         "flag causes": ", ".join(f"{jw.metrics.FLAG_REASONS[int(c)].split(' (')[0]}: {n}"
                                                  for c, n in causes.items()) or "-",
                         "region switches (mean, max)": f"{m.region_switches.mean():.1f}, {m.region_switches.max():.0f}",
                         "mean power (MW)": m.mean_power.mean() / 1e6})
        print(f"  operating range, {plant}")
    return pd.DataFrame(rows)


def modes_table():
    winds = np.arange(13.0, 25.5, 1.0)
    out = []
    tables = {}
    for plant, (ctrl, torque) in PLANTS.items():
        t = modes(ctrl, winds, torque=torque)
        t.insert(0, "plant", plant)
        tables[plant] = t
    fixed = modes(jw.IBC(gain_schedule=False), [13.0, 14.0])
    fixed.insert(0, "plant", "baseline, fixed gains")
    tables["baseline, fixed gains"] = fixed
    for plant, t in tables.items():
        for w in sorted(set(t.wind_speed)):
            out.append({"plant": plant, "wind (m/s)": w,
                        "torsion damping": mode_of(t, "torsion", w).iloc[0].damping_ratio,
                        "tower damping": mode_of(t, "tower", w).iloc[0].damping_ratio,
                        "least-damped mode": t[t.wind_speed == w].sort_values("damping_ratio").iloc[0].label})
    return pd.DataFrame(out), pd.concat(tables.values(), ignore_index=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None, help="folder for baseline.md, baseline.csv, modes.csv")
    ap.add_argument("--duration", type=float, default=600.0, help="horizon, s (default 600)")
    ap.add_argument("--seeds", type=int, default=12, help="seeds per wind in full load (default 12; twice as "
                                                         "many over the operating range)")
    ap.add_argument("--key", type=int, default=2024, help="seed of the winds and noise")
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"jaxwind {jw.__version__}, jax {jax.__version__}: IBC, class B rotor-effective turbulence, noise on, "
          f"{args.duration:g} s, float32")
    full = full_load_table(args.duration, args.seeds, args.key)
    rng = range_table(args.duration, 2 * args.seeds, args.key)
    mt, all_modes = modes_table()
    wall = time.perf_counter() - t0
    text = ["## Full load (12 seeds per wind)", "", markdown_table(full, ".3g"), "",
            "## Operating range (24 seeds per wind)", "", markdown_table(rng, ".3g"), "",
            "## Closed-loop modes (jaxwind modes)", "", markdown_table(mt, ".4f"), "",
            f"wall time {wall:.0f} s"]
    print("\n".join(text))
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "baseline.md").write_text("\n".join(text) + "\n")
        pd.concat([full.assign(table="full load"), rng.assign(table="operating range")]).to_csv(
            args.out / "baseline.csv", index=False)
        all_modes.to_csv(args.out / "modes.csv", index=False)
        write_runs(pd.concat(RUNS, ignore_index=True), args.out / "runs.parquet", RUN_COLUMNS)
        import json

        (args.out / "run.json").write_text(json.dumps({"wall_s": wall, "duration_s": args.duration,
                                                       "seeds": args.seeds, "key": args.key}, indent=2))
        print(f"wrote {args.out}/baseline.md, baseline.csv, modes.csv")


def readme_section(results_dir: Path) -> str:
    """The README's section "The baseline turbine", from ``baseline.csv``, ``modes.csv``,
    ``runs.parquet`` and ``run.json`` of ``results_dir`` only."""
    import json

    results_dir = Path(results_dir)
    tab = pd.read_csv(results_dir / "baseline.csv")
    modes_t = pd.read_csv(results_dir / "modes.csv")
    runs = pd.read_parquet(results_dir / "runs.parquet")
    meta = json.loads((results_dir / "run.json").read_text())
    full = tab[tab.table == "full load"].copy()
    rng = tab[tab.table == "operating range"].copy()
    fb = full[full.plant == "baseline"]
    fp = full[full.plant == "as published"]
    hi = fb[fb["wind (m/s)"] >= 18]
    rb = runs[(runs.plant == "baseline")]
    low = rb[(rb.table == "operating range")]
    rp = runs[(runs.plant == "as published") & (runs.table == "operating range")]

    def damp(plant, mode, winds=None):
        t = modes_t[(modes_t.plant == plant) & modes_t.label.astype(str).str.startswith(mode)]
        if winds is not None:
            t = t[t.wind_speed.isin(winds)]
        return t.groupby("wind_speed").damping_ratio.min()

    tb, tp = damp("baseline", "tower"), damp("as published", "tower")
    qb, qp = damp("baseline", "torsion"), damp("as published", "torsion")
    tfix = damp("baseline, fixed gains", "tower")
    targets = [
        ("mean C2 below 2e-4 rad/s in full load", fb["mean C2 (rad/s)"].max() < 2e-4,
         f"at most {fmt(fb['mean C2 (rad/s)'].max(), 2)}"),
        ("pitch at its rate limit under 1 % of the time", fb["rate-limit share (%)"].max() < 1,
         f"at most {fb['rate-limit share (%)'].max():.2g} %"),
        ("power standard deviation under 10 kW at 18-24 m/s", hi["power std (kW)"].max() < 10,
         f"at most {hi['power std (kW)'].max():.2g} kW"),
        ("RMS generator-speed error under 1 rad/s at 18 m/s and above", hi["RMS gen-speed error (rad/s)"].max() < 1,
         f"at most {hi['RMS gen-speed error (rad/s)'].max():.2g} rad/s"),
        ("no flagged run at 6-16 m/s", int(low.flagged.sum()) == 0, f"{int(low.flagged.sum())} of {len(low)} flagged"),
        ("the tower mode damped at 13 and 14 m/s", bool((tb.loc[[13.0, 14.0]] > 0).all()),
         f"damping ratio {tb.loc[13.0]:.3f} and {tb.loc[14.0]:.3f}"),
    ]
    stall = rp[rp.flagged.astype(bool)]
    lines = [
        "## The baseline turbine",
        "",
        "Every study runs the *credible baseline* unless it says otherwise: the IBC with a 1 Hz low-pass on the "
        "speed it reads and its gains scheduled with the pitch sensitivity (docs/MODEL.md 4.1), and the torque "
        "controller with its 1 Hz filter, region 1 (`Kopt*w**2`) and constant power in full load. The paper "
        "simulates a plant that is not (`--as-published`: the fixed-gain IBC and the constant-power law on the raw "
        "100 Hz speed sensor, no region 1). `python studies/baseline_check.py --out studies/results/baseline_check` "
        f"({meta['wall_s']:.0f} s on the shared 2-core machine) compares the two: class B rotor-effective "
        f"turbulence, noise on, {meta['duration_s']:g} s (criteria from 60 s), float32, {meta['seeds']} seeds per "
        f"wind in full load and {2 * meta['seeds']} over the operating range ({len(runs)} runs, per-run table "
        "`runs.parquet`), then the closed-loop modes (`jaxwind modes`).",
        "",
        markdown_table(full[["plant", "wind (m/s)", "mean C2 (rad/s)", "rate-limit share (%)", "power std (kW)",
                             "RMS gen-speed error (rad/s)", "mean C1", "flagged"]], ".3g"),
        "",
        ("The baseline meets every target of the credible-baseline issue: " if all(ok for _, ok, _ in targets) else
         f"The baseline meets {sum(ok for _, ok, _ in targets)} of the {len(targets)} targets of the credible-baseline "
         "issue: ") + "; ".join(
            f"{name} ({'met' if ok else 'NOT met'}: {what})" for name, ok, what in targets) + ". "
        f"The paper's plant puts the pitch at its rate limit {fp['rate-limit share (%)'].min():.2g}-"
        f"{fp['rate-limit share (%)'].max():.2g} % of the time with C2 up to {fmt(fp['mean C2 (rad/s)'].max(), 2)} "
        "rad/s near rated (the raw speed's noise through the fixed gains), and cannot run below rated: "
        f"{len(stall)} of its {len(rp)} runs at {', '.join(f'{v:g}' for v in sorted(rp.wind_speed.unique()))} m/s "
        f"stalled ({', '.join(f'{int(n)} at {v:g}' for v, n in stall.groupby('wind_speed').size().items())} m/s).",
        "",
        f"Modes at 13-25 m/s: the baseline's torsion damping ratio {qb.min():.4f}-{qb.max():.4f} and tower "
        f"{tb.min():.4f}-{tb.max():.4f}; the paper's plant has " + (" and ".join(x for x in (
            f"a negatively damped tower mode at {', '.join(f'{v:g}' for v in tp[tp < 0].index)} m/s" if (tp < 0).any() else "",
            f"a negatively damped torsion mode at {', '.join(f'{v:g}' for v in qp[qp < 0].index)} m/s" if (qp < 0).any() else "") if x)
            or "no negatively damped mode")
        + ". " + (f"Without the gain schedule the baseline's tower mode is negatively damped at "
                  f"{', '.join(f'{v:g}' for v in tfix[tfix < 0].index)} m/s (down to {tfix.min():.4f}): the schedule "
                  "is what keeps it damped near rated. " if (tfix < 0).any() else
                  f"Without the gain schedule the tower damping at 13-14 m/s is {tfix.min():.4f} or more. ")
        + "Tables: "
        "[studies/results/baseline_check/baseline.md](studies/results/baseline_check/baseline.md).",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
