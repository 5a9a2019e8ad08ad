"""Start-up and run time of ``jaxwind simulate``: one turbine x 1,400 s, the command end to end.

    python studies/bench_cli.py                      # ibc and adaptive-pid: 1 cold run, then 3 warm
    python studies/bench_cli.py --warm 5 --controllers adaptive-pid --results none   # print only

Each run is a fresh process, ``jaxwind simulate --controller C --wind-speed 18 --turbulence A
--faults dynamic-change --duration 1400 --out TMP`` (the command's defaults otherwise: float64, every
control step recorded), timed from its start to its exit. The first run of a controller starts
with an empty compilation-cache folder of its own (``JAXWIND_COMPILATION_CACHE``), the later ones
from that folder: the warm runs are what a user who runs the command again sees. The command's
``metrics.json`` gives the time of ``jaxwind.simulate`` inside it (set-up, trim, wind, compilation
or loading from the cache, the scan, the results), so that the import and the writing of the files
are what remains; ``python -c "import jaxwind"`` is timed alone too (the fastest of 3).

Stores ``runs.csv`` (one row per run) and ``run.json`` (machine, load, commit) in ``--results``
(default ``studies/results/bench_cli``); ``readme_section`` writes the README's figures from them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO = ("--wind-speed", "18", "--turbulence", "A", "--faults", "dynamic-change", "--duration", "1400")
TARGET_S = 5.0  # issue 24: one turbine x 1,400 s, start-up included, from a warm cache


def _command() -> list:
    """The ``jaxwind`` console script next to this Python, else ``python -m jaxwind.cli``."""
    exe = Path(sys.executable).with_name("jaxwind")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "jaxwind.cli"]


def time_run(controller: str, cache: Path, out: Path, extra=()) -> dict:
    """One ``jaxwind simulate`` process: its wall time and the simulate time it reports."""
    env = {**os.environ, "JAXWIND_COMPILATION_CACHE": str(cache)}
    cmd = [*_command(), "simulate", "--controller", controller, *SCENARIO, *extra, "--out", str(out)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    m = json.loads((out / "metrics.json").read_text())
    return {"wall_s": wall, "simulate_s": float(m["wall_time_s"]), "C1": float(m["C1"]),
            "flagged": bool(m.get("flagged", False))}


def import_seconds(repeats: int = 3) -> float:
    """The fastest of ``repeats`` fresh ``python -c "import jaxwind"``."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import jaxwind"], check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main():
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controllers", nargs="*", default=["ibc", "adaptive-pid"])
    ap.add_argument("--warm", type=int, default=3, help="warm runs per controller after the cold one (default 3)")
    ap.add_argument("--results", default=str(HERE / "results" / "bench_cli"), help="folder, or 'none'")
    args = ap.parse_args()
    if args.warm < 1:
        ap.error("--warm must be at least 1")
    load0 = os.getloadavg()
    rows = []
    work = Path(tempfile.mkdtemp(prefix="jaxwind_bench_cli_"))
    try:
        imp = import_seconds()
        for ctrl in args.controllers:
            cache = work / f"cache_{ctrl}"
            for i in range(1 + args.warm):
                r = time_run(ctrl, cache, work / f"out_{ctrl}_{i}")
                rows.append({"controller": ctrl, "run": i, "cache": "empty" if i == 0 else "warm", **r})
                print(f"{ctrl:14s} run {i} ({rows[-1]['cache']:5s}): {r['wall_s']:6.2f} s end to end, "
                      f"jaxwind.simulate {r['simulate_s']:5.2f} s", flush=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    table = pd.DataFrame(rows)
    meta = {"machine": f"{platform.machine()}, {os.cpu_count()} cores", "python": platform.python_version(),
            "jax": __import__("jax").__version__, "commit": _commit(), "import_s": imp,
            "scenario": " ".join(SCENARIO), "load_average_before": list(load0), "load_average_after": list(os.getloadavg())}
    if args.results != "none":
        dest = Path(args.results)
        dest.mkdir(parents=True, exist_ok=True)
        table.to_csv(dest / "runs.csv", index=False)
        (dest / "run.json").write_text(json.dumps(meta, indent=2) + "\n")
        print(readme_section(dest))
    else:
        print(table.to_string(index=False))


def readme_section(results_dir: Path) -> str:
    """The README's figures of the command's start-up, from ``runs.csv`` and ``run.json``."""
    import pandas as pd

    results_dir = Path(results_dir)
    t = pd.read_csv(results_dir / "runs.csv")
    m = json.loads((results_dir / "run.json").read_text())
    lines = [f"`python studies/bench_cli.py` times `jaxwind simulate --controller C {m['scenario']}` (one turbine, "
             f"float64, every control step recorded: 140,000 rows) as a user runs it, each run a fresh process from its "
             f"start to its exit, on {m['machine']} (jax {m['jax']}, commit {m['commit']}, load average "
             f"{m['load_average_before'][0]:.1f} before and {m['load_average_after'][0]:.1f} after). The first run "
             "has an empty compilation cache; the warm runs load every program of the run from it. "
             f"`import jaxwind` alone takes {m['import_s']:.1f} s.", "",
             "| controller | empty cache (s) | warm runs (s) | of which `jaxwind.simulate`, best warm run (s) | "
             f"target: at most {TARGET_S:g} s warm |", "|---|---:|---|---:|---|"]
    for ctrl, d in t.groupby("controller", sort=False):
        cold = d[d.cache == "empty"]
        warm = d[d.cache == "warm"]
        best = warm.loc[warm.wall_s.idxmin()]
        met = "met" if best.wall_s <= TARGET_S else "not met"
        lines.append(f"| {ctrl} | {float(cold.wall_s.iloc[0]):.1f} | "
                     f"{', '.join(f'{v:.1f}' for v in warm.wall_s)} | {best.simulate_s:.1f} | {met} ({best.wall_s:.1f}) |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
