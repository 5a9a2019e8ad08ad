"""Engine throughput: turbine-steps per second against a NumPy time loop and a fused Numba kernel, and peak memory.

    python studies/bench_engine.py                # the table of the README (a few minutes; the wall time goes into run.json)
    python studies/bench_engine.py --quick        # shorter horizons

Stores ``bench.csv`` (one row per batch size) and ``run.json`` (machine, versions, load average,
the memory probe) in ``--results`` (default ``studies/results/bench_engine``; ``--results none``
stores nothing); ``readme_section`` writes the README's "Speed" figures from them.

Each JAX figure is the best of three calls of the same compiled program after the first (compile
time is shown apart: the first call less a run), timed to completion. The case is the credible baseline (the IBC with its speed filter and gain
schedule, the torque controller with its filter and regions) with sensor noise on, every turbine
at its own constant full-load wind (14-24 m/s), no faults. The NumPy baseline
(``jaxwind.reference``: the IBC with the same speed filter but fixed gains, the same torque
controller) steps all turbines together in a Python loop over time, float64. The Numba baseline
(``jaxwind.reference.simulate_numba``, needs ``pip install numba``) is the same model and case as
the NumPy one written as one fused kernel (turbines outside, over ``numba.prange`` threads on every
core, time steps inside, the state in scalar locals), float64, over the JAX horizon: the best of
three calls after a warm-up call that compiles it (or loads it from Numba's on-disk cache); its
rate in one thread (``parallel=False``) is measured too (one turbine always runs in one thread),
and its ratio to JAX takes the faster of the two. Peak memory is measured in a fresh process
for 4,000 turbines over 1,400 s recording criteria only.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import platform
import resource
import subprocess
import sys
import time

import numpy as np

jw = jax = simulate_numpy = simulate_numba = None  # set by _setup(): importing this script has no side effects


def _setup():
    """One CPU device per core (before JAX starts) and 64-bit JAX, as the benchmark runs."""
    global jw, jax, simulate_numpy, simulate_numba
    import jaxwind

    jaxwind.use_cpu_devices(os.cpu_count() or 1)
    import jax as jax_module

    jax_module.config.update("jax_enable_x64", True)
    from jaxwind.reference import simulate_numba as sim_nb
    from jaxwind.reference import simulate_numpy as sim_np

    jw, jax, simulate_numpy, simulate_numba = jaxwind, jax_module, sim_np, sim_nb


def winds(n):
    return np.linspace(14.0, 24.0, n)


def time_jax(n, dtype, duration, devices=1):
    cfg = jw.SimConfig(duration_s=duration, dtype=dtype)
    wind = jw.ConstantWind(winds(n))
    devices = devices if n % devices == 0 else 1
    t0 = time.perf_counter()
    jw.simulate(jw.IBC(), wind, config=cfg, devices=devices)
    first = time.perf_counter() - t0
    runs = []
    for _ in range(3):  # the best of three: the machine's other load only ever slows a run down
        t0 = time.perf_counter()
        r = jw.simulate(jw.IBC(), wind, config=cfg, devices=devices)
        runs.append(time.perf_counter() - t0)
        assert not r.metrics["flagged"].any()
    run = min(runs)
    return n * cfg.n_steps / run, first - run, run


def time_numpy(n, n_steps):
    trim = jw.trim_rated(jw.default_params(), winds(n))
    x0 = np.array(trim.state)
    t0 = time.perf_counter()
    simulate_numpy(x0, winds(n), n_steps, pitch_filter_hz=1.0, torque_filter_hz=1.0, regions=True)
    return n * n_steps / (time.perf_counter() - t0)


def numba_warmup():
    """The first call of each Numba kernel (compiles it, or loads it from the on-disk cache): seconds."""
    x0 = np.array(jw.trim_rated(jw.default_params(), winds(2)).state)
    out = {}
    for parallel in (True, False):
        t0 = time.perf_counter()
        simulate_numba(x0, winds(2), 10, pitch_filter_hz=1.0, torque_filter_hz=1.0, regions=True, parallel=parallel)
        out["parallel" if parallel else "serial"] = time.perf_counter() - t0
    return out


def time_numba(n, n_steps, parallel=True):
    """The fused Numba kernel of the NumPy baseline's model and case: the best of three (after a warm-up call)."""
    x0 = np.array(jw.trim_rated(jw.default_params(), winds(n)).state)
    run = lambda: simulate_numba(x0, winds(n), n_steps, pitch_filter_hz=1.0, torque_filter_hz=1.0,  # noqa: E731
                                 regions=True, parallel=parallel)
    run()
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        run()
        runs.append(time.perf_counter() - t0)
    return n * n_steps / min(runs)


def memory_probe():
    cfg = jw.SimConfig(duration_s=1400.0, dtype="float32")
    t0 = time.perf_counter()
    r = jw.simulate(jw.IBC(), jw.ConstantWind(winds(4000)), config=cfg, devices=1)
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"peak_rss_mb": peak_mb, "wall_s": wall, "flagged": int(r.metrics["flagged"].sum())}))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter horizons")
    ap.add_argument("--memory-probe", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-memory", action="store_true", help="skip the 4,000 x 1,400 s memory run")
    ap.add_argument("--results", default=str(Path(__file__).resolve().parent / "results" / "bench_engine"),
                    help="folder of bench.csv and run.json ('none': store nothing)")
    args = ap.parse_args()
    _setup()
    t_start = time.perf_counter()
    load0 = os.getloadavg()[0]
    if args.memory_probe:
        memory_probe()
        return
    duration = 20.0 if args.quick else 100.0
    print(f"jaxwind {jw.__version__}, jax {jax.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, devices: {jax.devices()}")
    print(f"baseline IBC and torque controller, noise on, horizon {duration:g} s at dt = 0.01 s; "
          "M = million turbine-steps per second\n")
    try:
        import numba
    except ImportError:
        sys.exit("studies/bench_engine.py times the fused Numba kernel too: pip install numba "
                 "(or pip install -e '.[bench]')")
    threads = numba.get_num_threads()
    warm = numba_warmup()
    print(f"numba {numba.__version__}, {threads} threads ({numba.threading_layer()}); first calls (compile or "
          f"cache load): {warm['parallel']:.1f} s parallel, {warm['serial']:.1f} s serial\n")
    rows = []
    for n in (1, 100, 1000, 4000):
        np_steps = 2000 if n <= 100 else (400 if n <= 1000 else 150)
        numpy_rate = time_numpy(n, np_steps)
        nb_steps = int(round(duration / 0.01))  # the JAX horizon
        row = {"n": n, "numpy": numpy_rate, "numba": time_numba(n, nb_steps),
               "numba_serial": time_numba(n, nb_steps, parallel=False), "numba_threads": threads}
        for dtype in ("float32", "float64"):
            rate, compile_s, run_s = time_jax(n, dtype, duration)
            row[dtype] = rate
            row[dtype + "_compile"] = compile_s
        row["sharded"] = time_jax(n, "float32", duration, devices=len(jax.local_devices()))[0]
        rows.append(row)
    nd = len(jax.local_devices())
    for line in _table(_frame(rows), nd):
        print(line)
    mem = None
    if not args.no_memory:
        out = subprocess.run([sys.executable, __file__, "--memory-probe"], capture_output=True, text=True, check=True)
        mem = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"\n4,000 turbines x 1,400 s (140,000 steps), float32, criteria only: peak RSS "
              f"{mem['peak_rss_mb']:.0f} MB, wall {mem['wall_s']:.0f} s "
              f"({4000 * 140000 / mem['wall_s'] / 1e6:.1f} M turbine-steps/s, compile included)")
    if args.results != "none" and not args.quick:
        import pandas as pd

        res = Path(args.results)
        res.mkdir(parents=True, exist_ok=True)
        _frame(rows).to_csv(res / "bench.csv", index=False)
        (res / "run.json").write_text(json.dumps({
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "jax": jax.__version__, "jaxwind": jw.__version__, "devices": nd, "horizon_s": duration,
            "numba": numba.__version__, "numba_threads": threads, "numba_first_call_s": warm,
            "load_average_before": load0, "load_average_after": os.getloadavg()[0],
            "wall_s": time.perf_counter() - t_start, "memory": mem,
            "source": "python studies/bench_engine.py"}, indent=2))
        print(f"stored {res / 'bench.csv'} and run.json")


def _frame(rows):
    """The measured rows as bench.csv's table (``sharded`` stored as ``float32_sharded``)."""
    import pandas as pd

    return pd.DataFrame(rows).rename(columns={"sharded": "float32_sharded"})


def _table(t, nd):
    """The Markdown table of bench.csv's rows (the Numba columns where the file has them)."""
    if "n" in t.columns:
        t = t.set_index("n")
    numba = "numba" in t.columns
    head = f"| turbines | JAX float32, 1 device | JAX float64, 1 device | JAX float32, {nd} devices | NumPy loop | "
    if numba:
        th = int(t.numba_threads.iloc[0]) if "numba_threads" in t.columns else "all"
        head += f"Numba kernel, {th} threads (1 thread) | "
    head += f"float32 / NumPy (1 device, {nd} devices) | "
    if numba:
        head += f"float32 / Numba, the faster (1 device, {nd} devices) | "
    lines = [head + "compile f32 / f64 (s) |", "|---:" * (7 + 2 * numba) + "|"]
    for n, r in t.iterrows():
        line = (f"| {n:,} | {r.float32 / 1e6:.2f} | {r.float64 / 1e6:.2f} | {r.float32_sharded / 1e6:.2f} | "
                f"{r.numpy / 1e6:.3f} | ")
        if numba:
            line += f"{r.numba / 1e6:.2f} ({r.numba_serial / 1e6:.2f}) | "
        line += f"{r.float32 / r.numpy:.1f}x, {r.float32_sharded / r.numpy:.1f}x | "
        if numba:
            nb = max(r.numba, r.numba_serial)
            line += f"{r.float32 / nb:.1f}x, {r.float32_sharded / nb:.1f}x | "
        lines.append(line + f"{r.float32_compile:.1f} / {r.float64_compile:.1f} |")
    return lines


def readme_section(results_dir: Path) -> str:
    """The README's measured "Speed" figures, from ``bench.csv`` and ``run.json`` only."""
    import pandas as pd

    results_dir = Path(results_dir)
    t = pd.read_csv(results_dir / "bench.csv").set_index("n")
    meta = json.loads((results_dir / "run.json").read_text())
    nd = meta["devices"]
    how = [f"jax {meta['jax']}"] + ([f"numba {meta['numba']}"] if meta.get("numba") else [])
    if meta.get("load_average_before") is not None:
        how.append(f"load average {meta['load_average_before']:.1f} before and {meta['load_average_after']:.1f} after")
    if meta.get("wall_s") is not None:
        how.append(f"{meta['wall_s'] / 60:.0f} min in all")
    lines = [f"Measured on {meta['machine']} ({meta['source']}; {', '.join(how)}); million turbine-steps/s over "
             f"{meta['horizon_s']:g} s, the best of three calls of the compiled program (compile time apart):", ""]
    if "numba" in t.columns:
        lines[0] = lines[0][:-1] + ("; the Numba kernel is the NumPy loop's model and case (fixed gains, no noise) "
                                    "fused, float64, over all cores (in one thread in brackets), and the ratio "
                                    "to Numba takes the faster of the two:")
    lines += _table(t, nd)
    r1k = t.loc[1000]
    mem = meta.get("memory")
    met = lambda ok: "met" if ok else "not met"  # noqa: E731
    text = ("The targets: at least 10 M turbine-steps/s at 1,000 turbines in float32 on one device with the torque "
            f"controller in the loop: {met(r1k.float32 >= 1e7)} ({r1k.float32 / 1e6:.1f}); at least 30 M on {nd} devices "
            f"(issue 24): {met(r1k.float32_sharded >= 3e7)} ({r1k.float32_sharded / 1e6:.1f}); at least 10x the NumPy loop "
            f"at the same size: {met(r1k.float32 / r1k.numpy >= 10)} on one device ({r1k.float32 / r1k.numpy:.1f}x), "
            f"{met(r1k.float32_sharded / r1k.numpy >= 10)} with {nd} devices ({r1k.float32_sharded / r1k.numpy:.1f}x)")
    if "numba" in t.columns:
        nb = max(r1k.numba, r1k.numba_serial)
        text += (f"; at least 3x the fused Numba kernel (the faster of its threaded and one-thread runs) at the "
                 f"same size: {met(r1k.float32 / nb >= 3)} on one device ({r1k.float32 / nb:.1f}x), "
                 f"{met(r1k.float32_sharded / nb >= 3)} with {nd} devices ({r1k.float32_sharded / nb:.1f}x)")
    if mem:
        text += (f"; under 2 GB for 4,000 turbines x 1,400 s: {met(mem['peak_rss_mb'] < 2048)} (peak RSS "
                 f"{mem['peak_rss_mb']:.0f} MB, float32, criteria only, wall {mem['wall_s']:.0f} s: "
                 f"{4000 * 140000 / mem['wall_s'] / 1e6:.1f} M turbine-steps/s, compile included)")
    text += (f". One turbine alone costs about {1e6 / t.loc[1].float32:.0f} us per step: the step is many small kernels, "
             "so it pays to batch.")
    return "\n".join(lines + ["", text])


if __name__ == "__main__":
    main()
