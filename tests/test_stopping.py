"""Stopping a run (issue 26): a long compiled run goes in segments of about a second
(``simulation.run_segments``) with the same figures bit for bit; Ctrl-C, SIGTERM and SIGHUP end
``jaxwind`` within seconds with one line and exit code 128 + the signal, also during the imports,
and ``mc`` keeps its chunks without a crash at exit."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import jaxwind as jw
from jaxwind import simulation as sim


# --------------------------------------------------------------------------------------------
# Segments: the figures of the whole-horizon scan
# --------------------------------------------------------------------------------------------
def _run(n, config):
    wind = jw.turbulent_wind(np.linspace(12.0, 22.0, n), turbulence="B")
    return jw.simulate(jw.IBC(), wind, faults=jw.paper_faults("dynamic-change"), config=config, key=3)


def _assert_same(a, b):
    for k in a.metrics:
        assert np.array_equal(np.asarray(a.metrics[k]), np.asarray(b.metrics[k]), equal_nan=True), k
    if a.channels is not None:
        assert set(a.channels) == set(b.channels)
        for k in a.channels:
            assert np.array_equal(a.channels[k], b.channels[k], equal_nan=True), k
        assert np.array_equal(a.time_s, b.time_s)
    for u, v in zip(np.array(a.final_state), np.array(b.final_state)):
        assert np.array_equal(u, v)


def test_segments_give_the_whole_horizon_bit_for_bit(monkeypatch):
    # 25 s recorded every 0.1 s: 250 blocks of 10 steps, in 63 segments of 4 (the last one padded
    # past the horizon), against the whole horizon in one scan
    config = jw.SimConfig(duration_s=25.0, record_every_s=0.1, dtype="float32")
    n = 3
    n_blocks = int(np.ceil(config.n_steps / config.steps_per_block))
    monkeypatch.setattr(sim, "SEGMENT_SECONDS", 1e9)
    assert sim.segment_blocks(n, config) == n_blocks == 250
    whole = _run(n, config)
    per_block = sim.estimated_run_seconds(n, config) / config.n_steps * config.steps_per_block
    monkeypatch.setattr(sim, "SEGMENT_SECONDS", 4.5 * per_block)
    seg = sim.segment_blocks(n, config)
    assert seg == 4 and 63 * seg > n_blocks
    done = []
    segmented = jw.simulate(jw.IBC(), jw.turbulent_wind(np.linspace(12.0, 22.0, n), turbulence="B"),
                            faults=jw.paper_faults("dynamic-change"), config=config, key=3, on_progress=done.append)
    _assert_same(whole, segmented)
    assert len(done) == 63 and done[-1] == pytest.approx(config.duration_s) and np.all(np.diff(done) > 0)
    assert np.isfinite(whole.metrics["C1"]).all() and whole.channels["gen_speed"].shape == (n, 250)


@pytest.mark.parametrize("n_blocks", [1, 2, 7, 25, 600, 997])
@pytest.mark.parametrize("target", [1, 3, 50, 10**6])
def test_segments_cover_the_horizon_with_little_padding(monkeypatch, n_blocks, target):
    config = jw.SimConfig(duration_s=float(n_blocks), dtype="float32")  # 100-step blocks of 1 s
    per_block = sim.estimated_run_seconds(1, config) / n_blocks
    monkeypatch.setattr(sim, "SEGMENT_SECONDS", (target + 0.5) * per_block)
    seg = sim.segment_blocks(1, config)
    n_seg = int(np.ceil(n_blocks / seg))
    assert 1 <= seg <= max(target, 1) or seg == n_blocks
    assert n_seg * seg >= n_blocks and n_seg * seg - n_blocks < n_seg  # under one padded block per segment
    if target >= n_blocks:
        assert seg == n_blocks  # a short run stays one scan


def test_a_single_turbine_is_estimated_far_slower_per_turbine_than_a_batch():
    config = jw.SimConfig(duration_s=100.0)
    one = sim.estimated_run_seconds(1, config)
    batch = sim.estimated_run_seconds(1000, config) / 1000
    assert one > 50 * batch


# --------------------------------------------------------------------------------------------
# Signals, in a subprocess as a user runs jaxwind
# --------------------------------------------------------------------------------------------
#: A test run in the background (nohup, `&`) has SIGINT/SIGHUP ignored, and jaxwind keeps a signal that
#: it finds ignored ignored (as nohup asks): the child gets the defaults a terminal gives, then execs
#: jaxwind (an exec keeps them; no preexec_fn, which would fork this multithreaded process).
_WITH_DEFAULT_SIGNALS = ("import os, signal, sys\n"
                         "for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):\n"
                         "    signal.signal(s, signal.SIG_DFL)\n"
                         "os.execv(sys.executable, [sys.executable, '-m', 'jaxwind.cli', *sys.argv[1:]])\n")


def _start(args, cwd, **kw):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-c", _WITH_DEFAULT_SIGNALS, *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


class _Reader:
    """Collects a pipe's text in a thread; ``wait_for(text)`` until it appears."""

    def __init__(self, pipe):
        self.text = ""
        self._t = threading.Thread(target=self._read, args=(pipe,), daemon=True)
        self._t.start()

    def _read(self, pipe):
        for line in pipe:
            self.text += line

    def wait_for(self, text, proc, timeout):
        t0 = time.monotonic()
        while text not in self.text:
            if proc.poll() is not None or time.monotonic() - t0 > timeout:
                return False
            time.sleep(0.1)
        return True

    def join(self):
        self._t.join(timeout=5)


def _no_crash(text):
    assert "Traceback" not in text and "Segmentation" not in text and "Fatal Python error" not in text, text


@pytest.mark.skipif(not hasattr(signal, "SIGINT") or os.name != "posix", reason="POSIX signals")
def test_ctrl_c_stops_a_long_compiled_simulate_within_seconds(tmp_path):
    # 1e7 control steps of one turbine (about an hour): Ctrl-C once it runs (compiled) must end it
    out = tmp_path / "run"
    p = _start(["simulate", "--duration", "100000", "--wind-speed", "18", "--record-every", "10", "--dtype",
                "float32", "--out", str(out)], tmp_path)
    err = _Reader(p.stderr)
    try:
        # compiled and running (minutes on a loaded machine)
        assert err.wait_for("jaxwind: simulated", p, timeout=900), err.text
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        rc = p.wait(timeout=60)
        stopped_after = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    err.join()
    assert rc == 130, err.text
    assert stopped_after < 10.0, stopped_after  # segments of about a second
    lines = [ln for ln in err.text.splitlines() if not ln.startswith("jaxwind: simulated")]
    assert lines == ["jaxwind: stopped (SIGINT) before simulate finished; every file already written is complete"]
    _no_crash(err.text)
    assert not (out / "trajectory.csv").exists()


def _sigterm_caught(pid) -> bool:
    """Whether process ``pid`` catches SIGTERM (jaxwind installs its handler before the heavy imports)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
    return bool(mask & (1 << (signal.SIGTERM - 1)))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc to see when the handler is in")
def test_ctrl_c_during_the_imports_prints_one_line(tmp_path):
    p = _start(["simulate", "--duration", "10", "--out", str(tmp_path / "run")], tmp_path)
    try:
        t0 = time.monotonic()
        while not _sigterm_caught(p.pid) and p.poll() is None and time.monotonic() - t0 < 60:
            time.sleep(0.005)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    _no_crash(err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxwind: stopped (SIGINT)"), err


MC_STUDY = """
[study]
name = "stop"
samples = 8
chunk_size = 1
duration_s = 300
seed = 1

[[controllers]]
kind = "ibc"

[inputs]
wind_speed = {dist = "uniform", low = 14, high = 20}
turbulence = "B"
"""


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_sighup_to_the_process_group_ends_mc_cleanly_and_keeps_its_chunks(tmp_path):
    # as a closed terminal does: the signal reaches jaxwind and its loads worker; rc 129, no crash
    study = tmp_path / "stop.toml"
    study.write_text(MC_STUDY)
    out = tmp_path / "run"
    p = _start(["mc", str(study), "--out", str(out), "--no-progress"], tmp_path, start_new_session=True)
    err = _Reader(p.stderr)
    try:
        t0 = time.monotonic()
        first = out / "chunks" / "ibc__000000.parquet"
        while not first.exists() and p.poll() is None and time.monotonic() - t0 < 900:
            time.sleep(0.1)
        assert p.poll() is None, err.text
        os.killpg(p.pid, signal.SIGHUP)
        rc = p.wait(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    err.join()
    assert rc == 128 + signal.SIGHUP, err.text
    _no_crash(err.text)
    assert "jaxwind: stopped (SIGHUP); finished chunks are kept" in err.text
    chunks = sorted((out / "chunks").glob("*.parquet"))
    assert 1 <= len(chunks) < 8
    for c in chunks:
        assert len(pd.read_parquet(c)) == 1
    assert not (out / "results.parquet").exists()


# --------------------------------------------------------------------------------------------
# A stop is never lost (issue 36): not in a gc callback, not at any point of a study
# --------------------------------------------------------------------------------------------
SHORT_STUDY = """
[study]
name = "short"
samples = 6
chunk_size = 1
duration_s = 2
seed = 5

[[controllers]]
kind = "ibc"
"""


def _chunks_are_this_runs(out, study):
    """The folder resumes: every chunk file in it is a chunk of this study's run."""
    from jaxwind.study import runner

    files = sorted((out / "chunks").glob("*.parquet")) if (out / "chunks").is_dir() else []
    if not files:  # stopped before its first chunk (perhaps between study.json and inputs.parquet): taken over
        return 0
    table = pd.read_parquet(out / "inputs.parquet")
    fp = {runner.run_fingerprint(study)}
    for f in files:
        label, index = f.stem.rsplit("__", 1)
        assert runner.chunk_problem(f, fp, label, int(index), runner.chunk_rows(study, table, int(index))) is None
    assert not list(out.glob("**/*.tmp*"))
    return len(files)


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_a_ctrl_c_inside_a_gc_callback_still_stops_the_study(tmp_path, capsys):
    # the signal arrives while the main thread runs a garbage-collector callback (as JAX's
    # _xla_gc_callback): raised there it would be "Exception ignored" and the study would finish
    import gc

    from jaxwind import cli

    toml = tmp_path / "short.toml"
    toml.write_text(SHORT_STUDY)
    fired = []

    def _xla_gc_callback(phase, info):
        if phase == "start" and not fired:
            fired.append(1)
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs here, inside the callback
                pass

    def arm(label, i):
        gc.callbacks.append(_xla_gc_callback)
        gc.collect()
        gc.callbacks.remove(_xla_gc_callback)

    import unittest.mock as mock

    from jaxwind import study as st

    real = st.run_study

    def run_study(*a, **k):
        return real(*a, **{**k, "on_chunk": arm})

    with mock.patch("jaxwind.study.run_study", run_study):
        rc = cli.main(["mc", str(toml), "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert fired and rc == 130, err
    assert "Exception ignored" not in err and "stopped (SIGINT)" in err
    assert 1 <= _chunks_are_this_runs(tmp_path / "out", st.load_study(toml)) < 6


@pytest.mark.skipif(os.name != "posix", reason="POSIX signals")
def test_sigint_at_any_point_of_a_study_stops_it_with_130_and_a_resumable_folder(tmp_path):
    from jaxwind import cli
    from jaxwind import study as st

    toml = tmp_path / "short.toml"
    toml.write_text(SHORT_STUDY)
    study = st.load_study(toml)
    caught = []
    previous = signal.signal(signal.SIGINT, lambda s, f: caught.append(s))  # a late signal hits no test
    try:
        t0 = time.monotonic()
        assert cli.main(["mc", str(toml), "--out", str(tmp_path / "full"), "--no-progress"]) == 0
        whole = time.monotonic() - t0  # warm: compiled once
        t0 = time.monotonic()
        assert cli.main(["mc", str(toml), "--out", str(tmp_path / "again"), "--no-progress"]) == 0
        whole = time.monotonic() - t0
        points = np.linspace(0.0, 0.95, 12) * whole
        codes, kept = [], []
        for k, (sig, delay) in enumerate([(signal.SIGINT, d) for d in points] + [(signal.SIGTERM, 0.5 * whole)]):
            out = tmp_path / f"stop{k}"
            timer = threading.Timer(delay, os.kill, (os.getpid(), sig))
            timer.start()
            rc = cli.main(["mc", str(toml), "--out", str(out), "--no-progress"])
            timer.cancel()
            timer.join()
            codes.append((delay, rc))
            if rc == 0:  # it finished before the signal came: nothing to stop
                continue
            assert rc == 128 + sig, codes
            kept.append(_chunks_are_this_runs(out, study))
        assert sum(rc != 0 for _, rc in codes) >= 4, codes  # enough of the signals came before the end
        # a stopped folder resumes to the uninterrupted results
        out = tmp_path / "stop5"
        assert cli.main(["mc", str(toml), "--out", str(out), "--no-progress"]) == 0
        a = pd.read_parquet(out / "results.parquet")
        b = pd.read_parquet(tmp_path / "full" / "results.parquet")
        pd.testing.assert_frame_equal(a, b)
    finally:
        signal.signal(signal.SIGINT, previous)
