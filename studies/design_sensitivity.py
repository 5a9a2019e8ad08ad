"""Design-parameter sensitivity of the adaptive PID on the paper's fault set.

    python studies/design_sensitivity.py --out runs/design_sensitivity [--quick]

Runs, from ``studies/design_sensitivity.toml``: (1) a lam x sigma0 sweep with Monte Carlo
replications on common random numbers at every grid point, (2) first-order and total Sobol indices
of C1-C3 and of the divergence with respect to the randomised inputs and design values. Prints the
tables it writes. (Tuning: ``studies/tuning_study.py``.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/design_sensitivity"))
    ap.add_argument("--study", type=Path, default=HERE / "design_sensitivity.toml")
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ap.add_argument("--skip", nargs="*", default=[], choices=["sweep", "sobol"])
    args = ap.parse_args()
    from jaxwind import montecarlo as mc
    from jaxwind import sensitivity as sens

    study = mc.load_study(args.study)
    doc = mc.tomllib.loads(args.study.read_text())
    if args.quick:
        study = dataclasses.replace(study, samples=4, duration_s=60.0, eval_start_s=10.0, chunk_size=20)
        doc["sobol"]["base_samples"] = 8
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
    (args.out / "timings.json").write_text(json.dumps(timings, indent=2))


if __name__ == "__main__":
    main()
