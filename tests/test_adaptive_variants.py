"""The adaptive law's variants, its drift margin and flag causes (docs/MODEL.md 4.2, findings)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwind as jw
from jaxwind.controllers import AdaptivePID, nussbaum, nussbaum_lobe_end
from jaxwind.plant import Measurements

P = jw.default_params()


def _f64(duration, **kw):
    return jw.SimConfig(duration_s=duration, noise=False, dtype="float64", **kw)


def test_antiwindup_freezes_integral_xi_and_a_hat_at_the_lower_pitch_limit():
    c = AdaptivePID(antiwindup=True, a_hat0=0.01)
    trim = jw.operating_point(P, [18.0])
    state = c.init(trim, P)
    wr = P.rated_rotor_speed - 0.5  # far too slow: the law asks for a pitch below its limit
    meas = Measurements(jnp.asarray([wr]), jnp.asarray([wr * 95.0]), jnp.zeros(1), trim.state.gen_torque,
                        jnp.asarray([-2.0]), jnp.zeros(1), jnp.zeros(1))
    for _ in range(50):
        new, beta_ref, aux = c.step(state, meas, P, 0.01)
        state = new
    assert float(beta_ref[0]) == P.pitch.min_deg
    held, _, _ = c.step(state, meas, P, 0.01)
    for f in ("integral", "xi_offset", "a_hat"):
        assert float(getattr(held, f)[0]) == float(getattr(state, f)[0]), f
    # without anti-windup the same step winds them up
    paper = AdaptivePID(a_hat0=0.01)
    moved, _, _ = paper.step(state, meas, P, 0.01)
    for f in ("integral", "xi_offset"):
        assert float(getattr(moved, f)[0]) != float(getattr(state, f)[0]), f
    # in the engine: below rated the pitch sits at its limit for the whole run, and xi does not move
    r = jw.simulate(AdaptivePID.variant("antiwindup"), jw.ConstantWind(9.0), config=_f64(30.0))
    assert not r.metrics["flagged"][0]
    assert r.metrics["xi_final"][0] == pytest.approx(30 * np.pi, abs=1e-12)
    assert np.isinf(r.metrics["xi_drift_margin_s"][0])


def test_a_paper_law_winding_up_below_rated_is_flagged_as_a_sign_reversal():
    """At 9 m/s the paper's law holds its pitch at the lower limit, integral(e) and xi wind up and xi
    leaves its lobe of N: flagged with code 6 (not as a stall), its criteria NaN."""
    r = jw.simulate(AdaptivePID(), jw.ConstantWind(9.0), config=_f64(120.0))
    m = r.metrics
    assert m["flag_code"][0] == 6 and 0 < m["flag_time_s"][0] < 120
    assert m["xi_drift_margin_s"][0] == m["flag_time_s"][0]
    assert m["xi_final"][0] < nussbaum_lobe_end(30 * np.pi) <= m["xi_final"][0] + 0.5
    for k in ("C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "mean_power", "time_at_rate_limit_s"):
        assert np.isnan(m[k][0]), k
    assert m["eval_time_s"][0] == pytest.approx(m["flag_time_s"][0], abs=0.011)
    assert jw.metrics.FLAG_REASONS[6].startswith("the Nussbaum gain changed sign")


def test_drift_margin_of_a_constant_z_matches_its_closed_form():
    """At a full-load trim (noise off, constant wind) e = 0, so Z = beta_trim/KD is constant and
    dxi/dt = lD0*Z**2 (a_hat negligible with a tiny sigma1): the margin is (lobe_end - xi0)/(lD0*Z**2)."""
    c = AdaptivePID(sigma1=1e-12, filter_tau_s=0.0)
    r = jw.simulate(c, jw.ConstantWind(18.0), config=_f64(200.0))
    beta = float(r.trim.pitch_deg[0])
    z = beta / (c.lD0 * float(nussbaum(c.xi0)))
    expected = (nussbaum_lobe_end(c.xi0) - c.xi0) / (c.lD0 * z**2)
    assert r.metrics["xi_drift_margin_s"][0] == pytest.approx(expected, rel=2e-3)
    assert 4_000 < expected < 7_000  # about 1.5 h at 18 m/s with KD = 100
    assert abs(r.metrics["z_final"][0] - z) < 1e-3 * z


def test_dead_zone_stops_the_full_load_drift_and_variants_have_names():
    base = AdaptivePID(sigma1=1e-12, filter_tau_s=0.0)
    dz = AdaptivePID.variant("xi-deadzone", sigma1=1e-12, filter_tau_s=0.0)
    assert dz.xi_deadzone == 0.4 and dz.variant_name == "xi-deadzone" and base.variant_name == "paper"
    assert AdaptivePID.variant("antiwindup+xi-deadzone").variant_name == "antiwindup+xi-deadzone"
    r = jw.simulate(dz, jw.ConstantWind(18.0), config=_f64(60.0))
    assert r.metrics["xi_final"][0] == base.xi0 and np.isinf(r.metrics["xi_drift_margin_s"][0])
    with pytest.raises(ValueError, match="variant must be one of"):
        AdaptivePID.variant("fast")
    with pytest.raises(ValueError, match="controller field xi_deadzone"):
        jw.simulate(AdaptivePID(xi_deadzone=-1.0))


def test_a_non_finite_controller_output_is_flagged():
    @jw.pytree_dataclass
    class Broken:
        trim_mode = "rated"
        measured = ("gen_speed",)

        def validate(self):
            pass

        def init(self, trim, params):
            return ()

        def step(self, state, meas, params, dt):
            t_bad = meas.gen_speed > 1e9  # never: the output is NaN from the first step
            return state, jnp.where(t_bad, 0.0, jnp.nan) + 0.0 * meas.gen_speed, {}

    r = jw.simulate(Broken(), jw.ConstantWind(18.0), config=_f64(1.0))
    assert r.metrics["flag_code"][0] == 7 and np.isnan(r.metrics["C1"][0])


def test_a_runaway_adaptive_law_is_flagged_alike_in_float32_and_float64():
    """lam = 1000 (allowed) makes xi jump over whole lobes of N in one step: a jump that lands where N
    is positive again is caught by the lobe's end, so no such run passes as valid, in either dtype."""
    import jax

    from jaxwind.controllers import _NUSSBAUM_ZEROS

    jax.config.update("jax_enable_x64", True)
    n = 8
    wind = jw.turbulent_wind(np.linspace(12.0, 24.0, n), turbulence="A")
    faults = jw.stack_faults([jw.make_faults([{"kind": k, "start_s": 5, "end_s": 25}]) for k in ("PW", "HL") * 4])
    ctrl = jw.AdaptivePID(lam=1000.0)
    runs = {d: jw.simulate(ctrl, wind, faults=faults, config=jw.SimConfig(duration_s=30.0, dtype=d)).metrics
            for d in ("float32", "float64")}
    np.testing.assert_array_equal(runs["float32"]["flagged"], runs["float64"]["flagged"])
    end = float(_NUSSBAUM_ZEROS["xi2cos"](ctrl.xi0))
    for m in runs.values():
        assert m["flagged"].any()
        valid = ~m["flagged"]
        assert np.all(m["xi_max_abs"][valid] < end)  # a valid run kept xi inside its lobe
        assert np.all(np.isnan(m["C1"][~valid])) and np.all(np.isfinite(m["C1"][valid]))


def test_a_jump_over_whole_lobes_of_n_is_a_sign_reversal():
    """N(xi0 + 2 pi) > 0 again for xi2cos, but xi has left its lobe on the way: flag 6; a huge a_hat is 8."""
    ctrl = jw.AdaptivePID()
    trim = jw.operating_point(jw.default_params(), [18.0])
    st = ctrl.init(trim, jw.default_params())
    st = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (3,)) if jnp.ndim(x) <= 1 else x, st)
    offsets = jnp.array([0.1, 2 * jnp.pi + 0.1, 0.1])
    st = st._replace(xi_offset=offsets, a_hat=jnp.array([0.0, 0.0, 1e7]))
    assert float(nussbaum(ctrl.xi0 + offsets[1])) > 0  # the sign test alone would pass it
    codes = np.asarray(ctrl.flag_code(st, jnp.zeros(3)))
    np.testing.assert_array_equal(codes, [0, 6, 8])
