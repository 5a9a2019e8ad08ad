"""Pitch controllers and the generator torque law (MODEL.md 1.4 and section 4).

A controller is a frozen pytree dataclass: numeric design values are leaves (a scalar for the
whole batch or one value per turbine, differentiable), options are static fields. It provides

- ``trim_mode``: ``"rated"`` (start at rated speed with the balancing pitch) or ``"fixed-pitch"``;
- ``init(trim, params) -> state``: controller state that holds the trim (a pytree of arrays);
- ``step(state, meas, params, dt) -> (state, pitch_ref_deg, aux)``: one sample; ``aux`` is a dict
  of per-turbine signals (for example the filter value ``z``) that the simulator reports on;
- ``measured``: the ``Measurements`` fields it reads (only these, and the generator speed of the
  torque law, carry sensor noise);
- optionally ``plant_diagnostics(state, meas, plant, aero, params) -> dict``: report-only
  per-turbine signals that need the true plant state (``PlantState``) and aerodynamic loads
  (``AeroLoads``), e.g. the observed bound of the proof's unknown function; they join ``aux``
  and are never fed back to the controller;
- ``validate()``: raise ``ValueError`` naming the field if a design value is out of range.

Controllers see only ``Measurements``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass, static_field
from .parameters import TurbineParams
from .plant import Measurements


def full_load_torque(gen_speed_meas, params: TurbineParams):
    """Full-load torque law [benchmark]: ``Tg_ref = P_rated/(eta_g*wg_meas)``, then the limits."""
    g = params.generator
    wg = jnp.maximum(gen_speed_meas, 1e-3)
    return jnp.clip(g.rated_power / (g.efficiency * wg), g.torque_min, params.gen_torque_max)


def _check(name, value, lo=None, hi=None, lo_open=False, unit=""):
    try:
        v = np.asarray(value, dtype=float)
    except Exception:  # traced: nothing to check
        return
    ok = np.all(np.isfinite(v))
    if lo is not None:
        ok &= np.all(v > lo) if lo_open else np.all(v >= lo)
    if hi is not None:
        ok &= np.all(v <= hi)
    if not ok:
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        br = "(" if lo_open or lo is None else "["
        raise ValueError(f"controller field {name} must be finite and in {br}{lo_s}, {hi_s}] {unit}, got {v}")


@pytree_dataclass
class FixedPitch:
    """A constant pitch command (deg), for open-loop checks."""

    pitch_deg: float = 0.0
    name: str = static_field("fixed-pitch")

    trim_mode = "fixed-pitch"
    measured = ()

    def validate(self):
        _check("pitch_deg", self.pitch_deg, -90.0, 180.0, unit="deg")

    def init(self, trim, params):
        return ()

    def step(self, state, meas: Measurements, params, dt):
        return state, jnp.broadcast_to(self.pitch_deg, jnp.shape(meas.gen_speed)), {}


class IBCState(NamedTuple):
    integral: object  # integral of the generator-speed error, rad


@pytree_dataclass
class IBC:
    """Industrial baseline controller (MODEL.md 4.1) [benchmark].

    ``e = wg_meas - wg_rated``; ``beta_ref = clip(kp*e + ki*integral(e), beta_min, beta_max)``
    in degrees, with the integral term clamped to the same range (anti-windup) and advanced by
    forward Euler after the output.
    """

    kp: float = 4.0  # deg/(rad/s)
    ki: float = 1.0  # deg/(rad/s)/s
    name: str = static_field("ibc")

    trim_mode = "rated"
    measured = ("gen_speed",)

    def validate(self):
        _check("kp", self.kp, 0.0, unit="deg/(rad/s)")
        _check("ki", self.ki, 0.0, lo_open=True, unit="deg/(rad s)")

    def init(self, trim, params):
        return IBCState(integral=jnp.asarray(trim.pitch_deg) / self.ki)

    def step(self, state: IBCState, meas: Measurements, params: TurbineParams, dt):
        p = params.pitch
        e = meas.gen_speed - params.generator.rated_gen_speed
        out = jnp.clip(self.kp * e + self.ki * state.integral, p.min_deg, p.max_deg)
        integral = jnp.clip(state.integral + dt * e, p.min_deg / self.ki, p.max_deg / self.ki)
        return IBCState(integral), out, {}


CONTROLLERS = {"fixed-pitch": FixedPitch, "ibc": IBC}
