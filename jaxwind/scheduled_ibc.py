"""A gain-scheduled IBC with 20 design values (issue 34's high-dimensional design): the IBC's ``kp``
and ``ki`` each multiplied by a factor interpolated linearly over 10 pitch nodes.

``beta_ref = clip(s*kp*f_p(beta_f)*e + I)``, ``I = integral(s*ki*f_i(beta_f)*e)`` (the IBC's law,
:class:`jaxwind.controllers.IBC`, with ``s`` its gain schedule), where ``f_p`` and ``f_i`` interpolate
the factors ``kp_0..kp_9`` and ``ki_0..ki_9`` at the pitch nodes ``NODES_DEG`` (0 to 22.5 deg every
2.5 deg; held constant outside) on the low-passed measured pitch ``beta_f``. With every factor 1 it
is the IBC. The factors are the tunable values (``tunable``), so a study names the controller
``kind = "jaxwind.scheduled_ibc:ScheduledIBC"`` and ``jaxwind tune`` searches all 20.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass, static_field
from ._signal import low_pass
from .controllers import IBC, IBCState, schedule_scale

#: the pitch nodes of the factors (deg)
NODES_DEG = tuple(float(v) for v in np.arange(10) * 2.5)
KP_FACTORS = tuple(f"kp_{i}" for i in range(10))
KI_FACTORS = tuple(f"ki_{i}" for i in range(10))


def node_interpolation(values, pitch_deg):
    """The factors ``values`` (10 numbers or arrays broadcasting with ``pitch_deg``) at ``pitch_deg``,
    linear between ``NODES_DEG``, constant outside them."""
    pitch_deg = jnp.asarray(pitch_deg)
    F = jnp.stack([jnp.broadcast_to(jnp.asarray(v, pitch_deg.dtype), pitch_deg.shape) for v in values])
    u = jnp.clip((pitch_deg - NODES_DEG[0]) / (NODES_DEG[1] - NODES_DEG[0]), 0.0, len(NODES_DEG) - 1.0)
    i = jnp.floor(u)
    lo = jnp.take_along_axis(F, i.astype(jnp.int32)[None], axis=0)[0]
    hi = jnp.take_along_axis(F, jnp.minimum(i + 1, len(NODES_DEG) - 1).astype(jnp.int32)[None], axis=0)[0]
    return lo + (u - i) * (hi - lo)


@pytree_dataclass
class ScheduledIBC(IBC):
    """The IBC with ``kp`` and ``ki`` scheduled by 10 factors each over the pitch (module docstring)."""

    kp_0: float = 1.0
    kp_1: float = 1.0
    kp_2: float = 1.0
    kp_3: float = 1.0
    kp_4: float = 1.0
    kp_5: float = 1.0
    kp_6: float = 1.0
    kp_7: float = 1.0
    kp_8: float = 1.0
    kp_9: float = 1.0
    ki_0: float = 1.0
    ki_1: float = 1.0
    ki_2: float = 1.0
    ki_3: float = 1.0
    ki_4: float = 1.0
    ki_5: float = 1.0
    ki_6: float = 1.0
    ki_7: float = 1.0
    ki_8: float = 1.0
    ki_9: float = 1.0
    name: str = static_field("ibc-scheduled")

    #: the 20 factors, each searched over a decade either way [choice]
    tunable = {**{k: (0.1, 10.0) for k in KP_FACTORS}, **{k: (0.1, 10.0) for k in KI_FACTORS}}
    design_ranges = {**IBC.design_ranges, **{k: (0.0, 1e3) for k in KP_FACTORS + KI_FACTORS}}

    @property
    def measured(self):
        return ("gen_speed", "pitch_deg")

    def validate(self):
        super().validate()
        for k in KP_FACTORS + KI_FACTORS:
            v = getattr(self, k)
            if np.ndim(v) == 0 and not (np.isfinite(float(v)) and float(v) > 0):
                raise ValueError(f"controller field {k} must be a finite factor > 0, got {v!r}")

    def init(self, trim, params):
        s = super().init(trim, params)
        return s._replace(pitch_filtered=jnp.asarray(trim.pitch_deg))

    def step(self, state: IBCState, meas, params, dt):
        p = params.pitch
        wf = low_pass(state.speed_filtered, meas.gen_speed, self.speed_filter_hz, dt)
        e = wf - params.generator.rated_gen_speed
        beta_f = low_pass(state.pitch_filtered, meas.pitch_deg, self.schedule_filter_hz, dt)
        if self.gain_schedule:
            if self.schedule is None:
                raise ValueError("ScheduledIBC(gain_schedule=True) has no schedule yet: bind it to the turbine "
                                 "(jaxwind.simulate does) or give schedule=...")
            scale = schedule_scale(self.schedule, beta_f)
        else:
            scale = 1.0
        kp = self.kp * node_interpolation([getattr(self, k) for k in KP_FACTORS], beta_f)
        ki = self.ki * node_interpolation([getattr(self, k) for k in KI_FACTORS], beta_f)
        out = jnp.clip(scale * kp * e + state.integral_deg, p.min_deg, p.max_deg)
        integral = jnp.clip(state.integral_deg + dt * scale * ki * e, p.min_deg, p.max_deg)
        return IBCState(integral, None if self.speed_filter_hz is None else wf, beta_f), out, {}
