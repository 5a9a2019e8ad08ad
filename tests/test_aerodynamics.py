import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwind as jw
from jaxwind.aerodynamics import (actuator_disk_ct, actuator_disk_ct_exact, cp_formula,
                                  load_csv_table, load_rosco_table, make_table_rotor,
                                  power_coefficient, thrust_coefficient)


def test_cp_formula_maximum_matches_model():
    lam, beta = np.meshgrid(np.linspace(4, 12, 801), np.linspace(0, 5, 51))
    cp = cp_formula(lam, beta, np)
    i = np.argmax(cp)
    assert cp.flat[i] == pytest.approx(0.480, abs=5e-4)
    assert lam.flat[i] == pytest.approx(8.1, abs=0.05)
    assert beta.flat[i] == 0.0


def test_actuator_disk_ct_solves_the_momentum_relation():
    cp = np.linspace(0.0, 0.58, 500)
    ct = actuator_disk_ct(cp, np)
    assert np.max(np.abs(ct - actuator_disk_ct_exact(cp))) < 1e-9
    # the induction a behind Ct reproduces Cp = 4a(1-a)^2
    a = 0.5 * (1 - np.sqrt(1 - ct))
    assert np.max(np.abs(4 * a * (1 - a) ** 2 - cp)) < 1e-9
    # jax path agrees and is differentiable
    g = jax.grad(lambda c: actuator_disk_ct(c))(0.4)
    a4 = 0.5 * (1 - np.sqrt(1 - float(actuator_disk_ct(0.4, np))))
    assert float(g) == pytest.approx((1 - 2 * a4) / ((1 - a4) * (1 - 3 * a4)), rel=1e-6)


def test_formula_pitch_floor_avoids_the_pole_at_minus_one_degree():
    rotor = jw.FormulaRotor()
    beta = np.linspace(-2, 0, 201)
    cp = power_coefficient(rotor, np.full_like(beta, 8.0), beta, np)
    assert np.all(np.isfinite(cp)) and np.allclose(cp, cp_formula(8.0, 0.0, np))


def test_rosco_table_reads_and_interpolates_exactly_on_grid(shared_data):
    r = load_rosco_table(shared_data / "Cp_Ct_Cq.NREL5MW.txt")
    assert r.cp.shape == (26, 36) and r.ct.shape == (26, 36)
    assert r.cp.max() == pytest.approx(0.465861)
    i, j = 12, 5
    assert float(power_coefficient(r, r.tsr[i], r.pitch_deg[j], np)) == pytest.approx(r.cp[i, j], abs=1e-12)
    assert float(thrust_coefficient(r, r.tsr[i], r.pitch_deg[j], xp=np)) == pytest.approx(r.ct[i, j], abs=1e-12)
    # bilinear: midpoint of a cell is the mean of its corners
    mid = power_coefficient(r, 0.5 * (r.tsr[i] + r.tsr[i + 1]), 0.5 * (r.pitch_deg[j] + r.pitch_deg[j + 1]), np)
    assert float(mid) == pytest.approx(r.cp[i:i + 2, j:j + 2].mean(), abs=1e-12)


def test_benchmark_csv_table_and_its_gradient(shared_data):
    r = load_csv_table(shared_data / "benchmark_4p8mw_aero.csv")
    assert r.cp.max() == pytest.approx(0.4554)
    k = np.unravel_index(np.argmax(r.cp), r.cp.shape)
    assert r.tsr[k[0]] == 8.0
    g = jax.grad(lambda b: power_coefficient(r, jnp.asarray(6.3), b))(10.7)
    # the slope inside a cell is the finite difference of the bilinear surface
    h = 1e-4
    fd = (power_coefficient(r, 6.3, 10.7 + h, np) - power_coefficient(r, 6.3, 10.7 - h, np)) / (2 * h)
    assert np.isfinite(float(g)) and float(g) == pytest.approx(float(fd), rel=1e-6)


def test_table_rotor_runs_in_the_engine(shared_data):
    params = jw.default_params(rotor=jw.load_rotor_table(shared_data / "benchmark_4p8mw_aero.csv"))
    res = jw.simulate(jw.IBC(), jw.ConstantWind(18.0), params=params,
                      config=jw.SimConfig(duration_s=5.0, noise=False, dtype="float64"))
    assert not res.metrics["flagged"][0]
    assert res.metrics["C1"][0] < 1e-6  # trim holds: no noise, constant wind


@pytest.mark.parametrize("text, match", [
    ("# Pitch angle vector\n0 1\n# TSR vector\n2 3 4\n# Power coefficient\n0.1 0.2\n0.3 0.4\n", "cp"),
    ("# TSR vector\n2 3\n", "pitch angle vector"),
    ("# Pitch angle vector\n1 0\n# TSR vector\n2 3\n# Power coefficient\n0.1 0.2\n0.3 0.4\n", "pitch_deg"),
])
def test_malformed_rosco_table_names_the_field(tmp_path, text, match):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_rosco_table(f)


def test_malformed_csv_table(tmp_path):
    f = tmp_path / "bad.csv"
    f.write_text("tsr,pitch_deg,cp\n1,0,0.1\n1,1,0.2\n2,0,0.3\n")
    with pytest.raises(ValueError, match="full tsr x pitch grid"):
        load_csv_table(f)
    f.write_text("tsr,pitch,cp\n1,0,0.1\n")
    with pytest.raises(ValueError, match="pitch_deg"):
        load_csv_table(f)
    with pytest.raises(ValueError, match="cp values"):
        make_table_rotor([1, 2], [0, 1], [[0.1, 0.7], [0.2, 0.3]])
