"""Faults as registered kinds: the benchmark's sensor faults change exactly the signal they name, a
kind registered here runs without engine edits, and the study layer's inputs and columns."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxwind as jw
from jaxwind import faults as fl
from jaxwind.plant import Measurements, measure

P = jw.default_params()
ONSET, DURATION = 10.0, 10.0


def _cfg(duration=30.0):
    return jw.SimConfig(duration_s=duration, dtype="float64", record_every_s=0.01, noise=False)


def _masks(t):
    """Strictly before the onset, strictly inside the window, strictly after its end (the boundary
    steps left out)."""
    eps = 0.015
    return t < ONSET - eps, (t > ONSET + eps) & (t < ONSET + DURATION - eps), t > ONSET + DURATION + eps


def _window(prefix):
    return {f"{prefix}_onset_s": ONSET, f"{prefix}_duration_s": DURATION}


@pytest.fixture(scope="module")
def turbulent():
    return jw.turbulent_wind(18.0, "B")


@pytest.fixture(scope="module")
def ibc_baseline(turbulent):
    return jw.simulate(jw.IBC(), turbulent, config=_cfg(), key=2)


def test_generator_speed_gain_scales_the_measurement_inside_its_window_only(turbulent, ibc_baseline):
    f = jw.make_faults(gen_speed_sensor_gain=0.9, **_window("gen_speed_sensor_gain"))
    r = jw.simulate(jw.IBC(), turbulent, faults=f, config=_cfg(), key=2)
    before, inside, after = _masks(r.time_s)
    meas, true = r.channels["gen_speed_meas"][0], r.channels["gen_speed"][0]
    np.testing.assert_allclose(meas[inside], 0.9 * true[inside], rtol=1e-14)
    np.testing.assert_array_equal(meas[before | after], true[before | after])  # noise off: the true value
    # the true speed, and everything else, is untouched until the closed loop reacts after the onset
    for k in ("gen_speed", "pitch_deg", "gen_torque", "pitch_meas_deg"):
        np.testing.assert_array_equal(r.channels[k][0][before], ibc_baseline.channels[k][0][before], err_msg=k)
    assert np.max(np.abs(true[inside] - ibc_baseline.channels["gen_speed"][0][inside])) > 0.5  # it reacts
    # the pitch sensor never sees it
    np.testing.assert_array_equal(r.channels["pitch_meas_deg"][0], r.channels["pitch_deg"][0])


@pytest.mark.parametrize("kind, value", [("pitch_sensor_stuck_deg", 5.0), ("pitch_sensor_gain", 1.2)])
def test_pitch_sensor_faults_act_on_the_measured_pitch_only(turbulent, ibc_baseline, kind, value):
    prefix = kind.removesuffix("_deg")
    f = jw.make_faults(**{kind: value}, **_window(prefix))
    r = jw.simulate(jw.IBC(), turbulent, faults=f, config=_cfg(), key=2)
    before, inside, after = _masks(r.time_s)
    meas, true = r.channels["pitch_meas_deg"][0], r.channels["pitch_deg"][0]
    expected = np.full(inside.sum(), 5.0) if kind == "pitch_sensor_stuck_deg" else 1.2 * true[inside]
    np.testing.assert_allclose(meas[inside], expected, rtol=1e-14)
    np.testing.assert_array_equal(meas[before | after], true[before | after])
    # the generator-speed measurement is the true speed throughout (noise off), and before the onset
    # the run is the fault-free one
    np.testing.assert_array_equal(r.channels["gen_speed_meas"][0], r.channels["gen_speed"][0])
    for k in ("gen_speed", "pitch_deg", "gen_speed_meas"):
        np.testing.assert_array_equal(r.channels[k][0][before], ibc_baseline.channels[k][0][before], err_msg=k)
    # the IBC schedules its gains on the measured pitch: the true pitch changes through the loop
    assert np.max(np.abs(true[inside] - ibc_baseline.channels["pitch_deg"][0][inside])) > 1e-3


def test_a_sensor_fault_is_invisible_to_a_controller_that_does_not_read_the_sensor():
    """FixedPitch reads no sensor and the torque controller only the generator speed: a pitch-sensor
    fault changes the recorded measurement and nothing else; the generator-speed gain changes the
    torque and through it the true speed."""
    cfg = _cfg(25.0)
    base = jw.simulate(jw.FixedPitch(14.0), jw.ConstantWind(18.0), config=cfg)
    stuck = jw.simulate(jw.FixedPitch(14.0), jw.ConstantWind(18.0), config=cfg,
                        faults=jw.make_faults(pitch_sensor_stuck_deg=30.0, **_window("pitch_sensor_stuck")))
    _, inside, _ = _masks(stuck.time_s)
    assert np.all(stuck.channels["pitch_meas_deg"][0][inside] == 30.0)
    for k in set(base.channels) - {"pitch_meas_deg"}:
        np.testing.assert_array_equal(stuck.channels[k], base.channels[k], err_msg=k)
    gain = jw.simulate(jw.FixedPitch(14.0), jw.ConstantWind(18.0), config=cfg,
                       faults=jw.make_faults(gen_speed_sensor_gain=1.1, **_window("gen_speed_sensor_gain")))
    assert np.max(np.abs(gain.channels["gen_torque_ref"][0][inside] - base.channels["gen_torque_ref"][0][inside])) > 100


def test_a_batch_mixes_turbines_with_and_without_sensor_faults(turbulent):
    faults = jw.stack_faults([jw.make_faults(pitch_sensor_stuck_deg=5.0, **_window("pitch_sensor_stuck")),
                              jw.no_faults()])
    assert np.isnan(faults.registered["pitch_sensor_stuck_deg"][1])
    assert faults.registered["pitch_sensor_stuck_onset_s"][1] == 400.0  # the default of the kind
    cfg = _cfg(15.0)
    both = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), faults=faults, config=cfg, n_turbines=2)
    alone = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), config=cfg, turbine_ids=[1])
    _, inside, _ = _masks(both.time_s)
    assert np.all(both.channels["pitch_meas_deg"][0][inside] == 5.0)
    np.testing.assert_allclose(both.channels["pitch_meas_deg"][1], alone.channels["pitch_meas_deg"][0], rtol=1e-12)
    np.testing.assert_allclose(both.channels["pitch_deg"][1], alone.channels["pitch_deg"][0], rtol=1e-12)


def test_no_sensor_fault_is_not_even_traced():
    meas = measure(jw.trim_rated(P, np.array([18.0])).state, np.zeros(1), np.zeros(1), P)
    assert fl.apply_sensors(jw.no_faults(), meas, 0.0, P) is meas
    f = jw.make_faults(gen_speed_sensor_gain=1.1, **_window("gen_speed_sensor_gain"))
    assert fl.apply_sensors(f, meas, 0.0, P) is not meas


# --------------------------------------------------------------------------------------------
# A kind registered here, without touching the engine
# --------------------------------------------------------------------------------------------
@jw.pytree_dataclass
class RotorSpeedProbe:
    """A fixed pitch that reports the rotor speed it measures."""

    pitch_deg: float = 14.0
    measured = ("rotor_speed",)

    def validate(self):
        pass

    def trim(self, params, wind_speed, torque):
        return jw.trim_fixed_pitch(params, wind_speed, self.pitch_deg, torque)

    def init(self, trim, params):
        return ()

    def step(self, state, meas: Measurements, params, dt):
        return state, jnp.broadcast_to(self.pitch_deg, jnp.shape(meas.rotor_speed)), {"wr_meas": meas.rotor_speed}


@pytest.fixture
def rotor_bias_kind():
    kind = fl.register_fault(
        "rotor_speed_sensor_bias", point="sensor", channel="rotor_speed",
        params=(fl.FaultParam("rotor_speed_sensor_bias", 0.0, -1.0, 1.0, "rad/s"),
                *fl.window_params("rotor_speed_sensor_bias", 5.0, 5.0)),
        apply=lambda wr, f, t, params: wr + jnp.where(
            fl.in_window(t, f["rotor_speed_sensor_bias_onset_s"], f["rotor_speed_sensor_bias_duration_s"]),
            f["rotor_speed_sensor_bias"], 0.0),
        doc="a test kind: an offset on the rotor-speed sensor")
    yield kind
    fl.unregister_fault("rotor_speed_sensor_bias")


def test_a_kind_registered_outside_the_package_runs_in_the_engine(rotor_bias_kind):
    assert "rotor_speed_sensor_bias" in fl.study_inputs()
    f = jw.make_faults(rotor_speed_sensor_bias=0.2)  # the window of its defaults: [5, 10] s
    r = jw.simulate(RotorSpeedProbe(), jw.ConstantWind(18.0), faults=f, config=_cfg(15.0))
    t, wr, wr_meas = r.time_s, r.channels["rotor_speed"][0], r.channels["wr_meas"][0]
    inside = (t > 5.015) & (t < 9.985)
    outside = (t < 4.985) | (t > 10.015)
    np.testing.assert_allclose(wr_meas[inside], wr[inside] + 0.2, rtol=1e-14)
    np.testing.assert_array_equal(wr_meas[outside], wr[outside])
    base = jw.simulate(RotorSpeedProbe(), jw.ConstantWind(18.0), config=_cfg(15.0))
    np.testing.assert_array_equal(wr, base.channels["rotor_speed"][0])  # the plant never sees it
    # from a sample table too, and its range is checked
    cols = {"rotor_speed_sensor_bias": np.array([0.0, 0.3])}
    spec = fl.faults_from_columns(cols, 2)
    np.testing.assert_array_equal(spec.registered["rotor_speed_sensor_bias_onset_s"], [5.0, 5.0])
    with pytest.raises(ValueError, match=r"faults.rotor_speed_sensor_bias must be finite and in \[-1, 1\] rad/s"):
        jw.make_faults(rotor_speed_sensor_bias=2.0)


def test_registration_errors_name_what_is_wrong(rotor_bias_kind):
    with pytest.raises(ValueError, match="already registered"):
        fl.register_fault("rotor_speed_sensor_bias", point="sensor", channel="rotor_speed",
                          params=[("x_gain", 1.0, 0.0, 2.0, "-")], apply=lambda v, f, t, p: v)
    with pytest.raises(ValueError, match="needs channel, one of"):
        fl.register_fault("bad", point="sensor", channel="wind", params=[("x_gain", 1.0, 0.0, 2.0, "-")],
                          apply=lambda v, f, t, p: v)
    with pytest.raises(ValueError, match="point must be one of"):
        fl.register_fault("bad", point="tower", params=[("x_gain", 1.0, 0.0, 2.0, "-")], apply=lambda v, f, t, p: v)
    with pytest.raises(ValueError, match="'gen_speed_sensor_gain' is already used"):
        fl.register_fault("bad", point="sensor", channel="gen_speed",
                          params=[("gen_speed_sensor_gain", 1.0, 0.0, 2.0, "-")], apply=lambda v, f, t, p: v)
    with pytest.raises(ValueError, match="unknown fault parameter 'gen_speed_gain'"):
        jw.make_faults(gen_speed_gain=1.1)
    with pytest.raises(ValueError, match=r"faults.gen_speed_sensor_gain must be finite and in \[0.1, 5\]"):
        jw.make_faults(gen_speed_sensor_gain=0.0)
    with pytest.raises(ValueError, match="that can be removed"):
        fl.unregister_fault("bias")


# --------------------------------------------------------------------------------------------
# The study layer
# --------------------------------------------------------------------------------------------
#: montecarlo.INPUTS of the fault inputs before the kinds were registered
TODAY = {
    "fault_kind": ("none", None, None, {"none", "PW", "HL", "HAC"}),
    "fault_onset_s": (400.0, 0.0, 1e7, None),
    "fault_duration_s": (200.0, 0.0, 1e7, None),
    "bias_deg": (0.0, -45.0, 45.0, None),
    "bias_onset_s": (400.0, 0.0, 1e7, None),
    "bias_duration_s": (200.0, 0.0, 1e7, None),
    "effectiveness": (1.0, 1e-3, 1.0, None),
    "effectiveness_onset_s": (700.0, 0.0, 1e7, None),
    "effectiveness_duration_s": (200.0, 0.0, 1e7, None),
}


def test_study_inputs_keep_todays_names_and_add_the_sensor_faults():
    inputs = fl.study_inputs()
    for k, v in TODAY.items():
        assert inputs[k] == v, k
    assert inputs["pitch_sensor_stuck_deg"][0] is None
    assert inputs["pitch_sensor_gain"][0] == 1.0 and inputs["gen_speed_sensor_gain"][0] == 1.0
    for prefix in ("pitch_sensor_stuck", "pitch_sensor_gain", "gen_speed_sensor_gain"):
        assert inputs[f"{prefix}_onset_s"][1:3] == (0.0, 1e7) and f"{prefix}_duration_s" in inputs


def test_faults_from_columns_equals_the_hand_built_spec():
    n = 3
    cols = {"fault_kind": np.array(["PW", "none", "HAC"], dtype=object),
            "fault_onset_s": np.array([100.0, 200.0, 300.0]),
            "bias_deg": np.array([1.0, 0.0, -2.0]), "bias_onset_s": np.array([50.0, 60.0, 70.0]),
            "bias_duration_s": np.array([10.0, 20.0, 30.0]),
            "effectiveness": np.array([0.5, 1.0, 0.9])}  # no fault_duration_s, no effectiveness window
    expected = jw.FaultSpec(
        dc_kind=np.array([[1], [0], [3]], np.int32), dc_start_s=np.array([[100.0], [200.0], [300.0]]),
        dc_end_s=np.array([[300.0], [400.0], [500.0]]), dc_ramp_in_s=np.zeros((n, 1)), dc_ramp_out_s=np.zeros((n, 1)),
        bias_deg=np.array([1.0, 0.0, -2.0]), bias_start_s=np.array([50.0, 60.0, 70.0]),
        bias_end_s=np.array([60.0, 80.0, 100.0]), effectiveness=np.array([0.5, 1.0, 0.9]),
        effectiveness_start_s=np.full(n, 700.0), effectiveness_end_s=np.full(n, 900.0))
    got = fl.faults_from_columns(cols, n)
    assert got.registered == ()
    for name in jw.FaultSpec._fields[:-1]:
        a, b = getattr(got, name), getattr(expected, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    # a sensor kind joins only where some turbine has it; its missing columns take the defaults
    cols["gen_speed_sensor_gain"] = np.array([1.0, 0.9, 1.0])
    cols["pitch_sensor_gain"] = np.ones(n)
    cols["pitch_sensor_stuck_deg"] = np.array([None, None, None], dtype=object)
    got = fl.faults_from_columns(cols, n)
    assert set(got.registered) == {"gen_speed_sensor_gain", "gen_speed_sensor_gain_onset_s",
                                   "gen_speed_sensor_gain_duration_s"}
    np.testing.assert_array_equal(got.registered["gen_speed_sensor_gain"], [1.0, 0.9, 1.0])
    np.testing.assert_array_equal(got.registered["gen_speed_sensor_gain_onset_s"], np.full(n, 400.0))
    # and it runs as built
    r = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), faults=got, config=jw.SimConfig(duration_s=1.0))
    assert not r.metrics["flagged"].any()
    with pytest.raises(ValueError, match="faults.effectiveness must lie in"):
        fl.faults_from_columns({"effectiveness": np.array([0.0])}, 1)


def test_fault_kind_codes_come_from_one_table():
    assert fl.FAULT_KINDS == {"none": 0, "PW": 1, "HL": 2, "HAC": 3}
    assert fl.kind_code("hydraulic-leak") == 2 and fl.kind_code("hac") == 3 and fl.kind_code(1) == 1
    with pytest.raises(ValueError, match="allowed: none, PW, HL, HAC"):
        fl.kind_code("XX")
    with pytest.raises(ValueError, match=r"integer codes 0\.\.3"):
        fl.validate_faults(jw.make_faults()._replace(dc_kind=np.array([4], np.int32)))
    assert [k.point for k in fl.fault_kinds()][:3] == ["actuator", "pitch_command", "pitch_command"]
