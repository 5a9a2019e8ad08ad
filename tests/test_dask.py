"""Monte Carlo chunks on a local Dask cluster: the same rows as one process, resumable, and a killed
worker loses no chunk."""

import os
import sys
import time

import pandas as pd
import pytest
from distributed import Client, LocalCluster

from jaxwind import study as st
from jaxwind.study import cluster
from jaxwind.cli import main

STUDY = """
[study]
name = "d"
samples = {samples}
chunk_size = 8
duration_s = {duration}
eval_start_s = 2
seed = 5

[[controllers]]
kind = "ibc"
{second}

[inputs]
wind_speed = {{dist = "uniform", low = 15, high = 21}}
turbulence = {{dist = "choice", values = {turbulence}}}
fault_kind = {{dist = "choice", values = ["none", "PW", "HL", "HAC"]}}
fault_onset_s = {{dist = "uniform", low = 1, high = 4}}
fault_duration_s = 3
effectiveness = {{dist = "uniform", low = 0.6, high = 1.0}}

[loads]
enabled = {loads}
"""
SECOND = '[[controllers]]\nkind = "ibc"\nlabel = "ibc-soft"\nkp = 2.0\nki = 0.5'


def write_study(path, samples=24, duration=6, loads=True, two=True, turbulence='["A", "B", "C"]'):
    path.write_text(STUDY.format(samples=samples, duration=duration, loads=str(loads).lower(),
                                 second=SECOND if two else "", turbulence=turbulence))
    return path


@pytest.fixture(scope="module")
def client():
    # two single-threaded worker processes, as `jaxwind mc --dask-local 2` starts them
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": ":0"}) as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One persistent compilation cache for every cluster of this module."""
    return tmp_path_factory.mktemp("jax_cache")


@pytest.fixture(scope="module")
def run_cache():
    """The test run's own compilation cache (tests/conftest.py), where the local runs of this process
    keep their programs: workers given it load them instead of compiling them again (the tests that
    do not look at the cache's folder)."""
    return os.environ["JAXWIND_COMPILATION_CACHE"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The study with DELs, two controllers, 3 chunks each, run in this process."""
    d = tmp_path_factory.mktemp("reference")
    f = write_study(d / "s.toml")
    return f, st.run_study(st.load_study(f), d / "local", progress=False)


async def _die():
    os._exit(1)  # the worker process ends at once, with whatever chunk it is running


def chunk_bytes(out):
    return {p.name: p.read_bytes() for p in sorted((out / "chunks").glob("*.parquet"))}


def test_two_worker_cluster_writes_the_results_of_a_local_run(client, cache, reference, tmp_path):
    f, local = reference
    seen = []
    path = st.run_study(st.load_study(f), tmp_path / "dask", progress=False, dask=client,
                        compilation_cache=cache, on_chunk=lambda label, i: seen.append((label, i)))
    assert path.read_bytes() == local.read_bytes()
    assert chunk_bytes(tmp_path / "dask") == chunk_bytes(local.parent)
    pd.testing.assert_frame_equal(pd.read_parquet(path), pd.read_parquet(local), check_exact=True)
    assert sorted(seen) == [(c, i) for c in ("ibc", "ibc-soft") for i in range(3)]
    df = pd.read_parquet(path)  # with the DELs counted on the workers
    assert (df.del_shaft_torque > 0).all() and (df.del_tower_base_moment > 0).all()
    # the workers kept their compilations on disk, one folder per CPU kind
    entries = list(cache.glob("*/*-cache"))
    assert entries and all(e.parent.name == cluster.host_tag() for e in entries)


def test_resume_on_the_cluster_runs_only_the_missing_chunks(client, cache, reference, tmp_path):
    f, local = reference
    s = st.load_study(f)
    assert st.run_study(s, tmp_path / "o", progress=False, max_chunks=2) is None  # local, interrupted
    first = chunk_bytes(tmp_path / "o")
    one = []
    assert st.run_study(s, tmp_path / "o", progress=False, dask=client, compilation_cache=cache,
                        max_chunks=1, on_chunk=lambda label, i: one.append((label, i))) is None
    assert one == [("ibc", 2)] and len(chunk_bytes(tmp_path / "o")) == 3
    rest = []
    path = st.run_study(s, tmp_path / "o", progress=False, dask=client, compilation_cache=cache,
                        on_chunk=lambda label, i: rest.append((label, i)))
    assert sorted(rest) == [("ibc-soft", 0), ("ibc-soft", 1), ("ibc-soft", 2)]  # nothing ran twice
    assert {k: v for k, v in chunk_bytes(tmp_path / "o").items() if k in first} == first
    assert path.read_bytes() == local.read_bytes()


def test_killing_a_worker_loses_no_chunk(client, run_cache, tmp_path):
    # one controller, 6 chunks of ~0.6 s each on a warm worker (on this machine): when the first
    # arrives, four are left for two workers, so a chunk is in flight at the kill
    f = write_study(tmp_path / "k.toml", samples=48, duration=600, loads=False, two=False, turbulence='["off"]')
    s = st.load_study(f)
    local = st.run_study(s, tmp_path / "local", progress=False)
    pids_before = set(client.run(os.getpid).values())
    killed = {}

    def kill_a_busy_worker(label, i):
        if killed:
            return
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            busy = {w: keys for w, keys in client.processing().items() if keys}
            if busy:
                worker, keys = next(iter(busy.items()))
                killed.update(worker=worker, keys=set(keys), pid=client.run(os.getpid, workers=[worker])[worker])
                client.run(_die, workers=[worker], wait=False)
                return
            time.sleep(0.01)
        raise AssertionError("no worker was busy after the first chunk")

    path = st.run_study(s, tmp_path / "dask", progress=False, dask=client, compilation_cache=run_cache,
                        on_chunk=kill_a_busy_worker)
    assert killed and killed["pid"] in pids_before
    pd.testing.assert_frame_equal(pd.read_parquet(path), pd.read_parquet(local), check_exact=True)
    assert chunk_bytes(tmp_path / "dask") == chunk_bytes(tmp_path / "local")
    # the chunk that died with the worker went back from processing to released, and ran again
    story = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.story(*killed["keys"]))
    assert any(t[1] == "processing" and t[2] == "released" for t in story), story
    assert killed["pid"] not in set(client.run(os.getpid).values())
    client.wait_for_workers(2, timeout=120)  # the nanny restarts it


def test_a_chunk_that_raises_is_a_clear_error_and_keeps_the_others(client, run_cache, tmp_path):
    # chunk 1 alone mixes 'off' with turbulent samples (seed 15), which the engine refuses (chunk 0 is
    # checked before anything runs, so the bad chunk is a later one)
    f = write_study(tmp_path / "bad.toml", loads=False, two=False, turbulence='["off", "B"], weights = [1, 19]')
    f.write_text(f.read_text().replace("seed = 5", "seed = 15"))
    s = st.load_study(f)
    assert [list(st.sample_inputs(s).turbulence[i * 8:(i + 1) * 8]).count("off") for i in range(3)] == [0, 1, 0]
    with pytest.raises(ValueError, match="mixes 'off'"):
        st.run_study(s, tmp_path / "local", progress=False)
    with pytest.raises(ValueError, match="chunk 1 of controller 'ibc' failed on the Dask cluster.*mixes 'off'"):
        st.run_study(s, tmp_path / "dask", progress=False, dask=client, compilation_cache=run_cache, retries=1)
    written = {p.name for p in (tmp_path / "dask" / "chunks").iterdir()}
    assert written <= {"ibc__000000.parquet", "ibc__000002.parquet"}  # complete chunks only


def test_mc_command_on_a_local_dask_cluster(cache, reference, tmp_path, capsys):
    f, local = reference
    out = tmp_path / "o"
    # one worker keeps the test cheap; the cluster is started and closed by the command
    assert main(["mc", str(f), "--out", str(out), "--dask-local", "1", "--jax-cache", str(cache),
                 "--no-progress"]) == 0
    assert (out / "results.parquet").read_bytes() == local.read_bytes()
    assert "wrote" in capsys.readouterr().out


def test_mc_command_dask_options_are_checked(tmp_path, capsys, monkeypatch):
    f = write_study(tmp_path / "s.toml")
    with pytest.raises(SystemExit) as exc:  # argparse: not allowed together
        main(["mc", str(f), "--out", str(tmp_path / "o"), "--dask-local", "2", "--dask-scheduler", "tcp://h:1"])
    assert exc.value.code == 2 and "not allowed with argument" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["mc", str(f), "--out", str(tmp_path / "o"), "--dask-local", "0"])
    assert exc.value.code == 2 and "--dask-local must be an integer >= 1" in capsys.readouterr().err
    assert main(["mc", str(f), "--out", str(tmp_path / "o"), "--jax-cache", str(tmp_path / "c")]) == 2
    assert "--jax-cache applies to" in capsys.readouterr().err
    # without dask installed: a clear error, and nothing written
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["mc", str(f), "--out", str(tmp_path / "o"), "--dask-local", "2"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'jaxwind[dask]'" in err and "Traceback" not in err
    with pytest.raises(ImportError, match=r"jaxwind\[dask\]"):
        st.run_study(st.load_study(f), tmp_path / "o", dask=2)
    assert not (tmp_path / "o").exists()


def test_a_user_controller_study_runs_on_the_cluster_with_the_rows_of_one_process(client, run_cache, tmp_path):
    """The study's plugin (examples/gain_scheduled_pi/gspi.py) is imported on every worker."""
    import dataclasses
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "gain_scheduled_pi" / "study.toml"
    s = dataclasses.replace(st.load_study(example), samples=4, chunk_size=2, duration_s=10.0, eval_start_s=2.0,
                            loads=False)
    local = pd.read_parquet(st.run_study(s, tmp_path / "local", progress=False))
    remote = pd.read_parquet(st.run_study(s, tmp_path / "dask", progress=False, dask=client,
                                          compilation_cache=run_cache))
    assert set(local.controller) == {"ibc", "gs-pi"}
    pd.testing.assert_frame_equal(local, remote)


def test_a_sweep_on_the_cluster_equals_the_local_sweep(client, cache, tmp_path):
    from jaxwind import sensitivity as sens

    f = write_study(tmp_path / "s.toml", samples=3, duration=4, loads=False, two=False)
    f.write_text(f.read_text() + "\n[sweep]\nkp = [2.0, 6.0]\n")
    s = st.load_study(f)
    local = sens.run_sweep(s, tmp_path / "local", progress=False)
    remote = sens.run_sweep(s, tmp_path / "dask", progress=False, dask=client)
    assert len(local) == 6
    pd.testing.assert_frame_equal(local, remote)
