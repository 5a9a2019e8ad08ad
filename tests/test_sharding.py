"""Sharding the turbine axis over two CPU devices gives the same results (run in a subprocess,
because the device count must be set before JAX starts)."""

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
