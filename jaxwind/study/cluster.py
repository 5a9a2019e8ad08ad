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
            from jaxwind.study.cluster import configure_worker_jax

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


def run_chunks_on_dask(study, out: Path, fingerprint: str, table, todo, dask, *, retries, compilation_cache,
                       on_chunk):
    """Run the chunks ``todo`` (``(ControllerSpec, index)`` pairs) of ``table`` on a Dask cluster and
    write each one into ``out`` as it arrives (``runner.compute_chunk`` on the workers)."""
    import uuid

    import jax

    from .runner import chunk_rows, compute_chunk, write_chunk

    distributed = import_distributed()
    client, to_close = connect(dask)
    futures = {}
    try:
        cache = str(Path(compilation_cache).absolute()) if compilation_cache else None
        client.register_plugin(_worker_plugin(cache, bool(jax.config.jax_enable_x64)),
                               name="jaxwind-jax-setup")
        run = uuid.uuid4().hex[:8]
        for spec, i in todo:
            rows = chunk_rows(study, table, i)
            f = client.submit(compute_chunk, study, spec.label, rows, pure=False, retries=retries,
                              key=f"jaxwind-chunk-{run}-{spec.label}-{i:06d}")
            futures[f] = (spec.label, i, rows)
        for f in distributed.as_completed(list(futures)):
            label, i, rows = futures.pop(f)
            try:
                frame = f.result()
            except Exception as exc:
                msg = (f"chunk {i} of controller {label!r} failed on the Dask cluster "
                       f"({type(exc).__name__}: {exc}); the chunks written so far are kept: run again to resume")
                # a study the engine refuses stays a ValueError, as in a local run
                raise (ValueError(msg) if isinstance(exc, (ValueError, TypeError)) else RuntimeError(msg)) from exc
            write_chunk(out, fingerprint, label, i, rows, frame)
            f.release()
            on_chunk(label, i)
    finally:
        if futures:
            client.cancel(list(futures))
        for c in to_close:
            c.close()
