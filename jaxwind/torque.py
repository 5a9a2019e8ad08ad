"""The generator torque controller (docs/MODEL.md 4.0): speed filter, partial- and full-load laws,
region switching with hysteresis, optional friction compensation and drivetrain damper.

It is a component of its own, beside the pitch controller: the engine calls its ``step`` every
control sample and sends the returned ``Tg_ref`` to the converter (docs/MODEL.md 1.4). Its state lives
in the scan carry like the pitch controller's. A user may pass any object with the same methods
(``bind``, ``validate``, ``init``, ``step``, ``steady_torque``, ``switch_up_speed``, ``measured``).

The default is the credible baseline: a 1 Hz low-pass on the generator speed that the law reads,
region 1 ``Kopt*wf**2`` below rated and constant power above, with the benchmark's switching.
``TorqueController.as_published()`` is the plant of the paper's simulations: the constant-power law
on the raw 100 Hz speed sensor in every operating point (which destabilises the torsion mode,
docs/MODEL.md 4.0).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass, static_field
from ._signal import low_pass
from ._validate import check_field
from .aerodynamics import FormulaRotor, power_coefficient
from .parameters import TurbineParams

#: Full-load (region 2) laws: constant power [benchmark] or constant torque [choice, ROSCO's
#: default ``VS_ConstPower = 0``].
FULL_LOAD_LAWS = ("constant-power", "constant-torque")


def full_load_torque(gen_speed_meas, params: TurbineParams):
    """Constant-power full-load law [benchmark]: ``Tg_ref = P_rated/(eta_g*wg)``, then the limits."""
    g = params.generator
    wg = jnp.maximum(gen_speed_meas, 1e-3)
    return jnp.clip(g.rated_power / (g.efficiency * wg), g.torque_min, params.gen_torque_max)


def rotor_optimum(params: TurbineParams):
    """``(cp_max, tsr_opt, pitch_opt_deg)`` of the rotor in use over the pitch range of the actuator
    (NumPy, set-up): the formula rotor by a grid search refined twice around its best point (to
    about 1e-9 in the tip-speed ratio), a table at its grid points (where its bilinear surface
    peaks)."""
    rotor = params.rotor
    lo, hi = float(np.min(params.pitch.min_deg)), float(np.max(params.pitch.max_deg))
    if not isinstance(rotor, FormulaRotor):
        tsr = np.asarray(rotor.tsr, float)
        grid = np.asarray(rotor.pitch_deg, float)
        pitch = grid[(grid >= lo) & (grid <= hi)]
        if pitch.size == 0:
            pitch = np.array([np.clip(lo, grid[0], grid[-1])])
        cp = power_coefficient(rotor, tsr[:, None], pitch[None, :], xp=np)
        i, j = np.unravel_index(int(np.argmax(cp)), cp.shape)
        return float(cp[i, j]), float(tsr[i]), float(pitch[j])
    # the formula is evaluated at max(beta, min_pitch_deg); below about -0.85 deg it is meaningless
    b_lo = max(lo, float(rotor.min_pitch_deg), -0.85)
    b_hi = max(b_lo, min(hi, 10.0))
    t_range, b_range = (2.0, 16.0), (b_lo, b_hi)
    for _ in range(3):
        tsr = np.linspace(*t_range, 801)
        pitch = np.linspace(*b_range, 201) if b_range[1] > b_range[0] else np.array([b_range[0]])
        cp = power_coefficient(rotor, tsr[:, None], pitch[None, :], xp=np)
        i, j = np.unravel_index(int(np.argmax(cp)), cp.shape)
        dt_, db = tsr[1] - tsr[0], (pitch[1] - pitch[0]) if pitch.size > 1 else 0.0
        t_range = (tsr[i] - 2 * dt_, tsr[i] + 2 * dt_)
        b_range = (max(b_lo, pitch[j] - 2 * db), min(b_hi, pitch[j] + 2 * db))
    return float(cp[i, j]), float(tsr[i]), float(pitch[j])


def optimal_mode_gain(params: TurbineParams):
    """Region-1 gain ``Kopt = eta_dt*0.5*rho*pi*R**5*Cp_max/(lam_opt**3*Ng**3)`` (N m s^2) from the
    rotor in use (docs/MODEL.md 4.0) [derived]: 1.236 for the formula rotor (Cp_max 0.480 at 8.1),
    1.217 for the benchmark's table (0.4554 at 8). Per turbine where the parameters are."""
    cp_max, tsr_opt, _ = rotor_optimum(params)
    d = params.drivetrain
    r = np.asarray(params.rotor_radius, float)
    return (np.asarray(d.efficiency, float) * 0.5 * np.asarray(params.air_density, float) * math.pi * r**5
            * cp_max / (tsr_opt**3 * np.asarray(d.gear_ratio, float) ** 3))


class TorqueState(NamedTuple):
    """State of the torque controller."""

    speed_filtered: object  # wf, rad/s (None when the law reads the raw sensor)
    full_load: object  # bool, True in region 2 (full load)
    damper: tuple  # (s1, s2) of the damper's band-pass over its n0 (rad/s); () when it is off


@pytree_dataclass
class TorqueController:
    """Generator torque controller (docs/MODEL.md 4.0).

    - ``filter_hz`` (Hz, default 1.0): first-order low-pass on the measured generator speed that the
      law reads, ``wf += (1 - exp(-2*pi*fc*Ts))*(wg_meas - wf)``; ``None`` reads the raw sensor (the
      benchmark as published, which grows a torsional limit cycle). Keep it below about 3.5 Hz.
    - Region 1 (partial load): ``Tg_ref = Kopt*wf**2`` (``kopt`` N m s^2; ``None``: from the rotor in
      use, ``optimal_mode_gain``), minus ``(Bg + eta_dt*Br/Ng**2)*wf`` with ``friction_compensation``.
    - Region 2 (full load), ``law``: ``"constant-power"`` ``Tg_ref = P_rated/(eta_g*wf)`` [benchmark]
      or ``"constant-torque"`` ``Tg_ref = Tg_rated`` (the power then follows the speed).
    - Switching [benchmark]: 1 -> 2 when ``eta_g*Kopt*wf**3 >= P_rated`` or ``wf >= wg_rated``; 2 -> 1
      when ``wf < wg_rated - hysteresis_rad_s`` (15 rad/s). ``regions=False`` uses the full-load law
      everywhere (the paper's plant; the rotor stalls in winds below rated).
    - ``damper_gain`` (N m s/rad, ``None`` = off): adds ``K*2*z*w0*s/(s**2 + 2*z*w0*s + w0**2)`` of the raw
      measured speed (``damper_freq_rad_s`` w0 = 28, ``damper_damping`` z = 0.5; Tustin at Ts), which
      damps the torsion mode (ratio about 0.03 with K = 1000) but passes sensor noise to the torque.

    ``Tg_ref`` then goes through the converter's limits (docs/MODEL.md 1.4).
    """

    filter_hz: Optional[float] = 1.0
    kopt: Optional[float] = None
    hysteresis_rad_s: float = 15.0
    damper_gain: Optional[float] = None
    damper_freq_rad_s: float = 28.0
    damper_damping: float = 0.5
    law: str = static_field("constant-power")
    regions: bool = static_field(True)
    friction_compensation: bool = static_field(False)
    name: str = static_field("torque")

    #: design values that ``jaxwind.tuning`` may tune (as ``torque.<field>``), with their ranges [choice]
    tunable = {"filter_hz": (0.2, 5.0)}

    measured = ("gen_speed",)

    @classmethod
    def as_published(cls, law: str = "constant-power") -> "TorqueController":
        """The paper's plant: the full-load law on the raw speed sensor at every operating point."""
        return cls(filter_hz=None, regions=False, law=law)

    # ---- set-up ----------------------------------------------------------------------------
    def bind(self, params: TurbineParams) -> "TorqueController":
        """This controller with the values that depend on the turbine filled in (``kopt``)."""
        if self.kopt is not None:
            return self
        import dataclasses

        return dataclasses.replace(self, kopt=optimal_mode_gain(params))

    def validate(self) -> None:
        if self.law not in FULL_LOAD_LAWS:
            raise ValueError(f"torque controller field law must be one of {list(FULL_LOAD_LAWS)}, got {self.law!r}")
        for name in ("regions", "friction_compensation"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"torque controller field {name} must be true or false, "
                                 f"got {getattr(self, name)!r}")
        if self.filter_hz is not None:
            check_field("torque controller", "filter_hz", self.filter_hz, 0.0, 50.0, lo_open=True, unit="Hz",
                        note="or None for the raw sensor")
        if self.kopt is not None:
            check_field("torque controller", "kopt", self.kopt, 0.0, lo_open=True, unit="N m s^2")
        check_field("torque controller", "hysteresis_rad_s", self.hysteresis_rad_s, 0.0, unit="rad/s")
        if self.damper_gain is not None:
            check_field("torque controller", "damper_gain", self.damper_gain, 0.0, unit="N m s/rad")
            check_field("torque controller", "damper_freq_rad_s", self.damper_freq_rad_s, 0.0, lo_open=True,
                        unit="rad/s")
            check_field("torque controller", "damper_damping", self.damper_damping, 0.0, lo_open=True)

    # ---- the laws (NumPy or JAX through ``xp``) -------------------------------------------
    def switch_up_speed(self, params: TurbineParams, xp=np):
        """Filtered speed (rad/s) at which region 1 hands over to region 2:
        ``min(wg_rated, (P_rated/(eta_g*Kopt))**(1/3))``."""
        g = params.generator
        return xp.minimum(g.rated_gen_speed, (g.rated_power / (g.efficiency * self.kopt)) ** (1.0 / 3.0))

    def region1_torque(self, speed, params: TurbineParams, xp=np):
        """Region 1: ``Kopt*wf**2`` (minus the friction with ``friction_compensation``), N m."""
        tg = self.kopt * speed**2
        if self.friction_compensation:
            d = params.drivetrain
            tg = tg - (d.gen_friction + d.efficiency * d.rotor_friction / d.gear_ratio**2) * speed
        return tg

    def region2_torque(self, speed, params: TurbineParams, xp=np):
        """Region 2: constant power ``P_rated/(eta_g*wf)`` or constant torque ``Tg_rated``, N m."""
        g = params.generator
        if self.law == "constant-torque":
            return xp.broadcast_to(xp.asarray(params.rated_gen_torque, dtype=xp.result_type(speed)),
                                   xp.shape(speed))
        return g.rated_power / (g.efficiency * xp.maximum(speed, 1e-3))

    def steady_torque(self, gen_speed, params: TurbineParams, xp=np):
        """The law at a steady generator speed (filter and damper settled), after the converter's
        limits, for the trim: region 1 below ``switch_up_speed`` (the branch reached from below), the
        full-load law at and above it; the full-load law everywhere when ``regions`` is off."""
        full = self.region2_torque(gen_speed, params, xp)
        if self.regions:
            full = xp.where(gen_speed >= self.switch_up_speed(params, xp), full,
                            self.region1_torque(gen_speed, params, xp))
        return xp.clip(full, params.generator.torque_min, params.gen_torque_max)

    def steady_full_load(self, gen_speed, params: TurbineParams):
        """The region (True = full load) that ``steady_torque`` uses at ``gen_speed`` (NumPy)."""
        if not self.regions:
            return np.ones(np.shape(gen_speed), bool)
        return np.asarray(gen_speed) >= np.asarray(self.switch_up_speed(params, np))

    # ---- in the loop ---------------------------------------------------------------------
    def _damper_coefficients(self, dt):
        """Tustin band-pass ``2*z*w0*s/(s**2 + 2*z*w0*s + w0**2)``: (n0, d1, d2) with n1 = 0, n2 = -n0."""
        c = 2.0 / dt
        a1 = 2.0 * self.damper_damping * self.damper_freq_rad_s
        a0 = self.damper_freq_rad_s**2
        d0 = c * c + a1 * c + a0
        return a1 * c / d0, (2.0 * a0 - 2.0 * c * c) / d0, (c * c - a1 * c + a0) / d0

    def init(self, trim, params: TurbineParams) -> TorqueState:
        """The state that holds the trim: the filter at the trim speed, its region, the damper settled."""
        wg = jnp.asarray(trim.state.gen_speed)
        full = jnp.asarray(trim.full_load, bool) if trim.full_load is not None else jnp.ones(wg.shape, bool)
        # steady input, zero output (the band-pass has no DC gain): both scaled states equal -wg
        damper = () if self.damper_gain is None else (-wg, -wg)
        return TorqueState(None if self.filter_hz is None else wg, full, damper)

    def step(self, state: TorqueState, meas, params: TurbineParams, dt):
        """One sample: ``(state, Tg_ref (N m, within the converter's limits), full_load (bool))``."""
        g = params.generator
        wg = meas.gen_speed
        wf = low_pass(state.speed_filtered, wg, self.filter_hz, dt)
        if self.regions:
            up = wf >= self.switch_up_speed(params, jnp)
            down = wf < g.rated_gen_speed - self.hysteresis_rad_s
            full = jnp.where(state.full_load, ~down, up)
            tg = jnp.where(full, self.region2_torque(wf, params, jnp), self.region1_torque(wf, params, jnp))
        else:
            full = jnp.ones(jnp.shape(wf), bool)
            tg = self.region2_torque(wf, params, jnp)
        damper = ()
        if self.damper_gain is not None:
            # transposed direct form II with its states divided by n0 (so that the settled state
            # does not depend on Ts): y = n0*(u + s1), s1' = -d1*(u + s1) + s2, s2' = -u - d2*(u + s1)
            n0, d1, d2 = self._damper_coefficients(dt)
            s1, s2 = state.damper
            v = wg + s1
            damper = (-d1 * v + s2, -wg - d2 * v)
            tg = tg + self.damper_gain * n0 * v
        tg = jnp.clip(tg, g.torque_min, params.gen_torque_max)
        return TorqueState(None if self.filter_hz is None else wf, full, damper), tg, full


# --------------------------------------------------------------------------------------------
# ROSCO's generator torque controller
# --------------------------------------------------------------------------------------------
#: Every torque law the command line offers (``--torque-law``): the full-load laws of
#: ``TorqueController`` and ``"rosco"``, ROSCO's torque controller of the ``--discon`` file
#: (``jaxwind.rosco.ROSCOTorque``).
TORQUE_LAWS = FULL_LOAD_LAWS + ("rosco",)
