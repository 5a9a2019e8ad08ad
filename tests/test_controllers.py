"""Adaptive PID with a Nussbaum gain, MFO-PID and Moth-Flame Optimization (docs/MODEL.md 4.2, 4.3)."""

import json
import math

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import jaxwind as jw  # noqa: E402
from jaxwind import plant as pl  # noqa: E402
from jaxwind.aerodynamics import cp_formula, make_table_rotor  # noqa: E402
from jaxwind.controllers import (MFOPID, NUSSBAUM_FUNCTIONS, AdaptivePID, load_mfo_gains,  # noqa: E402
                                 nussbaum, nussbaum_lobe_end, nussbaum_running_mean, rotor_jerk)
from jaxwind.mfo import criteria_score, full_load_wind_ids, mfo, pid_objective, study_wind, tune_mfo  # noqa: E402

F64 = dict(dtype="float64")


@pytest.fixture(scope="module")
def wind_id():
    """A full-load realisation of the studies' turbulent wind over the tests' horizons."""
    return int(full_load_wind_ids(1, duration_s=200.0)[0])


# --------------------------------------------------------------------------------------------
# Nussbaum functions
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,r_max,bounds", [("xi2cos", 4000.0, (10.0, 100.0, 1000.0)),
                                               ("expcos", 12.0, (1e3, 1e10, 1e20))])
def test_nussbaum_definition_1(kind, r_max, bounds):
    """Definition 1: (1/r)*int_0^r N reaches beyond any bound of both signs as r grows."""
    r = np.linspace(1e-3, r_max, 400001)
    mean = nussbaum_running_mean(r, kind, n_grid=400001)
    for b in bounds:
        assert mean.max() > b and mean.min() < -b
    # and the extremes keep growing: each tenth of the range beats the previous one
    segs = np.array_split(np.abs(mean), 10)
    peaks = np.array([s.max() for s in segs])
    assert np.all(np.diff(peaks[1:]) > 0)
    x = np.linspace(-20, 20, 101)
    np.testing.assert_allclose(nussbaum(x, kind), nussbaum(-x, kind))  # even


def test_nussbaum_running_mean_matches_closed_form():
    r = np.linspace(0.5, 60.0, 300)
    exact = (r**2 * np.sin(r) + 2 * r * np.cos(r) - 2 * np.sin(r)) / r  # int_0^r x^2 cos x dx / r
    np.testing.assert_allclose(nussbaum_running_mean(r, "xi2cos", n_grid=200001), exact, rtol=1e-6, atol=1e-6)


def test_lobe_end():
    assert nussbaum_lobe_end(20 * np.pi) == pytest.approx(20 * np.pi + np.pi / 2, abs=2e-3)
    assert nussbaum_lobe_end(4.0, "expcos") == pytest.approx(5.0, abs=2e-3)
    assert set(NUSSBAUM_FUNCTIONS) >= {"xi2cos", "expcos"}


# --------------------------------------------------------------------------------------------
# Interface
# --------------------------------------------------------------------------------------------
def test_registry_and_interface():
    from jaxwind.registry import controller_entry

    assert controller_entry("adaptive-pid").cls is AdaptivePID and controller_entry("mfo-pid").cls is MFOPID
    c = AdaptivePID()
    assert isinstance(c, jw.Controller) and not hasattr(jw.controllers, "CONTROLLERS")
    assert "rotor_speed" not in c.measured and "rotor_speed" in AdaptivePID(speed_source="rotor_speed").measured
    p = jw.default_params()
    tr = jw.trim_rated(p, np.array([18.0]))
    st = c.init(tr, p)
    aero = pl.loads(tr.state, np.array([18.0]), p)
    meas = pl.measure(tr.state, np.zeros(1), np.zeros(1), p)
    diag = c.plant_diagnostics(st, meas, tr.state, aero, p)
    assert set(diag) == {"a_obs", "z_bound", "speed_error_bound", "speed_error"}
    assert AdaptivePID(diagnostics=False).plant_diagnostics(st, meas, tr.state, aero, p) == {}
    _, ref, aux = c.step(st, meas, p, 0.01)
    assert {"z", "xi", "a_hat"} <= set(aux) and float(ref[0]) == pytest.approx(float(tr.pitch_deg[0]), rel=1e-9)


@pytest.mark.parametrize("field,value", [("lam", 0.0), ("lD0", -1.0), ("sigma0", 0.0), ("sigma1", -1e-3),
                                         ("a_hat0", -1.0), ("filter_tau_s", -0.1), ("accel_filter_tau_s", np.nan),
                                         ("dta_dbeta_bound", -1.0), ("xi0", np.pi), ("nussbaum", "sin"),
                                         ("speed_source", "lidar")])
def test_validate_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        AdaptivePID(**{field: value}).validate()


@pytest.mark.parametrize("field,value", [("kp", -1.0), ("ki", 0.0), ("kd", -0.5)])
def test_mfopid_validate(field, value):
    with pytest.raises(ValueError, match=field):
        MFOPID(**{field: value}).validate()


def test_adaptive_pid_holds_trim_and_batches():
    """Noise off, constant wind: the integral's initial value of docs/MODEL.md 4.2 holds the trim (the
    first reference is the trim pitch; what moves afterwards is the adaptation itself: Z = beta/KD
    != 0 at trim (0.16 with KD = 100), so a_hat grows, KD = (lD0 + a_hat*phi**2)*N(xi) rises from 100
    to about 122 in 20 s and the speed moves by 1-3 rad/s, where a wrong initial integral would
    throw the pitch to zero); a turbine of a batch with per-turbine design values equals its
    single run."""
    cfg = jw.SimConfig(duration_s=20.0, noise=False, record_every_s=0.01, **F64)
    lam = np.array([0.3, 0.5, 0.7])
    r = jw.simulate(AdaptivePID(lam=lam), jw.ConstantWind(18.0), config=cfg)
    trim = r.trim.pitch_deg[0]
    np.testing.assert_allclose(r.channels["pitch_ref_deg"][:, 0], trim, rtol=1e-12)
    assert np.max(np.abs(r.channels["gen_speed"] - 162.0)) < 5.0
    assert np.all(r.metrics["kd_eff_final"] > 100.0) and np.all(r.metrics["kd_eff_final"] < 150.0)
    frozen = jw.simulate(AdaptivePID(lam=lam, sigma1=1e-12), jw.ConstantWind(18.0), config=cfg)
    # a_hat frozen: only the slow drift of xi moves N(xi), by millionths: the speed stays at trim
    assert np.max(np.abs(frozen.channels["gen_speed"] - 162.0)) < 5e-3
    one = jw.simulate(AdaptivePID(lam=0.5), jw.ConstantWind(18.0), config=cfg, turbine_ids=[1])
    for k in ("C1", "C2", "z_max_abs", "xi_final", "a_hat_final"):
        np.testing.assert_allclose(one.metrics[k][0], r.metrics[k][1], rtol=1e-12, atol=1e-15)


def test_control_law_is_continuous():
    """(19)-(20) are continuous in the controller state and the measurements: a perturbation of
    size eps moves beta_ref by O(eps) everywhere, also near a zero of N and at the pitch limits
    (no switching logic). Random points around the 18 m/s trim, float64."""
    import jax.numpy as jnp

    p = jw.default_params()
    c = AdaptivePID()
    rng = np.random.default_rng(0)
    n = 512
    tr = jw.trim_rated(p, np.full(n, 18.0))
    s0 = c.init(tr, p)
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    lobe = nussbaum_lobe_end(c.xi0) - c.xi0
    state = s0._replace(integral=np.asarray(s0.integral) * u(0.0, 2.0), xi_offset=u(0.0, lobe + 1.0),
                        a_hat=u(0.0, 1e-2), e_f=u(-0.05, 0.05), de_f=u(-0.05, 0.05), beta_f=u(0.0, 30.0))
    meas = pl.Measurements(u(1.6, 1.8), u(150.0, 175.0), u(-0.05, 0.05), u(2.8e4, 3.3e4), u(-2.0, 40.0),
                           u(-20.0, 20.0), u(4.5e6, 5.1e6))
    fields = [f for f in state._fields if f != "nussbaum_gain"]  # the cached N(xi) follows xi
    dirs = [rng.standard_normal(n) for _ in range(len(fields) + len(meas))]
    scale = [1.0, 0.1, 1e-3, 0.01, 0.01, 1.0, 1.0, 1.0, 0.01, 1.0, 0.01, 100.0, 1.0, 1.0, 1e4]

    def ref(eps):
        k = iter(range(len(dirs)))
        st = state._replace(**{f: jnp.asarray(getattr(state, f)) + eps * scale[i] * dirs[i] for f, i in zip(fields, k)})
        st = st._replace(nussbaum_gain=nussbaum(c.xi0 + st.xi_offset))
        me = pl.Measurements(*[jnp.asarray(v) + eps * scale[i] * dirs[i] for v, i in zip(meas, k)])
        return np.asarray(c.step(st, me, p, 0.01)[1])

    base = ref(0.0)
    d4, d6 = np.abs(ref(1e-4) - base), np.abs(ref(1e-6) - base)
    assert np.all(np.isfinite(base)) and np.any(base == p.pitch.max_deg) and np.any(base == p.pitch.min_deg)
    assert d6.max() < 0.05  # deg, and it scales with eps (a jump would not):
    assert d6.max() <= 0.02 * d4.max()


def test_rotor_jerk_matches_finite_difference():
    """The report-only rotor jerk (forward-mode dTa) equals the derivative of the rotor
    acceleration along the plant's motion (inputs held)."""
    p = jw.default_params()
    tr = jw.trim_rated(p, np.array([18.0]))
    st = pl.PlantState(*[np.asarray(v, float) + d for v, d in zip(
        tr.state, (0.02, 1.0, 1e-4, 0.01, 0.05, -500.0, 0.7, 2.0))])
    inputs = pl.PlantInputs(np.array([18.0]), np.array([17.0]), np.array([3.0e4]), np.array(123.4), np.array(6.67))
    aero = pl.loads(st, inputs.wind_speed, p)
    jerk, ta_beta = rotor_jerk(st, aero, p)
    der = pl.derivatives(st, inputs, p)

    def accel(h):
        s = pl.PlantState(*[np.asarray(x) + h * np.asarray(dx) for x, dx in zip(st, der)])
        return pl.rotor_accel(s, pl.loads(s, inputs.wind_speed, p).torque, p)

    h = 1e-4
    fd = (accel(h) - accel(-h)) / (2 * h)
    np.testing.assert_allclose(np.asarray(jerk), np.asarray(fd), rtol=1e-5)
    db = 1e-4
    ta = lambda b: pl.loads(st._replace(pitch_deg=st.pitch_deg + b), inputs.wind_speed, p).torque  # noqa: E731
    np.testing.assert_allclose(np.asarray(ta_beta), (np.asarray(ta(db)) - np.asarray(ta(-db))) / (2 * db), rtol=1e-6)
    assert float(np.asarray(ta_beta)[0]) < 0  # the benchmark's control direction (docs/MODEL.md section 7)


# --------------------------------------------------------------------------------------------
# Closed-loop properties
# --------------------------------------------------------------------------------------------
def _reversed_params(beta_star):
    """The benchmark with the control direction reversed: Cp mirrored about the trim pitch, so
    that Cp (and Ta) rises with pitch; equal to the formula rotor at ``beta_star``."""
    p = jw.default_params()
    tsr = np.linspace(2.0, 14.0, 121)
    pitch = np.linspace(-2.0, 40.0, 211)
    lam, beta = np.meshgrid(tsr, pitch, indexing="ij")
    cp = np.maximum(cp_formula(lam, np.clip(2 * beta_star - beta, 0.0, 90.0), np), 0.0)
    return p._replace(rotor=make_table_rotor(tsr, pitch, cp))


def test_reversed_control_direction():
    """With dTa/dbeta > 0 the Nussbaum gain finds the reversed sign and regulates; the IBC runs away.

    Two departures from the defaults, both reported in studies/paper_reproduction.py's findings:
    the pitch actuator is fast (rate limit 100 deg/s instead of the benchmark's 8 deg/s), and the
    design searches faster (xi0 = 10 pi, kd0 = 200 deg/(rad/s^2), lam = 0.25, sigma0 = 1, sigma1 = 1e-3,
    no filters). With
    the benchmark's rate limit, or with the defaults (tuned for the normal direction: a high gain
    that makes the reversed loop violently unstable), xi outruns the actuator and the rotor
    over-speeds.
    """
    p = jw.default_params()
    tr = jw.trim_rated(p, np.array([18.0]))
    rev = jw.replace_params(_reversed_params(float(tr.pitch_deg[0])), {"pitch.rate_max_deg": 100.0})
    wind = jw.step_wind([0.0, 20.0], [18.0, 18.5])
    cfg = jw.SimConfig(duration_s=200.0, noise=True)
    xi0 = 10 * np.pi
    # the direction is unknown here: finding the other sign of N is the point, not a failure
    c = AdaptivePID(xi0=xi0, lD0=200.0 / nussbaum(xi0), lam=0.25, sigma0=1.0, sigma1=1e-3,
                    filter_tau_s=0.0, accel_filter_tau_s=0.0, flag_sign_reversal=False)
    a = jw.simulate(c, wind, params=rev, config=cfg, initial_state=tr.state).metrics
    b = jw.simulate(jw.IBC.paper(), wind, params=rev, config=cfg, initial_state=tr.state)
    with pytest.raises(ValueError, match="gain schedule"):  # no schedule exists for a reversed rotor
        jw.simulate(jw.IBC(), wind, params=rev, config=cfg, initial_state=tr.state)
    assert not a["flagged"][0]
    assert a["speed_error_ultimate"][0] < 0.01  # rad/s on the rotor, i.e. < 1 rad/s on the generator
    assert a["nussbaum_gain_final"][0] < 0  # the sign was found ...
    assert a["xi_final"][0] - xi0 < 2 * np.pi  # ... within two lobes: xi stays bounded
    wr_ibc = b.final_state.rotor_speed[0]
    assert b.metrics["flagged"][0] or abs(wr_ibc - p.rated_rotor_speed) > 0.1
    assert b.metrics["gen_speed_rms_error"][0] > 10.0
    # the same design on the true plant keeps the sign it started with
    n = jw.simulate(c, wind, config=cfg).metrics
    assert not n["flagged"][0] and n["nussbaum_gain_final"][0] > 0 and n["speed_error_ultimate"][0] < 0.01


def _short_scenarios():
    """The four paper scenarios with their windows moved into a 180 s horizon."""
    pw, hl, hac = ({"kind": k, "start_s": s, "end_s": e} for k, s, e in
                   (("PW", 30.0, 70.0), ("HL", 80.0, 120.0), ("HAC", 130.0, 170.0)))
    return jw.stack_faults([
        jw.no_faults(),
        jw.make_faults([pw, hl, hac]),
        jw.make_faults([{"kind": "PW", "start_s": 30.0, "end_s": 120.0}], bias_deg=3.0, bias_window=(30.0, 120.0)),
        jw.make_faults([{"kind": "HL", "start_s": 30.0, "end_s": 120.0}], effectiveness=0.6,
                       effectiveness_window=(30.0, 120.0)),
    ])


def test_bounded_in_paper_scenarios(wind_id):
    """Normal and faulty scenarios, turbulent wind, noise on: no run is flagged, xi stays in its
    initial lobe, a_hat obeys the comparison bound of its adaptive law; in the normal scenario
    without noise the sampled reference moves by little per step.

    Not asserted because it does not hold: under the slow actuators (HAC, HL) without noise the
    closed loop falls into a torsional limit cycle whose reference jumps by tens of degrees per
    step (studies/paper_reproduction.py, findings section 5)."""
    c = AdaptivePID()
    faults = _short_scenarios()
    ids = np.full(4, wind_id)
    m = jw.simulate(c, study_wind(), faults=faults, config=jw.SimConfig(duration_s=180.0, noise=True),
                    turbine_ids=ids).metrics
    assert not np.any(m["flagged"])
    assert np.all(m["xi_final"] < nussbaum_lobe_end(c.xi0)) and np.all(m["nussbaum_gain_final"] > 0)
    # da_hat = -sigma0*a_hat + sigma1*phi**2*Z**2  =>  a_hat <= max(a_hat0, sigma1/sigma0*sup(phi**2*Z**2))
    bound = np.maximum(c.a_hat0, c.sigma1 / c.sigma0 * m["phi_max_abs"] ** 2 * m["z_max_abs"] ** 2)
    assert np.all(np.isfinite(m["a_hat_max_abs"])) and np.all(m["a_hat_max_abs"] <= bound * (1 + 1e-5))
    assert np.all(m["a_hat_max_abs"] > 0)
    r = jw.simulate(c, study_wind(), turbine_ids=[wind_id], n_turbines=1,
                    config=jw.SimConfig(duration_s=180.0, noise=False, record_every_s=0.01))
    step = np.abs(np.diff(r.channels["pitch_ref_deg"][0]))
    assert not r.metrics["flagged"][0] and step.max() < 0.5  # deg per 0.01 s


def test_reported_ultimate_bounds(wind_id):
    """The proof's report: the observed a, sqrt(2*c2/c1) from it, and the speed-error bound it
    implies; the adaptive PID keeps the rotor-speed error within the bound it reports."""
    c = AdaptivePID()
    m = jw.simulate(c, study_wind(), config=jw.SimConfig(duration_s=200.0, noise=True),
                    turbine_ids=[wind_id], n_turbines=1).metrics
    a = m["a_obs_max_abs"][0]
    assert a >= max(2 * c.lam, c.lam**2) - 1e-12
    c1 = min(c.sigma0, 2 * c.lD0)
    c2 = a / 4 + c.sigma0 * a**2 / (2 * c.sigma1)
    assert m["z_bound_max_abs"][0] == pytest.approx(math.sqrt(2 * c2 / c1), rel=1e-5)
    assert m["speed_error_bound_max_abs"][0] == pytest.approx(2 / (math.e * c.lam) * m["z_bound_max_abs"][0], rel=1e-5)
    assert 0 < m["z_ultimate"][0] <= m["z_bound_max_abs"][0]
    assert 0 < m["speed_error_ultimate"][0] <= m["speed_error_bound_max_abs"][0]


# --------------------------------------------------------------------------------------------
# Moth-Flame Optimization and the MFO-PID
# --------------------------------------------------------------------------------------------
def _rastrigin(x):
    x = np.asarray(x)
    return 10 * x.shape[1] + np.sum(x**2 - 10 * np.cos(2 * np.pi * x), axis=1)


def test_mfo_improves_and_is_reproducible():
    seen = []

    def f(x):
        seen.append(x.shape)
        return _rastrigin(x)

    lo, hi = -5.12 * np.ones(3), 5.12 * np.ones(3)
    r1 = mfo(f, lo, hi, n_moths=20, n_iter=30, seed=3)
    assert seen == [(20, 3)] * 30 and r1.evaluations == 30  # the whole population in every call
    assert r1.best_f < 0.5 * r1.first_best
    assert np.all(np.diff(r1.history) <= 0) and r1.history[0] == r1.first_best
    assert np.all(r1.best_x >= lo) and np.all(r1.best_x <= hi)
    assert _rastrigin(r1.best_x[None])[0] == pytest.approx(r1.best_f)
    r2 = mfo(_rastrigin, lo, hi, n_moths=20, n_iter=30, seed=3)
    np.testing.assert_array_equal(r1.best_x, r2.best_x)
    np.testing.assert_array_equal(r1.population_history, r2.population_history)
    r3 = mfo(_rastrigin, lo, hi, n_moths=20, n_iter=30, seed=4)
    assert not np.array_equal(r1.best_x, r3.best_x)


def test_pid_objective_is_one_batch(wind_id):
    calls = []
    f, ref = pid_objective([wind_id], duration_s=30.0, calls=calls, dtype="float64")
    x = np.array([[4.0, 1.0, 0.0], [8.0, 2.0, 0.5], [2.0, 0.5, 1.0]])
    v = f(x)
    assert calls == [3] and v.shape == (3,) and np.all(np.isfinite(v))
    assert v[0] == pytest.approx(1.0, rel=1e-6)  # the IBC's gains reproduce the reference
    assert f(x[1:2])[0] == pytest.approx(v[1], rel=1e-9)  # a moth's value does not depend on its batch
    flagged = {"C1": np.ones(2), "C2": np.ones(2), "C3": np.ones(2), "flagged": np.array([False, True])}
    assert np.isinf(criteria_score(flagged, {"C1": 1.0, "C2": 1.0, "C3": 1.0})[1])


def test_tune_mfo_reproducible(tmp_path):
    kw = dict(seed=1, iterations=4, population=6, duration_s=30.0, n_winds=1)
    rec = tune_mfo(tmp_path / "a.json", **kw)
    again = tune_mfo(tmp_path / "b.json", **kw)
    assert (rec["kp"], rec["ki"], rec["kd"]) == (again["kp"], again["ki"], again["kd"])
    assert rec["objective"] < rec["first_population_best"]
    assert np.all(np.diff(rec["history"]) <= 0)
    gains = load_mfo_gains(tmp_path / "a.json")
    MFOPID(kp=gains["kp"], ki=gains["ki"], kd=gains["kd"]).validate()


def test_mfopid_defaults_are_the_stored_tuning():
    stored = load_mfo_gains()
    c = MFOPID()
    assert (c.kp, c.ki, c.kd) == (stored["kp"], stored["ki"], stored["kd"])
    assert stored["objective"] < stored["first_population_best"]
    assert stored["history"][-1] == stored["objective"] and "command" in stored
    lo = {k: v[0] for k, v in stored["settings"]["bounds"].items()}
    hi = {k: v[1] for k, v in stored["settings"]["bounds"].items()}
    assert all(lo[k] <= stored[k] <= hi[k] for k in ("kp", "ki", "kd"))
    json.dumps(stored)
