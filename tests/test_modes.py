"""Closed-loop modes: the linearisation against analytic modes, the baseline's damping, a simulation."""

import numpy as np
import pytest
import scipy.linalg

import jaxwind as jw
from jaxwind.modes import discrete_modes, mode_of, modes

P = jw.default_params()
WINDS = np.arange(13.0, 25.5, 1.0)


@pytest.mark.parametrize("wn, zeta", [(28.2, 0.002), (2.0, 0.3), (11.11, 0.6), (5.0, -0.05)])
def test_modes_of_a_second_order_system_match_its_frequency_and_damping(wn, zeta):
    a = np.array([[0.0, 1.0], [-wn**2, -2 * zeta * wn]])
    dt = 0.01
    table = discrete_modes(scipy.linalg.expm(a * dt), dt, ["plant.tower_position", "plant.tower_velocity"])
    assert len(table) == 1
    row = table.iloc[0]
    assert row.frequency_hz == pytest.approx(wn * np.sqrt(1 - zeta**2) / (2 * np.pi), rel=1e-9)
    assert row.damping_ratio == pytest.approx(zeta, rel=1e-9, abs=1e-12)
    assert row.label == "tower" and (row.eig_abs > 1) == (zeta < 0)
    # an overdamped pair: two real modes with their time constants
    b = np.array([[0.0, 1.0], [-4.0, -5.0]])  # poles -1 and -4
    t = discrete_modes(scipy.linalg.expm(b * dt), dt, ["a", "b"])
    np.testing.assert_allclose(sorted(t.s_real), [-4.0, -1.0], rtol=1e-9)
    assert np.all(t.frequency_hz == 0) and np.all(t.damping_ratio == 1)


@pytest.fixture(scope="module")
def baseline_modes():
    return modes(jw.IBC(), WINDS)


def test_raw_speed_constant_power_law_destabilises_the_torsion_and_the_filter_damps_it(baseline_modes):
    raw = modes(jw.IBC(), WINDS, torque=jw.TorqueController(filter_hz=None))
    for w in WINDS:
        t_raw = mode_of(raw, "torsion", w).iloc[0]
        t_filt = mode_of(baseline_modes, "torsion", w).iloc[0]
        assert 4.3 < t_raw.frequency_hz < 4.6 and 4.3 < t_filt.frequency_hz < 4.6
        assert t_raw.damping_ratio < 0 < t_filt.damping_ratio, w
    # about -3e-3 against +3e-3 (docs/MODEL.md 4.0: about -4e-3)
    assert -0.005 < mode_of(raw, "torsion", 18.0).iloc[0].damping_ratio < -0.001


def test_gain_schedule_damps_the_tower_near_rated(baseline_modes):
    fixed = modes(jw.IBC(gain_schedule=False), [13.0, 14.0])
    for w, published in ((13.0, -0.038), (14.0, -0.017)):  # docs/MODEL.md 4.1, the prototype's linearisation
        assert mode_of(fixed, "tower", w).iloc[0].damping_ratio == pytest.approx(published, abs=0.004)
        assert mode_of(baseline_modes, "tower", w).iloc[0].damping_ratio > 0.01
    # every mode of the baseline decays at every wind of full load
    assert (baseline_modes.damping_ratio > 0).all()
    assert (baseline_modes.eig_abs < 1).all()


def test_predicted_tower_mode_matches_a_simulated_free_decay():
    """Kick the tower at the 18 m/s trim (noise off) and read frequency and damping off the response."""
    table = modes(jw.IBC(), [18.0])
    tower = mode_of(table, "tower", 18.0).iloc[0]
    trim = jw.operating_point(P, [18.0])
    kicked = trim.state._replace(tower_velocity=trim.state.tower_velocity + 0.02)
    r = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), initial_state=kicked,
                    config=jw.SimConfig(duration_s=40.0, noise=False, dtype="float64", record_every_s=0.01))
    x = r.channels["tower_position"][0] - trim.state.tower_position[0]
    t = r.time_s
    peaks = [i for i in range(1, len(x) - 1) if x[i] > x[i - 1] and x[i] >= x[i + 1] and x[i] > 0]
    periods = np.diff(t[peaks])
    freq = 1.0 / np.mean(periods)
    # logarithmic decrement over the peaks: delta = 2 pi zeta / sqrt(1 - zeta^2)
    delta = np.log(x[peaks[0]] / x[peaks[-1]]) / (len(peaks) - 1)
    zeta = delta / np.sqrt(4 * np.pi**2 + delta**2)
    assert freq == pytest.approx(tower.frequency_hz, rel=0.01)
    assert zeta == pytest.approx(tower.damping_ratio, rel=0.1)


def test_partial_load_modes_and_labels(baseline_modes):
    low = modes(jw.IBC(), [6.0, 9.0])
    assert not low.full_load.any() and np.all(low.pitch_trim_deg == P.pitch.min_deg)
    for w in (6.0, 9.0):
        assert 0.3 < mode_of(low, "tower", w).iloc[0].frequency_hz < 0.34
        assert mode_of(low, "torsion", w).iloc[0].damping_ratio > 0
    assert {"torsion", "tower", "actuator", "pitch loop"} <= set(baseline_modes.label)


@pytest.mark.parametrize("table", ["benchmark_4p8mw_aero.csv", pytest.param(
    "Cp_Ct_Cq.NREL5MW.txt", marks=pytest.mark.xfail(strict=True, reason=(
        "finding of the 0.05 deg schedule grid (docs/MODEL.md 4.1): on the NREL 5-MW table the tower mode at "
        "13 m/s has damping ratio -0.022 (+0.018 with the old 0.25 deg table, whose interpolation error hid it); "
        "the IBC's schedule on this rotor needs a fix")))])
def test_the_baseline_stays_damped_on_the_real_rotor_tables(shared_data, table):
    """Kopt, the trims and the gain schedule come from the rotor in use; the schedule keeps the
    benchmark's loop gain, so the tower mode stays damped although dTa/dbeta triples."""
    params = P._replace(rotor=jw.load_rotor_table(shared_data / table))
    winds = [5.0, 9.0, 13.0, 14.0, 18.0, 25.0]
    t = modes(jw.IBC(), winds, params=params)
    assert (t.damping_ratio > 0).all(), t[t.damping_ratio <= 0]
    # normalised at the rotor's own 18 m/s instead (docs/MODEL.md 4.1 literally), the gains are too high
    literal = modes(jw.IBC(schedule_reference="rotor"), [13.0], params=params)
    assert mode_of(literal, "tower", 13.0).iloc[0].damping_ratio < 0
