"""The chunk runner: rows of a table simulated in fixed-size chunks, each written as it finishes,
resumable, on this machine or a Dask cluster, with identical rows either way.

Monte Carlo studies, sweeps, Sobol runs and tuning evaluations all run through here. A run's folder
holds ``study.json`` (the fingerprint of the study and of its table, the thresholds, the
controllers), ``inputs.parquet`` (the table), ``chunks/<label>__<index>.parquet`` and, when every
chunk is present, ``results.parquet`` with one row per (controller, sample). Each chunk file
carries in its metadata the fingerprint, its controller, its first sample and its row count; a
chunk that does not match is computed again (with a warning) and collecting never writes a
duplicated or missing row. Writes are atomic and a lock file keeps a second process out.
"""

from __future__ import annotations

import hashlib
import json
import math
import warnings
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import numpy as np
import pandas as pd

from .. import _io, _stop
from ..endpoint import failure_endpoint
from .scenario import build_inputs, sim_config
from .schema import ControllerSpec, Study
from .sampling import sample_inputs

META_KEY = "jaxwind"


def table_digest(table: pd.DataFrame) -> str:
    """A digest of a sample table's values (a custom table joins the run's fingerprint)."""
    h = hashlib.sha256()
    h.update(json.dumps(list(map(str, table.columns))).encode())
    h.update(pd.util.hash_pandas_object(table, index=False).to_numpy().tobytes())
    return h.hexdigest()[:16]


def run_fingerprint(study: Study, kind: str = "study") -> str:
    """The fingerprint of a run folder: the study's content (not its name, which defaults to the
    file's: a renamed study file is the same study), and the kind of run for a run of another table
    (a sweep, a Sobol design). Each chunk also carries the digest of its rows, so a grown or changed
    table in the same folder reuses exactly the chunks whose rows are unchanged."""
    import dataclasses

    content = dataclasses.replace(study, name="").fingerprint()
    return content if kind == "study" else f"{content}-{kind}"


def _accepted_fingerprints(study: Study, kind: str) -> set:
    """The fingerprints a folder of this run may hold: the content fingerprint and the one that
    folders written before it carry (the study's name included), so those resume as they are."""
    legacy = study.fingerprint() if kind == "study" else f"{study.fingerprint()}-{kind}"
    return {run_fingerprint(study, kind), legacy}


def chunk_count(study: Study, n_rows: Optional[int] = None) -> int:
    return math.ceil((study.samples if n_rows is None else n_rows) / study.chunk_size)


def chunk_rows(study: Study, table: pd.DataFrame, index: int) -> pd.DataFrame:
    cs = study.chunk_size
    return table.iloc[index * cs:(index + 1) * cs]


class ChunkPlan(NamedTuple):
    """One chunk made ready to run (``plan_rows``): its rows, controller and the engine's plan."""

    study: Study
    rows: pd.DataFrame
    spec: ControllerSpec
    plan: object  # simulation.RunPlan


def plan_rows(study: Study, rows: pd.DataFrame, spec: ControllerSpec, config=None) -> ChunkPlan:
    """The work of ``simulate_rows`` before its run: the inputs of ``rows`` (one chunk) with
    controller ``spec``, padded to ``study.chunk_size`` so that every chunk runs the same compiled
    program, and the engine's plan of them (``simulation.plan_run``: wind, trims, devices)."""
    from ..simulation import plan_run

    config = sim_config(study) if config is None else config
    cs = study.chunk_size
    padded = rows
    if len(rows) < cs:
        padded = pd.concat([rows, rows.iloc[[-1] * (cs - len(rows))]], ignore_index=True)
    inputs = build_inputs(study, padded, spec)
    plan = plan_run(inputs.controller, inputs.wind, torque=inputs.torque, faults=inputs.faults, params=inputs.params,
                    config=config, key=study.seed, turbine_ids=padded["wind_seed"].to_numpy())
    return ChunkPlan(study, rows, spec, plan)


def simulate_rows(study: Study, rows: pd.DataFrame, spec: ControllerSpec, config=None):
    """Simulate ``rows`` (one chunk) with controller ``spec`` (``plan_rows``, then ``run_rows``):
    (the rows with their figures, the arguments of ``loads.chunk_dels`` or ``None`` when the study
    counts no loads)."""
    return run_rows(plan_rows(study, rows, spec, config))


def run_rows(chunk: ChunkPlan):
    """Run a planned chunk: ``simulate_rows``'s result."""
    from ..simulation import run_planned

    study, rows, spec = chunk.study, chunk.rows, chunk.spec
    res = run_planned(chunk.plan)
    config = res.config
    n_valid = len(rows)
    frame = rows.copy()
    frame.insert(0, "controller", spec.label)
    for k, v in res.metrics.items():
        frame[k] = np.asarray(v)[:n_valid]
    # the one failure endpoint of every study (failed, failure_time_s, failure_cause, observed_s)
    frame = failure_endpoint(frame, config.duration_s)
    if config.record_every_s is None or "shaft_torque" not in (res.channels or {}):
        return frame, None
    n_eq = study.duration_s - study.eval_start_s  # one cycle per second: 1 Hz DEL
    k0 = int(round(study.eval_start_s / study.loads_sample_s))
    # only the valid runs are counted: a flagged run has no DEL, like its other criteria
    valid = ~frame["flagged"].to_numpy(bool)
    pick = slice(None) if valid.all() else valid  # a view when every run is valid
    shaft = res.channels["shaft_torque"][:n_valid][pick, k0:]
    tower = res.channels["tower_base_moment"][:n_valid][pick, k0:]
    return frame, (shaft, tower, study.woehler_shaft, study.woehler_tower, n_eq)


def add_dels(frame: pd.DataFrame, dels) -> pd.DataFrame:
    """The DELs of the chunk's valid rows (``dels``: those of its unflagged rows, in order, as
    ``run_rows`` hands them to ``loads.chunk_dels``); NaN for a flagged run, like its other criteria."""
    valid = ~frame["flagged"].to_numpy(bool)
    for column, d in zip(("del_shaft_torque", "del_tower_base_moment"), dels):
        if len(d) != valid.sum():
            raise ValueError(f"add_dels: {len(d)} DELs for the {valid.sum()} valid rows of the chunk")
        full = np.full(len(frame), np.nan)
        full[valid] = d
        frame[column] = full
    return frame


def compute_chunk(study: Study, label: str, rows: pd.DataFrame) -> pd.DataFrame:
    """The finished rows of one chunk for controller ``label``: inputs, figures and DELs. A pure
    function of its arguments (what a Dask worker runs; the study's plugins are imported first)."""
    specs = {s.label: s for s in study.controllers}
    if label not in specs:
        raise ValueError(f"controller {label!r} is not one of {list(specs)}")
    frame, dels_args = simulate_rows(study, rows, specs[label])
    if dels_args is not None:
        from ..loads import chunk_dels

        add_dels(frame, chunk_dels(*dels_args))
    return frame


# --------------------------------------------------------------------------------------------
# Chunk files
# --------------------------------------------------------------------------------------------
def chunk_path(out: Path, label: str, index: int) -> Path:
    return Path(out) / "chunks" / f"{label}__{index:06d}.parquet"


def _chunk_meta(fingerprint: str, label: str, index: int, rows: pd.DataFrame) -> dict:
    samples = rows["sample"].to_numpy()
    return {"fingerprint": fingerprint, "controller": label, "index": int(index), "rows": int(len(rows)),
            "first_sample": int(samples[0]), "last_sample": int(samples[-1]), "rows_digest": table_digest(rows)}


def frame_digest(frame: pd.DataFrame) -> str:
    """The digest of every column of a chunk as its file holds it (inputs and figures): the frame
    as read back from Parquet (``pyarrow`` -> pandas), so that writing and reading agree."""
    import pyarrow as pa

    return table_digest(pa.Table.from_pandas(frame, preserve_index=False).to_pandas())


def write_chunk(out: Path, fingerprint: str, label: str, index: int, rows: pd.DataFrame, frame: pd.DataFrame) -> Path:
    meta = {**_chunk_meta(fingerprint, label, index, rows), "frame_digest": frame_digest(frame)}
    return _io.write_parquet(chunk_path(out, label, index), frame, {META_KEY: json.dumps(meta)})


def chunk_problem(path: Path, fingerprint, label: str, index: int, rows: pd.DataFrame,
                  read_rows: bool = False) -> Optional[str]:
    """Why the chunk file at ``path`` is not chunk ``index`` of ``label`` in this run, or ``None``.
    ``fingerprint`` is the run's (or a set of those it accepts). The file's content is checked
    against the digest of every column it was written with (an edited figure is found); a file
    written before that digest existed is checked by its rows (``read_rows``)."""
    accepted = {fingerprint} if isinstance(fingerprint, str) else set(fingerprint)
    try:
        meta = json.loads(_io.read_parquet_metadata(path).get(META_KEY, "null"))
    except Exception as exc:  # an unreadable or truncated file
        return f"unreadable ({type(exc).__name__})"
    if not isinstance(meta, dict):
        return "written without chunk metadata"
    want = _chunk_meta(sorted(accepted)[0], label, index, rows)
    diff = [k for k in want if k != "fingerprint" and meta.get(k) != want[k]]
    if meta.get("fingerprint") not in accepted:
        diff.insert(0, "fingerprint")
    if diff:
        return "its " + ", ".join(f"{k} is {meta.get(k)!r}, not {want[k]!r}" for k in diff)
    if "frame_digest" in meta:
        try:
            got = frame_digest(pd.read_parquet(path))
        except Exception as exc:
            return f"unreadable ({type(exc).__name__})"
        if got != meta["frame_digest"]:
            return "its content is not what was written (a value was edited or the file damaged)"
    if read_rows:
        try:
            got = pd.read_parquet(path, columns=["controller", "sample"])
        except Exception as exc:
            return f"unreadable ({type(exc).__name__})"
        if len(got) != len(rows) or not np.array_equal(got["sample"].to_numpy(), rows["sample"].to_numpy()) or not (
                got["controller"] == label).all():
            return "its rows are not the chunk's samples"
    return None


# --------------------------------------------------------------------------------------------
# The run folder
# --------------------------------------------------------------------------------------------
def _read_meta(out: Path) -> Optional[dict]:
    meta_path = out / "study.json"
    has_chunks = any((out / "chunks").glob("*.parquet")) if (out / "chunks").is_dir() else False
    if not meta_path.exists():
        if has_chunks:
            raise ValueError(f"{out} holds chunk files but no study.json, so they cannot be checked against this "
                             f"study; remove {out / 'chunks'} (or use another --out) to start afresh")
        return None
    try:
        meta = json.loads(meta_path.read_text())
        if not isinstance(meta, dict) or "fingerprint" not in meta:
            raise ValueError("no fingerprint")
    except (OSError, ValueError) as exc:
        if has_chunks:
            raise ValueError(f"{meta_path} is unreadable ({exc}); its chunk files cannot be checked: remove "
                             f"{meta_path} and {out / 'chunks'} (or use another --out) to start afresh") from None
        return None
    return meta


def _holds_results(out: Path) -> bool:
    """Whether a run folder holds any result (a chunk file or ``results.parquet``)."""
    chunks = out / "chunks"
    return (out / "results.parquet").exists() or (chunks.is_dir() and any(chunks.glob("*.parquet")))


def prepare_folder(study: Study, out, table: Optional[pd.DataFrame] = None, kind: str = "study") -> dict:
    """Check (or start) the run folder ``out`` for ``study`` and write its ``study.json`` and
    ``inputs.parquet``; returns the metadata. A folder that holds results of another study or table
    is refused; one that holds none (a run that stopped before its first chunk) is taken over."""
    out = _io.check_output_folder(out)
    table = sample_inputs(study) if table is None else table
    fingerprint = run_fingerprint(study, kind)
    meta = {"fingerprint": fingerprint, "kind": kind, "name": study.name, "samples": int(len(table)),
            "controllers": [s.label for s in study.controllers], "thresholds": study.thresholds,
            "randomised": study.randomised, "woehler_shaft": study.woehler_shaft,
            "woehler_tower": study.woehler_tower, "chunk_size": study.chunk_size}
    old = _read_meta(out)
    if old is not None and _holds_results(out):
        if old.get("fingerprint") not in _accepted_fingerprints(study, kind):
            raise ValueError(f"{out} holds results of a different study ({old.get('name')}, "
                             f"{old.get('kind', 'study')}); use another --out")
        if old.get("chunk_size") != study.chunk_size:
            # chunks are keyed by their first sample, so a new chunk size cannot reuse them
            raise ValueError(f"{out} was run with chunk_size {old.get('chunk_size')}; resume with the same chunk size")
    from ..provenance import study_record

    meta["provenance"] = study_record(study)
    (out / "chunks").mkdir(exist_ok=True)
    _io.write_text(out / "study.json", json.dumps(meta, indent=2))
    _io.write_parquet(out / "inputs.parquet", table)
    meta["table"] = table
    return meta


class FolderLock:
    """An exclusive lock on a run folder (``.lock``): a second process on the same folder is refused
    with a message instead of both writing it."""

    def __init__(self, out: Path):
        from filelock import FileLock

        self.path = Path(out) / ".lock"
        self._lock = FileLock(str(self.path), timeout=0)

    def __enter__(self):
        from filelock import Timeout

        try:
            self._lock.acquire()
        except Timeout:
            raise ValueError(f"another jaxwind process is writing {self.path.parent} (lock {self.path}); "
                             "wait for it to finish, or use another --out") from None
        return self

    def __exit__(self, *exc):
        self._lock.release()


def _todo(out, fingerprint, study, table, kind, on_bad: Callable[[str], None]):
    accepted = _accepted_fingerprints(study, kind) | {fingerprint}
    todo = []
    for spec in study.controllers:
        for i in range(chunk_count(study, len(table))):
            path = chunk_path(out, spec.label, i)
            if path.exists():
                why = chunk_problem(path, accepted, spec.label, i, chunk_rows(study, table, i))
                if why is None:
                    continue
                if kind == "study" or "rows_digest" not in why:
                    on_bad(f"chunk {path.name} does not belong to this run ({why}): computing it again")
            todo.append((spec, i))
    return todo


def _warn(message: str) -> None:
    warnings.warn(message, RuntimeWarning, stacklevel=3)


def check_study_size(study: Study, n_rows: int) -> None:
    """Refuse a study whose sample table would not fit in memory, or whose runs would take weeks,
    before anything is drawn or written (``JAXWIND_NO_SIZE_CHECK=1`` overrides)."""
    from ..simulation import (MAX_TURBINE_STEPS, check_run_size, estimated_run_seconds, physical_memory_bytes,
                              size_check_enabled)
    from .schema import INPUTS

    if not size_check_enabled():
        return
    table_bytes = 8.0 * n_rows * (len(INPUTS) + len(study.design) + len(study.turbine_inputs) + 60)
    if table_bytes > 0.25 * physical_memory_bytes():
        raise ValueError(f"{study.name}: {n_rows:,} samples need about {table_bytes / 2**30:.3g} GiB for their table "
                         "and results, more than a quarter of this machine's memory; use fewer samples, or set "
                         "JAXWIND_NO_SIZE_CHECK=1 to run it anyway")
    config = sim_config(study)
    steps = float(n_rows) * len(study.controllers) * config.n_steps * config.substeps
    if steps > 100 * MAX_TURBINE_STEPS:
        days = (estimated_run_seconds(study.chunk_size, config) * len(study.controllers)
                * math.ceil(n_rows / study.chunk_size) / 86400)
        raise ValueError(f"{study.name}: {n_rows:,} samples x {len(study.controllers)} controllers x "
                         f"{config.n_steps * config.substeps:,} steps = {steps:.3g} turbine-steps (the limit is "
                         f"{100 * MAX_TURBINE_STEPS:.0e}), about {days:.3g} days on a CPU in chunks of "
                         f"{study.chunk_size}; use fewer samples or a shorter horizon, or set "
                         "JAXWIND_NO_SIZE_CHECK=1 to run it anyway")
    check_run_size(study.chunk_size, config, n_channels=2)


def check_inputs(study: Study, table: pd.DataFrame) -> None:
    """Build and validate what the first chunk of every controller runs (controller, torque
    controller, turbine, wind and faults of its rows; no trim, nothing compiled), so that a study
    the engine would refuse is refused before its folder is written. What only the run finds (a
    trim, a later chunk) leaves a folder without results, which the corrected study takes over."""
    from ..faults import validate_faults
    from ..parameters import default_params, validate_params

    rows = chunk_rows(study, table, 0)
    config = sim_config(study)
    for spec in study.controllers:
        try:
            inputs = build_inputs(study, rows, spec)
            params = default_params() if inputs.params is None else inputs.params
            validate_params(params)
            validate_faults(inputs.faults)
            inputs.wind.validate(config.duration_s)
            inputs.torque.validate()
            inputs.controller.validate()  # (not the binds to the turbine: the IBC's schedule costs seconds)
        except (TypeError, ValueError) as exc:
            _refuse(study, spec, exc)
    _check_dtypes(study, table, config)


def _refuse(study: Study, spec: ControllerSpec, exc: BaseException):
    from ..registry import PluginError, user_frames

    if isinstance(exc, PluginError) or user_frames(exc.__traceback__) or str(exc).startswith(study.name):
        raise exc  # a plugin's error names the plugin itself
    raise ValueError(f"{study.name}: controller {spec.label!r}: {exc}") from exc


def _check_dtypes(study: Study, table: pd.DataFrame, config) -> None:
    """``simulation.check_dtypes`` of every controller (one step traced at the first row's wind; ROSCO's
    estimator), so that a state whose dtype would change fails before the folder is written:
    jaxwind's own component as an internal error, a plugin's as its error."""
    from ..parameters import default_params
    from ..simulation import check_dtypes

    rows = chunk_rows(study, table, 0).iloc[:1]
    for spec in study.controllers:
        inputs = build_inputs(study, rows, spec)
        wind = float(rows["wind_speed"].iloc[0]) if "wind_speed" in rows else 18.0
        params = default_params() if inputs.params is None else inputs.params
        try:
            check_dtypes(inputs.controller, inputs.torque, params, config.dtype, config.control_dt, wind)
        except (TypeError, ValueError) as exc:  # a plugin's, or a controller its turbine refuses (bind)
            _refuse(study, spec, exc)


def run_study(study: Study, out, *, table: Optional[pd.DataFrame] = None, kind: str = "study",
              progress: bool = True, max_chunks: Optional[int] = None, workers_for_loads: int = 1, dask=None,
              retries: int = 3, compilation_cache=None, on_chunk: Optional[Callable[[str, int], None]] = None,
              desc: Optional[str] = None) -> Optional[Path]:
    """Run (or resume) a study into folder ``out``; returns ``out/results.parquet`` when complete.

    ``table`` replaces the study's sample table (a sweep's grid, a Sobol design: any rows with the
    sample table's columns, ``sample`` numbering them 0..n-1); ``kind`` names what the run is.
    ``max_chunks`` stops after that many new chunks. The run's fingerprint is kept in
    ``out/study.json``: resuming a different study or table into the same folder is an error,
    never a silent mix, and a chunk file that is not this run's is computed again.

    ``dask`` runs the chunks on a Dask cluster instead of this process (needs ``jaxwind[dask]``): an
    int N starts a local cluster of N single-threaded worker processes, a string is the address of a
    running scheduler, and a ``distributed.Client`` is used as it is (and left open). Each chunk is
    written here as its result arrives, so a lost worker costs only its chunk (``retries`` more
    tries if the chunk itself raised); the rows are those of a local run. Workers keep a persistent
    compilation cache under ``compilation_cache`` (default ``out/.jax_cache``, ``False`` for none)
    and use this process's ``jax_enable_x64``. A run in this process keeps its compiled programs in
    a persistent cache too (``use_compilation_cache``: by default the user's cache folder, so a
    rerun or a resumed study does not compile again; ``compilation_cache=False`` or the
    environment variable ``JAXWIND_COMPILATION_CACHE=off`` for none). ``on_chunk(label, index)`` is
    called after each chunk is written. In this process, a thread plans the next chunk (inputs,
    wind, trims) while one runs, and ``workers_for_loads`` threads count its DELs while the next
    one runs (0: each chunk's DELs in turn).
    """
    from . import cluster

    if dask is not None:
        cluster.check_dask(dask)  # fail before anything is written
    if max_chunks is not None and (isinstance(max_chunks, bool) or not isinstance(max_chunks, int) or max_chunks < 0):
        raise ValueError(f"max_chunks must be an integer >= 0, got {max_chunks!r}")
    if table is not None:
        if "sample" not in table or not np.array_equal(table["sample"].to_numpy(), np.arange(len(table))):
            raise ValueError("a run's table needs a column 'sample' numbering its rows 0..n-1")
    check_study_size(study, len(table) if table is not None else study.samples)
    if table is None:
        table = sample_inputs(study)
    check_inputs(study, table)  # before anything is written
    out = _io.check_output_folder(out)
    with FolderLock(out):
        meta = prepare_folder(study, out, table, kind)
        table, fingerprint = meta.pop("table"), meta["fingerprint"]
        missing = _todo(out, fingerprint, study, table, kind, _warn)
        todo = missing if max_chunks is None else missing[:max_chunks]
        total = len(study.controllers) * chunk_count(study, len(table))
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, initial=total - len(missing), unit="chunk", desc=desc or f"{study.name} ({kind})",
                       smoothing=0.1)
            if todo:
                bar.set_postfix_str("compiling the first chunk")

        def written(label, i):
            if bar is not None:
                bar.set_postfix_str(f"{study.chunk_size} turbines/chunk")
                bar.update(1)
            if on_chunk is not None:
                on_chunk(label, i)

        try:
            if dask is not None:
                cache = out / ".jax_cache" if compilation_cache is None else compilation_cache
                def arrived(label, i, rows, frame):
                    write_chunk(out, fingerprint, label, i, rows, frame)
                    written(label, i)

                jobs = ((spec.label, i, chunk_rows(study, table, i)) for spec, i in todo)
                cluster.run_chunks_on_dask(compute_chunk, study, jobs, dask, retries=retries, compilation_cache=cache,
                                           on_result=arrived)
            else:
                use_compilation_cache(compilation_cache)
                _run_local(study, out, fingerprint, table, todo, workers_for_loads, written)
        finally:
            if bar is not None:
                bar.close()
        return collect_results(study, out, table)


#: Values of ``JAXWIND_COMPILATION_CACHE`` that turn the persistent compilation cache off.
CACHE_OFF = ("", "0", "off", "false", "no", "none")


def default_cache_dir() -> Path:
    """The user's folder of jaxwind's persistent compilation cache: ``$XDG_CACHE_HOME/jaxwind/
    jax_cache`` (``~/.cache/jaxwind/jax_cache`` by default)."""
    import os

    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxwind" / "jax_cache"


def use_compilation_cache(cache=None, min_compile_s: float = 1.0) -> Optional[str]:
    """Turn on JAX's persistent compilation cache for the studies of this process (one sub-folder
    per CPU kind, as on Dask workers; a compiled program loaded from it is the same program, so the
    rows are the same): ``cache`` a folder, ``False`` for none, ``None`` for the environment
    variable ``JAXWIND_COMPILATION_CACHE`` (a folder, or ``off``), else a cache folder this process
    already set (``jax_compilation_cache_dir``), else ``default_cache_dir()``. ``min_compile_s``: only
    programs that took at least this long to compile are stored (the studies' 1 s keeps the
    engine's programs; 0 stores every program, for a command whose start-up is most of its run).
    Returns the folder in use, or ``None``."""
    import os

    import jax

    from .cluster import configure_worker_jax

    if cache is False:
        return None
    if cache is None:
        env = os.environ.get("JAXWIND_COMPILATION_CACHE")
        if env is not None and env.strip().lower() in CACHE_OFF:
            return None
        if env is None and jax.config.jax_compilation_cache_dir:
            return jax.config.jax_compilation_cache_dir  # the user's own cache
        cache = env or default_cache_dir()
    path = configure_worker_jax(cache)
    if path is not None:
        # by default only programs that took a while to compile (the engine's), and a bounded folder [choice]
        jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
        if jax.config.jax_compilation_cache_max_size == -1:
            jax.config.update("jax_compilation_cache_max_size", 4 * 2**30)
    return path


def _chunk_major(study: Study, todo):
    """``todo`` chunk by chunk, each chunk's controllers in the study's order: the controllers of a
    chunk run one after the other, so they share its trims and wind synthesis (kept by
    ``trim.closed_loop_trim`` and the wind models); the same chunks, the same rows."""
    order = {s.label: j for j, s in enumerate(study.controllers)}
    return sorted(todo, key=lambda item: (item[1], order[item[0].label]))


def _run_local(study, out, fingerprint, table, todo, workers_for_loads, written):
    """The chunks ``todo`` in this process, chunk by chunk (``_chunk_major``), as a pipeline of three
    threads: while a chunk runs, the next one is planned (``plan_rows``: its inputs, wind and trims)
    and the previous one's DELs are counted (``workers_for_loads`` threads; 0 counts them in turn).
    The chunks, their rows and the order in which they are written are those of running them one
    after the other."""
    import concurrent.futures as cf

    from ..loads import chunk_dels

    todo = _chunk_major(study, todo)
    config = sim_config(study)
    loads_pool = None
    if study.loads and workers_for_loads > 0 and len(todo) > 1:
        loads_pool = cf.ThreadPoolExecutor(max_workers=workers_for_loads, thread_name_prefix="jaxwind-loads")
    plan_pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="jaxwind-plan") if len(todo) > 1 else None

    def plan(item):
        spec, i = item
        rows = chunk_rows(study, table, i)
        if plan_pool is None:
            return _done(plan_rows(study, rows, spec, config))
        return plan_pool.submit(plan_rows, study, rows, spec, config)

    pending = []

    def finish(item):
        spec, i, rows, frame, fut = item
        if fut is not None:
            add_dels(frame, fut.result())
        write_chunk(out, fingerprint, spec.label, i, rows, frame)
        written(spec.label, i)

    try:
        nxt = plan(todo[0]) if todo else None
        for j, (spec, i) in enumerate(todo):
            _stop.check()  # a stop request that a finaliser swallowed (jaxwind._stop)
            chunk = nxt.result()
            nxt = plan(todo[j + 1]) if j + 1 < len(todo) else None
            frame, dels_args = run_rows(chunk)
            rows, chunk = chunk.rows, None
            fut = None
            if dels_args is not None:
                fut = loads_pool.submit(chunk_dels, *dels_args) if loads_pool is not None else _done(chunk_dels(*dels_args))
            pending.append((spec, i, rows, frame, fut))
            # only the newest chunk stays in flight: its loads are counted while the next one runs
            while len(pending) > (1 if loads_pool is not None else 0):
                finish(pending.pop(0))
        while pending:
            finish(pending.pop(0))
        _stop.check()
    except BaseException:
        # stopped (Ctrl-C, a signal) or failed in a later chunk: a chunk that was simulated is still
        # written once its DELs are counted (well under a second), then the run stops
        while pending:
            try:
                finish(pending.pop(0))
            except Exception:  # its DELs or its file failed: it is computed again on resume
                pass
        raise
    finally:
        for pool in (plan_pool, loads_pool):
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)


def _done(value):
    """A finished future holding ``value``."""
    import concurrent.futures as cf

    fut = cf.Future()
    fut.set_result(value)
    return fut


def collect_results(study: Study, out, table: Optional[pd.DataFrame] = None) -> Optional[Path]:
    """Concatenate the chunk files into ``results.parquet`` once all are present and verified
    (every chunk this run's, every (controller, sample) exactly once); ``None`` while some are
    missing."""
    out = Path(out)
    meta = _read_meta(out)
    if meta is None:
        raise ValueError(f"{out} has no study.json: it is not a run folder (run the study first)")
    if table is None:
        table = pd.read_parquet(out / "inputs.parquet") if meta.get("kind", "study") != "study" else sample_inputs(study)
    kind = meta.get("kind", "study")
    fingerprint = _accepted_fingerprints(study, kind) | {meta["fingerprint"]}
    n_chunks = chunk_count(study, len(table))
    items = [(s.label, i) for s in study.controllers for i in range(n_chunks)]
    if not all(chunk_path(out, label, i).exists() for label, i in items):
        return None
    frames = []
    for label, i in items:
        path = chunk_path(out, label, i)
        rows = chunk_rows(study, table, i)
        why = chunk_problem(path, fingerprint, label, i, rows, read_rows=True)
        if why is not None:
            raise ValueError(f"{path} is not chunk {i} of {label!r} in this run ({why}); remove it and run the "
                             "same command again to recompute it")
        frames.append(pd.read_parquet(path))
    df = pd.concat(frames, ignore_index=True)
    expected = len(study.controllers) * len(table)
    if len(df) != expected or df.duplicated(["controller", "sample"]).any():
        raise ValueError(f"{out}: the chunks hold {len(df)} rows, expected {expected} distinct (controller, sample) "
                         "pairs; remove the chunks folder and run again")
    order = {s.label: j for j, s in enumerate(study.controllers)}
    df = df.sort_values(["controller", "sample"], key=lambda c: c.map(order) if c.name == "controller" else c,
                        kind="stable").reset_index(drop=True)
    return _write_results(out, df, meta["fingerprint"])


#: The key of ``results.parquet``'s metadata: the run's fingerprint and the digest of its content.
RESULTS_KEY = "jaxwind_results"


def _write_results(out: Path, df: pd.DataFrame, fingerprint: str) -> Path:
    path = Path(out) / "results.parquet"
    meta = {"fingerprint": fingerprint, "frame_digest": frame_digest(df), "rows": int(len(df))}
    _io.write_parquet(path, df, {RESULTS_KEY: json.dumps(meta)})
    return path


def _results_problem(path: Path, fingerprint: str):
    """``(frame, None)`` when ``results.parquet`` at ``path`` is what this run wrote (its fingerprint,
    the digest of every column), else ``(None, why)``; a file written before the digest existed is
    ``(frame, "unverified")`` (checked against the chunks by the caller)."""
    try:
        meta = json.loads(_io.read_parquet_metadata(path).get(RESULTS_KEY, "null"))
        df = pd.read_parquet(path)
    except Exception as exc:  # not Parquet, truncated, or unreadable
        return None, f"is not a readable Parquet file ({type(exc).__name__}: damaged, or another format under that name)"
    if meta is None:
        return df, "unverified"
    if not isinstance(meta, dict) or meta.get("fingerprint") != fingerprint:
        return None, "was written by another run (its fingerprint is not the one of study.json)"
    if len(df) != meta.get("rows") or frame_digest(df) != meta.get("frame_digest"):
        return None, ("is not what the run wrote (a column, a value or a row was changed, removed or added since; "
                      "its digest does not match)")
    return df, None


def _rebuilt(out: Path, meta: dict):
    """The results of a run folder from its chunk files alone (``study.json``'s fingerprint,
    controllers and chunk size, the table of ``inputs.parquet``), every chunk verified as
    ``collect_results`` does: ``(frame, None)``, or ``(None, why)``."""
    try:
        table = pd.read_parquet(out / "inputs.parquet")
        labels, cs = list(meta["controllers"]), int(meta["chunk_size"])
    except Exception as exc:
        return None, f"the folder's inputs.parquet or study.json is unreadable ({type(exc).__name__})"
    frames = []
    n_chunks = math.ceil(len(table) / cs)
    for label in labels:
        for i in range(n_chunks):
            path = chunk_path(out, label, i)
            if not path.exists():
                return None, f"chunk {path.name} is missing"
            why = chunk_problem(path, meta["fingerprint"], label, i, table.iloc[i * cs:(i + 1) * cs], read_rows=True)
            if why is not None:
                return None, f"chunk {path.name} is not this run's ({why})"
            frames.append(pd.read_parquet(path))
    df = pd.concat(frames, ignore_index=True)
    order = {label: j for j, label in enumerate(labels)}
    df = df.sort_values(["controller", "sample"], key=lambda c: c.map(order) if c.name == "controller" else c,
                        kind="stable").reset_index(drop=True)
    return df, None


def verified_results(out) -> tuple:
    """``(results, notes)``: the ``results.parquet`` of run folder ``out`` once checked against the
    fingerprint of its ``study.json`` and the digest it was written with (a file written before
    that digest existed: against its chunks). A file that fails (a column removed, a value edited,
    rows duplicated, damaged, not Parquet) is rebuilt from the verified chunks and written again,
    with a note saying so; when the chunks cannot rebuild it, a ``ValueError`` naming the file. A
    folder without a run's ``study.json`` (a table written by hand) is read as it is, with a note."""
    out = Path(out)
    path = out / "results.parquet"
    if not path.is_file():
        raise ValueError(f"{path} does not exist: run `jaxwind mc STUDY.toml --out {out}` (to completion) first")
    try:
        meta = json.loads((out / "study.json").read_text())
    except (OSError, ValueError):
        meta = None
    if not isinstance(meta, dict) or "fingerprint" not in meta:
        try:
            df = pd.read_parquet(path)
        except Exception as exc:
            raise ValueError(f"{path} is not a readable Parquet file ({type(exc).__name__}: damaged, or another "
                             "format under that name)") from None
        return df, [f"{path} has no run's study.json beside it: read as it is, not checked against a run"]
    df, why = _results_problem(path, meta["fingerprint"])
    if why is None:
        return df, []
    rebuilt, why_chunks = _rebuilt(out, meta)
    if why == "unverified":  # written before results carried a digest: its chunks check it
        if rebuilt is None:
            raise ValueError(f"{path} carries no digest of the run (written before jaxwind kept one, or by another "
                             f"program) and its chunks cannot check it ({why_chunks}): run the study again with the "
                             "same --out to recompute the missing chunks")
        if frame_digest(rebuilt) == frame_digest(df):
            return df, []
        why = "is not what the run wrote (it does not hold the rows of its chunks)"
    if rebuilt is None:
        raise ValueError(f"{path} {why}, and its chunks cannot rebuild it ({why_chunks}): run the study again with "
                         f"the same --out to recompute the missing chunks")
    _write_results(out, rebuilt, meta["fingerprint"])
    return rebuilt, [f"{path} {why}: rebuilt from its {len(meta['controllers'])} controller(s)' verified chunks"]
