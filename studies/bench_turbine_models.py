"""The cost per turbine-step of the NREL 5-MW model's structural freedoms and rotational sampling.

    python studies/bench_turbine_models.py            # 256 turbines, 120 s, float32, 5 interleaved rounds

Each model runs the same case: ROSCO's NREL-5MW DISCON (pitch and torque), IEC class B turbulence at
winds of 6-22 m/s, sensor noise on, criteria only. The models:

- ``nrel5mw-rigid``: the rigid rotor and one rotor-effective wind (8 plant states);
- ``edge``: with the blades' collective edge mode coupled with the drivetrain (10 states);
- ``sampling``: with rotational sampling (each blade's wind with shear and the tower's influence; 9 states);
- ``nrel5mw``: both (the registered default, 11 states).

Each round calls every model's compiled program once, in turn (after one call that compiles it), so
the machine's load falls on all alike; the table gives each model's median rate over the rounds and
its paired ratio to ``nrel5mw-rigid`` (median and range of the per-round ratios). Stores
``bench.csv`` and ``run.json`` (load averages) in ``studies/results/bench_turbine_models``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "bench_turbine_models"
DISCON = HERE.parent / "tests" / "data" / "rosco" / "NREL-5MW" / "DISCON.IN"


def models():
    from jaxwind.nrel5mw import nrel5mw_params

    return {"nrel5mw-rigid": nrel5mw_params(edge_mode=False, rotational_sampling=False),
            "edge": nrel5mw_params(edge_mode=True, rotational_sampling=False),
            "sampling": nrel5mw_params(edge_mode=False, rotational_sampling=True),
            "nrel5mw": nrel5mw_params()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--turbines", type=int, default=256)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    import jax
    import jaxwind as jw
    from jaxwind.rosco import ROSCOPitch, ROSCOTorque
    from jaxwind.simulation import plan_run, run_planned

    n = args.turbines
    winds = np.linspace(6.0, 22.0, n)
    cfg = jw.SimConfig(duration_s=args.duration, dtype="float32", eval_start_s=10.0)
    plans = {}
    for name, params in models().items():
        plan = plan_run(ROSCOPitch.from_discon(DISCON), jw.turbulent_wind(winds, turbulence="B"),
                        torque=ROSCOTorque.from_discon(DISCON), params=params, config=cfg, key=1)
        t0 = time.perf_counter()
        jax.block_until_ready(run_planned(plan).metrics["C1"])
        plans[name] = (plan, time.perf_counter() - t0)
    rates = {k: [] for k in plans}
    load = [os.getloadavg()[0]]
    for _ in range(args.rounds):
        for name, (plan, _) in plans.items():
            t0 = time.perf_counter()
            res = run_planned(plan)
            np.asarray(res.metrics["C1"])
            rates[name].append(n * cfg.n_steps / (time.perf_counter() - t0))
        load.append(os.getloadavg()[0])
    base = np.array(rates["nrel5mw-rigid"])
    rows = []
    for name in plans:
        r = np.array(rates[name])
        ratio = base / r  # cost per turbine-step relative to the rigid model
        rows.append({"model": name, "turbine_steps_per_s": float(np.median(r)),
                     "cost_ratio_median": float(np.median(ratio)), "cost_ratio_min": float(ratio.min()),
                     "cost_ratio_max": float(ratio.max()), "first_call_s": plans[name][1]})
    import pandas as pd

    df = pd.DataFrame(rows)
    print(f"{n} turbines, {args.duration:g} s, float32, {args.rounds} rounds, load {min(load):.1f}-{max(load):.1f}")
    print(df.to_string(index=False, float_format=lambda x: f"{x:,.3g}"))
    if args.results != "none":
        out = Path(args.results)
        out.mkdir(parents=True, exist_ok=True)
        df.to_csv(out / "bench.csv", index=False)
        (out / "run.json").write_text(json.dumps({"turbines": n, "duration_s": args.duration, "rounds": args.rounds,
                                                  "load_average_1min": load, "cpu_count": os.cpu_count(),
                                                  "jax": jax.__version__}, indent=1))


def readme_section(results_dir: Path) -> str:
    """The cost table of ``docs/concepts/nrel5mw-model.md``, from ``bench.csv`` and ``run.json``."""
    import pandas as pd

    df = pd.read_csv(Path(results_dir) / "bench.csv")
    run = json.loads((Path(results_dir) / "run.json").read_text())
    load = run["load_average_1min"]
    lines = [f"`python studies/bench_turbine_models.py`: {run['turbines']} turbines, {run['duration_s']:g} s, float32, "
             f"{run['rounds']} interleaved rounds on {run['cpu_count']} cores (jax {run['jax']}), 1-minute load average "
             f"{min(load):.1f}-{max(load):.1f} (other work ran beside it: the ratios are paired per round, the rates "
             "are not the machine's idle ones).", "",
             "| model | turbine-steps/s (median) | cost per turbine-step / nrel5mw-rigid: median (range over rounds) |",
             "|---|---:|---|"]
    for r in df.itertuples():
        lines.append(f"| {r.model} | {r.turbine_steps_per_s:,.0f} | {r.cost_ratio_median:.2f} "
                     f"({r.cost_ratio_min:.2f}-{r.cost_ratio_max:.2f}) |")
    row = df.set_index("model").loc["nrel5mw"]
    full = row["cost_ratio_median"]
    lines += ["", f"The registered `nrel5mw` (edge mode and rotational sampling) costs {full:.2f}x the rigid, "
              f"rotor-averaged model per turbine-step in the median round (the rounds range over "
              f"{row['cost_ratio_min']:.2f}-{row['cost_ratio_max']:.2f}x): the target of at most 1.5x is "
              f"{'met by the median' if full <= 1.5 else 'not met'}"
              f"{'' if row['cost_ratio_max'] <= 1.5 else ', not by every round'}. The benchmark turbine's step "
              "is unchanged (none of these parts is in it)."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
