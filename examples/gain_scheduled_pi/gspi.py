"""A user-written pitch controller run by jaxwind without editing jaxwind: a gain-scheduled PI.

The gains fall with pitch as ``GK(beta) = 1/(1 + beta/pitch_knee_deg)`` (Jonkman et al. 2009, the
NREL 5-MW baseline's gain correction): the aerodynamic sensitivity dTa/dbeta grows roughly in
proportion to the pitch above rated, so the loop gain stays about constant across full load.
``kp`` and ``ki`` are the gains at ``reference_pitch_deg``. The controller reads the measured
generator speed (low-passed at ``filter_hz``) and its own pitch command for the schedule.

Importing this module registers the controller as ``gain-scheduled-pi``; a study names the module
in ``plugins`` (see ``study.toml`` here), the command line in ``--plugin``.
"""

from typing import NamedTuple

import jax.numpy as jnp

import jaxwind as jw


class GainScheduledPIState(NamedTuple):
    integral_deg: object  # the integral term, deg
    speed_filtered: object  # low-passed generator speed, rad/s
    pitch_cmd_deg: object  # the last command, deg (what the schedule reads)


@jw.pytree_dataclass
class GainScheduledPI:
    """``beta = clip(GK*kp*e + I)``, ``I += dt*GK*ki*e`` clamped (anti-windup), ``e = wf - wg_rated``,
    ``GK = (1 + beta_ref/knee)/(1 + beta/knee)`` (deg units)."""

    kp: float = 4.0  # deg/(rad/s) at the reference pitch
    ki: float = 1.0  # deg/(rad/s)/s at the reference pitch
    reference_pitch_deg: float = 15.0  # deg, where kp and ki apply unscaled
    pitch_knee_deg: float = 6.0  # deg, the pitch at which the gain has halved from 0 deg
    filter_hz: float = 1.0  # Hz, low-pass corner on the measured generator speed
    name: str = jw.static_field("gain-scheduled-pi")

    measured = ("gen_speed",)
    design_ranges = {"kp": (0.0, 100.0), "ki": (0.0, 100.0), "pitch_knee_deg": (0.1, 90.0)}
    tunable = {"kp": (0.4, 40.0), "ki": (0.1, 10.0)}

    def validate(self):
        for field, lo in (("kp", 0.0), ("ki", 0.0), ("pitch_knee_deg", 1e-3), ("filter_hz", 1e-3)):
            value = jnp.asarray(getattr(self, field))
            if not bool(jnp.all(jnp.isfinite(value) & (value >= lo))):
                raise ValueError(f"controller field {field} must be finite and >= {lo}, got {value}")

    def trim(self, params, wind_speed, torque):
        return jw.operating_point(params, wind_speed, torque)

    def init(self, trim, params):
        beta = jnp.clip(jnp.asarray(trim.pitch_deg), params.pitch.min_deg, params.pitch.max_deg)
        return GainScheduledPIState(beta, jnp.asarray(trim.state.gen_speed), beta)

    def _gain(self, pitch_deg):
        return (1.0 + self.reference_pitch_deg / self.pitch_knee_deg) / (
            1.0 + jnp.maximum(pitch_deg, 0.0) / self.pitch_knee_deg)

    def step(self, state, meas, params, dt):
        p = params.pitch
        a = 1.0 - jnp.exp(-2.0 * jnp.pi * self.filter_hz * dt)
        wf = state.speed_filtered + a * (meas.gen_speed - state.speed_filtered)
        e = wf - params.generator.rated_gen_speed
        gk = self._gain(state.pitch_cmd_deg)
        out = jnp.clip(gk * self.kp * e + state.integral_deg, p.min_deg, p.max_deg)
        integral = jnp.clip(state.integral_deg + dt * gk * self.ki * e, p.min_deg, p.max_deg)
        return GainScheduledPIState(integral, wf, out), out, {"gain_scale": gk}


jw.register_controller("gain-scheduled-pi", GainScheduledPI)
