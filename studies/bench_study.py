"""Study throughput: the stages of study chunks in the configuration of ``studies/mc_10k.toml``.

    python studies/bench_study.py                       # 500 turbines x 200 s chunks, every controller
    python studies/bench_study.py --turbines 1000 --duration 1400 --chunks 2
    python studies/bench_study.py --results none        # print only
    python studies/bench_study.py --mode before --tag before --cache-dir C   # the runner as it was, cold
    python studies/bench_study.py --mode after --tag after --cache-dir C     # now, from that cache
    python studies/bench_study.py --duration 10 --controllers ibc --ablate full:1 full:500 all-off:500
    python studies/bench_study.py --turbines 1000 --duration 1400 --chunks 4 --devices 2 --mode after --tag after \
        --cache-dir C --pipeline 6 --pipeline-rounds 3    # then the chunks back to back through the runner

``--mode before`` runs the controllers one after the other with the reuse of trims and winds off
(the runner before issue 24), ``after`` (the default) chunk by chunk as the runner now does.
``--ablate VARIANT:TURBINES ...`` times only the scan of one chunk per case (``ABLATIONS``: noise,
loads, turbulence or faults off) and stores ``ablation.csv``.

Each chunk runs the runner's own code (``jaxwind.study.runner.simulate_rows``, ``add_dels``,
``write_chunk``) with timers around its stages: input building (rows -> controller, wind and
faults; validation and binding), the trims, the wind synthesis, compilation, the scan, the DELs
and the writing of the chunk file. The compiled programs are the engine's own (``_run``, or
``_init`` and ``_segment`` for a run in segments), lowered and compiled explicitly so that
compilation and the scan are timed apart; a controller's second chunk reuses its compiled
program as the runner's does. Compilation is timed cold in this process (a fresh persistent
cache folder) and again from that persistent cache in a second process. XLA's cost analysis of
each controller's compiled program gives flops and bytes accessed per turbine-step.

The chunks are those of ``mc_10k.toml`` (turbulent rotor-effective wind of classes A-C at 4-25
m/s, the fault set and the IBC's bias/effectiveness faults randomised, sensor noise, loads at
10 Hz, float32) with the fault windows and the evaluation start scaled to the chunk's horizon
(``duration / 1400``), so that the faults act inside it. Stores ``stages_<tag>.csv`` (one row per
chunk and controller: wall and CPU seconds per stage), ``cost_<tag>.csv`` and ``run_<tag>.json``
(machine, load average, cores) in ``--results`` (default ``studies/results/bench_study``);
``readme_section`` writes the README's figures. On a shared machine the CPU seconds of the process
are the steadier figure; the wall times carry the other jobs' load.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
from pathlib import Path
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = Path(__file__).resolve().parent
STAGES = ("inputs", "trims", "wind", "compile", "scan", "dels", "write")
FULL_HORIZON_S = 1400.0  # mc_10k.toml's duration_s: the fault windows are scaled from it
TIME_COLUMNS = ("fault_onset_s", "fault_duration_s", "bias_onset_s", "bias_duration_s", "effectiveness_onset_s",
                "effectiveness_duration_s")


class Stopwatch:
    """Wall time per stage (s), summed over the calls of the current chunk; nested calls of the same
    stage count once (the outermost)."""

    def __init__(self):
        self.t, self.cpu = {}, {}
        self._depth = {}

    @contextlib.contextmanager
    def __call__(self, stage):
        self._depth[stage] = self._depth.get(stage, 0) + 1
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self._depth[stage] -= 1
            if self._depth[stage] == 0:
                self.t[stage] = self.t.get(stage, 0.0) + time.perf_counter() - t0
                self.cpu[stage] = self.cpu.get(stage, 0.0) + time.process_time() - c0

    def take(self):
        out, cpu, self.t, self.cpu = self.t, self.cpu, {}, {}
        return out, cpu


def bench_study(path: Path, n: int, duration: float, chunks: int):
    """The study of ``path`` cut to chunks of ``n`` turbines x ``duration`` s, with its sample table
    (fault windows and evaluation start scaled to the horizon)."""
    from jaxwind import study as st
    from jaxwind.study.sampling import sample_inputs

    base = st.load_study(path)
    scale = duration / FULL_HORIZON_S
    study = dataclasses.replace(base, samples=n * chunks, chunk_size=n, duration_s=duration,
                                eval_start_s=base.eval_start_s * scale)
    table = sample_inputs(study)
    for c in TIME_COLUMNS:
        if c in table:
            table[c] = table[c] * scale
    return study, table


def _shapes_key(config, seg, args):
    import jax

    leaves, treedef = jax.tree_util.tree_flatten(args)
    return (config, seg, treedef, tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves))


class Instrumented:
    """Timers around the stages of ``simulate_rows`` (patched in for the benchmark's process only)
    and the engine's programs compiled explicitly (``lower().compile()``), kept per chunk shape like
    the jit cache of a study run."""

    def __init__(self, sw: Stopwatch):
        import jaxwind.simulation as sim
        import jaxwind.wind as wind_mod

        self.sw, self.sim = sw, sim
        self.programs = {}
        self.cost = {}
        self.compiled_now = []
        self._patches = []
        orig_trim = sim._initial_trim

        def timed_trim(*a, **k):
            with sw("trims"):
                return orig_trim(*a, **k)

        self._patch(sim, "_initial_trim", timed_trim)
        for name in ("ConstantWind", "TimeSeriesWind", "SumWind", "KaimalTurbulence", "FilterTurbulence", "GustWind"):
            cls = getattr(wind_mod, name, None)
            if cls is not None and "init" in vars(cls):
                self._patch(cls, "init", self._timed_init(cls.init))
        self._patch(sim, "run_segments", self.run_segments)

    def _timed_init(self, init):
        sw = self.sw

        def timed(*a, **k):
            with sw("wind"):
                return init(*a, **k)

        return timed

    def _patch(self, obj, name, new):
        self._patches.append((obj, name, getattr(obj, name)))
        setattr(obj, name, new)

    def close(self):
        for obj, name, old in reversed(self._patches):
            setattr(obj, name, old)

    def run_segments(self, config, n, args, on_progress=None):
        """``simulation.run_segments`` with the programs compiled apart (same programs, same loop)."""
        import jax
        import jax.numpy as jnp

        sim = self.sim
        self.segment_cpu_s = []
        n_blocks = int(math.ceil(config.n_steps / config.steps_per_block))
        devices = sim.device_count(args[5].rotor_speed)
        seg = sim.segment_blocks(n, config, devices)
        key = _shapes_key(config, seg, args)
        if key not in self.programs:
            with self.sw("compile"):
                if seg >= n_blocks:
                    prog = (None, sim._run.lower(config, *args).compile())
                else:
                    init_c = sim._init.lower(config, *args).compile()
                    # a real initial carry placed as ``simulation.run_segments`` places it, so that
                    # the segment is compiled for the shardings it runs with
                    carry0 = sim._sharded_like(init_c(*args), args[5].rotor_speed, n)
                    prog = (init_c, sim._segment.lower(config, seg, carry0, jnp.int32(0), *args).compile())
            self.programs[key] = prog
            # XLA's cost analysis counts a loop's body once: one control step of every turbine (plus
            # the once-per-block work of the outer loop); sharded over d devices it is one device's
            # program, of n / d turbines
            self.cost[key] = (prog[1].cost_analysis(), n // devices)
            self.compiled_now.append(key)
        init_c, main_c = self.programs[key]
        with self.sw("scan"):
            if init_c is None:
                out = main_c(*args)
                jax.block_until_ready(out)
                return out
            carry = sim._sharded_like(init_c(*args), args[5].rotor_speed, n)
            records = None
            for b0 in range(0, n_blocks, seg):
                c0 = time.process_time()
                carry, rec = main_c(carry, jnp.int32(b0), *args)
                if rec is not None:
                    records = sim.copy_records(records, rec, b0, n_blocks)
                else:
                    jax.block_until_ready(carry)
                self.segment_cpu_s.append(time.process_time() - c0)
            return sim.RunOutput(carry.acc, carry.flag, carry.flag_time_s, carry.plant, records)


def _cost_numbers(cost, turbine_steps):
    c = cost[0] if isinstance(cost, (list, tuple)) else cost
    return {"flops": float(c.get("flops", np.nan)), "bytes_accessed": float(c.get("bytes accessed", np.nan)),
            "transcendentals": float(c.get("transcendentals", np.nan)), "turbine_steps_counted": turbine_steps}


def hlo_stats(text: str) -> dict:
    """Counts of the kernels in a compiled module's text (after optimisation): fusions, loops,
    gathers, dynamic slices, copies, custom calls and all instructions of the entry and loop bodies."""
    import re

    ops = re.findall(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*.*?\s([a-z][a-z0-9\-]*)\(", text, flags=re.M)
    count = lambda name: sum(1 for o in ops if o == name)  # noqa: E731
    return {"hlo_instructions": len(ops), "hlo_fusions": count("fusion"), "hlo_whiles": count("while"),
            "hlo_gathers": text.count(" gather("), "hlo_dynamic_slices": count("dynamic-slice"),
            "hlo_copies": count("copy"), "hlo_custom_calls": count("custom-call"),
            # elementwise ops as often as they appear in the fused kernels: a value that several kernels
            # read is recomputed in each (the noise hash: xor; the Nussbaum function: cosine)
            "hlo_multiplies": count("multiply"), "hlo_xors": count("xor"), "hlo_cosines": count("cosine")}


def run_chunks(study, table, labels, out_dir, chunk_major=False, hlo_dir=None):
    """Every chunk of ``table`` for each controller in ``labels`` (controller by controller, or chunk
    by chunk as the runner now runs them): per-stage wall and CPU times and the cost analysis of
    each compiled program."""
    from jaxwind.loads import chunk_dels
    from jaxwind.study import runner

    sw = Stopwatch()
    ins = Instrumented(sw)
    specs = {s.label: s for s in study.controllers}
    config = runner.sim_config(study)
    rows_out, cost_out = [], []
    items = [(label, i) for label in labels for i in range(runner.chunk_count(study, len(table)))]
    if chunk_major:
        items.sort(key=lambda it: (it[1], labels.index(it[0])))
    try:
        for label, i in items:
            spec = specs[label]
            rows = runner.chunk_rows(study, table, i)
            ins.compiled_now = []
            t0, c0 = time.perf_counter(), time.process_time()
            frame, dels_args = runner.simulate_rows(study, rows, spec, config)
            t_sim, c_sim = time.perf_counter() - t0, time.process_time() - c0
            if dels_args is not None:
                with sw("dels"):
                    runner.add_dels(frame, chunk_dels(*dels_args))
            with sw("write"):
                runner.write_chunk(out_dir, "bench", label, i, rows, frame)
            t, cpu = sw.take()
            t["inputs"] = t_sim - sum(t.get(s, 0.0) for s in ("trims", "wind", "compile", "scan"))
            cpu["inputs"] = c_sim - sum(cpu.get(s, 0.0) for s in ("trims", "wind", "compile", "scan"))
            total = sum(t.get(s, 0.0) for s in STAGES)
            steps = len(rows) * config.n_steps * config.substeps
            row = {"controller": label, "chunk": i, "turbines": len(rows), "duration_s": study.duration_s,
                   **{f"{s}_s": t.get(s, 0.0) for s in STAGES}, "total_s": total,
                   **{f"{s}_cpu_s": cpu.get(s, 0.0) for s in STAGES},
                   "msteps_per_s": steps / total / 1e6, "scan_msteps_per_s": steps / t["scan"] / 1e6,
                   "scan_cpu_us_per_turbine_step": 1e6 * cpu["scan"] / steps,
                   "flagged": int(frame["flagged"].sum()),
                   "segments": len(getattr(ins, "segment_cpu_s", [])),
                   "first_segment_cpu_s": (getattr(ins, "segment_cpu_s", None) or [np.nan])[0],
                   "last_segment_cpu_s": (getattr(ins, "segment_cpu_s", None) or [np.nan])[-1]}
            rows_out.append(row)
            print(" ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                  flush=True)
            for key in ins.compiled_now:
                cost, counted = ins.cost[key]
                prog = ins.programs[key][1]
                text = prog.as_text()
                if hlo_dir is not None:
                    Path(hlo_dir).mkdir(parents=True, exist_ok=True)
                    (Path(hlo_dir) / f"{label}.hlo.txt").write_text(text)
                cost_out.append({"controller": label, "kind": spec.kind, "turbines": len(rows),
                                 "steps_per_block": config.steps_per_block,
                                 **_cost_numbers(cost, counted), **hlo_stats(text)})
    finally:
        ins.close()
    return rows_out, cost_out


def compile_from_cache(study, table, labels):
    """Compile (from the persistent cache of the first process) chunk 0 of each controller: s each."""
    from jaxwind.study import runner

    sw = Stopwatch()
    ins = Instrumented(sw)
    specs = {s.label: s for s in study.controllers}
    config = runner.sim_config(study)
    out = {}
    orig = ins.run_segments

    class Done(Exception):
        pass

    def compile_only(config, n, args, on_progress=None):
        n_blocks = int(math.ceil(config.n_steps / config.steps_per_block))
        seg = ins.sim.segment_blocks(n, config, ins.sim.device_count(args[5].rotor_speed))
        import jax
        import jax.numpy as jnp

        sim = ins.sim
        t0 = time.perf_counter()
        if seg >= n_blocks:
            sim._run.lower(config, *args).compile()
        else:
            sim._init.lower(config, *args).compile()
            carry0 = jax.eval_shape(lambda *a: sim._init_impl(config, *a), *args)
            sim._segment.lower(config, seg, carry0, jnp.int32(0), *args).compile()
        out[current[0]] = time.perf_counter() - t0
        raise Done

    ins.sim.run_segments = compile_only
    current = [None]
    try:
        for label in labels:
            current[0] = label
            try:
                runner.simulate_rows(study, runner.chunk_rows(study, table, 0), specs[label], config)
            except Done:
                pass
    finally:
        ins.sim.run_segments = orig
        ins.close()
    return out


ABLATIONS = ("full", "no-noise", "no-loads", "constant-wind", "no-faults", "all-off")


def ablated(study, table, variant):
    """The study and table of an ablation (for measuring what the step costs; not a study)."""
    if variant in ("no-noise", "all-off"):
        study = dataclasses.replace(study, noise=False)
    if variant in ("no-loads", "all-off"):
        study = dataclasses.replace(study, loads=False)
    table = table.copy()
    if variant in ("constant-wind", "all-off"):
        table["turbulence"] = "off"
        table["ti"] = np.nan
    if variant in ("no-faults", "all-off"):
        table = table.drop(columns=[c for c in table.columns if c.startswith(("fault_", "bias_", "effectiveness"))])
    return study, table


def run_ablation(study, table, label, cases, out_dir, repeats: int = 3):
    """The scan of one chunk per (variant, turbines) case: wall and CPU time per turbine-step (the
    fastest of ``repeats`` runs of the chunk, the first compiling) and the compiled program's
    statistics."""
    import dataclasses as dc

    out = []
    for variant, n in cases:
        if n > len(table):
            raise ValueError(f"--ablate {variant}:{n}: the table holds {len(table)} turbines")
        st_v, tb_v = ablated(dc.replace(study, chunk_size=n, samples=n), table.iloc[:n].copy(), variant)
        tries = [run_chunks(st_v, tb_v, [label], out_dir) for _ in range(max(int(repeats), 1))]
        compile_s = tries[0][0][0]["compile_s"]
        rows, cost = min(tries, key=lambda t: t[0][0]["scan_cpu_s"])
        r = dict(rows[0], compile_s=compile_s)
        out.append({"variant": variant, "turbines": n, "controller": label, "duration_s": st_v.duration_s,
                    "flagged": r["flagged"], "scan_s": r["scan_s"],
                    "scan_cpu_s": r["scan_cpu_s"], "compile_s": r["compile_s"], "repeats": len(tries),
                    "wall_us_per_turbine_step": 1e6 * r["scan_s"] / (n * st_v.duration_s / 0.01),
                    "cpu_us_per_turbine_step": r["scan_cpu_us_per_turbine_step"],
                    **{k: v for k, v in cost[0].items() if k not in ("controller", "kind", "turbines")}})
        print(out[-1], flush=True)
    return out


def run_pipeline(path: Path, n: int, duration: float, chunks: int, labels, devices: int, rounds: int = 1) -> list:
    """Each controller's ``chunks`` chunks back to back through the study runner itself
    (``jaxwind.study.run_study``, in a temporary folder): the period of its chunks once it runs
    steadily (while one chunk runs, the next is planned and the previous one's DELs counted), from
    the times the chunk files are written. The first period (compilation, from the persistent cache
    of the stage run) and the last (the DELs of the last chunk alone) are left out. With ``rounds``
    > 1 the controllers take turns, round after round, so that their ratio is paired by round."""
    from jaxwind import loads as loads_mod
    from jaxwind import study as st

    if chunks < 4:
        raise ValueError("--pipeline needs at least 4 chunks (the first and last periods are left out)")
    study, table = bench_study(path, n, duration, chunks)
    out = []
    for rnd, label in ((r, lab) for r in range(1, rounds + 1) for lab in labels):
        one = dataclasses.replace(study, controllers=[c for c in study.controllers if c.label == label])
        marks = []
        with tempfile.TemporaryDirectory(prefix="jaxwind_bench_pipeline_") as folder:
            t0, c0 = time.perf_counter(), time.process_time()
            st.run_study(one, folder, table=table, progress=False,
                         on_chunk=lambda lab, i: marks.append((time.perf_counter(), time.process_time())))
        gaps = np.diff([t0] + [m[0] for m in marks])
        cpus = np.diff([c0] + [m[1] for m in marks])
        steady, steady_cpu = gaps[1:-1], cpus[1:-1]
        steps = n * duration / 0.01
        row = {"controller": label, "round": rnd, "dels": "numba" if loads_mod._kernels() else "numpy",
               "turbines": n, "duration_s": duration, "chunks": chunks, "devices": devices,
               "first_s": gaps[0], "period_s": float(np.median(steady)), "period_min_s": float(steady.min()),
               "period_max_s": float(steady.max()), "cpu_per_period_s": float(np.median(steady_cpu)),
               "msteps_per_s": steps / float(np.median(steady)) / 1e6,
               "periods_s": " ".join(f"{g:.3f}" for g in gaps)}
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)
        out.append(row)
    return out


def use_cache(folder):
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--study", default=str(HERE / "mc_10k.toml"), help="study file (default mc_10k.toml)")
    ap.add_argument("--turbines", type=int, default=500, help="turbines per chunk (default 500)")
    ap.add_argument("--duration", type=float, default=200.0, help="horizon of a chunk, s (default 200)")
    ap.add_argument("--chunks", type=int, default=2, help="chunks per controller (default 2: cold, then warm)")
    ap.add_argument("--controllers", nargs="*", default=None, help="labels (default: every controller)")
    ap.add_argument("--devices", type=int, default=1, help="CPU devices the turbines are sharded over (default 1)")
    ap.add_argument("--results", default=str(HERE / "results" / "bench_study"),
                    help="folder of stages.csv, cost.csv and run.json ('none': store nothing)")
    ap.add_argument("--tag", default="", help="a label of this run stored with its rows (e.g. 'before')")
    ap.add_argument("--no-cache-process", action="store_true", help="skip the second process (cached compile)")
    ap.add_argument("--mode", choices=("before", "after"), default="after",
                    help="'before': the runner as it was (controller by controller, no trim or wind reuse); "
                         "'after' (default): chunk by chunk with the trims and winds reused")
    ap.add_argument("--cache-dir", default=None, help="persistent compilation cache (default: a new empty folder)")
    ap.add_argument("--hlo-dir", default=None, help="write each compiled program's text here")
    ap.add_argument("--ablate", nargs="*", default=None, metavar="VARIANT:TURBINES",
                    help=f"time the scan of one chunk per case instead ({', '.join(ABLATIONS)}), e.g. full:500")
    ap.add_argument("--repeats", type=int, default=3, help="--ablate: runs per case, the fastest kept (default 3)")
    ap.add_argument("--pipeline", type=int, default=0, metavar="CHUNKS",
                    help="then run CHUNKS chunks per controller back to back through the study runner and time "
                         "their steady period (stored in pipeline_<tag>.csv; at least 4)")
    ap.add_argument("--pipeline-rounds", type=int, default=1, metavar="R",
                    help="--pipeline: R rounds, the controllers taking turns (default 1)")
    ap.add_argument("--no-numba", action="store_true",
                    help="count the DELs by the NumPy path even where Numba is installed (what a core install runs)")
    ap.add_argument("--compile-from-cache", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()

    import jaxwind as jw
    import jaxwind.loads as loads_mod

    if args.no_numba:
        loads_mod._kernels = lambda: {}
    if args.devices > 1:
        jw.use_cpu_devices(args.devices)
    import jax

    study, table = bench_study(Path(args.study), args.turbines, args.duration, args.chunks)
    labels = args.controllers or [s.label for s in study.controllers]
    if args.compile_from_cache:
        use_cache(args.compile_from_cache)
        print(json.dumps(compile_from_cache(study, table, labels)))
        return

    load0, t_start = os.getloadavg(), time.perf_counter()
    cache = args.cache_dir or tempfile.mkdtemp(prefix="jaxwind_bench_cache_")
    use_cache(cache)
    if args.ablate is not None:
        import pandas as pd

        cases = [(c.split(":")[0], int(c.split(":")[1])) for c in args.ablate]
        if max(n for _, n in cases) > len(table):  # every case's turbines from one table
            study, table = bench_study(Path(args.study), max(n for _, n in cases), args.duration, 1)
        with tempfile.TemporaryDirectory(prefix="jaxwind_bench_out_") as out_dir:
            (Path(out_dir) / "chunks").mkdir()
            abl = pd.DataFrame([r for label in labels for r in run_ablation(study, table, label, cases, Path(out_dir),
                                                                                 args.repeats)])
        abl["load_average_before"], abl["load_average_after"] = load0[0], os.getloadavg()[0]
        print(abl.to_string(index=False))
        if args.results != "none":
            Path(args.results).mkdir(parents=True, exist_ok=True)
            abl.to_csv(Path(args.results) / f"ablation{'_' + args.tag if args.tag else ''}.csv", index=False)
        return
    if args.mode == "before":
        import jaxwind.trim as trim_mod
        import jaxwind.wind as wind_mod

        trim_mod.TRIM_CACHE_SIZE = 0
        wind_mod._SYNTHESIS.max_entries = 0
    print(f"jaxwind {jw.__version__}, jax {jax.__version__}, {os.cpu_count()} cores, devices {jax.devices()}, "
          f"load average {load0[0]:.1f}; {len(labels)} controllers x {args.chunks} chunks of {args.turbines} "
          f"turbines x {args.duration:g} s", flush=True)
    with tempfile.TemporaryDirectory(prefix="jaxwind_bench_out_") as out_dir:
        (Path(out_dir) / "chunks").mkdir()
        rows, costs = run_chunks(study, table, labels, Path(out_dir), chunk_major=args.mode == "after",
                                 hlo_dir=args.hlo_dir)
    cached = {}
    if not args.no_cache_process:
        cmd = [sys.executable, __file__, "--study", args.study, "--turbines", str(args.turbines), "--duration",
               str(args.duration), "--chunks", str(args.chunks), "--devices", str(args.devices),
               "--compile-from-cache", cache, "--controllers", *labels]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode == 0:
            cached = json.loads(res.stdout.strip().splitlines()[-1])
        else:
            print(res.stderr[-3000:], file=sys.stderr)
    import pandas as pd

    df = pd.DataFrame(rows)
    df["compile_cached_s"] = [cached.get(r["controller"], np.nan) if r["chunk"] == 0 else np.nan for r in rows]
    df.insert(0, "tag", args.tag)
    cost = pd.DataFrame(costs)
    if len(cost):
        cost["flops_per_turbine_step"] = cost.flops / cost.turbine_steps_counted
        cost["bytes_per_turbine_step"] = cost.bytes_accessed / cost.turbine_steps_counted
        cost.insert(0, "tag", args.tag)
    pipe = None
    if args.pipeline:
        pipe = pd.DataFrame(run_pipeline(Path(args.study), args.turbines, args.duration, args.pipeline, labels,
                                         args.devices, args.pipeline_rounds))
        pipe.insert(0, "tag", args.tag)
    load1 = os.getloadavg()
    wall = time.perf_counter() - t_start
    print(df.to_string(index=False))
    if pipe is not None:
        print(pipe.to_string(index=False))
    print(cost.to_string(index=False))
    if args.results != "none":
        res_dir = Path(args.results)
        res_dir.mkdir(parents=True, exist_ok=True)
        suffix = f"_{args.tag}" if args.tag else ""
        df.to_csv(res_dir / f"stages{suffix}.csv", index=False)
        cost.to_csv(res_dir / f"cost{suffix}.csv", index=False)
        if pipe is not None:
            pipe.to_csv(res_dir / f"pipeline{suffix}.csv", index=False)
        (res_dir / f"run{suffix}.json").write_text(json.dumps({
            "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "jaxwind": jw.__version__,
            "devices": args.devices, "turbines": args.turbines, "duration_s": args.duration, "chunks": args.chunks,
            "controllers": labels, "mode": args.mode, "load_average_before": list(load0), "load_average_after": list(load1),
            "wall_s": wall, "source": "python studies/bench_study.py " + " ".join(sys.argv[1:])}, indent=2))
        print(f"stored {res_dir}")


def _load_note(meta) -> str:
    cores = meta["cpu_count"]
    lo, hi = meta["load_average_before"][0], meta["load_average_after"][0]
    text = f"load average {lo:.1f} before and {hi:.1f} after on {cores} cores"
    if max(lo, hi) > cores:
        text += (": a loaded machine (other jobs shared it), so the wall times are stretched by their load; the CPU "
                 "time of this process is the steadier figure")
    return text


def _turbine_steps(d) -> float:
    """The turbine-steps of the stage rows ``d`` (control steps of 0.01 s)."""
    return float((d.turbines * d.duration_s / 0.01).sum())


def _pipeline(path: Path, n: int):
    """The stored ``--pipeline`` rows of ``path`` at ``n`` turbines (``None`` when there are none)."""
    import pandas as pd

    if not path.exists():
        return None
    pipe = pd.read_csv(path)
    pipe = pipe[pipe.turbines == n]
    return pipe if len(pipe) else None


def _targets(st, meta, results_dir: Path) -> list:
    """Issue 24's targets for study chunks, from the stored stages of the run ``st`` (its warm chunks,
    compiled already), its ``--pipeline`` rows and the engine benchmark's stored table at the same
    batch size and devices: the IBC's chunks end to end against the engine, the adaptive PID's
    against the IBC's."""
    import pandas as pd

    engine_dir = results_dir.parent / "bench_engine"
    warm = st[st.chunk > 0]
    if warm.empty:
        return []
    rate = {lab: (_turbine_steps(d) / d.total_s.sum() / 1e6, _turbine_steps(d) / d.scan_s.sum() / 1e6)
            for lab, d in warm.groupby("controller")}
    out = []
    n, devices = int(warm.turbines.iloc[0]), int(meta["devices"])
    pipe_all = _pipeline(results_dir / "pipeline_after.csv", n)
    bench = engine_dir / "bench.csv"
    if "ibc" in rate and bench.exists():
        e = pd.read_csv(bench)
        e_meta = json.loads((engine_dir / "run.json").read_text())
        col = "float32" if devices == 1 else ("float32_sharded" if devices == e_meta.get("devices") else None)
        row = e[e.n == n]
        if col is not None and len(row):
            eng = float(row[col].iloc[0]) / 1e6
            share = rate["ibc"][0] / eng
            pipe = None if pipe_all is None else pipe_all[pipe_all.controller == "ibc"]
            where = (f"the engine benchmark's {eng:.1f} at {n:,} turbines on {devices} device{'s' if devices > 1 else ''} "
                     f"(`studies/results/bench_engine/bench.csv`; 100 s of constant wind)")
            text = (f"Targets (the warm chunks, compiled already): one IBC chunk alone, its stages one after the other "
                    f"(the sum of the table's stages; no study runs them so), runs at {rate['ibc'][0]:.1f} M "
                    f"turbine-steps/s end to end (its scan alone {rate['ibc'][1]:.1f}), {100 * share:.0f} % of {where}.")
            if pipe is not None and len(pipe):
                rates = pipe.msteps_per_s.to_numpy(float)
                ibc_rate = float(np.median(rates))
                share = ibc_rate / eng
                p = pipe.iloc[int(np.argsort(rates)[len(rates) // 2])]  # the median round (the upper one of two)
                periods = [float(x) for x in str(p.periods_s).split()]
                text += (f" In the study runner, {int(p.chunks)} IBC chunks back to back (`--pipeline`: while one chunk "
                         f"runs, the next is planned and the previous one's DELs counted, in threads), "
                         + (f"{len(pipe)} rounds, " if len(pipe) > 1 else "")
                         + f"a chunk is written every {p.period_s:.2f} s once the run is steady (median"
                         + (" round" if len(pipe) > 1 else "") + f"; {p.period_min_s:.2f}-{p.period_max_s:.2f} s; "
                         f"{p.cpu_per_period_s:.1f} CPU-s each; every period: "
                         + ", ".join(f"{x:.2f}" for x in periods) + " s, the first compiling, the last the DELs "
                         f"alone): {ibc_rate:.1f} M turbine-steps/s end to end"
                         + (f" (rounds {', '.join(f'{r:.1f}' for r in rates)})" if len(pipe) > 1 else "")
                         + f", {100 * share:.0f} % of the engine's.")
            text += (" Target 80 %" + (", in the runner" if pipe is not None and len(pipe) else "") + ": "
                     + ("met" if share >= 0.8 else "not met") + ".")
            q = _pipeline(results_dir / "numpy_dels" / "pipeline_after.csv", n)
            if pipe is not None and len(pipe) and q is not None:
                q = q[q.controller == "ibc"]
                if len(q):
                    r = float(np.median(q.msteps_per_s))
                    text += (f" Those figures count the DELs by compiled loops (Numba, the `fast` extra); by the NumPy "
                             f"path alone (a core install; `--no-numba`, `numpy_dels/`, {len(q)} round"
                             f"{'s' if len(q) > 1 else ''}) the runner writes an IBC chunk every "
                             f"{float(np.median(q.period_s)):.2f} s: {r:.1f} M turbine-steps/s, {100 * r / eng:.0f} % "
                             "of the engine's" + (", short of the target." if r / eng < 0.8 else "."))
            out.append(text)
    if "ibc" in rate and "adaptive-pid" in rate:
        a, i = rate["adaptive-pid"], rate["ibc"]
        text = (f"The adaptive PID's chunks alone run at {a[0]:.1f} M turbine-steps/s end to end, {100 * a[0] / i[0]:.0f} % "
                f"of the IBC's (their scans {100 * a[1] / i[1]:.0f} %): target 60 %, "
                + ("met" if a[0] / i[0] >= 0.6 else "not met") + ".")
        if pipe_all is not None:
            by = pipe_all.pivot_table(index="round", columns="controller", values="msteps_per_s")
            if {"ibc", "adaptive-pid"} <= set(by.columns):
                ratios = (by["adaptive-pid"] / by["ibc"]).to_numpy(float)
                ratio = float(np.median(ratios))
                text += (f" In the runner (`--pipeline`), {float(by['adaptive-pid'].median()):.1f} M turbine-steps/s "
                         f"against the IBC's {float(by['ibc'].median()):.1f}, {100 * ratio:.0f} % "
                         + (f"(the median of {len(ratios)} rounds, paired: " + ", ".join(f"{100 * r:.0f}" for r in ratios)
                            + " %)" if len(ratios) > 1 else "")
                         + ": " + ("met" if ratio >= 0.6 else "not met") + "; the overlap hides more of the IBC's "
                         "shorter chunks' other work, so there the ratio tends to that of the scans.")
        out.append(text)
    return ["", " ".join(out)] if out else []


def readme_section(results_dir: Path) -> str:
    """The README's study-benchmark figures, from the stored files only (``stages_*.csv``,
    ``cost_*.csv``, ``run_*.json``, ``ablation.csv``)."""
    import pandas as pd

    results_dir = Path(results_dir)
    runs = [t for t in ("before", "after") if (results_dir / f"stages_{t}.csv").exists()]
    metas = {t: json.loads((results_dir / f"run_{t}.json").read_text()) for t in runs}
    m0 = metas[runs[-1]]
    lines = [f"`python studies/bench_study.py` runs chunks of `mc_10k.toml`'s configuration (turbulent rotor-effective "
             f"wind of classes A-C, the fault set, sensor noise, loads at 10 Hz, float32; fault windows scaled to the "
             f"horizon) through the study runner's own code with a timer on each stage: {m0['chunks']} chunks of "
             f"{m0['turbines']:,} turbines x {m0['duration_s']:,g} s per controller, {m0['devices']} "
             f"device{'s' if m0['devices'] > 1 else ''}, on "
             f"{m0['machine']} (jax {m0['jax']}). Seconds per controller, summed over its chunks; 'before' is the runner "
             "as it was (controller by controller, every chunk trimmed and its wind synthesised once per controller, "
             "compiled cold), 'after' the runner now (chunk by chunk, each chunk's trims and wind shared by its "
             "controllers, compiled programs from the persistent cache of the run before):", ""]
    for t in runs:
        lines.append(f"- {t}: {_load_note(metas[t])}; {metas[t]['wall_s'] / 60:.1f} min in all.")
    frames = {t: pd.read_csv(results_dir / f"stages_{t}.csv") for t in runs}
    has_cached = any(f["compile_cached_s"].notna().any() for f in frames.values())
    lines += ["", "| controller | run | inputs | trims | wind | compile" + (" (cached, 2nd process)" if has_cached else "")
              + " | scan | DELs | write | total | total CPU | M turbine-steps/s end to end | scan: CPU us per turbine-step |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    cpu_cols = [s + "_cpu_s" for s in STAGES]
    for label in frames[runs[-1]]["controller"].drop_duplicates():
        for t in runs:
            d = frames[t][frames[t]["controller"] == label]
            if d.empty:
                continue
            steps = _turbine_steps(d)
            cached = d["compile_cached_s"].dropna()
            cached = f" ({cached.iloc[0]:.1f})" if len(cached) else ""
            lines.append(f"| {label} | {t} | " + " | ".join(f"{d[s + '_s'].sum():.1f}" for s in STAGES[:3])
                         + f" | {d['compile_s'].sum():.1f}{cached} | "
                         + " | ".join(f"{d[s + '_s'].sum():.1f}" for s in STAGES[4:])
                         + f" | {d['total_s'].sum():.1f} | {d[cpu_cols].to_numpy().sum():.1f} | "
                         f"{steps / d['total_s'].sum() / 1e6:.2f} | "
                         f"{1e6 * d['scan_cpu_s'].sum() / steps:.3f} |")
    lines += _targets(frames[runs[-1]], m0, results_dir)
    all_before = frames[runs[0]]["total_s"].sum()
    all_after = frames[runs[-1]]["total_s"].sum()
    if len(runs) == 2:
        cb, ca = (float(frames[t][cpu_cols].to_numpy().sum()) for t in ("before", "after"))
        ob, oa = (float(frames[t][[c for c in cpu_cols if c != "scan_cpu_s"]].to_numpy().sum()) for t in ("before", "after"))
        kb, ka = (float(frames[t]["compile_cpu_s"].sum()) for t in ("before", "after"))
        lines += ["", f"All controllers: {all_before:.0f} s wall before and {all_after:.0f} s after, but the two runs met "
                  "different loads, so the CPU time of the process is the comparison: "
                  f"{cb:.1f} CPU-s before and {ca:.1f} after ({cb / ca:.2f}x), of which outside the scan {ob:.1f} and "
                  f"{oa:.1f} and compilation {kb:.1f} and {ka:.1f}. Units are seconds; 'inputs' holds the one-time set-up "
                  "of a process too (the IBC's gain schedule, the cut-in wind, small compiled helpers), paid by its first chunk."]
    cost_path = results_dir / f"cost_{runs[-1]}.csv"
    if cost_path.exists():
        c = pd.read_csv(cost_path)
        lines += ["", "XLA's cost analysis of each compiled chunk program (one control step of every turbine; "
                  "the loop bodies counted once) and the kernels of its optimised module:", "",
                  "| controller | flops per turbine-step | bytes accessed per turbine-step | flops per byte | "
                  "transcendentals per turbine-step | fusions | instructions | multiplies | xors (noise hash) | "
                  "cosines (Nussbaum) |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for _, r in c.iterrows():
            extra = " | ".join(f"{int(r[k]):,}" if k in r and pd.notna(r[k]) else "-"
                               for k in ("hlo_multiplies", "hlo_xors", "hlo_cosines"))
            lines.append(f"| {r.controller} | {r.flops_per_turbine_step:,.0f} | {r.bytes_per_turbine_step:,.0f} | "
                         f"{r.flops / r.bytes_accessed:.2f} | {r.transcendentals / r.turbine_steps_counted:,.0f} | "
                         f"{int(r.hlo_fusions)} | {int(r.hlo_instructions):,} | {extra} |")
        kinds = c.set_index("kind")
        if {"ibc", "adaptive-pid"} <= set(kinds.index) and "hlo_xors" in c:
            i, a = kinds.loc[["ibc"]].iloc[0], kinds.loc[["adaptive-pid"]].iloc[0]
            st = frames[runs[-1]]
            cpu = {k: 1e6 * st[st.controller == lab].scan_cpu_s.sum() / _turbine_steps(st[st.controller == lab])
                   for k, lab in (("ibc", i.controller), ("adaptive-pid", a.controller))}
            lines += ["", f"The adaptive PID's step does {a.flops_per_turbine_step / i.flops_per_turbine_step:.1f}x the "
                      f"IBC's flops and its scan costs {cpu['adaptive-pid'] / cpu['ibc']:.1f}x the IBC's CPU time per "
                      f"turbine-step ({cpu['adaptive-pid']:.3f} against {cpu['ibc']:.3f} us, the same runs). Its optimised "
                      f"program holds {int(a.hlo_xors):,} xors of the noise hash against the IBC's {int(i.hlo_xors)} "
                      "(6 noise channels against 2; 7 xors make one draw) and "
                      f"{int(a.hlo_cosines)} cosine{'' if int(a.hlo_cosines) == 1 else 's'} for its one Nussbaum function N(xi) = "
                      "xi^2 cos(xi). The engine "
                      "draws a block's sensor noise in one pass before the block's steps (``noise_stage``), so a draw is "
                      "computed once and stored." + _noise_per_step_note(results_dir) + " The difference to the IBC is "
                      "the controller's own work: the core function phi of eq. (37), the proof's diagnostics (two "
                      "forward-mode derivatives of the rotor's torque per step) and N(xi), in more kernels."
                      + _validity_once_note(results_dir)]
    abl_path = results_dir / "ablation.csv"
    if abl_path.exists():
        a = pd.read_csv(abl_path)
        best = (f", the fastest of {int(a.repeats.iloc[0])} runs of the chunk" if "repeats" in a and a.repeats.iloc[0] > 1
                else "")
        lines += ["", f"What bounds the step: the scan alone, one chunk of {a.duration_s.iloc[0]:g} s per case{best} (compile apart; CPU time of this process, so that the other load counts "
                  f"less; load average {a.load_average_before.iloc[0]:.1f} before, {a.load_average_after.iloc[0]:.1f} after):",
                  "", "| controller | case | turbines | CPU us per turbine-step | wall us per turbine-step | fusions | "
                  "flops per turbine-step | bytes per turbine-step |", "|---|---|---:|---:|---:|---:|---:|---:|"]
        for _, r in a.iterrows():
            lines.append(f"| {r.controller} | {r.variant} | {int(r.turbines):,} | {r.cpu_us_per_turbine_step:.3f} | "
                         f"{r.wall_us_per_turbine_step:.3f} | {int(r.hlo_fusions)} | "
                         f"{r.flops / r.turbine_steps_counted:,.0f} | {r.bytes_accessed / r.turbine_steps_counted:,.0f} |")
        lines += ["", _findings(a)]
    return "\n".join(lines)


def _ab_pair(results_dir: Path, name: str, column: str, before: str, after: str):
    """The rows of the stored A/B table ``name`` whose ``column`` is ``before`` and ``after``, or
    ``None`` when the file or either side is missing."""
    import pandas as pd

    path = results_dir / name
    if not path.exists():
        return None
    ab = pd.read_csv(path)
    old, new = ab[ab[column] == before], ab[ab[column] == after]
    return None if old.empty or new.empty else (ab, old, new)


def _ab_verdict(old, new, what: str) -> str:
    """What the rounds of an A/B table say: a change when the two sides' ranges of CPU time per
    turbine-step do not overlap (with the ratio of their fastest rounds), else none beyond the spread."""
    a, b = old.cpu_us_per_turbine_step, new.cpu_us_per_turbine_step
    ratio = a.min() / b.min()
    if a.min() > b.max() or b.min() > a.max():
        return (f"{'fell' if ratio > 1 else 'rose'} by {ratio:.2f}x (the fastest rounds; the two sides' rounds do not "
                f"overlap): {what} {'was' if ratio > 1 else 'was not'} part of what bounds the step")
    return f"did not change beyond the spread of the rounds ({ratio:.2f}x, the fastest): {what} was not what bounds the step"


def _noise_per_step_note(results_dir: Path) -> str:
    """The adaptive PID's chunk program with the noise drawn in each step (its commit) against drawn
    per block, measured alternately in the same session (``noise_per_step_ab.csv``: one chunk of
    500 turbines, the fastest of 3 runs per round, rounds interleaved)."""
    pair = _ab_pair(results_dir, "noise_per_step_ab.csv", "noise_draws", "per step", "per block")
    if pair is None:
        return ""
    _, old, new = pair

    def cpu(d):
        return ", ".join(f"{v:.2f}" for v in d.cpu_us_per_turbine_step)

    o, n = old.iloc[0], new.iloc[0]
    return (f" Against the same chunk with each step drawing its own noise (commit {o.commit}, against "
            f"{n.commit}; `noise_per_step_ab.csv`, {int(o.turbines):,} turbines x {o.duration_s:g} s, {len(old)} "
            f"rounds each, alternating, `python studies/bench_ab.py`): {int(o.hlo_xors):,} xors against {int(n.hlo_xors):,}, {int(o.hlo_instructions):,} "
            f"instructions against {int(n.hlo_instructions):,}, {o.flops / n.flops:.2f}x the flops, and "
            f"{old.compile_s.mean():.1f} s to compile against {new.compile_s.mean():.1f} s: XLA's fusion had "
            "recomputed a draw inside every kernel that read the measurement. The scan's CPU time per turbine-step "
            f"({cpu(old)} us before, {cpu(new)} us after, by round) " + _ab_verdict(old, new, "the recomputed hash")
            + ". The draws are the same numbers; the "
            "measurement true + std*noise rounds once more where the fused kernel used a fused multiply-add: "
            "float64 runs of 30 s agree to about 1e-11 with the runs before, float32 runs differ from them in "
            "the last bits of their criteria.")


def _validity_once_note(results_dir: Path) -> str:
    """The chunk programs with the validity test recomputed inside each freezing select (its commit)
    against the test computed once (the conditional of ``simulation.freeze_stage`` and the adaptive
    PID's stored N(xi)), measured alternately in the same session (``validity_once_ab.csv``: one
    chunk of 500 turbines per controller, the fastest of 3 runs per round, rounds interleaved)."""
    pair = _ab_pair(results_dir, "validity_once_ab.csv", "validity_test", "in each select", "once")
    if pair is None:
        return ""
    ab, old, new = pair
    parts = []
    for ctrl, o in old.groupby("controller", sort=False):
        n = new[new.controller == ctrl]
        if n.empty:
            continue
        ratio = o.cpu_us_per_turbine_step.min() / n.cpu_us_per_turbine_step.min()
        parts.append(f"{ctrl} {', '.join(f'{v:.2f}' for v in o.cpu_us_per_turbine_step)} against "
                     f"{', '.join(f'{v:.2f}' for v in n.cpu_us_per_turbine_step)} CPU-us per turbine-step by round "
                     f"({ratio:.2f}x, the fastest rounds), {int(o.flops.iloc[0] / o.turbine_steps_counted.iloc[0]):,} "
                     f"against {int(n.flops.iloc[0] / n.turbine_steps_counted.iloc[0]):,} flops per turbine-step, "
                     f"{int(o.hlo_fusions.iloc[0])} against "
                     f"{int(n.hlo_fusions.iloc[0])} fusions, {int(o.hlo_cosines.iloc[0])} against "
                     f"{int(n.hlo_cosines.iloc[0])} cosines")
    o = old.iloc[0]
    flags = ", ".join(f"{ctrl}: {', '.join(str(v) for v in sorted(set(d.flagged)))} of {int(d.turbines.iloc[0])}"
                      for ctrl, d in ab.groupby("controller", sort=False))
    return (" Before commit 0d24388 XLA had fused the whole validity test of a step (the controller's sign test of "
            "N(xi), with its cosine, and the plant's limits) into each select that freezes a flagged turbine; the "
            "engine now passes the freezing masks through a conditional, whose operands are computed once, and the "
            "adaptive PID stores N(xi). Against that program (commit "
            f"{o.commit}; `validity_once_ab.csv`, {int(o.turbines):,} turbines x {o.duration_s:g} s, the fastest of "
            f"{int(o.repeats)} runs per round, {old.run_order.nunique()} rounds of that program and "
            f"{new.run_order.nunique()} of commit {new.commit.iloc[0]}'s in one session, alternating, "
            "`python studies/bench_ab.py`): " + "; ".join(parts)
            + f". Both programs flag the same runs ({flags}). By controller, the CPU time per turbine-step "
            + "; ".join(f"{ctrl}: " + _ab_verdict(o_, new[new.controller == ctrl], "the recomputed test")
                        for ctrl, o_ in old.groupby("controller", sort=False) if (new.controller == ctrl).any()) + ".")


def _findings(a) -> str:
    """The conclusions of the ablation table, its numbers formatted in."""
    out = []
    for label, d in a.groupby("controller", sort=False):
        full = d[d.variant == "full"].set_index("turbines")
        if len(full) >= 2 and 1 in full.index:
            t1 = float(full.loc[1, "cpu_us_per_turbine_step"])  # one turbine: the cost of a step itself
            fus = int(full.loc[1, "hlo_fusions"])
            shares = ", ".join(f"{100 * t1 / (float(full.loc[m, 'cpu_us_per_turbine_step']) * m):.0f} % at {m:,} "
                               f"turbines ({float(full.loc[m, 'cpu_us_per_turbine_step']):.2f} CPU-us per turbine-step)"
                               for m in full.index if m > 1)
            big = max(full.index)
            out.append(f"{label}: one turbine costs {t1:.1f} CPU-us per step, about {t1 / max(fus, 1) * 1e3:.0f} ns for "
                       f"each of the {fus} fused kernels of its program; that fixed cost of the loop is {shares} of a "
                       "step, so at study batch sizes the step is bound by the work per turbine, not by the loop's "
                       f"overhead: {float(full.loc[big, 'bytes_accessed']) / float(full.loc[big, 'flops']):.1f} bytes "
                       "pass between kernels per flop.")
        base = d[(d.variant == "full") & (d.turbines == 500)]
        if len(base):
            b = float(base.cpu_us_per_turbine_step.iloc[0])
            parts = []
            ref = base.iloc[0]
            others = d[(d.turbines == 500) & (d.variant != "full")]
            same = (others.flops == ref.flops) & (others.hlo_fusions == ref.hlo_fusions)
            # a case that compiles to the full configuration's program measures the run-to-run noise
            noise = float(np.max(np.abs(others[same].cpu_us_per_turbine_step / b - 1))) if same.any() else None
            for (_, r), s_ in zip(others.iterrows(), same):
                change = r.cpu_us_per_turbine_step / b - 1
                note = (" (the same program: the fault kinds stay in the step, inactive, so this is the run-to-run "
                        "noise)" if s_ else (" (within that noise)" if noise is not None and abs(change) <= noise else ""))
                parts.append(f"{r.variant} {100 * change:+.0f} %{note}")
            if parts:
                out.append(f"{label} at 500 turbines, the scan's CPU time against the full configuration: "
                           + ", ".join(parts) + ".")
    return " ".join(out)


if __name__ == "__main__":
    main()
