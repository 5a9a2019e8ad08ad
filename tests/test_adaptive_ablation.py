"""The adaptive law's ablation switches (``freeze_xi``, ``freeze_a_hat``; docs/MODEL.md 4.2): with both
on, the law is the fixed-gain PID of its initial gains; each switch freezes only its own state."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxwind as jw
from jaxwind import study as st
from jaxwind.controllers import AdaptivePID, nussbaum
from jaxwind.plant import Measurements
from jaxwind.registry import controller_entry

P = jw.default_params()


def _config(duration, **kw):
    return jw.SimConfig(duration_s=duration, dtype="float64", record_every_s=0.01, **kw)


@jw.pytree_dataclass
class ExplicitPID:
    """An independent fixed-gain PID written from the matched-gain mapping (not through AdaptivePID):
    ``e_f`` a backward-Euler low-pass (tau ``filter_tau_s``) of ``wg/Ng - wr_rated`` (rad/s), ``de`` the
    measured rotor acceleration (rad/s^2), ``I`` the integral term in deg (starts at the trim pitch,
    ``I += dt*ki*e_f``, held while the unclipped output is at or below the lower pitch limit when
    ``antiwindup``); ``beta_ref = clip(kd*de + kp*e_f + I)``."""

    kp: float = 0.0  # deg/(rad/s), rotor side
    ki: float = 0.0  # deg/(rad/s)/s
    kd: float = 0.0  # deg/(rad/s^2)
    filter_tau_s: float = 0.05
    antiwindup: bool = jw.static_field(False)
    name: str = jw.static_field("explicit-pid")
    # the same sensor channels as AdaptivePID, so that both runs see the same noise
    measured = ("gen_speed", "rotor_accel", "gen_torque", "pitch_deg", "pitch_accel_deg")

    def validate(self):
        pass

    def trim(self, params, wind_speed, torque):
        from jaxwind.trim import closed_loop_trim

        return closed_loop_trim(params, wind_speed, torque)

    def init(self, trim, params):
        beta = jnp.asarray(trim.pitch_deg)
        return (jnp.zeros_like(beta), beta)

    def step(self, state, meas, params, dt):
        e_f, integral_deg = state
        p = params.pitch
        wr = meas.gen_speed / params.drivetrain.gear_ratio
        e_f = e_f + dt / (self.filter_tau_s + dt) * (wr - params.rated_rotor_speed - e_f)
        unclipped = self.kd * meas.rotor_accel + self.kp * e_f + integral_deg
        new_integral = integral_deg + dt * self.ki * e_f
        if self.antiwindup:
            new_integral = jnp.where(unclipped <= p.min_deg, integral_deg, new_integral)
        return (e_f, new_integral), jnp.clip(unclipped, p.min_deg, p.max_deg), {}


def test_matched_gains_come_from_the_initial_state():
    c = AdaptivePID(lam=0.7)
    g = c.matched_pid_gains(P)
    kd = c.lD0 * float(nussbaum(c.xi0))
    assert g["kd"] == pytest.approx(kd, rel=1e-15) and g["kd"] == pytest.approx(100.0, rel=1e-12)
    assert g["kp"] == pytest.approx(2 * 0.7 * kd, rel=1e-15) and g["ki"] == pytest.approx(0.49 * kd, rel=1e-15)
    assert g["kp_gen"] == pytest.approx(g["kp"] / P.drivetrain.gear_ratio, rel=1e-15)
    with pytest.raises(ValueError, match="a_hat0 = 0"):
        AdaptivePID(a_hat0=0.1).matched_pid_gains()


def _signals(n=3000, dt=0.01, amplitude=1.0, dip=True):
    """A measured sequence (float64) near rated: rotor speed with slow and fast swings and noise, its
    acceleration, a moving pitch; with ``dip`` a 5 s stretch far below rated (the law's output at its
    lower pitch limit)."""
    rng = np.random.default_rng(0)
    t = np.arange(n) * dt
    wr = P.rated_rotor_speed + amplitude * (0.08 * np.sin(0.7 * t) + 0.03 * np.sin(3.1 * t)) \
        + amplitude * 0.005 * rng.standard_normal(n)
    if dip:
        wr = np.where((t > 10) & (t < 15), P.rated_rotor_speed - 0.4, wr)
    acc = np.gradient(wr, dt) + amplitude * 0.01 * rng.standard_normal(n)
    pitch = 10 + 5 * np.sin(0.3 * t)
    z = np.zeros(n)
    return Measurements(wr, wr * P.drivetrain.gear_ratio, acc, np.full(n, 4.0e4), pitch, z, z)


def _drive(controller, meas, pitch0=10.0):
    """Run ``controller.step`` over the sequence ``meas`` (one lax.scan; only the controller is
    compiled) from its state at a full-load trim whose pitch is ``pitch0``: (outputs, aux, final state)."""
    import jax

    trim = jw.operating_point(P, [18.0])
    trim = trim._replace(pitch_deg=jnp.asarray([pitch0]))
    state0 = controller.init(trim, P)

    def body(state, m):
        m1 = Measurements(*(jnp.reshape(x, (1,)) for x in m))
        new, beta, aux = controller.step(state, m1, P, 0.01)
        return new, (beta[0], {k: v[0] for k, v in aux.items()})

    final, (beta, aux) = jax.jit(lambda s, ms: jax.lax.scan(body, s, ms))(state0, tuple(jnp.asarray(x) for x in meas))
    return np.asarray(beta), {k: np.asarray(v) for k, v in aux.items()}, final


@pytest.mark.parametrize("variant", ["paper", "antiwindup+xi-deadzone"])
def test_both_frozen_steps_as_the_explicit_pid_of_the_initial_gains(variant):
    """Open loop on a measured sequence near rated with a dip to the lower pitch limit (float64): the law
    with xi and a_hat frozen gives the explicit PID's command at every step, to round-off."""
    meas = _signals()
    frozen = AdaptivePID.variant(variant, lam=0.8, freeze_xi=True, freeze_a_hat=True)
    g = frozen.matched_pid_gains()
    ref = ExplicitPID(kp=g["kp"], ki=g["ki"], kd=g["kd"], antiwindup=frozen.antiwindup)
    beta_a, aux, _ = _drive(frozen, meas)
    beta_b, _, _ = _drive(ref, meas)
    assert np.mean(beta_a <= P.pitch.min_deg) > 0.01 and np.ptp(beta_a) > 5  # it reaches the limit and moves
    np.testing.assert_allclose(beta_a, beta_b, rtol=0, atol=1e-9)
    assert np.all(aux["xi"] == frozen.xi0) and np.all(aux["a_hat"] == 0.0)
    # not a test that cannot fail: the free law and a PID of other gains differ
    beta_free, _, _ = _drive(AdaptivePID.variant(variant, lam=0.8), meas)
    assert np.max(np.abs(beta_free - beta_b)) > 1e-3
    beta_off, _, _ = _drive(ExplicitPID(kp=g["kp"] * 1.001, ki=g["ki"], kd=g["kd"], antiwindup=frozen.antiwindup), meas)
    assert np.max(np.abs(beta_off - beta_b)) > 1e-6


def test_both_frozen_is_the_explicit_pid_in_closed_loop():
    """Closed loop, float64, two turbines (12.5 and 17 m/s, class A turbulence), sensor noise, a hydraulic
    leak with a 60 % effectiveness: the anti-windup variant with both states frozen and the explicit PID
    give the same pitch command and speed to round-off."""
    frozen = AdaptivePID.variant("antiwindup+xi-deadzone", lam=0.8, freeze_xi=True, freeze_a_hat=True)
    g = frozen.matched_pid_gains()
    ref = ExplicitPID(kp=g["kp"], ki=g["ki"], kd=g["kd"], antiwindup=True)
    wind = jw.turbulent_wind(np.array([12.5, 17.0]), "A", rotor_average=True)
    faults = jw.make_faults([{"kind": "HL", "start_s": 10.0, "end_s": 40.0}], effectiveness=0.6,
                            effectiveness_window=(10.0, 40.0))
    kw = dict(faults=faults, config=_config(50.0, channels=("pitch_ref_deg", "gen_speed")), key=3)
    a = jw.simulate(frozen, wind, **kw)
    b = jw.simulate(ref, wind, **kw)
    assert not a.metrics["flagged"].any() and not b.metrics["flagged"].any()
    for i in range(2):
        ta, tb = a.trajectory(i), b.trajectory(i)
        assert np.ptp(ta.pitch_ref_deg) > 1.0  # the loop is working
        np.testing.assert_allclose(ta.pitch_ref_deg, tb.pitch_ref_deg, rtol=0, atol=1e-8)
        np.testing.assert_allclose(ta.gen_speed, tb.gen_speed, rtol=1e-11, atol=0)
    np.testing.assert_allclose(a.metrics["C2"], b.metrics["C2"], rtol=1e-8)


def test_each_switch_freezes_only_its_own_state():
    """Freezing a_hat keeps a_hat at a_hat0 while xi still grows; freezing xi keeps xi (and N) at xi0
    while a_hat still adapts; a frozen state that would not have moved changes nothing."""
    meas = _signals(dip=False)
    _, free, _ = _drive(AdaptivePID(a_hat0=0.01), meas)
    _, fa, _ = _drive(AdaptivePID(a_hat0=0.01, freeze_a_hat=True), meas)
    _, fx, _ = _drive(AdaptivePID(a_hat0=0.01, freeze_xi=True), meas)
    assert np.ptp(free["xi"]) > 1e-3 and np.ptp(free["a_hat"]) > 1e-4
    assert np.all(fa["a_hat"] == 0.01) and np.ptp(fa["xi"]) > 1e-3
    assert np.all(fx["xi"] == 30 * np.pi) and np.all(fx["nussbaum_gain"] == fx["nussbaum_gain"][0])
    assert np.ptp(fx["a_hat"]) > 1e-4
    # small swings: |Z| stays inside the variant's dead-zone, xi does not grow, and freezing it is the
    # variant bit for bit; freezing a_hat (which does adapt) is not
    small = _signals(amplitude=0.1, dip=False)
    bv, v, _ = _drive(AdaptivePID.variant("antiwindup+xi-deadzone"), small)
    bx, _, _ = _drive(AdaptivePID.variant("antiwindup+xi-deadzone", freeze_xi=True), small)
    ba, _, _ = _drive(AdaptivePID.variant("antiwindup+xi-deadzone", freeze_a_hat=True), small)
    assert np.all(v["xi"] == 30 * np.pi) and np.ptp(v["a_hat"]) > 0
    np.testing.assert_array_equal(bv, bx)
    assert np.max(np.abs(ba - bv)) > 0


def test_the_step_freezes_exactly_the_named_states():
    c = AdaptivePID(a_hat0=0.02)
    trim = jw.operating_point(P, [18.0])
    s0 = c.init(trim, P)
    wr = P.rated_rotor_speed + 0.05
    meas = Measurements(jnp.asarray([wr]), jnp.asarray([wr * 95.0]), jnp.asarray([0.01]), trim.state.gen_torque,
                        trim.pitch_deg, jnp.zeros(1), jnp.zeros(1))
    moved, _, _ = c.step(s0, meas, P, 0.01)
    for switches, frozen in (({"freeze_xi": True}, ("xi_offset",)), ({"freeze_a_hat": True}, ("a_hat",)),
                             ({"freeze_xi": True, "freeze_a_hat": True}, ("xi_offset", "a_hat"))):
        new, beta, _ = AdaptivePID(a_hat0=0.02, **switches).step(s0, meas, P, 0.01)
        _, beta_free, _ = c.step(s0, meas, P, 0.01)
        assert float(beta[0]) == float(beta_free[0])  # the output of this step does not depend on them
        for f in ("integral", "xi_offset", "a_hat"):
            want = getattr(s0, f) if f in frozen else getattr(moved, f)
            assert float(getattr(new, f)[0]) == float(want[0]), (switches, f)
        assert float(moved.xi_offset[0]) != float(s0.xi_offset[0]) and float(moved.a_hat[0]) != float(s0.a_hat[0])
    assert AdaptivePID(freeze_xi=True, freeze_a_hat=True).variant_name == "paper+freeze-xi+freeze-a_hat"
    AdaptivePID(freeze_xi=1.0, freeze_a_hat=True).validate()
    with pytest.raises(ValueError, match="freeze_xi must be true or false"):
        AdaptivePID(freeze_xi=0.5).validate()


def test_switches_from_a_study_table_and_the_command_line(tmp_path):
    entry = controller_entry("adaptive-pid")
    vals = entry.values({"kind": "adaptive-pid", "variant": "antiwindup+xi-deadzone", "freeze_a_hat": True},
                        "controllers[0]")
    c = entry.build(vals)
    assert c.freeze_a_hat and not c.freeze_xi and c.antiwindup and c.xi_deadzone == 0.4
    assert vals["freeze_a_hat"] == 1.0 and isinstance(vals["freeze_a_hat"], float)  # one program for all switches
    with pytest.raises(ValueError, match="controllers.0.: controller field freeze_xi must be true or false"):
        entry.values({"freeze_xi": 2.0}, "controllers[0]")
    from jaxwind.cli import _build, build_parser

    args = build_parser().parse_args(["simulate", "--controller", "adaptive-pid", "--variant",
                                      "antiwindup+xi-deadzone", "--set", "freeze_xi=true", "--duration", "5",
                                      "--out", str(tmp_path / "o")])
    built = _build(args)
    ctrl = built[0] if isinstance(built, tuple) else built.controller
    assert ctrl.freeze_xi and not ctrl.freeze_a_hat and ctrl.antiwindup
    # the ablation study file builds the five adaptive controllers with their switches
    s = st.load_study(__import__("pathlib").Path(__file__).parents[1] / "studies" / "ablation.toml")
    by = {spec.label: spec for spec in s.controllers}
    assert set(by) >= {"paper", "variant", "variant-frozen-a_hat", "variant-frozen-xi", "matched-pid", "ibc", "gs-pi"}
