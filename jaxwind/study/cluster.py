"""Running a study's chunks on a Dask cluster (optional: ``pip install 'jaxwind[dask]'``).

The scheduler hands each chunk (its rows and the frozen study) to a worker, which runs
``runner.compute_chunk``; this process writes each finished chunk as it arrives, so a lost worker
costs only its chunk. Workers set up JAX before compiling anything (``configure_worker_jax``: the
parent's float64 setting and a persistent compilation cache per CPU kind), and import the study's
plugins before building its controllers.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

from .. import _stop


#: A run on a Dask cluster stops with a message when the cluster has had no worker for this long (s)
#: [choice: long enough for a nanny to restart a killed worker].
NO_WORKER_TIMEOUT_S = 60.0

#: ... or when no chunk has finished for this long (s), nor for 20 times the estimated time of one
#: chunk (``simulation.estimated_run_seconds``) [choice: room for the first compilation].
STALL_TIMEOUT_S = 1800.0


class ClusterError(RuntimeError):
    """The Dask cluster failed the run (a chunk raised there, every worker is gone, nothing moves);
    the chunks written so far are kept."""


def import_distributed():
    """``dask.distributed``, or an ``ImportError`` that says how to install it."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError("running a study on a Dask cluster needs dask.distributed: "
                          "pip install 'jaxwind[dask]'") from exc
    return distributed


def host_tag() -> str:
    """A name for this machine's CPU (architecture, model and instruction-set flags): compiled CPU
    code is kept apart per CPU kind, so a cache shared by unlike cluster nodes never feeds one
    node's code to another (JAX's cache key does not hold the host CPU)."""
    import hashlib
    import platform

    text = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:  # the first processor's block
                if not line.strip():
                    break
                if line.startswith(("model name", "flags", "Features", "CPU part")):
                    text += line
    except OSError:
        text += platform.processor()
    return f"{platform.machine()}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def configure_worker_jax(cache_dir=None, x64: Optional[bool] = None) -> Optional[str]:
    """Set up JAX in a worker process before it compiles anything: ``jax_enable_x64`` as given and
    a persistent compilation cache under ``cache_dir`` (one sub-folder per CPU kind; every
    compilation is kept, so a worker compiles a chunk shape once and a restarted worker loads it).
    Returns the cache folder in use, or ``None``."""
    import warnings

    import jax

    if x64 is not None:
        jax.config.update("jax_enable_x64", bool(x64))
    if not cache_dir:
        return None
    path = os.path.join(str(cache_dir), host_tag())
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        warnings.warn(f"jaxwind: no persistent compilation cache on this worker ({path}: {exc})")
        return None
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if jax.config.jax_compilation_cache_dir != path:
        from jax.experimental.compilation_cache import compilation_cache

        jax.config.update("jax_compilation_cache_dir", path)
        compilation_cache.reset_cache()  # JAX opens its cache once: reopen it in the new folder
    return path


def _worker_plugin(cache_dir, x64):
    """A ``WorkerPlugin`` that runs ``configure_worker_jax`` on every worker, also those that join
    or restart later (the scheduler keeps registered plugins)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class JaxWorkerSetup(WorkerPlugin):
        idempotent = False  # a new study may bring another cache folder

        def __init__(self, cache_dir, x64):
            self.cache_dir, self.x64 = cache_dir, x64

        def setup(self, worker):
            configure_worker_jax(self.cache_dir, self.x64)

    return JaxWorkerSetup(cache_dir, x64)


def check_dask(dask) -> None:
    distributed = import_distributed()
    if isinstance(dask, distributed.Client):
        return
    if isinstance(dask, bool) or not isinstance(dask, (int, str)):
        raise TypeError(f"dask must be a number of local workers, a scheduler address or a "
                        f"distributed.Client, got {dask!r}")
    if isinstance(dask, int) and dask < 1:
        raise ValueError(f"a local Dask cluster needs >= 1 workers, got {dask}")
    if isinstance(dask, str) and not dask.strip():
        raise ValueError("the Dask scheduler address is empty")


def connect(dask):
    """(client, things to close afterwards) for ``run_study(dask=...)``."""
    distributed = import_distributed()
    check_dask(dask)
    if isinstance(dask, distributed.Client):
        return dask, []
    if isinstance(dask, int):
        # one thread per worker: JAX runs its own threads; no dashboard, nothing on a fixed port
        cluster = distributed.LocalCluster(n_workers=dask, threads_per_worker=1, processes=True,
                                           dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
        client = distributed.Client(cluster)
        return client, [client, cluster]
    try:
        client = distributed.Client(dask)
    except OSError as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {dask!r}: {exc}") from None
    return client, [client]


def run_chunks_on_dask(compute, study, jobs, dask, *, retries, compilation_cache, on_result):
    """Run ``compute(study, label, rows)`` for each chunk ``(label, index, rows)`` of ``jobs`` on a Dask
    cluster, and call ``on_result(label, index, rows, frame)`` in this process as each one arrives
    (the runner passes ``runner.compute_chunk`` and its chunk writer: this module knows no runner)."""
    import uuid

    import jax

    distributed = import_distributed()
    client, to_close = connect(dask)
    futures = {}
    try:
        cache = str(Path(compilation_cache).absolute()) if compilation_cache else None
        client.register_plugin(_worker_plugin(cache, bool(jax.config.jax_enable_x64)),
                               name="jaxwind-jax-setup")
        run = uuid.uuid4().hex[:8]
        for label, i, rows in jobs:
            f = client.submit(compute, study, label, rows, pure=False, retries=retries,
                              key=f"jaxwind-chunk-{run}-{label}-{i:06d}")
            futures[f] = (label, i, rows)
        for f in _as_completed_or_stall(client, distributed, list(futures), _stall_timeout(study), len(futures)):
            label, i, rows = futures.pop(f)
            try:
                frame = f.result()
            except Exception as exc:
                from ..registry import PluginError

                if isinstance(exc, PluginError):  # the plugin's own message, file and line
                    raise
                msg = (f"chunk {i} of controller {label!r} failed on the Dask cluster "
                       f"({type(exc).__name__}: {exc}); the chunks written so far are kept: run again to resume")
                # a study the engine refuses stays a ValueError, as in a local run
                raise (ValueError(msg) if isinstance(exc, (ValueError, TypeError)) else ClusterError(msg)) from exc
            on_result(label, i, rows, frame)
            f.release()
    finally:
        if futures:
            client.cancel(list(futures))
        for c in to_close:
            c.close()


def _stall_timeout(study) -> float:
    """How long a run waits for the next chunk before it calls the cluster stalled (s)."""
    from ..simulation import estimated_run_seconds
    from .schema import sim_config

    return max(STALL_TIMEOUT_S, 20.0 * estimated_run_seconds(study.chunk_size, sim_config(study)))


def _as_completed_or_stall(client, distributed, futures, stall_s: float, total: int, poll_s: float = 0.5):
    """The futures as they finish, like ``distributed.as_completed``; raises ``ClusterError`` when
    the cluster has had no worker for ``NO_WORKER_TIMEOUT_S`` or no future has finished for
    ``stall_s`` (instead of waiting for ever)."""
    import time

    pending = distributed.as_completed(futures)
    last_done = time.monotonic()
    no_worker_since = None
    next_check = 0.0
    done = 0
    while not pending.is_empty():
        _stop.check()  # a stop request that a finaliser swallowed (jaxwind._stop)
        if pending.has_ready():
            for f in pending.next_batch(block=False):
                done += 1
                last_done = time.monotonic()
                yield f
            continue
        time.sleep(poll_s)
        now = time.monotonic()
        if now >= next_check:
            next_check = now + 2.0
            try:
                workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
            except Exception:  # the scheduler itself is gone
                workers = 0
            no_worker_since = None if workers else (no_worker_since or now)
        kept = f"{done} of {total} chunk(s) of this run were written and are kept"
        if no_worker_since is not None and now - no_worker_since > NO_WORKER_TIMEOUT_S:
            raise ClusterError(f"the Dask cluster has had no worker for {now - no_worker_since:.0f} s (killed, out "
                               f"of memory or never started); {kept}: start workers (or use --dask-local) and run "
                               "the same command again to resume")
        if now - last_done > stall_s:
            raise ClusterError(f"no chunk has finished on the Dask cluster for {now - last_done:.0f} s (the limit); "
                               f"{kept}: check the workers and run the same command again to resume")
