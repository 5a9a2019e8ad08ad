"""Design-value sensitivity of the adaptive PID on the credible baseline, with the IBC as a cross-check.

    python studies/design_sensitivity.py --out runs/design_sensitivity   # resumable; about 20 min on 2 cores
    python studies/design_sensitivity.py --out runs/ds --quick           # a smoke run (small sizes)

From ``studies/design_sensitivity.toml`` (the adaptive PID in its variant ``antiwindup+xi-deadzone``,
the paper's fault set randomised (which dynamic change, a bias and an effectiveness loss, in fixed
windows), mean wind 13-25 m/s, IEC A/B/C rotor-effective turbulence, 300 s, criteria from 60 s):

1. three 2-D maps of the adaptive PID's design values, ``lam x sigma0``, ``lam x lD0`` and
   ``sigma1 x xi0``, each grid point on the same sampled turbines (common random numbers): mean and
   95th percentile of C1-C3, the divergence rate and the empirical/theoretical UUB ratio, the
   default marked;
2. Sobol indices (first order and total, 95 % bootstrap intervals) of C1-C3, the over-speed and the
   two DELs with respect to every randomised input and design value, for the adaptive PID and, as a
   cross-check, for the IBC's gains; a convergence figure of each against the base sample size.

Everything runs through the study chunk runner, sharded over one JAX CPU device per core. Writes the
figures and tables into ``--results`` (default ``studies/results/design_sensitivity``) with
``summary.md``: the maps' tables, the indices, the widest bootstrap half-width reached and the wall
times.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pandas as pd

from _common import markdown_table

HERE = Path(__file__).resolve().parent
#: the maps: (x axis, y axis), each (name, low, high, points) log-spaced, or (name, values); xi0 takes
#: even multiples of pi, where N(xi0) = xi0**2 > 0 (the law's sign at the start)
MAPS = (
    (("lam", 0.1, 3.0, 6), ("sigma0", 0.01, 100.0, 5)),
    (("lam", 0.1, 3.0, 6), ("lD0", 1e-3, 1e-1, 5)),
    (("sigma1", 1e-7, 1e-3, 5), ("xi0", tuple(k * math.pi for k in (10, 20, 30, 60, 120)))),
)


def _axes(spec):
    if len(spec) == 2:
        return spec[0], tuple(float(v) for v in spec[1])
    name, lo, hi, n = spec
    return name, tuple(float(v) for v in np.geomspace(lo, hi, n))


def _quick(spec):
    return (spec[0], spec[1][:2]) if len(spec) == 2 else (spec[0], spec[1], spec[2], 2)


def run_maps(study, out: Path, results: Path, quick: bool):
    from jaxwind import sensitivity as sens
    from jaxwind.study import SweepSpec

    tables, timings = {}, {}
    for (x, y) in MAPS:
        if quick:
            x, y = _quick(x), _quick(y)
        key = f"{x[0]}_x_{y[0]}"
        t0 = time.perf_counter()
        s = dataclasses.replace(study, sweep=SweepSpec("adaptive-pid", (_axes(x), _axes(y))))
        res = sens.run_sweep(s, out / key)
        timings[key] = time.perf_counter() - t0
        summ = sens.summarize_sweep(res, [x[0], y[0]])
        tables[key] = summ
        summ.to_csv(results / f"map_{key}.csv", index=False)
        shutil.copy(out / key / "sweep.png", results / f"map_{key}.png")
        print(f"{key}: {len(res)} runs in {timings[key]:.0f} s")
    return tables, timings


def run_indices(study, out: Path, results: Path, quick: bool):
    from jaxwind import sensitivity as sens

    runs, timings = {}, {}
    for label in ("adaptive-pid", "ibc"):
        sob = dataclasses.replace(study.sobol, controller=label, base_samples=8 if quick else study.sobol.base_samples)
        t0 = time.perf_counter()
        run = sens.run_sobol(dataclasses.replace(study, sobol=sob), out / f"sobol_{label}")
        timings[f"sobol_{label}"] = time.perf_counter() - t0
        runs[label] = run
        for name in ("sobol.csv", "sobol.png", "sobol_convergence.png", "sobol_convergence.csv", "sobol_warnings.txt"):
            shutil.copy(out / f"sobol_{label}" / name, results / f"{label}_{name}")
        print(f"Sobol {label}: {len(run.samples)} runs in {timings[f'sobol_{label}']:.0f} s; "
              f"widest half-width {widest(run.table):.3f}")
    return runs, timings


def widest(table: pd.DataFrame, outputs=None) -> float:
    t = table[~table.input.astype(str).str.contains(":")]
    if outputs is not None:
        t = t[t.output.isin(outputs)]
    return float(np.nanmax(np.concatenate([t.S1_half.to_numpy(), t.ST_half.to_numpy()])))


def summary(study, maps, runs, timings, results: Path):
    spec = study.controllers[0]
    lines = ["# Design-value sensitivity of the adaptive PID (credible baseline)", "",
             f"`python studies/design_sensitivity.py` (`studies/design_sensitivity.toml`): {sum(timings.values()):.0f} s "
             "on the 2-core machine, every stage through the chunk runner sharded over 2 CPU devices "
             f"({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())}).", "",
             f"Controller `{spec.label}` ({json.dumps({k: v for k, v in spec.values.items()})}); {study.duration_s:g} s "
             f"runs, criteria from {study.eval_start_s:g} s, the paper's fault set randomised in fixed windows, mean wind "
             "13-25 m/s. Sobol indices: first order by Janon et al. (2014), total by Jansen (1999), 95 % "
             "percentile-bootstrap intervals over base samples; each base sample's A- and B-side runs share a "
             "turbulence seed, so that an index measures its input and not a change of seed.", ""]
    for key, t in maps.items():
        lines += [f"## Map {key.replace('_x_', ' x ')} ({study.samples} samples per grid point)", "",
                  markdown_table(t, ".3g"), ""]
    for label, run in runs.items():
        t = run.table
        crit = [o for o in t.output.unique() if o != "diverged"]
        lines += [f"## Sobol indices, {label} (N = {int(t.base_samples.iloc[0])}, {len(run.samples)} runs, "
                  f"{int(t.flagged_runs.iloc[0])} flagged)", "",
                  f"Widest 95 % bootstrap half-width over the figures: {widest(t, crit):.3f} "
                  f"(over all outputs, the divergence included: {widest(t):.3f}).", "",
                  markdown_table(t[["output", "input", "S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"]], ".3f"), ""]
        if run.warnings:
            lines += ["Warnings:", ""] + [f"- {w}" for w in run.warnings] + [""]
    (results / "summary.md").write_text("\n".join(lines))
    (results / "timings.json").write_text(json.dumps(timings, indent=2))
    print("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/design_sensitivity"), help="run folders (resumable)")
    ap.add_argument("--results", type=Path, default=HERE / "results" / "design_sensitivity",
                    help="where the tables and figures go")
    ap.add_argument("--study", type=Path, default=HERE / "design_sensitivity.toml")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["maps", "sobol"])
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="JAX CPU devices to shard each chunk over (default: one per core)")
    args = ap.parse_args()
    if args.devices > 1:
        import jaxwind

        jaxwind.use_cpu_devices(args.devices)
    from jaxwind import study as st

    study = st.load_study(args.study)
    if args.quick:
        study = dataclasses.replace(study, samples=4, duration_s=60.0, eval_start_s=10.0, chunk_size=32)
    args.results.mkdir(parents=True, exist_ok=True)
    maps, runs, timings = {}, {}, {}
    if "maps" not in args.skip:
        maps, t = run_maps(study, args.out, args.results, args.quick)
        timings.update(t)
    if "sobol" not in args.skip:
        runs, t = run_indices(study, args.out, args.results, args.quick)
        timings.update(t)
    summary(study, maps, runs, timings, args.results)


if __name__ == "__main__":
    main()
