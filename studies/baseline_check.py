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

from _common import markdown_table  # noqa: E402

FULL_LOAD = (16.0, 18.0, 20.0, 24.0)
RANGE = (6.0, 9.0, 12.0, 14.0, 16.0)
PLANTS = {
    "baseline": (jw.IBC(), jw.TorqueController()),
    "as published": (jw.IBC.paper(), jw.TorqueController.as_published()),
}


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
        print(f"wrote {args.out}/baseline.md, baseline.csv, modes.csv")


if __name__ == "__main__":
    main()
