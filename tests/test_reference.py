"""The JAX engine against an independent NumPy implementation of docs/MODEL.md."""

import numpy as np
import pytest

import jaxwind as jw
from jaxwind.reference import optimal_gain, simulate_numpy

SCALE = np.array([1, 100, 1e-3, 0.1, 0.1, 3e4, 10, 1.0])[:, None]


def _engine(ctrl, torque, v1, trim, n):
    return jw.simulate(ctrl, jw.ConstantWind(v1), torque=torque, initial_state=trim.state,
                       config=jw.SimConfig(duration_s=n * 0.01, noise=False, dtype="float64", record_every_s=0.01))


@pytest.mark.parametrize("filtered", [False, True])
def test_engine_matches_independent_numpy_implementation_after_a_wind_step(filtered):
    """Full load: the paper's raw-speed IBC and constant-power law, or both speeds filtered at 1 Hz."""
    p = jw.default_params()
    v0 = np.array([16.0, 18.0, 22.0])
    trim = jw.trim_rated(p, v0)
    v1 = v0 + np.array([2.0, -1.5, 1.0])  # a wind step at t = 0 from the trim
    n = 1500
    fc = 1.0 if filtered else None
    x_np, c1_np, c3_np, pg_np = simulate_numpy(np.array(trim.state), v1, n, pitch_filter_hz=fc, torque_filter_hz=fc)
    ctrl = jw.IBC(gain_schedule=False, speed_filter_hz=fc)
    torque = jw.TorqueController(filter_hz=fc, regions=False)
    r = _engine(ctrl, torque, v1, trim, n)
    assert np.max(np.abs(np.array(r.final_state) - x_np) / SCALE) < 1e-8
    np.testing.assert_allclose(r.channels["gen_power"][0], pg_np, rtol=1e-9)
    np.testing.assert_allclose(r.metrics["C1"], c1_np, rtol=1e-8)
    np.testing.assert_allclose(r.metrics["C3"], c3_np, rtol=1e-8)
    # the step really moved the loop
    assert np.all(np.abs(r.final_state.pitch_deg - trim.pitch_deg) > 0.5)


def test_engine_matches_numpy_through_the_region_switches():
    """Steps across rated: from partial load up into full load, and from full load down into region 1."""
    p = jw.default_params()
    assert jw.optimal_mode_gain(p) == pytest.approx(optimal_gain(), rel=1e-6)
    v0 = np.array([11.0, 12.5, 15.0, 14.0])
    trim = jw.operating_point(p, v0)
    assert list(trim.full_load) == [False, False, True, True]
    v1 = np.array([15.0, 14.0, 10.0, 11.5])
    n = 6000
    x_np, c1_np, c3_np, pg_np = simulate_numpy(np.array(trim.state), v1, n, pitch_filter_hz=1.0,
                                               torque_filter_hz=1.0, regions=True, full_load0=trim.full_load)
    r = _engine(jw.IBC(gain_schedule=False), None, v1, trim, n)
    # Kopt agrees to 4e-8 (each side finds the Cp maximum by its own search); 60 s of closed loop
    # amplify that to about 1e-6 of the scale
    assert np.max(np.abs(np.array(r.final_state) - x_np) / SCALE) < 1e-5
    np.testing.assert_allclose(r.channels["gen_power"][0], pg_np, rtol=1e-6)
    np.testing.assert_allclose(r.metrics["C1"], c1_np, rtol=1e-6)
    # every turbine changed region once
    np.testing.assert_array_equal(r.metrics["region_switches"], [1, 1, 1, 1])
    np.testing.assert_array_equal(r.channels["full_load"][:, -1], [1, 1, 0, 0])
