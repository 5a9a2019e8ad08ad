"""The generator torque controller (docs/MODEL.md 4.0): laws, switching, filters, trim below rated."""

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pytest

import jaxwind as jw
from jaxwind.aerodynamics import aero_loads
from jaxwind.plant import Measurements

P = jw.default_params()
D = P.drivetrain


def _f64(duration, **kw):
    return jw.SimConfig(duration_s=duration, noise=False, dtype="float64", **kw)


def test_kopt_of_the_benchmark_table(shared_data):
    table = jw.load_rotor_table(shared_data / "benchmark_4p8mw_aero.csv")
    assert jw.optimal_mode_gain(P._replace(rotor=table)) == pytest.approx(1.217, abs=5e-4)
    assert jw.cut_in_wind_speed(P._replace(rotor=table)) == pytest.approx(4.20, abs=0.01)


def test_kopt_comes_from_the_rotor_in_use():
    assert jw.optimal_mode_gain(P) == pytest.approx(1.236, abs=5e-4)
    # a table of the formula on a grid gives the same Kopt (to the grid's resolution)
    tsr = np.linspace(2.0, 14.0, 241)
    pitch = np.linspace(0.0, 30.0, 61)
    from jaxwind.aerodynamics import cp_formula, make_table_rotor

    cp = np.maximum(cp_formula(tsr[:, None], pitch[None, :], np), 0.0)
    table = make_table_rotor(tsr, pitch, cp)
    assert jw.optimal_mode_gain(P._replace(rotor=table)) == pytest.approx(1.236, rel=2e-3)
    # the handover speed: the Kopt law reaches rated power at 158.25 rad/s, below rated speed
    tc = jw.TorqueController().bind(P)
    assert float(tc.switch_up_speed(P)) == pytest.approx((4.8e6 / (0.98 * float(tc.kopt))) ** (1 / 3))
    assert 158.0 < float(tc.switch_up_speed(P)) < 158.5


@pytest.mark.parametrize("wind", [6.0, 9.0, 11.0])
def test_region_one_equilibrium_holds_with_the_kopt_law_and_power_balance(wind):
    trim = jw.operating_point(P, [wind])
    assert not trim.full_load[0] and trim.pitch_deg[0] == P.pitch.min_deg
    r = jw.simulate(jw.IBC(), jw.ConstantWind(wind), config=_f64(60.0, record_every_s=0.5))
    s = r.final_state
    for a, b in zip(s, trim.state):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
    kopt = float(r.torque.kopt)
    assert s.gen_torque[0] == pytest.approx(kopt * s.gen_speed[0] ** 2, rel=1e-9)  # Tg = Kopt*wg**2
    ta = aero_loads(P.rotor, P.rotor_radius, P.air_density, np.array([wind]), s.tower_velocity, s.rotor_speed,
                    s.pitch_deg, xp=np).torque
    losses = D.rotor_friction * s.rotor_speed**2 + (s.gen_torque * s.gen_speed + D.gen_friction * s.gen_speed**2) / D.efficiency
    np.testing.assert_allclose(ta * s.rotor_speed, losses, rtol=1e-8)  # Pa = friction + Pg/eta_g/eta_dt
    assert r.metrics["region_switches"][0] == 0 and r.metrics["time_full_load_s"][0] == 0
    assert np.all(r.channels["full_load"][0] == 0) and np.all(r.channels["pitch_deg"][0] == P.pitch.min_deg)
    # between cut-in and rated the rotor runs near its optimal tip-speed ratio, below it (friction)
    tsr = P.rotor_radius * s.rotor_speed[0] / wind
    assert 6.5 < tsr < 8.1


def test_friction_compensation_moves_the_rotor_towards_its_optimal_tip_speed_ratio():
    plain = jw.operating_point(P, [9.0])
    comp = jw.operating_point(P, [9.0], jw.TorqueController(friction_compensation=True))
    tsr = lambda t: P.rotor_radius * t.state.rotor_speed[0] / 9.0  # noqa: E731
    assert tsr(plain) < tsr(comp) < 8.2
    assert jw.cut_in_wind_speed(P, jw.TorqueController(friction_compensation=True)) == 3.0  # the [choice] floor
    assert jw.cut_in_wind_speed(P) == pytest.approx(3.36, abs=0.01)  # the friction needs more


class _Meas(NamedTuple):
    gen_speed: object


def test_switching_follows_the_benchmark_hysteresis():
    tc = jw.TorqueController(filter_hz=None).bind(P)
    w_up = float(tc.switch_up_speed(P))
    w_down = 162.0 - 15.0
    speeds = np.array([150.0, w_up - 0.01, w_up + 0.01, 155.0, w_down + 0.01, w_down - 0.01, 152.0, 170.0])
    expected = [False, False, True, True, True, False, False, True]
    state = jw.torque.TorqueState(None, jnp.asarray([False]), ())
    got, torques = [], []
    for w in speeds:
        state, tg, full = tc.step(state, _Meas(jnp.asarray([w])), P, 0.01)
        got.append(bool(full[0]))
        torques.append(float(tg[0]))
    assert got == expected
    kopt = float(tc.kopt)
    assert torques[0] == pytest.approx(kopt * 150.0**2)
    assert torques[3] == pytest.approx(4.8e6 / (0.98 * 155.0))  # constant power inside the hysteresis band
    assert torques[6] == pytest.approx(kopt * 152.0**2)
    assert torques[7] == pytest.approx(4.8e6 / (0.98 * 170.0))  # up again, straight from region 1 at 170


def test_constant_torque_law_holds_rated_torque_and_lets_power_follow_speed():
    tc = jw.TorqueController(law="constant-torque", filter_hz=None).bind(P)
    state = jw.torque.TorqueState(None, jnp.asarray([True]), ())
    for w in (160.0, 165.0):
        state, tg, full = tc.step(state, _Meas(jnp.asarray([w])), P, 0.01)
        assert float(tg[0]) == pytest.approx(P.rated_gen_torque) and bool(full[0])
    wind = jw.turbulent_wind(np.full(2, 18.0), turbulence="B", rotor_average=True)
    r = jw.simulate(jw.IBC(), wind, torque=jw.TorqueController(law="constant-torque"),
                    config=jw.SimConfig(duration_s=60.0, record_every_s=0.1, dtype="float64"))
    tg = r.channels["gen_torque"]
    assert np.allclose(tg, P.rated_gen_torque, rtol=1e-3)
    pg, wg = r.channels["gen_power"], r.channels["gen_speed"]
    np.testing.assert_allclose(pg, 0.98 * wg * tg, rtol=1e-12)
    assert np.corrcoef(pg.ravel(), wg.ravel())[0, 1] > 0.99


def test_speed_filter_is_the_exact_first_order_response():
    fc, dt = 1.0, 0.01
    tc = jw.TorqueController(filter_hz=fc, regions=False).bind(P)
    state = jw.torque.TorqueState(jnp.asarray([162.0]), jnp.asarray([True]), ())
    out = []
    for _ in range(100):
        state, _, _ = tc.step(state, _Meas(jnp.asarray([172.0])), P, dt)
        out.append(float(state.speed_filtered[0]))
    k = np.arange(1, 101)
    np.testing.assert_allclose(out, 162.0 + 10.0 * (1 - np.exp(-2 * np.pi * fc * dt * k)), rtol=1e-12)


def test_drivetrain_damper_is_a_band_pass_at_its_frequency():
    k, w0, dt = 1000.0, 28.0, 0.01
    tc = jw.TorqueController(filter_hz=None, regions=False, damper_gain=k).bind(P)
    n = 3000
    t = np.arange(n) * dt
    u = 162.0 + 0.5 * np.sin(w0 * t)
    state = tc.init(jw.Trim(jw.PlantState(*[np.zeros(1)] * 8)._replace(gen_speed=np.array([162.0])), None, None,
                            None, None, np.array([True])), P)
    extra = []
    for x in u:
        state, tg, _ = tc.step(state, _Meas(jnp.asarray([x])), P, dt)
        extra.append(float(tg[0]) - 4.8e6 / (0.98 * x))
    extra = np.array(extra[n // 2:])
    # unit gain at w0 (Tustin warps the peak by 0.7 %): amplitude K * 0.5 rad/s
    assert np.max(np.abs(extra)) == pytest.approx(k * 0.5, rel=0.01)
    # and no response to a constant speed: the settled state gives zero output
    state = tc.init(jw.Trim(jw.PlantState(*[np.zeros(1)] * 8)._replace(gen_speed=np.array([150.0])), None, None,
                            None, None, np.array([True])), P)
    _, tg, _ = tc.step(state, _Meas(jnp.asarray([150.0])), P, dt)
    assert float(tg[0]) == pytest.approx(4.8e6 / (0.98 * 150.0), rel=1e-12)


def test_hysteresis_prevents_chattering_in_turbulence_around_rated():
    wind = jw.turbulent_wind(np.full(8, 12.0), turbulence="B", rotor_average=True)
    cfg = jw.SimConfig(duration_s=600.0, dtype="float32")
    r = jw.simulate(jw.IBC(), wind, config=cfg, key=5)
    sw = r.metrics["region_switches"]
    # the wind crosses rated every minute or so (4-11 switches per turbine in 600 s on these seeds);
    # without the hysteresis the noisy speed chatters across it about 10,000 times
    bare = jw.simulate(jw.IBC(), wind, torque=jw.TorqueController(hysteresis_rad_s=0.0), config=cfg, key=5)
    assert np.all(sw < 20), sw
    assert np.all(100 * sw < bare.metrics["region_switches"]), (sw, bare.metrics["region_switches"])
    assert sw.sum() > 0  # the wind does cross rated: the switching is exercised
    assert not r.metrics["flagged"].any()


@jw.pytree_dataclass
class PitchAccelProbe:
    """A user-written controller: a fixed pitch command that reports the measured pitch acceleration."""

    command_deg: float = 30.0
    trim_mode = "rated"
    measured = ("gen_speed", "pitch_accel_deg")

    def validate(self):
        pass

    def init(self, trim, params):
        return ()

    def step(self, state, meas: Measurements, params, dt):
        return state, jnp.full(jnp.shape(meas.gen_speed), self.command_deg), {"ddbeta": meas.pitch_accel_deg}


def test_measured_pitch_acceleration_is_the_constrained_one():
    """Commanded far away, the actuator slews at 8 deg/s: the measured acceleration is then 0, not the
    unconstrained expression -wn**2*(beta - beta_u) - 2*wn*xi*dbeta (thousands of deg/s^2)."""
    r = jw.simulate(PitchAccelProbe(30.0), jw.ConstantWind(18.0),
                    config=_f64(3.0, record_every_s=0.01, channels=("pitch_rate_deg", "pitch_deg", "ddbeta")))
    rate, beta, ddb = (r.channels[k][0] for k in ("pitch_rate_deg", "pitch_deg", "ddbeta"))
    slewing = np.abs(rate) >= P.pitch.rate_max_deg * (1 - 1e-9)
    assert slewing.sum() > 100  # about 1.7 s of the 3 s at the limit
    assert np.all(ddb[slewing] == 0.0)
    unconstrained = -P.pitch.wn_nominal**2 * (beta - 30.0) - 2 * P.pitch.wn_nominal * P.pitch.xi_nominal * rate
    assert np.mean(np.abs(unconstrained[slewing]) > 100.0) > 0.9  # up to 1,600 deg/s^2
    # off the limits it is the actuator's own expression
    free = ~slewing & (np.arange(rate.size) > 10)
    assert free.sum() > 50
    np.testing.assert_allclose(ddb[free], unconstrained[free], rtol=1e-9, atol=1e-9)


def test_a_user_torque_controller_runs_in_the_engine():
    @jw.pytree_dataclass
    class HalfTorque:
        measured = ("gen_speed",)
        regions = False

        def validate(self):
            pass

        def init(self, trim, params):
            return ()

        def step(self, state, meas, params, dt):
            return state, 0.5 * params.rated_gen_torque + 0.0 * meas.gen_speed, jnp.ones(jnp.shape(meas.gen_speed), bool)

        def steady_torque(self, gen_speed, params, xp=np):
            return xp.broadcast_to(0.5 * params.rated_gen_torque, xp.shape(gen_speed))

        def steady_full_load(self, gen_speed, params):
            return np.ones(np.shape(gen_speed), bool)

    r = jw.simulate(jw.FixedPitch(20.0), jw.ConstantWind(18.0), torque=HalfTorque(),
                    config=_f64(5.0, record_every_s=0.1))
    np.testing.assert_allclose(r.channels["gen_torque_ref"][0], 0.5 * P.rated_gen_torque)
    np.testing.assert_allclose(r.trim.state.gen_torque, 0.5 * P.rated_gen_torque)

    @dataclasses.dataclass(frozen=True)
    class NotAPytree:
        gain: float = 1.0

    with pytest.raises(TypeError, match="must be a pytree whose leaves are numbers"):
        jw.simulate(jw.IBC(), torque=NotAPytree())


@pytest.mark.parametrize("wind", [3.5, 6.0, 12.5, 13.0, 25.0])
def test_runs_start_anywhere_from_cut_in_to_cut_out(wind):
    r = jw.simulate(jw.IBC(), jw.ConstantWind(wind), config=jw.SimConfig(duration_s=30.0, dtype="float64"))
    assert not r.metrics["flagged"][0]
    assert r.trim.full_load[0] == (wind >= jw.rated_wind_speed(P))
    assert abs(r.final_state.gen_speed[0] - r.trim.state.gen_speed[0]) < 2.0  # noise only


def test_the_as_published_plant_has_no_partial_load():
    tc = jw.TorqueController.as_published()
    assert tc.filter_hz is None and not tc.regions and tc.law == "constant-power"
    with pytest.raises(ValueError, match="no full-load trim"):
        jw.simulate(jw.IBC(), jw.ConstantWind(10.0), torque=tc)
    ibc = jw.IBC.paper()
    assert ibc.speed_filter_hz is None and not ibc.gain_schedule and ibc.measured == ("gen_speed",)
