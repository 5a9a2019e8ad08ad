"""The blades' edge mode coupled with the drivetrain (jaxwind.blade_modes, plant.edge_accel)."""

import math
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxwind as jw
from jaxwind.blade_modes import (blade_edge_params, edge_modal_properties, read_elastodyn_blade,
                                 torsion_frequencies_hz)
from jaxwind.nrel5mw import BLADE_EDGE, ROTOR_INERTIA, nrel5mw_params, nrel5mw_rigid_params

BLADE = Path(__file__).parent / "data" / "elastodyn" / "NRELOffshrBsline5MW_Blade.dat"
JG_LSS = 534.116 * 97.0**2
K_SHAFT = 8.67637e8


def test_the_nrel5mw_edge_mode_is_the_elastodyn_blade_files():
    blade = read_elastodyn_blade(BLADE)
    props = edge_modal_properties(blade, 63.0, 1.5, 2.5)
    # the blade's mass: 17,740 kg in Jonkman et al. (2009), Table 2-1
    assert props["blade_mass"] == pytest.approx(17_740, rel=0.01)
    # its first edge frequency, clamped: the asymmetric edgewise modes at 1.079-1.090 Hz (Table 9-1)
    assert 1.07 < props["frequency_hz"] < 1.11
    mine = blade_edge_params(blade, 63.0, 1.5, 2.5)
    for a, b in zip(mine, BLADE_EDGE):
        assert a == pytest.approx(b, rel=1e-6)


def test_the_drivetrain_modes_with_the_edge_mode_match_the_definition_and_openfast():
    held = torsion_frequencies_hz(ROTOR_INERTIA, JG_LSS, K_SHAFT, BLADE_EDGE, generator_locked=True)
    free = torsion_frequencies_hz(ROTOR_INERTIA, JG_LSS, K_SHAFT, BLADE_EDGE)
    rigid = torsion_frequencies_hz(ROTOR_INERTIA, JG_LSS, K_SHAFT)
    assert held[0] == pytest.approx(0.6205, rel=0.02)  # Table 9-1, "drivetrain torsion" (FAST)
    assert 1.67 * 0.95 < free[0] < 1.72 * 1.05  # OpenFAST's coupled peak in operation (issue 35)
    assert rigid[0] == pytest.approx(math.sqrt(K_SHAFT * (1 / ROTOR_INERTIA + 1 / JG_LSS)) / (2 * math.pi))


def test_the_chain_frequencies_are_the_eigenvalues_of_an_independent_two_dof_blade_model():
    """The chain form against the blade's own coordinates (hub angle, tip deflection q) with the
    coupling mass M_tq: the same frequencies with the generator held."""
    blade = read_elastodyn_blade(BLADE)
    p = edge_modal_properties(blade, 63.0, 1.5, 2.5)
    n = 3
    m = np.array([[ROTOR_INERTIA, n * p["M_tq"]], [n * p["M_tq"], n * p["M_qq"]]])
    k = np.array([[K_SHAFT, 0.0], [0.0, n * p["K_qq"]]])
    f = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(m, k)).real)) / (2 * math.pi)
    mine = torsion_frequencies_hz(ROTOR_INERTIA, JG_LSS, K_SHAFT, blade_edge_params(blade, 63.0, 1.5, 2.5),
                                  generator_locked=True)
    np.testing.assert_allclose(mine, f, rtol=1e-9)


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def _fixed(params, wind, duration=20.0, record=0.05, noise=False):
    trim = jw.trim_rated(params, np.atleast_1d(wind))
    ctrl = jw.FixedPitch(float(trim.pitch_deg[0]))
    return jw.simulate(ctrl, jw.ConstantWind(wind), params=params, key=0,
                       config=jw.SimConfig(duration_s=duration, record_every_s=record, dtype="float64",
                                           noise=noise, channels=("gen_speed", "shaft_torque", "rotor_speed")))


def test_the_trim_is_a_steady_state_with_the_edge_mode_and_equals_the_rigid_rotors(x64):
    edge, rigid = nrel5mw_params(rotational_sampling=False), nrel5mw_rigid_params()
    a, b = _fixed(edge, 16.0), _fixed(rigid, 16.0)
    st = a.final_state
    assert hasattr(st, "edge_angle") and not hasattr(b.final_state, "edge_angle")
    ta = jw.operating_point(edge, np.array([16.0])).aero_torque[0]
    assert st.edge_angle[0] == pytest.approx(ta / BLADE_EDGE.stiffness, rel=1e-6)
    assert abs(st.edge_rate[0]) < 1e-9
    for ch in ("gen_speed", "shaft_torque"):
        np.testing.assert_allclose(a.channels[ch], b.channels[ch], rtol=1e-7)


def test_a_torque_step_rings_at_the_coupled_frequency(x64):
    """Displaced from its trim by a shaft twist, the free drivetrain rings at the chain's frequency:
    1.74 Hz with the edge mode, 2.22 Hz with the rigid rotor."""
    for params, f_expected in ((nrel5mw_params(rotational_sampling=False), 1.7433),
                               (nrel5mw_rigid_params(), 2.2227)):
        trim = jw.trim_rated(params, np.array([16.0]))
        st = trim.state._replace(torsion_angle=trim.state.torsion_angle * 1.05)
        res = jw.simulate(jw.FixedPitch(float(trim.pitch_deg[0])), jw.ConstantWind(16.0), params=params, key=0,
                          initial_state=st, config=jw.SimConfig(duration_s=20.0, record_every_s=0.01,
                                                               dtype="float64", noise=False,
                                                               channels=("shaft_torque",)))
        y = res.channels["shaft_torque"][0]
        y = (y - y.mean()) * np.hanning(y.size)
        spec = np.abs(np.fft.rfft(y, 16 * y.size))
        f = np.fft.rfftfreq(16 * y.size, 0.01)
        band = (f > 1.0) & (f < 4.0)
        assert f[band][np.argmax(spec[band])] == pytest.approx(f_expected, rel=0.02)


def test_bad_edge_values_name_the_field():
    p = nrel5mw_params()
    with pytest.raises(ValueError, match="blade_edge.modal_inertia"):
        jw.validate_params(p._replace(blade_edge=BLADE_EDGE._replace(modal_inertia=2 * ROTOR_INERTIA)))
    with pytest.raises(ValueError, match="blade_edge.stiffness"):
        jw.validate_params(p._replace(blade_edge=BLADE_EDGE._replace(stiffness=0.0)))


def test_a_turbine_file_can_give_an_edge_mode_and_must_give_all_of_it(tmp_path):
    f = tmp_path / "t.toml"
    f.write_text("[blade_edge]\nmodal_inertia = 3.0e7\nstiffness = 1.5e9\ndamping = 2e6\n")
    p = jw.load_params(f)
    assert p.blade_edge.stiffness == 1.5e9
    f.write_text("[blade_edge]\nmodal_inertia = 3.0e7\n")
    with pytest.raises(ValueError, match="missing"):
        jw.load_params(f)
