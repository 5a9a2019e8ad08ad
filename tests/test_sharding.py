"""Sharding the turbine axis over two CPU devices gives the same results (run in a subprocess,
because the device count must be set before JAX starts)."""

import os
import subprocess
import sys
import textwrap


def test_sharded_and_unsharded_runs_agree():
    code = textwrap.dedent("""
        import jaxwind as jw
        jw.use_cpu_devices(2)
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        assert len(jax.local_devices()) == 2
        n = 16
        ctrl = jw.IBC(kp=np.linspace(3, 5, n))
        wind = jw.ConstantWind(np.linspace(15, 22, n))
        faults = jw.stack_faults([jw.make_faults([{"kind": k, "start_s": 2, "end_s": 6}])
                                  for k in ["none", "PW", "HL", "HAC"] * 4])
        cfg = jw.SimConfig(duration_s=10.0, dtype="float64", record_every_s=0.5)
        one = jw.simulate(ctrl, wind, faults=faults, config=cfg, devices=1)
        two = jw.simulate(ctrl, wind, faults=faults, config=cfg, devices=2)
        for k in ("C1", "C2", "C3", "pitch_travel_deg"):
            np.testing.assert_allclose(two.metrics[k], one.metrics[k], rtol=1e-12, err_msg=k)
        np.testing.assert_allclose(two.channels["gen_power"], one.channels["gen_power"], rtol=1e-12)
        try:
            jw.simulate(ctrl, wind, faults=faults, config=cfg, devices=3)
        except ValueError as exc:
            assert "devices must lie in [1, 2]" in str(exc)
        else:
            raise AssertionError("devices=3 was accepted")
        print("OK")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")


def test_a_long_sharded_run_compiles_one_segment_program():
    """A run long enough to go in segments, sharded over two devices: every segment runs one
    compiled program (``_init``'s accumulators are placed like the turbines' arrays, which is how
    the segments return them; left replicated, the first segment compiled a program of its own),
    and the figures are those of one device."""
    code = textwrap.dedent("""
        import jaxwind as jw
        jw.use_cpu_devices(2)
        import jax, numpy as np
        from jaxwind import simulation
        simulation.SEGMENT_SECONDS = 1e-3  # segments of one block each
        n = 8
        cfg = jw.SimConfig(duration_s=3.0, block_steps=50)
        wind = jw.ConstantWind(np.linspace(15, 22, n))
        two = jw.simulate(jw.IBC(), wind, config=cfg, devices=2)
        assert simulation.segment_blocks(n, cfg) < 6
        assert simulation._segment._cache_size() == 1, simulation._segment._cache_size()
        one = jw.simulate(jw.IBC(), wind, config=cfg, devices=1)
        for k in ("C1", "C2", "C3"):
            np.testing.assert_array_equal(two.metrics[k], one.metrics[k], err_msg=k)
        print("OK")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("OK")


_CLI_STUDY = """
[study]
name = "devices"
samples = 4
chunk_size = 4
duration_s = 20
eval_start_s = 5
seed = 3

[[controllers]]
kind = "ibc"

[[controllers]]
kind = "adaptive-pid"

[inputs]
wind_speed = {dist = "uniform", low = 13, high = 22}
turbulence = "B"
fault_kind = {dist = "choice", values = ["none", "PW", "HL"]}
fault_onset_s = 8
fault_duration_s = 6
"""


def test_mc_splits_its_chunks_over_the_devices_it_is_given_with_the_same_rows(tmp_path):
    """``jaxwind mc --devices 2`` runs each chunk over two CPU devices and says so; its rows are
    those of ``--devices 1``, every column."""
    import pandas as pd

    study = tmp_path / "devices.toml"
    study.write_text(_CLI_STUDY)
    outs = {}
    for n in (1, 2):
        run = subprocess.run([sys.executable, "-m", "jaxwind.cli", "mc", str(study), "--out", str(tmp_path / f"d{n}"),
                              "--no-progress", "--devices", str(n)], capture_output=True, text=True, timeout=300,
                             env={**os.environ, "JAXWIND_COMPILATION_CACHE": "off"})
        assert run.returncode == 0, run.stderr[-3000:]
        assert f"on {n} cpu device{'s' if n > 1 else ''};" in run.stdout, run.stdout
        outs[n] = pd.read_parquet(tmp_path / f"d{n}" / "results.parquet")
    pd.testing.assert_frame_equal(outs[1], outs[2], check_exact=True)
    assert outs[2]["flagged"].sum() < len(outs[2])  # figures to compare, not only flags


def test_devices_with_a_dask_cluster_is_refused(tmp_path, capsys):
    from jaxwind import cli

    study = tmp_path / "devices.toml"
    study.write_text(_CLI_STUDY)
    assert cli.main(["mc", str(study), "--out", str(tmp_path / "x"), "--devices", "2", "--dask-local", "1"]) != 0
    assert "--devices applies to chunks run in this process" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
