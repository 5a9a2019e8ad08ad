"""IEC DLC 1.2 of the baseline IBC and the adaptive PID's variant, with intervals over seeds.

    python studies/dlc12.py --out runs/dlc12     # = jaxwind dlc studies/dlc12.toml --out runs/dlc12, then
                                                 #   the stored results in studies/results/dlc12/

Runs ``studies/dlc12.toml`` through ``jaxwind.study.dlc.run_dlc`` (resumable in ``--out``) and stores
``dlc_bins.csv``, ``dlc_lifetime.csv``, ``dlc_paired.csv``, ``dlc.json``, ``dlc.png`` and the per-run
table ``runs.parquet`` (one row per controller, bin and seed) in ``--results``, plus ``run.json``
(wall time) and ``friction.json``: the annual energy the benchmark's generator friction costs
(``friction_aep``: the steady power curves with and without it).
``readme_section`` writes the README's DLC paragraph from these files only.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import pandas as pd

from _common import fmt, markdown_table, write_runs

HERE = Path(__file__).resolve().parent
FILES = ("dlc_bins.csv", "dlc_lifetime.csv", "dlc_paired.csv", "dlc.json", "dlc.png")
RUN_COLUMNS = ("controller", "sample", "dlc_bin", "dlc_seed", "wind_seed", "wind_speed", "turbulence", "mean_power",
               "gen_speed_mean", "C1", "C2", "C3", "max_overspeed", "pitch_travel_deg", "gen_speed_rms_error",
               "del_shaft_torque", "del_tower_base_moment", "flagged", "flag_code")


def friction_aep(study) -> dict:
    """What the benchmark's generator friction ``Bg*wg**2`` (docs/MODEL.md) costs in annual energy: the
    steady power curve ``eta_g*Tg*wg`` at the closed-loop trim of every bin centre
    (``jaxwind.operating_point``, the default torque controller), with the benchmark's ``Bg`` and with
    ``Bg = 0``, each weighted by the DLC's bin probabilities (``loads.annual_energy_kwh``)."""
    import numpy as np

    import jaxwind as jw
    from jaxwind.loads import annual_energy_kwh
    from jaxwind.parameters import default_params, replace_params
    from jaxwind.study.dlc import bin_weights

    v = np.asarray(study.dlc.wind_speeds, float)
    w = bin_weights(study.dlc)
    out = {"wind_speed": v.tolist(), "weight": w.tolist()}
    base = default_params()
    for name, p in (("benchmark", base), ("no_gen_friction", replace_params(base, {"drivetrain.gen_friction": 0.0}))):
        t = jw.operating_point(p, v)
        power = p.generator.efficiency * np.asarray(t.gen_torque_ref) * np.asarray(t.state.gen_speed)
        out[name] = {"gen_friction_N_m_s_per_rad": float(p.drivetrain.gen_friction),
                     "gen_speed_rad_s": np.asarray(t.state.gen_speed).tolist(), "power_w": power.tolist(),
                     "aep_mwh": annual_energy_kwh(power, w, study.dlc.availability) / 1e3}
    bg, wg = float(base.drivetrain.gen_friction), float(base.generator.rated_gen_speed)
    out["friction_at_rated_w"] = bg * wg ** 2
    out["aep_loss_share"] = 1.0 - out["benchmark"]["aep_mwh"] / out["no_gen_friction"]["aep_mwh"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/dlc12"), help="run folder (resumable)")
    ap.add_argument("--study", type=Path, default=HERE / "dlc12.toml")
    ap.add_argument("--results", type=Path, default=HERE / "results" / "dlc12")
    args = ap.parse_args(argv)
    from jaxwind import study as st
    from jaxwind.study.dlc import run_dlc

    study = st.load_study(args.study)
    done_before = (args.out / "dlc_run" / "results.parquet").exists()
    t0 = time.perf_counter()
    res = run_dlc(study, args.out)
    wall = time.perf_counter() - t0
    stored = args.results / "run.json"
    if done_before and stored.exists():  # nothing was simulated: keep the wall time of the run that was
        wall = json.loads(stored.read_text())["wall_s"]
    args.results.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        if (args.out / name).exists():
            shutil.copy(args.out / name, args.results / name)
    write_runs(res.runs, args.results / "runs.parquet", RUN_COLUMNS)
    (args.results / "friction.json").write_text(json.dumps(friction_aep(study), indent=2))
    (args.results / "run.json").write_text(json.dumps({"wall_s": wall, "command": "python studies/dlc12.py"}, indent=2))
    print(f"stored {args.results}: {len(res.runs)} runs in {wall:.0f} s")


def _rated(fric, name):
    """The first bin centre at rated power on a steady power curve of ``friction.json``."""
    p = fric[name]["power_w"]
    return next(v for v, x in zip(fric["wind_speed"], p) if x >= 0.999 * max(p))


def _iv(row, fig, scale=1.0, digits=3):
    return (f"{fmt(row[fig] * scale, digits)} ({fmt(row[f'{fig}_low'] * scale, digits)} to "
            f"{fmt(row[f'{fig}_high'] * scale, digits)})")


def readme_section(results_dir: Path) -> str:
    """The README's DLC paragraph, from the stored files of ``results_dir`` only."""
    results_dir = Path(results_dir)
    life = pd.read_csv(results_dir / "dlc_lifetime.csv").set_index("controller")
    bins = pd.read_csv(results_dir / "dlc_bins.csv")
    paired = pd.read_csv(results_dir / "dlc_paired.csv")
    meta = json.loads((results_dir / "dlc.json").read_text())
    fric = json.loads((results_dir / "friction.json").read_text())
    wall = json.loads((results_dir / "run.json").read_text())["wall_s"]
    runs = pd.read_parquet(results_dir / "runs.parquet")
    spec = meta["dlc"]
    counts = meta["seeds_per_bin"]
    labels = list(life.index)
    ref, other = labels[0], labels[1]
    ibc, ada = life.loc[ref], life.loc[other]
    pr = paired[paired.controller == other].set_index("figure")
    flagged = int(runs.flagged.sum())
    m_tower = meta["woehler"]["del_tower_base_moment"]
    b = bins.pivot(index="wind_speed", columns="controller", values="del_tower_base_moment") / 1e6
    tw = {c: (b[c] ** m_tower * bins[bins.controller == c].set_index("wind_speed").weight) for c in labels}
    share = {c: tw[c] / tw[c].sum() for c in labels}
    top = share[ref].sort_values(ascending=False)
    top2 = top.index[:2]

    def rel(fig, d=0):
        r = pr.loc[fig]
        return (f"{100 * r.relative:+.{d}f} % ({100 * r.relative_low:+.{d}f} to {100 * r.relative_high:+.{d}f} %)")

    full = bins[bins.wind_speed >= 14]
    c2 = full.pivot(index="wind_speed", columns="controller", values="C2_mean")
    lines = [
        f"Measured with `python studies/dlc12.py` ({wall:.0f} s on the shared 2-core machine; the same as `jaxwind dlc "
        f"studies/dlc12.toml`; {len(spec['wind_speeds'])} bins from {spec['wind_speeds'][0]:g} to "
        f"{spec['wind_speeds'][-1]:g} m/s, {min(counts)} seeds per bin and more where the damage sits ("
        + ", ".join(f"{n} at {' and '.join(f'{v:g}' for v, k in zip(spec['wind_speeds'], counts) if k == n)} m/s"
                    for n in sorted(set(counts) - {min(counts)}))
        + f"; {sum(counts)} per controller), {len(labels)} controllers, "
        f"{meta['duration_s']:g} s each (criteria from {meta['eval_start_s']:g} s), class {spec['turbulence']} turbulence, the Rayleigh wind of class {spec['turbine_class']}; "
        f"results and the per-run table in `studies/results/dlc12/`; intervals: 95 % bootstrap over seeds, "
        f"{int(ibc.bootstrap)} replicates, each bin's seeds resampled and the bins summed with their weights; "
        f"the differences paired on the same seeds). {'No run was flagged.' if flagged == 0 else f'{flagged} runs were flagged.'}",
        "",
        markdown_table(pd.DataFrame({
            "controller": labels,
            "AEP (GWh)": [_iv(life.loc[c], "aep_mwh", 1e-3, 4) for c in labels],
            "lifetime shaft DEL, 1 Hz (MN m)": [_iv(life.loc[c], "del_shaft_torque_life_1hz", 1e-6) for c in labels],
            "lifetime tower DEL, 1 Hz (MN m)": [_iv(life.loc[c], "del_tower_base_moment_life_1hz", 1e-6) for c in labels],
            "tower DEL at 1e7 cycles (MN m)": [_iv(life.loc[c], "del_tower_base_moment_life_1e7", 1e-6) for c in labels],
        })),
        "",
        f"Paired, `{other}` against `{ref}`: the lifetime tower-base DEL {rel('del_tower_base_moment_life_1hz')}, the "
        f"shaft DEL {rel('del_shaft_torque_life_1hz', 1)}, the annual energy {pr.loc['aep_mwh', 'difference']:+.1f} MWh "
        f"({pr.loc['aep_mwh', 'difference_low']:+.1f} to {pr.loc['aep_mwh', 'difference_high']:+.1f} MWh, "
        f"{100 * pr.loc['aep_mwh', 'relative']:+.3f} %). "
        f"{100 * (share[ref][top2].sum()):.0f} % of the IBC's tower damage comes from the "
        f"{' and '.join(f'{v:g}' for v in sorted(top2))} m/s bins ({', '.join(f'{b.loc[v, ref]:.1f}' for v in sorted(top2))} "
        f"MN m against {', '.join(f'{b.loc[v, other]:.1f}' for v in sorted(top2))} MN m for `{other}`"
        + (", whose derivative action damps the tower near rated" if all(b.loc[v, other] < b.loc[v, ref] for v in top2)
           else "") + f"). The C2 of `{other}` at 14-24 m/s is "
        f"{fmt(c2[other].min(), 2)} to {fmt(c2[other].max(), 2)} rad/s against {fmt(c2[ref].min(), 2)} to "
        f"{fmt(c2[ref].max(), 2)} rad/s ({c2[other].div(c2[ref]).min():.1f}-{c2[other].div(c2[ref]).max():.1f} times)"
        + (": the rotor-acceleration noise on its pitch through the derivative term." if (c2[other] > c2[ref]).all()
           else "."),
    ]
    bm, nf = fric["benchmark"], fric["no_gen_friction"]
    lines += ["", f"Why the annual energy is low ({fmt(ibc.aep_mwh / 1e3, 4)} GWh, the bins covering "
              f"{100 * ibc.weight_covered:.0f} % of the year): the benchmark's generator friction `Bg*wg**2` "
              f"(Bg = {bm['gen_friction_N_m_s_per_rad']:g} N m s/rad) dissipates {fric['friction_at_rated_w'] / 1e6:.2f} MW "
              f"at rated speed. In full load the torque law still delivers rated power (the pitch sheds the "
              f"surplus); below rated the friction takes its share of a small aerodynamic power and holds the rotor "
              f"below its optimal speed. On the steady power curve (the trims of the bin centres, same bin "
              f"weights) it costs {100 * fric['aep_loss_share']:.1f} % of the annual energy: "
              f"{fmt(bm['aep_mwh'] / 1e3, 4)} GWh with it, {fmt(nf['aep_mwh'] / 1e3, 4)} GWh with `Bg = 0`, and rated "
              f"power is reached at {_rated(fric, 'no_gen_friction'):g} m/s instead of "
              f"{_rated(fric, 'benchmark'):g} m/s among the bins. A turbine of this rating without it would "
              f"therefore produce about {100 * (nf['aep_mwh'] / bm['aep_mwh'] - 1):.0f} % more; "
              "the option `--friction-compensation` (region 1: `Kopt*w**2 - (Bg + eta_dt*Br/Ng**2)*w`) is not part of "
              "this DLC."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
