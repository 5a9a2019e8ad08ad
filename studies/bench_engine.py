"""Engine throughput: turbine-steps per second against a NumPy time loop, and peak memory.

    python studies/bench_engine.py                # the table of the README
    python studies/bench_engine.py --quick        # shorter horizons

Each JAX figure is the best of three calls of the same compiled program after the first (compile
time is shown apart: the first call less a run), timed to completion. The case is the credible baseline (the IBC with its speed filter and gain
schedule, the torque controller with its filter and regions) with sensor noise on, every turbine
at its own constant full-load wind (14-24 m/s), no faults. The NumPy baseline
(``jaxwind.reference``: the IBC with the same speed filter but fixed gains, the same torque
controller) steps all turbines together in a Python loop over time, float64. Peak memory is
measured in a fresh process for 4,000 turbines over 1,400 s recording criteria only.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import jaxwind as jw

jw.use_cpu_devices(os.cpu_count() or 1)  # one CPU device per core, before JAX starts

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxwind.reference import simulate_numpy  # noqa: E402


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
    args = ap.parse_args()
    if args.memory_probe:
        memory_probe()
        return
    duration = 20.0 if args.quick else 100.0
    print(f"jaxwind {jw.__version__}, jax {jax.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, devices: {jax.devices()}")
    print(f"baseline IBC and torque controller, noise on, horizon {duration:g} s at dt = 0.01 s; "
          "M = million turbine-steps per second\n")
    rows = []
    for n in (1, 100, 1000, 4000):
        np_steps = 2000 if n <= 100 else (400 if n <= 1000 else 150)
        numpy_rate = time_numpy(n, np_steps)
        row = {"n": n, "numpy": numpy_rate}
        for dtype in ("float32", "float64"):
            rate, compile_s, run_s = time_jax(n, dtype, duration)
            row[dtype] = rate
            row[dtype + "_compile"] = compile_s
        row["sharded"] = time_jax(n, "float32", duration, devices=len(jax.local_devices()))[0]
        rows.append(row)
    nd = len(jax.local_devices())
    print(f"| turbines | JAX float32, 1 device | JAX float64, 1 device | JAX float32, {nd} devices | NumPy loop | "
          f"float32 / NumPy (1 device, {nd} devices) | compile f32 / f64 (s) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['n']:,} | {r['float32'] / 1e6:.2f} | {r['float64'] / 1e6:.2f} | {r['sharded'] / 1e6:.2f} | "
              f"{r['numpy'] / 1e6:.3f} | {r['float32'] / r['numpy']:.1f}x, {r['sharded'] / r['numpy']:.1f}x | "
              f"{r['float32_compile']:.1f} / {r['float64_compile']:.1f} |")
    if not args.no_memory:
        out = subprocess.run([sys.executable, __file__, "--memory-probe"], capture_output=True, text=True, check=True)
        mem = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"\n4,000 turbines x 1,400 s (140,000 steps), float32, criteria only: peak RSS "
              f"{mem['peak_rss_mb']:.0f} MB, wall {mem['wall_s']:.0f} s "
              f"({4000 * 140000 / mem['wall_s'] / 1e6:.1f} M turbine-steps/s, compile included)")


if __name__ == "__main__":
    main()
