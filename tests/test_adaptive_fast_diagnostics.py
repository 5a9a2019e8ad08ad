"""The adaptive PID's report-only diagnostics in closed form equal what they were computed as before:
forward-mode derivatives (``jax.jvp``) of the rotor torque through ``aero_loads`` (issue 33, "Long
runs stay cheap"); and the statistics of the aux signals, kept stacked, are those of the signals."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxwind as jw  # noqa: E402
from jaxwind import plant as pl  # noqa: E402
from jaxwind.aerodynamics import (FormulaRotor, aero_loads, aero_torque_partials, cp_formula,  # noqa: E402
                                  make_table_rotor, power_coefficient, power_coefficient_partials)
from jaxwind.controllers import rotor_jerk  # noqa: E402


def _jvp_partials(params, wind, dxt, wr, beta):
    """The previous computation: ``jax.jvp`` of the rotor torque in each of (wr, beta, dxt)."""
    lim = params.limits

    def torque(w, b, v):
        return aero_loads(params.rotor, params.rotor_radius, params.air_density, wind, v, w, b,
                          rel_wind_floor=lim.rel_wind_min * 0.2, rotor_speed_floor=lim.rotor_speed_min,
                          cp_scale=params.cp_scale).torque

    prim = (wr, beta, dxt)
    one, zero = jnp.ones_like(wr), jnp.zeros_like(wr)
    return [jax.jvp(torque, prim, t)[1] for t in ((one, zero, zero), (zero, one, zero), (zero, zero, one))]


def _rotor_jerk_jvp(plant, aero, params):
    """``rotor_jerk`` as it was computed before the closed form (two jvps through ``aero_loads``)."""
    wind = aero.rel_wind + plant.tower_velocity
    lim = params.limits

    def torque(wr, beta, dxt):
        return aero_loads(params.rotor, params.rotor_radius, params.air_density, wind, dxt, wr, beta,
                          rel_wind_floor=lim.rel_wind_min * 0.2, rotor_speed_floor=lim.rotor_speed_min,
                          cp_scale=params.cp_scale).torque

    z = jnp.zeros_like(plant.rotor_speed)
    der = pl.derivatives(plant, pl.PlantInputs(wind, plant.pitch_deg, plant.gen_torque, z, z), params, aero)
    prim = (plant.rotor_speed, plant.pitch_deg, plant.tower_velocity)
    _, d_ta = jax.jvp(torque, prim, (der.rotor_speed, der.pitch_deg, der.tower_velocity))
    _, ta_beta = jax.jvp(torque, prim, (z, jnp.ones_like(z), z))
    d = params.drivetrain
    jerk = (d_ta - d.shaft_stiffness * der.torsion_angle - (d.rotor_friction + d.shaft_damping) * der.rotor_speed
            + d.shaft_damping * der.gen_speed / d.gear_ratio) / d.rotor_inertia
    return jerk, ta_beta


def _grid(params):
    """Operating points over the whole envelope: winds 3-27 m/s, rotor speeds from the floor to twice
    rated, pitch from the actuator's lower limit (-2 deg) through the formula's guard (exactly on
    it, 0 deg, too) to 45 deg, tower velocities of either sign, and the floors of Vr and wr hit exactly."""
    lim = params.limits
    wind, wr, beta, dxt = np.meshgrid(np.linspace(3.0, 27.0, 7), np.linspace(0.3, 3.2, 6),
                                      np.array([-2.0, -0.3, 0.0, 0.0, 2.5, 11.0, 23.0, 45.0]),
                                      np.array([-0.8, 0.0, 0.6]), indexing="ij")
    wind, wr, beta, dxt = (a.ravel() for a in (wind, wr, beta, dxt))
    floor_v, floor_w = lim.rel_wind_min * 0.2, lim.rotor_speed_min
    # ties and the far side of each floor: Vr = floor, Vr below it, wr = floor, wr below it
    extra_wind = np.array([floor_v + 0.4, floor_v - 0.1 + 0.4, 12.0, 12.0])
    extra_dxt = np.array([0.4, 0.4, 0.0, 0.0])
    extra_wr = np.array([1.2, 1.2, floor_w, 0.5 * floor_w])
    extra_beta = np.array([5.0, 5.0, 3.0, 3.0])
    return (np.concatenate([wind, extra_wind]), np.concatenate([dxt, extra_dxt]),
            np.concatenate([wr, extra_wr]), np.concatenate([beta, extra_beta]))


def _rotors():
    tsr = np.linspace(2.0, 14.0, 61)
    pitch = np.linspace(-2.0, 40.0, 106)
    lam, beta = np.meshgrid(tsr, pitch, indexing="ij")
    table = make_table_rotor(tsr, pitch, np.maximum(cp_formula(lam, np.maximum(beta, 0.0), np), 0.0))
    return {"formula": FormulaRotor(), "formula-unguarded": FormulaRotor(min_pitch_deg=-0.5), "table": table}


@pytest.mark.parametrize("rotor", ["formula", "formula-unguarded", "table"])
@pytest.mark.parametrize("cp_scale", [1.0, 0.9])
def test_torque_partials_equal_jvp(rotor, cp_scale):
    """The closed-form partials of the rotor torque equal jax.jvp's over the envelope, to 1e-10
    relative to the derivatives' scale, ties at the floors and the pitch guard included."""
    p = jw.default_params()._replace(rotor=_rotors()[rotor], cp_scale=cp_scale)
    wind, dxt, wr, beta = _grid(p)
    if rotor == "table":  # a point on a grid line of the table, and one beyond each edge
        wind, dxt = np.append(wind, [15.0, 15.0, 15.0]), np.append(dxt, [0.0, 0.0, 0.0])
        wr, beta = np.append(wr, [1.5, 1.5, 3.0]), np.append(beta, [p.rotor.pitch_deg[40], 41.0, 10.0])
    aero = pl.loads(pl.PlantState(wr, wr * 97.0, 0 * wr, 0 * wr, dxt, 0 * wr, beta, 0 * wr), wind, p)
    lim = p.limits
    got = aero_torque_partials(p.rotor, p.rotor_radius, p.air_density, aero.rel_wind, wr, beta, aero.tsr, aero.torque,
                               rel_wind_floor=lim.rel_wind_min * 0.2, rotor_speed_floor=lim.rotor_speed_min,
                               cp_scale=p.cp_scale)
    ref = _jvp_partials(p, wind, dxt, wr, beta)
    for name, g, r in zip(("dTa/dwr", "dTa/dbeta", "dTa/ddxt"), got, ref):
        g, r = np.asarray(g), np.asarray(r)
        scale = np.max(np.abs(r))
        assert scale > 0, name
        np.testing.assert_allclose(g, r, rtol=1e-10, atol=1e-10 * scale, err_msg=name)
    # the grid holds the ties (half the slope) and the zero slopes below the floors: they were compared
    assert np.any(beta == 0.0) and np.any(aero.rel_wind <= lim.rel_wind_min * 0.2)


def test_power_coefficient_partials_against_finite_difference():
    """Away from the guard, the partials of Cp are its slopes (central differences, float64)."""
    lam, beta = np.meshgrid(np.linspace(3.0, 13.0, 11), np.linspace(0.5, 30.0, 9), indexing="ij")
    d_lam, d_beta = power_coefficient_partials(FormulaRotor(), lam, beta, np)
    h = 1e-6
    cp = lambda a, b: power_coefficient(FormulaRotor(), a, b, np)  # noqa: E731
    np.testing.assert_allclose(d_lam, (cp(lam + h, beta) - cp(lam - h, beta)) / (2 * h), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(d_beta, (cp(lam, beta + h) - cp(lam, beta - h)) / (2 * h), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("rotor", ["formula", "table"])
def test_rotor_jerk_equals_the_jvp_computation(rotor):
    """``rotor_jerk`` (closed form) equals the two-jvp computation it replaced, over operating points
    with the plant moving (pitch at its guard and at the rate limit included)."""
    p = jw.default_params()._replace(rotor=_rotors()[rotor])
    wind, dxt, wr, beta = _grid(p)
    n = wind.size
    rng = np.random.default_rng(4)
    pp = p.pitch
    beta = np.clip(beta, pp.min_deg, pp.max_deg)
    st = pl.PlantState(wr, wr * p.drivetrain.gear_ratio * (1 + 1e-3 * rng.standard_normal(n)),
                       1e-3 * rng.standard_normal(n), 0.1 * rng.standard_normal(n), dxt,
                       rng.uniform(1e4, 4e4, n), beta, rng.choice([-pp.rate_max_deg, -2.0, 0.0, 3.0, pp.rate_max_deg], n))
    aero = pl.loads(st, wind, p)
    jerk, ta_beta = rotor_jerk(st, aero, p)
    jerk0, ta_beta0 = _rotor_jerk_jvp(st, aero, p)
    np.testing.assert_allclose(np.asarray(ta_beta), np.asarray(ta_beta0), rtol=1e-10,
                               atol=1e-10 * float(np.max(np.abs(ta_beta0))))
    np.testing.assert_allclose(np.asarray(jerk), np.asarray(jerk0), rtol=1e-10,
                               atol=1e-10 * float(np.max(np.abs(jerk0))))
    assert np.any(np.asarray(jerk0) != 0) and np.any(beta == pp.min_deg) and np.any(beta == 0.0)


def _adaptive_run(duration_s=8.0, **config):
    n = 6
    c = jw.AdaptivePID.variant("antiwindup+xi-deadzone", lam=np.linspace(0.4, 1.2, n))
    return jw.simulate(c, jw.turbulent_wind(np.linspace(9.0, 24.0, n), turbulence="B", rotor_average=True),
                       faults=jw.paper_faults("dynamic-change"),
                       config=jw.SimConfig(duration_s=duration_s, dtype="float64", eval_start_s=2.0, **config), key=5)


def test_aux_statistics_equal_the_recorded_signals():
    """The statistics of every aux signal (kept stacked, one array for all signals) are those of the
    signal as recorded at every control step: max |x| over the evaluation window, over the ultimate
    window, and the last value; a mix-up of the signals' order would show here."""
    cfg = dict(record_every_s=0.01)
    res = _adaptive_run(**cfg)
    t = res.time_s
    keys = ("z", "xi", "xi_drift", "a_hat", "phi", "nussbaum_gain", "kd_eff", "a_obs", "z_bound",
            "speed_error_bound", "speed_error")
    ev, ult = t >= res.config.eval_start_s, t >= res.config.ultimate_start
    assert np.all(res.metrics["flag_code"] == 0)
    for k in keys:
        x = np.asarray(res.channels[k], float)
        np.testing.assert_array_equal(res.metrics[f"{k}_max_abs"], np.abs(x[:, ev]).max(axis=1), err_msg=k)
        np.testing.assert_array_equal(res.metrics[f"{k}_ultimate"], np.abs(x[:, ult]).max(axis=1), err_msg=k)
        np.testing.assert_array_equal(res.metrics[f"{k}_final"], x[:, -1], err_msg=k)
    # the signals differ from each other, so equal statistics of the wrong signal cannot pass
    finals = np.array([res.metrics[f"{k}_final"] for k in keys])
    assert len({tuple(np.round(f, 12)) for f in finals}) == len(keys)

