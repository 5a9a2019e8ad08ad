"""The batched engine: batch = single runs, float32 ~ float64, noise, recompilation, bad input."""

import numpy as np
import pytest

import jaxwind as jw
from jaxwind import simulation
from jaxwind.plant import Measurements

P = jw.default_params()
STEP = jw.step_wind([0.0, 10.0], [17.0, 20.0])


def _batch_inputs():
    winds = np.array([[17.0, 20.0], [16.0, 19.0], [21.0, 18.0], [18.0, 18.0]])
    wind = jw.TimeSeriesWind(np.array([0.0, 10.0, 10.0, 30.0]),
                             np.repeat(winds, 2, axis=1), interp="linear")
    faults = jw.stack_faults([
        jw.no_faults(),
        jw.make_faults([{"kind": "HL", "start_s": 5, "end_s": 25, "ramp_in_s": 3}]),
        jw.make_faults([{"kind": "PW", "start_s": 2, "end_s": 12}], bias_deg=2.0, bias_window=(4, 20)),
        jw.make_faults([{"kind": "HAC", "start_s": 0, "end_s": 30}, {"kind": "PW", "start_s": 3, "end_s": 9}],
                       effectiveness=0.7, effectiveness_window=(10, 20)),
    ])
    ctrl = jw.IBC(kp=np.array([4.0, 3.0, 5.0, 4.5]), ki=np.array([1.0, 0.8, 1.2, 1.0]))
    return ctrl, wind, faults


def test_a_batch_gives_the_same_results_as_each_turbine_alone():
    ctrl, wind, faults = _batch_inputs()
    cfg = jw.SimConfig(duration_s=30.0, dtype="float64", record_every_s=0.5)
    batch = jw.simulate(ctrl, wind, faults=faults, config=cfg, key=7)
    for i in range(4):
        one = jw.simulate(jw.IBC(kp=ctrl.kp[i:i + 1], ki=ctrl.ki[i:i + 1]),
                          jw.TimeSeriesWind(wind.time_s, wind.wind_speed[i:i + 1]),
                          faults=jw.FaultSpec(*[np.asarray(f)[i:i + 1] for f in faults]),
                          config=cfg, key=7, turbine_ids=[i])
        for k in ("C1", "C2", "C3", "pitch_travel_deg", "gen_speed_rms_error"):
            np.testing.assert_allclose(one.metrics[k][0], batch.metrics[k][i], rtol=1e-10, err_msg=k)
        np.testing.assert_allclose(one.channels["gen_power"][0], batch.channels["gen_power"][i], rtol=1e-10)
    # the turbines are really different
    assert len(set(np.round(batch.metrics["C3"], 3))) == 4


def test_float32_agrees_with_float64_on_the_criteria():
    ctrl, wind, faults = _batch_inputs()
    r64 = jw.simulate(ctrl, wind, faults=faults, config=jw.SimConfig(duration_s=30.0, dtype="float64"))
    r32 = jw.simulate(ctrl, wind, faults=faults, config=jw.SimConfig(duration_s=30.0, dtype="float32"))
    for k in ("C1", "C2", "C3"):
        np.testing.assert_allclose(r32.metrics[k], r64.metrics[k], rtol=0.02, err_msg=k)
    # turbine 3 (HAC and PW at once, then 70 % effectiveness) swings its pitch from -2 to 54 deg and drops
    # into region 1; float32 follows that violent run to 1e-4 in mean power
    np.testing.assert_allclose(r32.metrics["mean_power"], r64.metrics["mean_power"], rtol=3e-4)


def test_criteria_match_a_direct_computation_on_the_recorded_channels():
    cfg = jw.SimConfig(duration_s=20.0, dtype="float64", record_every_s=0.01, eval_start_s=5.0)
    r = jw.simulate(jw.IBC(), STEP, config=cfg, faults=jw.paper_faults("none"))
    t = r.time_s
    w = t >= 5.0
    pg = r.channels["gen_power"][0][w]
    assert r.metrics["C1"][0] == pytest.approx(np.mean(np.abs(pg - 4.8e6)) / 4.8e6, rel=1e-9)
    assert r.metrics["C3"][0] == pytest.approx(np.max(np.abs(pg - 4.8e6)), rel=1e-12)
    assert r.metrics["C2"][0] == pytest.approx(np.sqrt(np.mean(r.channels["torsion_rate"][0][w] ** 2)), rel=1e-9)
    assert r.metrics["eval_time_s"][0] == pytest.approx(15.0)


def test_sensor_noise_has_the_benchmark_levels_and_belongs_to_the_turbine():
    cfg = jw.SimConfig(duration_s=20.0, dtype="float64", record_every_s=0.01)
    r = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), config=cfg, key=3, n_turbines=3, turbine_ids=[10, 11, 12])
    err = r.channels["gen_speed_meas"] - r.channels["gen_speed"]
    assert np.std(err) == pytest.approx(np.sqrt(0.05), rel=0.03)
    assert abs(np.mean(err)) < 0.01
    z = err / np.sqrt(0.05)
    kurt = np.mean(z**4) / np.mean(z**2) ** 2
    assert kurt == pytest.approx(3.0, abs=0.15)
    lag1 = np.mean(z[:, 1:] * z[:, :-1])
    assert abs(lag1) < 0.03 and abs(np.corrcoef(z[0], z[1])[0, 1]) < 0.03
    alone = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), config=cfg, key=3, turbine_ids=[11])
    # the same draws; the plant may differ in the last bit between vector widths
    np.testing.assert_allclose(alone.channels["gen_speed_meas"][0], r.channels["gen_speed_meas"][1], rtol=1e-12)
    other = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), config=cfg, key=4, turbine_ids=[11])
    assert not np.allclose(other.channels["gen_speed_meas"][0], alone.channels["gen_speed_meas"][0])


def _numpy_counter_normal(seed0, seed1, counter):
    """An independent NumPy/SciPy version of ``jaxwind._random.counter_normal`` in float64."""
    from scipy.special import erfinv

    def fmix32(x):
        x = x ^ (x >> np.uint32(16))
        x = x * np.uint32(0x85EBCA6B)
        x = x ^ (x >> np.uint32(13))
        x = x * np.uint32(0xC2B2AE35)
        return x ^ (x >> np.uint32(16))

    with np.errstate(over="ignore"):
        x = fmix32(fmix32(np.asarray(counter, np.uint32) + np.uint32(seed0)) ^ np.uint32(seed1))
    u = ((x >> np.uint32(9)).astype(np.float64) + 0.5) * (2.0 / 8388608.0) - 1.0
    return np.sqrt(2.0) * erfinv(u)


def test_block_drawn_noise_is_the_draw_of_each_step_and_channel():
    """The engine draws a block's noise in one pass: every recorded step (the first of each block of
    10) reads the draw of its own step counter and channel, ``8*step + channel`` (docs/MODEL.md 1.6),
    for each turbine by its own seeds; checked against an independent NumPy hash and inverse CDF."""
    from jaxwind._random import seeds_from_keys

    cfg = jw.SimConfig(duration_s=3.0, dtype="float64", record_every_s=0.1)
    ids = [5, 2]
    r = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), config=cfg, key=9, n_turbines=2, turbine_ids=ids)
    seeds = np.asarray(seeds_from_keys(simulation.turbine_keys(9, ids)[1]))
    steps = np.round(r.time_s / cfg.control_dt).astype(np.int64)
    assert steps[1] - steps[0] == 10 and len(steps) == 30
    ch = Measurements._fields.index("gen_speed")
    std = float(jw.default_params().sensors.gen_speed)
    for i in range(len(ids)):
        z = _numpy_counter_normal(seeds[0, i], seeds[1, i], 8 * steps + ch)
        err = r.channels["gen_speed_meas"][i] - r.channels["gen_speed"][i]
        np.testing.assert_allclose(err, std * z, rtol=1e-9, atol=1e-9)


def test_the_step_computes_the_validity_test_and_the_nussbaum_gain_once():
    """XLA fuses each select that freezes a flagged turbine with its producers: without the
    conditional in ``freeze_stage`` and the adaptive PID's stored ``N(xi)`` it recomputed the whole
    validity test and the cosine of N inside each of about 30 fused kernels of the step (about half
    the step's time). Compiled, the engine's program holds the cosine of N once."""
    cfg = jw.SimConfig(duration_s=1.0)
    prep = simulation.prepare(jw.AdaptivePID(), jw.turbulent_wind(18.0, turbulence="A"), config=cfg,
                              faults=jw.paper_faults("dynamic-change"), n_turbines=4)
    hlo = simulation._run.lower(cfg, *simulation._traced_args(jw.AdaptivePID(), prep)).compile().as_text()
    assert hlo.count(" cosine(") == 1


def test_controllers_read_only_measurements():
    assert set(jw.IBC().measured) <= set(Measurements._fields)
    assert set(jw.IBC.paper().measured) <= set(Measurements._fields)


def test_no_recompilation_for_new_values_of_the_same_shapes():
    cfg = jw.SimConfig(duration_s=3.0, dtype="float64")
    jw.simulate(jw.IBC(kp=np.array([4.0, 3.0])), jw.ConstantWind(np.array([18.0, 19.0])), config=cfg)
    before = simulation._run._cache_size()
    jw.simulate(jw.IBC(kp=np.array([2.0, 5.0])), jw.ConstantWind(np.array([21.0, 16.0])), config=cfg,
                faults=jw.make_faults([{"kind": "PW", "start_s": 1, "end_s": 2}]))
    assert simulation._run._cache_size() == before


def test_wind_file_interpolation(tmp_path):
    f = tmp_path / "wind.csv"
    f.write_text("# a wind step\ntime_s,wind_speed\n0,18\n5,18\n5,20\n7,22\n10,22\n")
    cfg = jw.SimConfig(duration_s=10.0, dtype="float64", record_every_s=0.01, noise=False)
    lin = jw.simulate(jw.IBC(), jw.load_wind_file(f), config=cfg).channels["wind_speed"][0]
    hold = jw.simulate(jw.IBC(), jw.load_wind_file(f, interp="hold"), config=cfg).channels["wind_speed"][0]
    t = np.arange(1000) * 0.01
    expected = np.where(t < 5, 18.0, np.where(t < 7, 20.0 + (t - 5), 22.0))
    np.testing.assert_allclose(lin, expected, atol=1e-9)
    assert lin[499] == 18.0 and lin[500] == 20.0 and lin[600] == pytest.approx(21.0)
    assert hold[600] == 20.0 and hold[700] == 22.0


@pytest.mark.parametrize("make, match", [
    (lambda: jw.simulate(jw.IBC(), jw.ConstantWind(-3.0)), "wind_speed must be >= 0"),
    (lambda: jw.simulate(jw.IBC(), jw.ConstantWind(float("nan"))), "wind_speed must be finite"),
    (lambda: jw.SimConfig(dt=0.0), "dt must be a finite number > 0"),
    (lambda: jw.SimConfig(dt=-0.01), "dt must be"),
    (lambda: jw.SimConfig(duration_s=10.0, control_dt=0.01, dt=0.003), "control_dt must be a positive whole multiple"),
    (lambda: jw.simulate(jw.IBC(), params=jw.replace_params(P, {"pitch.min_deg": 95.0})), "pitch.min_deg < pitch.max_deg"),
    (lambda: jw.replace_params(P, {"pitch.maximum": 3.0}), "unknown parameter 'pitch.maximum'"),
    (lambda: jw.simulate(jw.IBC(), params=jw.replace_params(P, {"drivetrain.rotor_inertia": -1.0})), "rotor_inertia"),
    (lambda: jw.simulate(jw.IBC(ki=0.0)), "controller field ki"),
    (lambda: jw.simulate(jw.IBC(), jw.TimeSeriesWind(np.array([0.0, 5.0]), np.array([18.0, 18.0])),
                         config=jw.SimConfig(duration_s=10.0)), "covers \\[0, 5\\] s but the run needs \\[0, 10\\] s"),
    (lambda: jw.simulate(jw.IBC(), jw.ConstantWind(np.array([18.0, 19.0])), n_turbines=3), "inconsistent batch sizes"),
    (lambda: jw.simulate(jw.IBC(), config=jw.SimConfig(duration_s=10.0, eval_start_s=20.0)), "eval_start_s"),
    (lambda: jw.simulate(jw.IBC(), jw.ConstantWind(9.0), torque=jw.TorqueController.as_published()),
     "no full-load trim"),
    (lambda: jw.simulate(jw.IBC(), jw.ConstantWind(2.5)), "below the cut-in wind speed 3.36 m/s"),
    (lambda: jw.simulate(jw.IBC(), torque=jw.TorqueController(filter_hz=-1.0)), "torque controller field filter_hz"),
    (lambda: jw.simulate(jw.IBC(), torque=jw.TorqueController(law="constant-speed")), "field law must be one of"),
    (lambda: jw.simulate(jw.IBC(speed_filter_hz=0.0)), "controller field speed_filter_hz"),
])
def test_bad_input_gets_a_clear_error(make, match):
    with pytest.raises(ValueError, match=match):
        make()


@pytest.mark.parametrize("text, match", [
    ("time,wind\n0,1\n", "missing column 'time_s'"),
    ("time_s,wind_speed\n0,18\n5,abc\n", "non-numeric"),
    ("time_s,wind_speed\n0,18\n5,-1\n", "wind_speed must be finite and >= 0"),
    ("time_s,wind_speed\n5,18\n0,18\n", "non-decreasing"),
])
def test_malformed_wind_file(tmp_path, text, match):
    f = tmp_path / "w.csv"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        jw.load_wind_file(f)


def test_turbulent_wind_starting_below_the_lowest_operating_point_starts_there():
    # with the torque controller's regions: partial load below rated, the cut-in trim below cut-in
    # (3.5 m/s: about half of the 40 turbulent winds start below the 3.36 m/s cut-in)
    wind = jw.turbulent_wind(np.full(40, 3.5), turbulence="A")
    r = jw.simulate(jw.IBC(), wind, config=jw.SimConfig(duration_s=5.0))
    v_cut = jw.cut_in_wind_speed(P)
    assert v_cut == pytest.approx(3.36, abs=0.01)
    assert r.trim.wind_speed.min() >= v_cut and r.trim.wind_speed.min() < v_cut + 0.05  # clamped
    assert not r.trim.full_load.any() and not r.metrics["flagged"].any()
    # the paper's full-load law alone: the trim of the rated wind
    wind = jw.turbulent_wind(np.full(40, 13.2), turbulence="A")
    r = jw.simulate(jw.IBC(), wind, torque=jw.TorqueController.as_published(), config=jw.SimConfig(duration_s=5.0))
    v_rated = jw.rated_wind_speed(P)
    assert v_rated == pytest.approx(12.75, abs=0.02)
    assert r.trim.wind_speed.min() >= v_rated  # clamped where the turbulent wind starts lower
    assert np.any(r.trim.wind_speed > 13.5) and not r.metrics["flagged"].any()


# --------------------------------------------------------------------------------------------
# One implementation of the criteria and of the plant outputs; the trim protocol
# --------------------------------------------------------------------------------------------
def test_traced_criteria_agree_with_the_reported_ones():
    wind = jw.turbulent_wind(np.array([16.0, 20.0]), "B")
    faults = jw.make_faults([{"kind": "HL", "start_s": 5.0, "end_s": 15.0}], bias_deg=2.0, bias_window=(8.0, 12.0))
    cfg = jw.SimConfig(duration_s=20.0, dtype="float64", eval_start_s=4.0)
    prep = simulation.prepare(jw.AdaptivePID(), wind, faults=faults, config=cfg, key=5)
    traced = simulation.traced_criteria(jw.AdaptivePID(), prep)
    r = jw.simulate(jw.AdaptivePID(), wind, faults=faults, config=cfg, key=5)
    for k in ("C1", "C2", "C3", "max_overspeed", "min_speed_ratio"):
        np.testing.assert_allclose(np.asarray(traced[k]), r.metrics[k], rtol=1e-12, atol=0, err_msg=k)
    np.testing.assert_array_equal(np.asarray(traced["xi_final"]), r.metrics["xi_final"])


def test_criteria_of_an_empty_window_and_a_finite_gradient_at_zero():
    import jax
    import jax.numpy as jnp

    from jaxwind import metrics as mt

    acc = mt.init(2, jnp.float64)
    for xp in (np, jnp):
        c = mt.criteria({k: xp.asarray(v) for k, v in acc.total.items()},
                        {k: xp.asarray(v) for k, v in acc.maxima.items()}, 4.8e6, 162.0, xp)
        for k in mt.CRITERIA:
            assert np.all(np.asarray(c[k]) == 0.0), (xp.__name__, k)  # not -inf, not NaN
    zero = {k: jnp.zeros(1) for k in mt.SUM_KEYS}
    g = jax.grad(lambda s: mt.criteria({**zero, "n": jnp.ones(1), "torsion_rate_sq": s}, acc.maxima,
                                       4.8e6, 162.0, jnp)["C2"].sum())(jnp.zeros(1))
    assert np.all(np.isfinite(g))
    assert float(mt.safe_sqrt(jnp.asarray(2.25))) == 1.5 and np.isnan(mt.safe_sqrt(np.nan, np))


def test_recorded_loads_are_the_plant_outputs():
    from jaxwind.plant import plant_outputs

    r = jw.simulate(jw.IBC(), jw.ConstantWind(np.array([14.0, 20.0])),
                    config=jw.SimConfig(duration_s=2.0, dtype="float64", record_every_s=0.5, noise=False))
    out = plant_outputs(r.trim.state, P)  # the first record is the state at t = 0, the trim
    for k in ("gen_power", "torsion_rate", "shaft_torque", "tower_base_moment"):
        np.testing.assert_array_equal(r.channels[k][:, 0], np.asarray(getattr(out, k)), err_msg=k)
    # at the trim the shaft carries the aerodynamic torque less the rotor friction, the tower the thrust
    d, tw = P.drivetrain, P.tower
    np.testing.assert_allclose(out.shaft_torque, r.trim.aero_torque - d.rotor_friction * r.trim.state.rotor_speed,
                               rtol=1e-9)
    np.testing.assert_allclose(out.tower_base_moment, tw.hub_height * tw.stiffness * r.trim.state.tower_position,
                               rtol=1e-12)


@jw.pytree_dataclass
class _OffsetTrimIBC(jw.IBC):
    """An IBC that starts from the closed-loop trim of a 2 m/s stronger wind."""

    def trim(self, params, wind_speed, torque):
        from jaxwind.trim import closed_loop_trim

        return closed_loop_trim(params, np.asarray(wind_speed) + 2.0, torque)


@jw.pytree_dataclass
class _DrawnConstantWind(jw.ConstantWind):
    """A constant wind that declares itself random: the engine must ask, not look at the class."""

    deterministic = False


@jw.pytree_dataclass
class _DeclaredSum(jw.SumWind):
    deterministic = True


def test_the_run_starts_from_the_controllers_trim():
    cfg = jw.SimConfig(duration_s=1.0, dtype="float64")
    r = jw.simulate(_OffsetTrimIBC(), jw.ConstantWind(18.0), config=cfg)
    np.testing.assert_array_equal(r.trim.wind_speed, [20.0])
    np.testing.assert_array_equal(r.trim.state.pitch_deg, jw.operating_point(P, [20.0]).state.pitch_deg)
    fixed = jw.simulate(jw.FixedPitch(14.0), jw.ConstantWind(18.0), config=cfg)
    np.testing.assert_array_equal(fixed.trim.state.rotor_speed, jw.trim_fixed_pitch(P, [18.0], 14.0).state.rotor_speed)


def test_the_start_below_the_cut_in_asks_the_wind_whether_it_is_deterministic():
    cfg = jw.SimConfig(duration_s=1.0, dtype="float64")
    v_cut = jw.cut_in_wind_speed(P)
    r = jw.simulate(jw.IBC(), _DrawnConstantWind(2.0), config=cfg)
    np.testing.assert_allclose(r.trim.wind_speed, [v_cut + 0.01])  # clamped: it said it is random
    with pytest.raises(ValueError, match="below the cut-in wind speed"):
        jw.simulate(jw.IBC(), jw.ConstantWind(2.0), config=cfg)
    with pytest.raises(ValueError, match="below the cut-in wind speed"):
        jw.simulate(jw.IBC(), _DeclaredSum((jw.ConstantWind(2.0),)), config=cfg)
    assert simulation.is_deterministic(jw.ConstantWind()) and not simulation.is_deterministic(
        jw.turbulent_wind(18.0, "B"))
