"""Scaling out a Monte Carlo study: one device against all local devices, one process against a
two-worker local Dask cluster, on the same study.

    python studies/bench_scale.py            # 2,000 turbines x 200 s (the table of the README; a few minutes)
    python studies/bench_scale.py --quick    # 512 turbines x 50 s

Stores ``bench.csv`` (one row per configuration) and ``run.json`` (machine, load average, the row
checks) in ``--results`` (default ``studies/results/bench_scale``; not with ``--quick``);
``readme_section`` writes the README's table of "Scaling out" from them.

Each configuration runs in its own process (the CPU device count must be set before JAX starts), as
``jaxwind mc`` runs a study, into fresh folders: once "cold" (compilation and, for Dask, starting
the cluster included), then ``--repeat`` times "warm" (the compiled programs reused); the best warm
run gives the throughput, as the least disturbed by other work on the machine. The load average is
printed with the table. The study: IBC, float32, sensor noise on, turbulent wind (17-23 m/s,
intensity 0.05), a random actuator fault per turbine, criteria only (loads off), chunks of 250.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STUDY = """
[study]
name = "bench-scale"
samples = {samples}
chunk_size = {chunk}
duration_s = {duration}
eval_start_s = {eval_start}
seed = 7
dtype = "float32"

[[controllers]]
kind = "ibc"

[inputs]
wind_speed = {{dist = "uniform", low = 17, high = 23}}
ti = 0.05                  # turbulent, yet every turbine starts above rated wind
fault_kind = {{dist = "choice", values = ["none", "PW", "HL", "HAC"]}}
fault_onset_s = {{dist = "uniform", low = {onset_lo}, high = {onset_hi}}}
fault_duration_s = {fault_duration}

[loads]
enabled = false
"""


def study_size(quick: bool):
    return (512, 50.0) if quick else (2000, 200.0)


def study_text(quick: bool) -> str:
    samples, duration = study_size(quick)
    return STUDY.format(samples=samples, chunk=128 if quick else 250, duration=duration,
                        eval_start=0.1 * duration, onset_lo=0.2 * duration, onset_hi=0.6 * duration,
                        fault_duration=0.2 * duration)


def run_config(config: str, study_file: str, out: str, repeat: int) -> dict:
    """One configuration, in this (fresh) process: the study cold, then ``repeat`` times warm."""
    import jaxwind as jw

    jw.use_cpu_devices(os.cpu_count() if config == "all-devices" else 1)  # before JAX starts
    import jax

    jax.config.update("jax_enable_x64", True)  # as `jaxwind mc` runs
    from jaxwind import study as st

    study = st.load_study(study_file)
    client = cluster = None
    kw = {}
    t0 = time.perf_counter()
    if config == "dask-2":
        from distributed import Client, LocalCluster

        # what `--dask-local 2` starts, kept for both runs so that the warm run finds warm workers
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               scheduler_kwargs={"dashboard_address": ":0"})
        client = Client(cluster)
        kw = dict(dask=client, compilation_cache=os.path.join(out, "jax_cache"))
    walls = []
    for run in ["cold"] + [f"warm{k}" for k in range(repeat)]:
        t = time.perf_counter()
        path = st.run_study(study, os.path.join(out, run), progress=False, **kw)
        walls.append(time.perf_counter() - (t0 if run == "cold" else t))
    if client is not None:
        client.close()
        cluster.close()
    n_steps = round(study.duration_s / 0.01)
    return {"config": config, "devices": len(jax.local_devices()), "cold_s": walls[0], "warm_s": min(walls[1:]),
            "warm_all_s": walls[1:], "turbine_steps": study.samples * n_steps, "results": str(path)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="512 turbines x 50 s")
    ap.add_argument("--repeat", type=int, default=3, help="warm runs per configuration; the best counts (default 3)")
    ap.add_argument("--results", default=str(Path(__file__).resolve().parent / "results" / "bench_scale"),
                    help="folder of bench.csv and run.json ('none': store nothing)")
    ap.add_argument("--config", help=argparse.SUPPRESS)
    ap.add_argument("--study-file", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.config:
        print(json.dumps(run_config(args.config, args.study_file, args.out, max(args.repeat, 1))))
        return

    import pandas as pd

    import jaxwind as jw

    text = study_text(args.quick)
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        study_file = os.path.join(tmp, "study.toml")
        with open(study_file, "w") as f:
            f.write(text)
        rows = {}
        load0 = os.getloadavg()
        for config in ("one-device", "all-devices", "dask-2"):
            out = os.path.join(tmp, config)
            proc = subprocess.run([sys.executable, os.path.abspath(__file__), "--config", config,
                                   "--study-file", study_file, "--out", out, "--repeat", str(args.repeat)],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                sys.exit(f"{config} failed:\n{proc.stderr[-4000:]}")
            rows[config] = json.loads(proc.stdout.strip().splitlines()[-1])
        load1 = os.getloadavg()
        base = pd.read_parquet(rows["one-device"]["results"])
        same_dask = base.equals(pd.read_parquet(rows["dask-2"]["results"]))
        sharded = pd.read_parquet(rows["all-devices"]["results"])
        num = [c for c in base.columns if base[c].dtype.kind == "f"]
        rel = ((sharded[num] - base[num]).abs() / base[num].abs().clip(lower=1e-30)).max().max()

    st = rows["one-device"]
    print(f"jaxwind {jw.__version__}, {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"load average {load0[0]:.1f} before, {load1[0]:.1f} after")
    samples, duration = study_size(args.quick)
    print(f"study: {samples:,} turbines x {duration:g} s, IBC, float32, turbulent wind, random faults, "
          f"loads off; M = million turbine-steps per second (best warm run)\n")
    names = {"one-device": "one process, 1 device",
             "all-devices": f"one process, {rows['all-devices']['devices']} devices (sharded)",
             "dask-2": "local Dask cluster, 2 workers x 1 device"}
    print(f"| configuration | cold run (s) | warm runs (s) | M turbine-steps/s (best) | speed-up (best) |")
    print("|---|---:|---:|---:|---:|")
    for config, r in rows.items():
        rate = r["turbine_steps"] / r["warm_s"]
        warm = ", ".join(f"{w:.1f}" for w in r["warm_all_s"])
        print(f"| {names[config]} | {r['cold_s']:.1f} | {warm} | {rate / 1e6:.2f} | {st['warm_s'] / r['warm_s']:.2f}x |")
    print(f"\nrows: Dask identical to one process: {same_dask}; sharded vs one device: "
          f"max relative difference {rel:.1e}")
    if args.results != "none" and not args.quick:
        res = Path(args.results)
        res.mkdir(parents=True, exist_ok=True)
        pd.DataFrame([{"config": c, "name": names[c], "devices": r["devices"], "cold_s": r["cold_s"],
                       "warm_s": ";".join(f"{w:.3f}" for w in r["warm_all_s"]), "best_warm_s": r["warm_s"],
                       "turbine_steps": r["turbine_steps"]} for c, r in rows.items()]).to_csv(res / "bench.csv", index=False)
        (res / "run.json").write_text(json.dumps({
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores", "jaxwind": jw.__version__,
            "samples": samples, "duration_s": duration, "load_average_before": load0[0], "load_average_after": load1[0],
            "dask_rows_identical": bool(same_dask), "sharded_max_relative_difference": float(rel),
            "source": "python studies/bench_scale.py"}, indent=2))
        print(f"stored {res / 'bench.csv'} and run.json")


def readme_section(results_dir: Path) -> str:
    """The README's measured table of "Scaling out", from ``bench.csv`` and ``run.json`` only."""
    import pandas as pd

    results_dir = Path(results_dir)
    t = pd.read_csv(results_dir / "bench.csv")
    meta = json.loads((results_dir / "run.json").read_text())
    base = float(t.loc[t.config == "one-device", "best_warm_s"].iloc[0])
    load = (f"; load average {meta['load_average_before']:.1f} before, {meta['load_average_after']:.1f} after the run"
            if meta.get("load_average_before") is not None else "")
    lines = [f"On {meta['machine']} ({meta['source']}; {meta['samples']:,} turbines x {meta['duration_s']:g} s{load}):", "",
             "| configuration | cold run (s) | warm runs (s) | M turbine-steps/s (best) | speed-up (best) |",
             "|---|---:|---:|---:|---:|"]
    for r in t.itertuples():
        warm = ", ".join(f"{float(w):.1f}" for w in str(r.warm_s).split(";"))
        lines.append(f"| {r.name} | {r.cold_s:.1f} | {warm} | {r.turbine_steps / r.best_warm_s / 1e6:.2f} | "
                     f"{base / r.best_warm_s:.2f}x |")
    lines += ["", f"Rows: the Dask run {'identical to' if meta['dask_rows_identical'] else 'DIFFERENT from'} the "
              f"one-process run; sharded against one device, max relative difference "
              f"{meta['sharded_max_relative_difference']:.2g}."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
