"""Plant physics: integration order, equilibria, actuator limits and fault dynamics."""

import numpy as np
import pytest

import jaxwind as jw
from jaxwind.aerodynamics import aero_loads
from jaxwind.faults import actuator_coefficients, fault_indices

P = jw.default_params()


def _f64(duration, **kw):
    return jw.SimConfig(duration_s=duration, noise=False, dtype="float64", **kw)


def test_rk4_converges_at_fourth_order():
    trim = jw.trim_rated(P, [18.0])
    st = trim.state._replace(gen_speed=trim.state.gen_speed * 1.002,
                             tower_velocity=trim.state.tower_velocity + 0.05,
                             gen_torque=trim.state.gen_torque * 0.997)
    ctrl = jw.FixedPitch(float(trim.pitch_deg[0]) + 0.3)
    wind = jw.step_wind([0.0, 0.4], [18.0, 19.0])

    def final(dt):
        r = jw.simulate(ctrl, wind, initial_state=st, config=_f64(2.0, dt=dt, control_dt=0.04))
        return np.array(r.final_state)[:, 0]

    ref = final(0.04 / 256)
    scale = np.array([1, 100, 1e-3, 0.1, 0.1, 3e4, 10, 1.0])
    errs = [np.max(np.abs(final(dt) - ref) / scale) for dt in (0.01, 0.005, 0.0025)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.6), orders


def test_closed_loop_trim_matches_model_table():
    winds = np.array([13, 14, 15, 16, 18, 20, 22, 25.0])
    expected = np.array([0.62, 1.52, 4.44, 9.23, 16.12, 20.98, 24.69, 28.90])
    trim = jw.trim_rated(P, winds)
    np.testing.assert_allclose(trim.pitch_deg, expected, atol=0.006)
    # the sensitivity dTa/dbeta (docs/MODEL.md 7): negative, least near 15 m/s
    wr = trim.state.rotor_speed
    h = 1e-4
    ta = lambda b: aero_loads(P.rotor, P.rotor_radius, P.air_density, winds, 0.0, wr, b, xp=np).torque  # noqa: E731
    slope = (ta(trim.pitch_deg + h) - ta(trim.pitch_deg - h)) / (2 * h)
    np.testing.assert_allclose(slope[[0, 1, 2, 3, 4, 5, 6, 7]],
                               [-5.0e5, -4.3e5, -8.3e4, -1.1e5, -2.0e5, -2.9e5, -3.9e5, -5.7e5], rtol=0.06)


def test_below_rated_closed_loop_trim_is_a_clear_error():
    with pytest.raises(ValueError, match="wind_speed 10 m/s"):
        jw.trim_rated(P, [10.0])


def test_fixed_pitch_equilibrium_holds_and_balances_power():
    pitch = jw.trim_rated(P, [18.0, 22.0]).pitch_deg - 0.1
    trim = jw.trim_fixed_pitch(P, [18.0, 22.0], pitch)
    res = jw.simulate(jw.FixedPitch(pitch), jw.ConstantWind(np.array([18.0, 22.0])), config=_f64(60.0))
    for a, b in zip(np.array(res.final_state), np.array(trim.state)):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-10)
    # nearest rated
    assert np.all(np.abs(trim.state.rotor_speed / P.rated_rotor_speed - 1) < 0.05)
    # power balance at steady state: Pa = Br*wr^2 + (Tg*wg + Bg*wg^2)/eta_dt, and Pg = eta_g*wg*Tg
    s = res.final_state
    d = P.drivetrain
    ta = aero_loads(P.rotor, P.rotor_radius, P.air_density, np.array([18.0, 22.0]), s.tower_velocity,
                    s.rotor_speed, s.pitch_deg, xp=np).torque
    pa = ta * s.rotor_speed
    losses = d.rotor_friction * s.rotor_speed**2 + (s.gen_torque * s.gen_speed + d.gen_friction * s.gen_speed**2) / d.efficiency
    np.testing.assert_allclose(pa, losses, rtol=1e-8)
    np.testing.assert_allclose(res.metrics["mean_power"], P.generator.efficiency * s.gen_speed * s.gen_torque, rtol=1e-8)
    # about 6.3 MW of aerodynamic power at rated (docs/MODEL.md 7)
    assert pa[0] == pytest.approx(6.3e6, rel=0.02)


def test_pitch_actuator_never_leaves_its_limits():
    # narrow limits so that both bounds are reached before the rotor speed drifts far
    params = jw.replace_params(P, {"pitch.min_deg": 20.0, "pitch.max_deg": 25.0})
    cfg = jw.SimConfig(duration_s=5.0, noise=False, dtype="float64", record_every_s=0.01)
    up = jw.simulate(jw.FixedPitch(150.0), jw.ConstantWind(18.0), params=params,
                     initial_state=jw.trim_rated(P, [18.0]).state._replace(pitch_deg=21.0), config=cfg)
    down = jw.simulate(jw.FixedPitch(-60.0), jw.ConstantWind(25.0), params=params,
                       initial_state=jw.trim_rated(P, [25.0]).state._replace(pitch_deg=24.0), config=cfg)
    for r in (up, down):
        assert not r.metrics["flagged"][0]
        beta, rate = r.channels["pitch_deg"][0], r.channels["pitch_rate_deg"][0]
        assert beta.min() >= 20.0 - 1e-12 and beta.max() <= 25.0 + 1e-12
        assert np.abs(rate).max() <= P.pitch.rate_max_deg
        # it slewed at the rate limit, then rests on the bound with zero rate
        assert np.isclose(np.abs(rate).max(), P.pitch.rate_max_deg)
        assert r.metrics["time_at_pitch_limit_s"][0] > 3.0 and rate[-1] == 0.0
    assert up.channels["pitch_deg"][0, -1] == 25.0 and down.channels["pitch_deg"][0, -1] == 20.0


def test_a_turbine_leaving_the_valid_range_is_flagged_and_frozen():
    """Fully feathered against the constant-power torque law, the rotor stops within seconds."""
    cfg = jw.SimConfig(duration_s=12.0, noise=False, dtype="float64")
    r = jw.simulate(jw.FixedPitch(np.array([150.0, 16.0])), jw.ConstantWind(18.0), config=cfg,
                    initial_state=jw.trim_rated(P, [18.0, 18.0]).state)
    assert list(r.metrics["flagged"]) == [True, False]
    assert r.metrics["flag_code"][0] == 5 and 5.0 < r.metrics["flag_time_s"][0] < 9.0  # stalled
    assert np.all(np.isfinite(np.array(r.final_state)))
    # a flagged run has no criteria (NaN), the other keeps its own
    assert np.isnan(r.metrics["C1"][0]) and np.isfinite(r.metrics["C1"][1]) and r.metrics["eval_time_s"][0] < 9.0


@pytest.mark.parametrize("kind, wn, xi", [("none", 11.11, 0.6), ("PW", 7.27, 0.75),
                                          ("HL", 3.42, 0.9), ("HAC", 5.73, 0.45)])
def test_dynamic_change_gives_the_second_order_step_response(kind, wn, xi):
    trim = jw.trim_rated(P, [20.0])
    beta0 = float(trim.pitch_deg[0])
    step = 0.4
    faults = jw.make_faults([{"kind": kind, "start_s": 0.0, "end_s": 100.0}])
    r = jw.simulate(jw.FixedPitch(beta0 + step), jw.ConstantWind(20.0), faults=faults,
                    initial_state=trim.state, config=_f64(4.0, record_every_s=0.01))
    t = r.time_s
    wd = wn * np.sqrt(1 - xi**2)
    analytic = beta0 + step * (1 - np.exp(-xi * wn * t) * (np.cos(wd * t) + xi / np.sqrt(1 - xi**2) * np.sin(wd * t)))
    assert np.max(np.abs(r.channels["pitch_deg"][0] - analytic)) < 1e-5
    assert np.abs(r.channels["pitch_rate_deg"][0]).max() < P.pitch.rate_max_deg  # linear regime


def test_fault_indices_and_windows_match_model():
    af1, af2 = fault_indices(P.pitch, np.array([1, 2, 3]))
    np.testing.assert_allclose(np.asarray(af1), [0.632, 1.0, 0.811], atol=1e-3)
    np.testing.assert_allclose(np.asarray(af2), [0.297, 0.878, 1.0], atol=1e-3)
    f = jw.stack_faults([jw.make_faults([{"kind": "HL", "start_s": 10, "end_s": 50, "ramp_in_s": 30, "ramp_out_s": 0}],
                                        bias_deg=3.0, bias_window=(20, 30), effectiveness=0.6,
                                        effectiveness_window=(5, 8))])
    coef = lambda t: actuator_coefficients(f, P.pitch, np.float64(t))  # noqa: E731
    wn_n2 = P.pitch.wn_nominal**2
    assert float(coef(9.0).wn2[0]) == pytest.approx(wn_n2)
    assert float(coef(25.0).wn2[0]) == pytest.approx(wn_n2 + 0.5 * (P.pitch.wn_hl**2 - wn_n2))  # half-way up the ramp
    assert float(coef(45.0).wn2[0]) == pytest.approx(P.pitch.wn_hl**2)
    assert float(coef(45.0).wnxi[0]) == pytest.approx(P.pitch.wn_hl * P.pitch.xi_hl)
    assert float(coef(51.0).wn2[0]) == pytest.approx(wn_n2)
    assert float(coef(25.0).bias_deg[0]) == 3.0 and float(coef(31.0).bias_deg[0]) == 0.0
    assert float(coef(6.0).effectiveness[0]) == 0.6 and float(coef(9.0).effectiveness[0]) == 1.0


@pytest.mark.parametrize("bad, match", [
    (dict(events=[{"kind": "XYZ"}]), "unknown fault kind"),
    (dict(events=[{"kind": "PW", "start_s": 5, "end_s": 1}]), "dc_end_s"),
    (dict(effectiveness=1.5, effectiveness_window=(0, 1)), "effectiveness"),
    (dict(effectiveness=0.0, effectiveness_window=(0, 1)), "effectiveness"),
    (dict(events=[{"kind": "PW", "onset": 3}]), "unknown fault event field"),
])
def test_bad_faults_are_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        jw.make_faults(**bad)
