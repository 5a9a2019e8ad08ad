"""Study speed-ups that must not change a row: the trims and winds of a chunk reused across its
controllers (chunk by chunk), and the persistent compilation cache of study runs (issue 24)."""

import copy

import jax
import numpy as np
import pandas as pd
import pytest

import jaxwind.trim as trim_mod
import jaxwind.wind as wind_mod
from jaxwind import default_params
from jaxwind import study as st
from jaxwind.study import runner
from jaxwind.torque import TorqueController

STUDY = """
[study]
name = "reuse"
samples = 12
chunk_size = 6
duration_s = 6
eval_start_s = 2
seed = 5
dtype = "float32"

[[controllers]]
kind = "ibc"

[[controllers]]
kind = "ibc"
label = "ibc-soft"
kp = 2.0
ki = 0.5

[inputs]
wind_speed = {dist = "uniform", low = 8, high = 21}
turbulence = {dist = "choice", values = ["A", "B", "C"]}
fault_kind = {dist = "choice", values = ["none", "PW", "HL", "HAC"]}
fault_onset_s = {dist = "uniform", low = 1, high = 4}
fault_duration_s = 3
bias_deg = {dist = "normal", mean = 0, std = 1}

[thresholds]
max_overspeed = 0.01
C3 = 30000

[loads]
sample_s = 0.1
"""


def _counting(monkeypatch, obj, name):
    calls = []
    orig = getattr(obj, name)

    def counted(*a, **k):
        calls.append(1)
        return orig(*a, **k)

    monkeypatch.setattr(obj, name, counted)
    return calls


def _chunk_frames(out):
    return {p.name: pd.read_parquet(p) for p in sorted((out / "chunks").glob("*.parquet"))}


def test_chunk_by_chunk_with_reused_trims_and_winds_gives_the_same_rows(tmp_path, monkeypatch):
    f = tmp_path / "reuse.toml"
    f.write_text(STUDY)
    s = st.load_study(f)
    monkeypatch.setenv("JAXWIND_COMPILATION_CACHE", "off")
    trims = _counting(monkeypatch, trim_mod, "operating_point")
    winds = _counting(monkeypatch, wind_mod.KaimalTurbulence, "_synthesise")

    # as the runner was: controller by controller, every chunk trimmed and synthesised per controller
    with monkeypatch.context() as m:
        m.setattr(trim_mod, "TRIM_CACHE_SIZE", 0)
        m.setattr(wind_mod._SYNTHESIS, "max_entries", 0)
        m.setattr(runner, "_chunk_major", lambda study, todo: list(todo))
        wind_mod._SYNTHESIS.clear()
        trim_mod._TRIM_CACHE.clear()
        old = st.run_study(s, tmp_path / "old", progress=False, workers_for_loads=0)
    assert (len(trims), len(winds)) == (4, 4)  # 2 controllers x 2 chunks

    trims.clear()
    winds.clear()
    wind_mod._SYNTHESIS.clear()
    trim_mod._TRIM_CACHE.clear()
    new = st.run_study(s, tmp_path / "new", progress=False, workers_for_loads=0)
    assert (len(trims), len(winds)) == (2, 2)  # once per chunk, shared by its controllers

    a, b = pd.read_parquet(old), pd.read_parquet(new)
    assert len(a) == 24 and a["wind_speed"].min() < 12 < a["wind_speed"].max()  # partial and full load
    assert np.isfinite(a["del_tower_base_moment"]).any()
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    fa, fb = _chunk_frames(tmp_path / "old"), _chunk_frames(tmp_path / "new")
    assert fa.keys() == fb.keys()
    for k in fa:
        pd.testing.assert_frame_equal(fa[k], fb[k], check_exact=True)


def test_a_reused_trim_is_the_computed_trim_and_a_private_copy():
    p = default_params()
    tq = TorqueController().bind(p)
    wind = np.array([7.0, 11.0, 13.5, 20.0])
    trim_mod._TRIM_CACHE.clear()
    first = trim_mod.closed_loop_trim(p, wind, tq)
    reference = trim_mod.operating_point(p, wind, tq)
    for x, y in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(reference)):
        np.testing.assert_array_equal(x, y)
    kept = copy.deepcopy(first)
    first.state.rotor_speed[:] = -1.0  # a caller writing into its trim changes no later trim
    again = trim_mod.closed_loop_trim(p, wind.copy(), tq)
    for x, y in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(kept)):
        np.testing.assert_array_equal(x, y)
    other = trim_mod.closed_loop_trim(p, wind + 0.5, tq)  # another wind is trimmed afresh
    assert not np.array_equal(other.state.rotor_speed, kept.state.rotor_speed)
    np.testing.assert_array_equal(other.pitch_deg, trim_mod.operating_point(p, wind + 0.5, tq).pitch_deg)
    assert len(trim_mod._TRIM_CACHE) <= trim_mod.TRIM_CACHE_SIZE


def test_a_reused_wind_synthesis_is_the_synthesis_of_the_same_keys():
    turb = wind_mod.KaimalTurbulence(np.array([8.0, 15.0]), np.array([1.2, 2.0]), rotor_average=True)
    keys = jax.random.split(jax.random.key(3), 2)
    wind_mod._SYNTHESIS.clear()
    a = turb.init(keys, 2, 3000, 0.01, "float32")
    b = turb.init(keys, 2, 3000, 0.01, "float32")
    assert b.series is a.series  # reused
    fresh = turb._synthesise(keys, 2, 3000, 0.01, "float32")
    np.testing.assert_array_equal(np.asarray(a.series), np.asarray(fresh.series))
    c = turb.init(jax.random.split(jax.random.key(4), 2), 2, 3000, 0.01, "float32")  # other keys
    assert not np.array_equal(np.asarray(c.series), np.asarray(a.series))
    d = turb.init(keys, 2, 3000, 0.01, "float64")  # another dtype is another synthesis
    assert d.series.dtype == np.float64 and d.series is not a.series


@pytest.fixture
def restore_cache_config():
    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs,
              jax.config.jax_compilation_cache_max_size)
    yield
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_compilation_cache_dir", before[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", before[1])
    jax.config.update("jax_compilation_cache_max_size", before[2])
    compilation_cache.reset_cache()


def test_the_compilation_cache_of_studies_is_on_by_default_and_can_be_turned_off(tmp_path, monkeypatch,
                                                                                 restore_cache_config):
    monkeypatch.setenv("JAXWIND_COMPILATION_CACHE", "off")
    assert runner.use_compilation_cache() is None
    assert runner.use_compilation_cache(False) is None
    monkeypatch.delenv("JAXWIND_COMPILATION_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    jax.config.update("jax_compilation_cache_dir", None)
    path = runner.use_compilation_cache()
    assert path is not None and path.startswith(str(tmp_path / "xdg" / "jaxwind" / "jax_cache"))
    assert jax.config.jax_compilation_cache_dir == path
    # a folder this process already set is kept; an explicit folder or the environment's wins
    assert runner.use_compilation_cache() == path
    monkeypatch.setenv("JAXWIND_COMPILATION_CACHE", str(tmp_path / "env"))
    assert runner.use_compilation_cache().startswith(str(tmp_path / "env"))
    assert runner.use_compilation_cache(tmp_path / "mine").startswith(str(tmp_path / "mine"))


def test_runs_go_chunk_by_chunk_in_the_study_order_of_controllers(tmp_path):
    f = tmp_path / "reuse.toml"
    f.write_text(STUDY)
    s = st.load_study(f)
    specs = {x.label: x for x in s.controllers}
    todo = [(specs["ibc"], 0), (specs["ibc"], 1), (specs["ibc-soft"], 0), (specs["ibc-soft"], 1)]
    got = [(spec.label, i) for spec, i in runner._chunk_major(s, todo)]
    assert got == [("ibc", 0), ("ibc-soft", 0), ("ibc", 1), ("ibc-soft", 1)]


def test_the_pipelined_runner_plans_ahead_and_writes_the_rows_of_each_chunk_alone(tmp_path, monkeypatch):
    """While a chunk runs, the next one is planned in another thread and the previous one's DELs are
    counted in a third: every chunk file holds exactly the rows that ``compute_chunk`` gives that
    chunk alone, and the plan of the next chunk is made while the current one runs (each run waits
    for it: without the overlap it would time out)."""
    import threading

    f = tmp_path / "reuse.toml"
    f.write_text(STUDY.replace("samples = 12", "samples = 18"))
    s = st.load_study(f)
    planned, overlapped = [], []
    plan_rows, run_rows = runner.plan_rows, runner.run_rows
    order = [(c.label, 6 * i) for i in range(3) for c in s.controllers]  # chunk by chunk
    done = {key: threading.Event() for key in order}

    def plan(study, rows, spec, config=None):
        chunk = plan_rows(study, rows, spec, config)
        key = (spec.label, int(rows["sample"].iloc[0]))
        planned.append((key, threading.current_thread() is threading.main_thread()))
        done[key].set()
        return chunk

    def run(chunk):
        out = run_rows(chunk)
        j = order.index((chunk.spec.label, int(chunk.rows["sample"].iloc[0])))
        overlapped.append(j + 1 == len(order) or done[order[j + 1]].wait(timeout=30))
        return out

    monkeypatch.setattr(runner, "plan_rows", plan)
    monkeypatch.setattr(runner, "run_rows", run)
    st.run_study(s, tmp_path / "run", progress=False, workers_for_loads=1)
    assert [key for key, _ in planned] == order and not any(main for _, main in planned)
    assert len(overlapped) == 6 and all(overlapped)
    monkeypatch.setattr(runner, "plan_rows", plan_rows)
    monkeypatch.setattr(runner, "run_rows", run_rows)
    table = pd.read_parquet(tmp_path / "run" / "inputs.parquet")
    for spec in s.controllers:
        for i in range(3):
            rows = runner.chunk_rows(s, table, i)
            alone = runner.compute_chunk(s, spec.label, rows)
            got = pd.read_parquet(runner.chunk_path(tmp_path / "run", spec.label, i))
            pd.testing.assert_frame_equal(got.reset_index(drop=True), alone.reset_index(drop=True), check_exact=True)


def test_a_chunk_simulated_before_a_later_one_fails_is_still_written(tmp_path, monkeypatch):
    """The pipeline holds a simulated chunk while its DELs are counted: when the next chunk fails
    (or the run is stopped), that chunk is still written, with its DELs, before the error goes on."""
    f = tmp_path / "reuse.toml"
    f.write_text(STUDY)
    s = st.load_study(f)
    run_rows, calls = runner.run_rows, []

    def failing(chunk):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("the second chunk fails")
        return run_rows(chunk)

    monkeypatch.setattr(runner, "run_rows", failing)
    with pytest.raises(RuntimeError, match="the second chunk fails"):
        st.run_study(s, tmp_path / "run", progress=False, workers_for_loads=1)
    frames = _chunk_frames(tmp_path / "run")
    assert list(frames) == ["ibc__000000.parquet"]
    assert np.isfinite(frames["ibc__000000.parquet"]["del_tower_base_moment"]).all()
