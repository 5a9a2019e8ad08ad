"""The JAX engine against an independent NumPy implementation of MODEL.md."""

import numpy as np

import jaxwind as jw
from jaxwind.reference import simulate_numpy


def test_engine_matches_independent_numpy_implementation_after_a_wind_step():
    p = jw.default_params()
    v0 = np.array([16.0, 18.0, 22.0])
    trim = jw.trim_rated(p, v0)
    v1 = v0 + np.array([2.0, -1.5, 1.0])  # a wind step at t = 0 from the trim
    n = 1500
    x_np, c1_np, c3_np, pg_np = simulate_numpy(np.array(trim.state), v1, n)
    r = jw.simulate(jw.IBC(), jw.ConstantWind(v1), initial_state=trim.state,
                    config=jw.SimConfig(duration_s=n * 0.01, noise=False, dtype="float64", record_every_s=0.01))
    scale = np.array([1, 100, 1e-3, 0.1, 0.1, 3e4, 10, 1.0])[:, None]
    assert np.max(np.abs(np.array(r.final_state) - x_np) / scale) < 1e-8
    np.testing.assert_allclose(r.channels["gen_power"][0], pg_np, rtol=1e-9)
    np.testing.assert_allclose(r.metrics["C1"], c1_np, rtol=1e-8)
    np.testing.assert_allclose(r.metrics["C3"], c3_np, rtol=1e-8)
    # the step really moved the loop
    assert np.all(np.abs(r.final_state.pitch_deg - trim.pitch_deg) > 0.5)
