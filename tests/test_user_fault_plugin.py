"""A user's fault kind, registered by a plugin file beside a study (issue 25): the study's plugins are
imported before its tables are checked, so the kind's parameters are inputs of the study, randomised,
columns of the sample table and of ``results.parquet``, Sobol inputs of ``jaxwind sweep``, known on
every Dask worker, and listed in the report like a built-in kind's.

The kind is an offset on the generator-speed sensor. What it must change, and only that: a turbine
whose offset is 0, or whose fault window opens after the end of the run, gives bit for bit the rows
of the same turbine run without the fault; one with an active offset ``b`` has its pitch loop hold the
*measured* speed at rated, so the true generator speed settles ``b`` below rated (an RMS speed error
between b/2, the transient from onset, and b) with more pitch and less power than without it.
"""

import sys

import numpy as np
import pandas as pd
import pytest

from jaxwind import faults as fl
from jaxwind import study as st
from jaxwind.cli import main

KIND = "gen_speed_sensor_offset"
OFFSET = 8.0  # rad/s on the measured generator speed (rated: 162 rad/s)
DURATION_S, ONSET_S = 6.0, 3.0

PLUGIN = f'''
import jax.numpy as jnp

import jaxwind as jw
from jaxwind import faults as fl

jw.register_fault(
    "{KIND}", point="sensor", channel="gen_speed",
    params=(fl.FaultParam("{KIND}", 0.0, -20.0, 20.0, "rad/s"), *fl.window_params("{KIND}", 400.0, 100.0)),
    apply=lambda w, f, t, params: w + jnp.where(
        fl.in_window(t, f["{KIND}_onset_s"], f["{KIND}_duration_s"]), f["{KIND}"], 0.0),
    doc="an offset on the generator-speed sensor (rad/s)")
'''

HEAD = f"""
plugins = ["user_faults.py"]

[study]
name = "user-fault"
samples = 8
chunk_size = 4
duration_s = {DURATION_S}
eval_start_s = 2
seed = 3
sampling = "lhs"

[[controllers]]
kind = "ibc"

[loads]
enabled = false
"""
#: the offset drawn as 0 or OFFSET, its window opening inside the run or after its end (50 s)
MC_INPUTS = f"""
[inputs]
wind_speed = {{dist = "uniform", low = 15, high = 21}}
turbulence = "off"
{KIND} = {{dist = "choice", values = [0.0, {OFFSET}]}}
{KIND}_onset_s = {{dist = "choice", values = [{ONSET_S}, 50.0]}}
"""
SOBOL_INPUTS = f"""
[inputs]
wind_speed = {{dist = "uniform", low = 15, high = 21}}
turbulence = "off"
{KIND} = {{dist = "uniform", low = 0.0, high = {OFFSET}}}
{KIND}_onset_s = {ONSET_S}

[sobol]
figures = ["gen_speed_rms_error", "mean_power"]
base_samples = 4
bootstrap = 100
"""
FIGURES = ["C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "min_speed_ratio", "pitch_travel_deg",
           "mean_power", "mean_pitch_deg", "flagged"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """A study folder with the plugin beside the study files; the kind is removed afterwards, so the
    other test modules of this process see only the built-in kinds."""
    d = tmp_path_factory.mktemp("user_fault")
    (d / "user_faults.py").write_text(PLUGIN)
    (d / "mc.toml").write_text(HEAD + MC_INPUTS)
    (d / "sobol.toml").write_text(HEAD + SOBOL_INPUTS)
    yield d
    if KIND in {k.name for k in fl.fault_kinds()}:
        fl.unregister_fault(KIND)
    for name, module in list(sys.modules.items()):
        if str(getattr(module, "__file__", "") or "").startswith(str(d)):
            del sys.modules[name]


@pytest.fixture(scope="module")
def jax_cache(tmp_path_factory):
    """A persistent compilation cache for this module, this process's included, so that the Dask
    workers load the engine this process compiled instead of compiling it again (as a cluster's
    workers share one); this process's settings are restored afterwards."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    from jaxwind.study import cluster

    keep = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    path = tmp_path_factory.mktemp("jax_cache")
    cluster.configure_worker_jax(path, bool(jax.config.jax_enable_x64))
    yield path
    jax.config.update("jax_compilation_cache_dir", keep[0])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", keep[1])
    compilation_cache.reset_cache()


@pytest.fixture(scope="module")
def mc_run(folder, jax_cache):
    out = folder / "mc_out"
    assert main(["mc", str(folder / "mc.toml"), "--out", str(out), "--no-progress"]) == 0
    return out


def _without_the_fault(study, rows):
    """The same rows with the offset at its default (no fault), through the same chunk runner."""
    clean = rows[[c for c in rows.columns if c in st.INPUTS or c == "sample"]].copy()
    clean[KIND] = 0.0
    cs = study.chunk_size
    return pd.concat([st.compute_chunk(study, "ibc", clean.iloc[i:i + cs]) for i in range(0, len(clean), cs)],
                     ignore_index=True)


def test_the_kind_is_a_randomised_input_and_a_column_of_the_results(folder, mc_run):
    study = st.load_study(folder / "mc.toml")
    assert KIND in st.INPUTS and study.randomised == ["wind_speed", KIND, f"{KIND}_onset_s"]
    df = pd.read_parquet(mc_run / "results.parquet")
    for col in (KIND, f"{KIND}_onset_s", f"{KIND}_duration_s"):
        assert col in df.columns
    assert sorted(set(df[KIND])) == [0.0, OFFSET] and sorted(set(df[f"{KIND}_onset_s"])) == [ONSET_S, 50.0]
    assert (df[f"{KIND}_duration_s"] == 100.0).all()  # the kind's own default
    np.testing.assert_array_equal(df[KIND], st.sample_inputs(study)[KIND])


def test_the_fault_changes_only_what_it_should(folder, mc_run):
    study = st.load_study(folder / "mc.toml")
    df = pd.read_parquet(mc_run / "results.parquet")
    base = _without_the_fault(study, df)
    assert not base.flagged.any() and not df.flagged.any()
    active = ((df[KIND] != 0) & (df[f"{KIND}_onset_s"] < DURATION_S)).to_numpy()
    assert 0 < active.sum() < len(df)  # both kinds of turbine are drawn (LHS over the choices)
    # no fault, or a window after the end: the rows of the run without it, bit for bit
    pd.testing.assert_frame_equal(df.loc[~active, FIGURES].reset_index(drop=True),
                                  base.loc[~active, FIGURES].reset_index(drop=True), check_exact=True)
    # an active offset: the true speed settles OFFSET below rated, with more pitch and less power
    err, err0 = df.gen_speed_rms_error.to_numpy()[active], base.gen_speed_rms_error.to_numpy()[active]
    assert np.all(err0 < 0.05 * OFFSET), err0
    assert np.all((err > 0.5 * OFFSET) & (err < OFFSET)), err
    assert np.all(df.mean_pitch_deg.to_numpy()[active] > base.mean_pitch_deg.to_numpy()[active] + 0.5)
    assert np.all(df.mean_power.to_numpy()[active] < 0.99 * base.mean_power.to_numpy()[active])
    # and the report lists it among the randomised inputs, as it does a built-in kind's
    assert main(["report", str(mc_run)]) == 0
    assert "Gen speed sensor offset" in (mc_run / "report.md").read_text()


def test_the_kind_is_a_sobol_input_of_jaxwind_sweep(folder):
    out = folder / "sobol_out"
    assert main(["sweep", str(folder / "sobol.toml"), "--out", str(out), "--no-progress"]) == 0
    table = pd.read_csv(out / "sobol.csv")
    assert set(table.input) >= {"wind_speed", KIND}
    samples = pd.read_parquet(out / "sobol_samples.parquet")
    assert len(samples) == 4 * (2 + 2) and samples[KIND].between(0.0, OFFSET).all() and samples[KIND].std() > 1.0
    # the offset, not the mean wind, sets the speed error: its total index dominates
    err = table[table.output == "gen_speed_rms_error"]
    total = dict(zip(err.input, err.ST))
    assert total[KIND] > 0.8 and total[KIND] > 5 * abs(total["wind_speed"]), total
    # each run is the engine's: the error grows with the offset drawn
    rho = pd.Series(samples.gen_speed_rms_error.to_numpy()).corr(pd.Series(samples[KIND].to_numpy()), method="spearman")
    assert rho > 0.9


def test_two_dask_workers_import_the_plugin_and_give_the_local_rows(folder, mc_run, jax_cache, tmp_path):
    out = tmp_path / "dask"
    assert main(["mc", str(folder / "mc.toml"), "--out", str(out), "--no-progress", "--dask-local", "2",
                 "--jax-cache", str(jax_cache)]) == 0
    # a worker without the plugin would drop the offset columns' effect: the rows would differ
    pd.testing.assert_frame_equal(pd.read_parquet(out / "results.parquet"), pd.read_parquet(mc_run / "results.parquet"),
                                  check_exact=True)
