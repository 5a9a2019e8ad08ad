"""Design-parameter sensitivity and tuning of the adaptive PID on the paper's fault set.

    python studies/design_sensitivity.py --out runs/design_sensitivity [--quick]

Runs, from ``studies/design_sensitivity.toml``: (1) a lam x sigma0 sweep with Monte Carlo
replications on common random numbers at every grid point, (2) first-order and total Sobol indices
of C1-C3 with respect to the randomised inputs and design values, (3) gradient-based tuning of lam,
sigma0, sigma1 with an evaluation on held-out samples against the defaults, a random search of the
same number of simulations, the MFO-PID and the IBC; and (4) the peak memory of one checkpointed
tuning gradient for 256 turbines over 600 s, in a fresh process. Prints the tables it writes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def memory_probe(duration_s: float, n: int):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxwind as jw
    from jaxwind.controllers import AdaptivePID
    from jaxwind.simulation import prepare, traced_criteria

    base = AdaptivePID()
    wind = jw.turbulent_wind(np.linspace(14, 22, n), turbulence="B")
    faults = jw.paper_faults("dynamic-change")
    prep = prepare(base, wind, faults=faults, config=jw.SimConfig(duration_s=duration_s, checkpoint=True))

    def loss(x):
        c = dataclasses.replace(base, lam=jnp.exp(x[0]), sigma0=jnp.exp(x[1]), sigma1=jnp.exp(x[2]))
        m = traced_criteria(c, prep)
        return jnp.mean(m["C1"]) + jnp.mean(m["C2"])

    g = jax.jit(jax.grad(loss))
    x = jnp.log(jnp.array([base.lam, base.sigma0, base.sigma1]))
    t0 = time.perf_counter()
    out = g(x).block_until_ready()
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    g(x).block_until_ready()
    second = time.perf_counter() - t0
    print(json.dumps({"peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "first_s": first, "second_s": second, "grad": [float(v) for v in out]}))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/design_sensitivity"))
    ap.add_argument("--study", type=Path, default=HERE / "design_sensitivity.toml")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--memory-probe", nargs=2, type=float, metavar=("DURATION_S", "N"), help=argparse.SUPPRESS)
    ap.add_argument("--skip", nargs="*", default=[], choices=["sweep", "sobol", "tune", "memory"])
    args = ap.parse_args()
    if args.memory_probe:
        memory_probe(args.memory_probe[0], int(args.memory_probe[1]))
        return
    from jaxwind import montecarlo as mc
    from jaxwind import sensitivity as sens
    from jaxwind.tuning import parse_tune, tune

    study = mc.load_study(args.study)
    doc = mc.tomllib.loads(args.study.read_text())
    if args.quick:
        study = dataclasses.replace(study, samples=4, duration_s=60.0, eval_start_s=10.0, chunk_size=20)
        doc["sobol"]["base_samples"] = 8
        doc["tune"].update(iterations=3, train_samples=8, holdout_samples=16)
    args.out.mkdir(parents=True, exist_ok=True)
    timings = {}
    if "sweep" not in args.skip:
        t0 = time.perf_counter()
        spec, axes = sens.parse_sweep(doc, study)
        sens.run_sweep(study, spec, axes, args.out / "sweep")
        timings["sweep_s"] = time.perf_counter() - t0
        import pandas as pd

        print(pd.read_csv(args.out / "sweep" / "sweep_summary.csv").to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if "sobol" not in args.skip:
        t0 = time.perf_counter()
        table = sens.run_sobol(study, None, int(doc["sobol"]["base_samples"]), args.out / "sobol")
        timings["sobol_s"] = time.perf_counter() - t0
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    if "tune" not in args.skip:
        t0 = time.perf_counter()
        res = tune(study, parse_tune(doc), args.out / "tune")
        timings["tune_s"] = time.perf_counter() - t0
        print(res["evaluation"].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if "memory" not in args.skip:
        dur, n = (60.0, 32) if args.quick else (600.0, 256)
        out = subprocess.run([sys.executable, __file__, "--memory-probe", str(dur), str(n)],
                             capture_output=True, text=True, check=True)
        mem = json.loads(out.stdout.strip().splitlines()[-1])
        timings["memory"] = mem
        print(f"one checkpointed tuning gradient, {n} turbines x {dur:g} s: peak RSS {mem['peak_rss_mb']:.0f} MB, "
              f"{mem['first_s']:.0f} s with compilation, {mem['second_s']:.0f} s after")
    (args.out / "timings.json").write_text(json.dumps(timings, indent=2))


if __name__ == "__main__":
    main()
