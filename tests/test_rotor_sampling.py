"""Rotational sampling: the blades' own winds (jaxwind.rotor_sampling, wind.FieldWind)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwind as jw
from jaxwind.nrel5mw import ROTOR_SAMPLING, nrel5mw_params
from jaxwind.openfast import TurbSimField, bts_rotor_average
from jaxwind.rotor_sampling import blade_winds, tower_influence
from jaxwind.wind import field_sector_winds


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def _field(u_of, nt=41, dt=0.5, n=31, width=150.0, hub=90.0):
    y = np.linspace(-width / 2, width / 2, n)
    z = hub + np.linspace(-width / 2, width / 2, n)
    t = np.arange(nt) * dt
    u = u_of(t[:, None, None], y[None, :, None], z[None, None, :])
    return TurbSimField(t, y, z, np.broadcast_to(u, (nt, n, n)).astype(float), hub, 13.0, False)


def test_sector_winds_of_a_linear_field_and_their_mean_is_the_disk_average():
    f = _field(lambda t, y, z: 12.0 + 0.02 * (z - 90.0) + 0.01 * y + 0.1 * t)
    s = field_sector_winds(f, 63.0)
    edges = np.linspace(6.3, 63.0, 10)
    radii = 0.5 * (edges[1:] + edges[:-1])
    r_bar = float((radii**2).sum() / radii.sum())  # the area-weighted mean radius on a blade
    psi = 2 * np.pi * np.arange(s.shape[0]) / s.shape[0]
    expected = 12.0 + 0.1 * f.time_s[None, :] + r_bar * (0.02 * np.cos(psi) + 0.01 * np.sin(psi))[:, None]
    np.testing.assert_allclose(s, expected, rtol=1e-12)
    np.testing.assert_allclose(s.mean(axis=0), bts_rotor_average(f, 63.0), rtol=2e-3)


def test_the_tower_influence_is_potential_flow_at_the_blades_point():
    p = nrel5mw_params()
    r_e = 0.7 * 63.0
    x = ROTOR_SAMPLING.apex_upwind + ROTOR_SAMPLING.clearance_slope * r_e
    z = 90.0 - r_e
    d = 6.0 + (3.87 - 6.0) * z / 87.6
    assert float(tower_influence(jnp.asarray(math.pi), p)) == pytest.approx(1 - (d / 2) ** 2 / x**2, rel=1e-12)
    a = np.array([math.pi - 0.3, math.pi + 0.3])
    np.testing.assert_allclose(*np.asarray(tower_influence(jnp.asarray(a), p)), rtol=1e-12)  # symmetric
    assert float(tower_influence(jnp.asarray(0.2), p)) == 1.0  # above the hub: no tower


def test_a_uniform_field_and_one_speed_without_shear_give_the_same_blade_winds():
    p = nrel5mw_params()._replace(rotor_sampling=ROTOR_SAMPLING._replace(shear_exponent=0.0))
    az = jnp.asarray(np.linspace(0, 2 * np.pi, 7))
    sectors = jnp.full((72, az.size), 11.0)
    np.testing.assert_allclose(blade_winds(sectors, az, p), blade_winds(jnp.full(az.size, 11.0), az, p), rtol=1e-12)


def _run(params, wind, duration=30.0):
    trim = jw.trim_rated(params, np.array([16.0]))
    return jw.simulate(jw.FixedPitch(float(trim.pitch_deg[0])), wind, params=params, key=0,
                       config=jw.SimConfig(duration_s=duration, record_every_s=0.01, dtype="float64", noise=False,
                                           channels=("aero_torque", "rotor_speed", "wind_speed")))


def test_without_shear_and_tower_the_blades_sum_to_the_rotor_averaged_model():
    rigid = nrel5mw_params(rotational_sampling=False)
    none = ROTOR_SAMPLING._replace(shear_exponent=0.0, tower_base_diameter=1e-9, tower_top_diameter=1e-9)
    a = _run(rigid, jw.ConstantWind(16.0))
    b = _run(rigid._replace(rotor_sampling=none), jw.ConstantWind(16.0))
    np.testing.assert_allclose(a.channels["aero_torque"], b.channels["aero_torque"], rtol=1e-9)
    assert hasattr(b.final_state, "azimuth") and not hasattr(a.final_state, "azimuth")


def test_the_tower_and_shear_put_a_3p_line_and_no_1p_in_the_rotor_torque():
    res = _run(nrel5mw_params(rotational_sampling=True, edge_mode=False), jw.ConstantWind(16.0), duration=60.0)
    y = res.channels["aero_torque"][0][1000:]
    f_rot = float(np.mean(res.channels["rotor_speed"][0][1000:])) / (2 * np.pi)
    y = (y - y.mean()) * np.hanning(y.size)
    spec = np.abs(np.fft.rfft(y))
    f = np.fft.rfftfreq(y.size, 0.01)

    def at(fr):
        return spec[np.argmin(np.abs(f - fr))]

    assert f[np.argmax(spec[f > 0.05]) + np.count_nonzero(f <= 0.05)] == pytest.approx(3 * f_rot, rel=0.03)
    assert at(f_rot) < 1e-3 * at(3 * f_rot)  # three equal blades: the 1P cancels


def test_a_field_wind_runs_the_blades_through_the_field_and_records_its_rotor_average():
    f = _field(lambda t, y, z: 16.0 * ((z / 90.0) ** 0.2) + 0.0 * t + 0.0 * y, nt=81)
    sectors = field_sector_winds(f, 63.0)
    wind = jw.FieldWind(f.time_s, sectors)
    res = _run(nrel5mw_params(edge_mode=False), wind, duration=30.0)
    np.testing.assert_allclose(res.channels["wind_speed"][0], sectors.mean(axis=0)[0], rtol=1e-9)
    # the field's shear at the blades against the power law of one speed: the same rotor torque to 1 %
    one = _run(nrel5mw_params(edge_mode=False), jw.ConstantWind(16.0), duration=30.0)
    assert np.mean(res.channels["aero_torque"]) == pytest.approx(np.mean(one.channels["aero_torque"]), rel=0.01)


def test_a_field_wind_on_a_turbine_without_rotational_sampling_is_an_error():
    f = _field(lambda t, y, z: 12.0 + 0 * t + 0 * y + 0 * z)
    with pytest.raises(ValueError, match="rotational sampling"):
        _run(nrel5mw_params(rotational_sampling=False), jw.FieldWind(f.time_s, field_sector_winds(f, 63.0)), 5.0)


def test_bad_sampling_values_name_the_field():
    with pytest.raises(ValueError, match="rotor_sampling.effective_radius_fraction"):
        jw.validate_params(nrel5mw_params()._replace(rotor_sampling=ROTOR_SAMPLING._replace(
            effective_radius_fraction=1.5)))


def test_jaxwinds_own_field_has_the_iec_point_spectrum_coherence_and_mean(monkeypatch):
    """With one radius the sectors are points of the field: their variance is sigma**2 (of the Kaimal
    spectrum resolved up to 2.5 Hz), the coherence of two neighbouring sectors the IEC exponential one,
    and the mean the power-law profile."""
    from scipy.signal import coherence

    import jaxwind.wind as wmod

    monkeypatch.setattr(wmod, "IEC_FIELD_RADII", 1)
    v, n = 13.0, 24
    w = wmod.iec_field_wind(np.full(n, v), "B", duration_s=1200.0, key=5, rotor_radius=63.0, hub_height=90.0,
                            shear_exponent=0.2)
    s = np.asarray(w.sector_speed)  # (n, 24, M): one point per sector at r = 0.55 R
    r = 0.55 * 63.0
    psi = 2 * np.pi * np.arange(24) / 24
    np.testing.assert_allclose(s.mean(axis=(0, 2)), v * ((90.0 + r * np.cos(psi)) / 90.0) ** 0.2, rtol=0.02)
    sigma = jw.wind.iec_sigma(v, "B")
    point_std = np.sqrt(np.mean(np.var(s, axis=2)))
    # the variance the record resolves: the Kaimal spectrum between 1/1200 s and 2.5 Hz (97-98 %)
    assert point_std == pytest.approx(sigma, rel=0.06)
    d = 2 * r * math.sin(math.pi / 24)  # the chord between neighbouring sectors
    f, c = coherence(s[:, 0, :], s[:, 1, :], fs=1 / wmod.IEC_FIELD_DT, nperseg=256, axis=-1)
    c = c.mean(axis=0)
    for fr in (0.05, 0.2, 0.5):
        k = np.argmin(np.abs(f - fr))
        expected = np.exp(-12 * np.sqrt((f[k] * d / v) ** 2 + (0.12 * d / 340.2) ** 2)) ** 2  # magnitude-squared
        assert c[k] == pytest.approx(expected, abs=0.08)


def test_jaxwinds_field_turns_into_blade_winds_with_the_rotational_sampling_peaks():
    """A blade turning through a turbulent field sees the turbulence at 1P and its multiples: the
    rotor's mean of the three blades' winds at 3P, above its neighbours."""
    w = jw.iec_field_wind(14.0, "B", duration_s=600.0, key=2)
    res = _run(nrel5mw_params(edge_mode=False)._replace(rotor_sampling=ROTOR_SAMPLING._replace(
        tower_base_diameter=1e-9, tower_top_diameter=1e-9)), w, duration=600.0)
    from scipy.signal import welch

    y = res.channels["aero_torque"][0][6000:]
    f3 = 3 * float(np.mean(res.channels["rotor_speed"][0][6000:])) / (2 * np.pi)
    f, p = welch(y - y.mean(), fs=100.0, nperseg=8192)
    at = p[np.argmin(np.abs(f - f3))]
    around = np.median(p[(np.abs(f - f3) > 0.08) & (np.abs(f - f3) < 0.2)])
    assert at > 3 * around


def test_the_cli_runs_a_field_wind_on_nrel5mw_and_refuses_it_on_the_benchmark(tmp_path):
    from jaxwind.cli import main

    out = tmp_path / "run"
    assert main(["simulate", "--turbine", "nrel5mw", "--wind-speed", "14", "--turbulence", "B", "--wind-model", "field",
                 "--duration", "5", "--record-every", "0.5", "--out", str(out)]) == 0
    assert (out / "trajectory.csv").is_file()
    assert main(["simulate", "--wind-speed", "14", "--turbulence", "B", "--wind-model", "field", "--duration", "5",
                 "--out", str(tmp_path / "b")]) != 0
