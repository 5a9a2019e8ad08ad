"""Pitch controllers and the generator torque law (docs/MODEL.md 1.4 and section 4).

A controller is a frozen pytree dataclass: numeric design values are leaves (a scalar for the
whole batch or one value per turbine, differentiable), options are static fields. It provides

- ``trim(params, wind_speed, torque) -> Trim``: the operating point a run starts from (closed-loop
  controllers: ``trim.closed_loop_trim``; ``closed_loop = False`` for one that trims at any wind);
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

from typing import NamedTuple, Optional, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from ._pytree import fingerprint, pytree_dataclass, static_field
from ._signal import low_pass
from ._validate import check_field
from .parameters import TurbineParams
from .plant import Measurements


@runtime_checkable
class Controller(Protocol):
    """What the engine asks of a pitch controller (a frozen ``@jaxwind.pytree_dataclass``: numeric
    design values are leaves, options ``static_field``). Register one with
    ``jaxwind.register_controller(name, cls)`` to run it from a study file or the command line;
    ``examples/gain_scheduled_pi/`` is a worked example.

    - ``validate()``: raise ``ValueError`` naming the field and its range for a bad design value;
    - ``trim(params, wind_speed, torque) -> Trim``: the operating point a run starts from at the
      initial wind ``wind_speed`` (m/s, shape ``(n,)``); closed-loop controllers return
      ``jaxwind.trim.operating_point(params, wind_speed, torque)``;
    - ``init(trim, params) -> state``: the controller's state at the trim (a pytree of arrays);
    - ``step(state, meas, params, dt) -> (state, pitch_ref_deg, aux)``: one sample of period ``dt``
      (s) from the ``Measurements`` ``meas``; ``aux`` is a dict of per-turbine signals to report.

    Optional class attributes: ``measured`` (the ``Measurements`` fields read: only these carry
    noise), ``closed_loop`` (default True: a turbulent wind that starts below the lowest operating
    point starts at it; False for a controller that trims at any wind), ``design_ranges`` (``{field: (low, high)}`` a study may randomise over) and
    ``tunable`` (``{field: (low, high)}`` a tuning run may change).
    """

    def validate(self) -> None: ...

    def trim(self, params: TurbineParams, wind_speed, torque): ...

    def init(self, trim, params: TurbineParams): ...

    def step(self, state, meas: Measurements, params: TurbineParams, dt: float): ...


def _check(name, value, lo=None, hi=None, lo_open=False, unit=""):
    check_field("controller", name, value, lo, hi, lo_open, unit)


@pytree_dataclass
class FixedPitch:
    """A constant pitch command (deg), for open-loop checks."""

    pitch_deg: float = 0.0
    name: str = static_field("fixed-pitch")

    closed_loop = False  # trims at its pitch at any wind (no operating point needed)
    measured = ()

    def validate(self):
        _check("pitch_deg", self.pitch_deg, -90.0, 180.0, unit="deg")

    def trim(self, params: TurbineParams, wind_speed, torque):
        """The open-loop trim at the fixed pitch (``jaxwind.trim.trim_fixed_pitch``); a command beyond
        the actuator's range drives it to its bound, so the trim is at the bound."""
        from .trim import trim_fixed_pitch

        return trim_fixed_pitch(params, wind_speed, np.asarray(self.pitch_deg, float), torque)

    def init(self, trim, params):
        return ()

    def step(self, state, meas: Measurements, params, dt):
        return state, jnp.broadcast_to(self.pitch_deg, jnp.shape(meas.gen_speed)), {}


class IBCState(NamedTuple):
    integral_deg: object  # the integral term, integral of s*ki*e (deg), clamped to the pitch range
    speed_filtered: object  # low-passed generator speed, rad/s (None without the speed filter)
    pitch_filtered: object  # low-passed measured pitch, deg: the scheduling variable (None unscheduled)


_SCHEDULES: dict = {}


def gain_schedule(params: TurbineParams, reference_wind_speed: float = 18.0, step_deg: float = 0.05,
                  max_scale: float = 10.0, reference: str = "benchmark"):
    """The IBC's gain schedule (docs/MODEL.md 4.1) from the rotor in use: ``(pitch0_deg, step_deg,
    scales)`` with ``scale(beta) = dTa/dbeta(trim at reference_wind_speed) / dTa/dbeta(trim at beta)``
    on a uniform pitch grid from the trim pitch at rated wind to that at 40 m/s (or the highest pitch
    with a full-load trim, for a table of limited pitch range), so that the loop
    gain ``scale*Kp*dTa/dbeta`` along the full-load trim is the one of the reference. A slope
    weaker than ``1/max_scale`` of the reference (or of the wrong sign) is taken at that bound, so
    ``scale <= max_scale`` [choice]. Per-turbine parameters: the schedule of their batch mean (the
    controller is designed for the nominal turbine). The grid step is 0.05 deg by default (docs/MODEL.md
    4.1): between 0 and 4.5 deg G swings 0.93 -> 0.27 -> 2.35, and a 0.25 deg grid is up to 6.5 % off
    there, where the schedule keeps the tower mode damped; at 0.05 deg the linear interpolation is
    within 0.3 % of the exact schedule."""
    if reference not in SCHEDULE_REFERENCES:
        raise ValueError(f"gain schedule reference must be one of {SCHEDULE_REFERENCES}, got {reference!r}")
    key = fingerprint((params, reference_wind_speed, step_deg, max_scale)) + (reference,)
    if key not in _SCHEDULES:
        if len(_SCHEDULES) > 64:
            _SCHEDULES.clear()
        _SCHEDULES[key] = _gain_schedule(params, reference_wind_speed, step_deg, max_scale, reference)
    return _SCHEDULES[key]


#: Where the IBC's schedule takes its reference sensitivity (``gain_schedule``).
SCHEDULE_REFERENCES = ("benchmark", "rotor")


def _reference_sensitivity(params, reference_wind_speed):
    from .trim import trim_pitch_sensitivity, trim_rated

    return float(trim_pitch_sensitivity(params, trim_rated(params, [reference_wind_speed]).pitch_deg)[1][0])


def _gain_schedule(params, reference_wind_speed, step_deg, max_scale, reference):
    from .trim import rated_wind_speed, trim_pitch_sensitivity, trim_rated

    mean = jax.tree_util.tree_map(lambda x: float(np.mean(np.asarray(x, float))), params._replace(rotor=None))
    nominal = mean._replace(rotor=params.rotor)
    try:
        lo = float(trim_rated(nominal, [rated_wind_speed(nominal) + 1e-3]).pitch_deg[0])
        ref_params = nominal if reference == "rotor" else TurbineParams()
        ref = _reference_sensitivity(ref_params, reference_wind_speed)
    except ValueError as exc:
        raise ValueError(f"the IBC's gain schedule needs the full-load trims of the rotor in use at rated and "
                         f"{reference_wind_speed:g} m/s ({exc}); use IBC(gain_schedule=False) or give "
                         "IBC(schedule=...)") from None
    if not ref < 0:
        raise ValueError(f"the IBC's gain schedule needs dTa/dbeta < 0 at the {reference_wind_speed:g} m/s trim "
                         f"(the benchmark's control direction), got {ref:.3g} N m/deg; use IBC(gain_schedule=False)")
    # up to the trim pitch at 40 m/s, or as far as the rotor has full-load trims (a table's pitch range)
    top = float(nominal.pitch.max_deg)
    if hasattr(nominal.rotor, "pitch_deg"):  # a table: inside its last pitch column (the slope's stencil)
        top = min(top, float(np.max(nominal.rotor.pitch_deg)) - step_deg)
    grid = np.arange(lo, top + step_deg, step_deg)
    wind, slope = trim_pitch_sensitivity(nominal, grid)
    usable = np.isfinite(slope) & (wind <= 40.0)
    stop = int(np.argmin(usable)) if not usable.all() else grid.size
    grid, slope = grid[:max(stop, 2)], slope[:max(stop, 2)]
    slope = np.where(np.isfinite(slope), slope, ref)
    slope = np.minimum(slope, ref / max_scale)  # negative slopes: no weaker than ref/max_scale
    return float(lo), float(step_deg), tuple(float(x) for x in ref / slope)


def schedule_scale(schedule, pitch_deg):
    """The gain scale at ``pitch_deg`` (linear between the grid points, constant beyond them): one
    gather of (value, slope) per turbine."""
    pitch0, step, scales = schedule
    s = np.asarray(scales, dtype=float)
    table = jnp.asarray(np.stack([s, np.append(np.diff(s), 0.0)], axis=1), dtype=jnp.result_type(pitch_deg))
    u = jnp.clip((pitch_deg - pitch0) / step, 0.0, len(scales) - 1.0)
    i = jnp.floor(u)
    row = jnp.take(table, i.astype(jnp.int32), axis=0)
    return row[..., 0] + (u - i) * row[..., 1]


@pytree_dataclass
class IBC:
    """Industrial baseline controller (docs/MODEL.md 4.1) [benchmark], by default in its credible form.

    ``e = wf - wg_rated`` with ``wf`` the measured generator speed, low-passed at ``speed_filter_hz``
    (Hz, default 1; ``None``: the raw sensor, as the paper); ``beta_ref = clip(s*kp*e + I, beta_min, beta_max)``
    (deg) with the integral term ``I = integral(s*ki*e)`` clamped to the same range (anti-windup) and
    advanced by forward Euler after the output. ``s`` is the gain scale: 1 without a schedule, or,
    with ``gain_schedule``, ``schedule_scale`` of the measured pitch low-passed at
    ``schedule_filter_hz``: the benchmark's ``dTa/dbeta`` at 18 m/s over the rotor's ``dTa/dbeta`` at
    that trim pitch (``gain_schedule``; ROSCO's ``PC_GS_angles/KP/KI``), so that ``kp`` and ``ki`` are
    the gains at 18 m/s of the formula rotor and keep their loop gain on any rotor
    (``schedule_reference="rotor"``: normalised at the rotor's own 18 m/s). A ``schedule``
    ``(pitch0_deg, step_deg, scales)`` may also be given.

    ``direction`` (static, +1 or -1, default +1): the sign of ``dTa/dbeta`` the loop assumes, as ROSCO's
    gain signs do; -1 regulates a rotor whose pitch acts the other way round (more pitch, more torque)
    with the same gains: ``e`` enters with its sign flipped. The control-direction study's reference.

    ``IBC.paper()`` is the paper's: fixed gains on the raw sensor. The defaults [choice, a deviation
    from docs/MODEL.md 4.1, which keeps the filter off by default] are the credible baseline, measured with
    ``jaxwind modes`` (``studies/baseline_check.py``, docs/concepts/plant-and-baseline.md): the schedule keeps the tower mode damped near rated (damping
    ratio +0.036 at 13 m/s, -0.038 with fixed gains) and the 1 Hz filter keeps the pitch loop off the
    4.5 Hz torsion mode.
    """

    kp: float = 4.0  # deg/(rad/s)
    ki: float = 1.0  # deg/(rad/s)/s
    speed_filter_hz: Optional[float] = 1.0  # Hz
    schedule_filter_hz: float = 1.0  # Hz
    gain_schedule: bool = static_field(True)
    schedule_reference: str = static_field("benchmark")
    schedule: Optional[tuple] = static_field(None)
    direction: int = static_field(1)
    name: str = static_field("ibc")

    #: design values that ``jaxwind.tuning`` may tune, with their search ranges [choice]
    tunable = {"kp": (0.4, 40.0), "ki": (0.1, 10.0)}
    design_ranges = {"kp": (0.0, 1e3), "ki": (0.0, 1e3)}

    @classmethod
    def paper(cls, **values) -> "IBC":
        """The benchmark's baseline as the paper simulates it: fixed gains on the raw speed sensor."""
        return cls(speed_filter_hz=None, gain_schedule=False, **values)

    @property
    def measured(self):
        return ("gen_speed", "pitch_deg") if self.gain_schedule else ("gen_speed",)

    def trim(self, params: TurbineParams, wind_speed, torque):
        """The operating point a run starts from at the initial wind (m/s, ``(n,)``): the closed-loop
        trim (``jaxwind.trim.closed_loop_trim``)."""
        from .trim import closed_loop_trim

        return closed_loop_trim(params, wind_speed, torque)

    def bind(self, params: TurbineParams) -> "IBC":
        """With ``gain_schedule``, this controller with the schedule of the rotor in use filled in."""
        if not self.gain_schedule or self.schedule is not None:
            return self
        import dataclasses

        return dataclasses.replace(self, schedule=gain_schedule(params, reference=self.schedule_reference))

    def validate(self):
        _check("kp", self.kp, 0.0, unit="deg/(rad/s)")
        _check("ki", self.ki, 0.0, lo_open=True, unit="deg/(rad s)")
        if self.speed_filter_hz is not None:
            check_field("controller", "speed_filter_hz", self.speed_filter_hz, 0.0, 50.0, lo_open=True, unit="Hz",
                        note="or None for the raw sensor")
        check_field("controller", "schedule_filter_hz", self.schedule_filter_hz, 0.0, 50.0, lo_open=True, unit="Hz")
        if not isinstance(self.gain_schedule, bool):
            raise ValueError(f"controller field gain_schedule must be true or false, got {self.gain_schedule!r}")
        if isinstance(self.direction, bool) or self.direction not in (1, -1):
            raise ValueError(f"controller field direction must be 1 or -1 (the sign of dTa/dbeta the loop assumes "
                             f"is that of the benchmark, or reversed), got {self.direction!r}")
        if self.schedule_reference not in SCHEDULE_REFERENCES:
            raise ValueError(f"controller field schedule_reference must be one of {list(SCHEDULE_REFERENCES)}, "
                             f"got {self.schedule_reference!r}")
        if self.schedule is not None:
            try:
                pitch0, step, scales = self.schedule
                ok = (np.isfinite(pitch0) and step > 0 and len(scales) >= 2
                      and all(np.isfinite(x) and x > 0 for x in scales))
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ValueError("controller field schedule must be (pitch0_deg, step_deg > 0, scales) with at "
                                 f"least 2 finite scales > 0, got {self.schedule!r}")

    def init(self, trim, params):
        beta = jnp.asarray(trim.pitch_deg)
        p = params.pitch
        return IBCState(integral_deg=jnp.clip(beta, p.min_deg, p.max_deg),
                        speed_filtered=None if self.speed_filter_hz is None else jnp.asarray(trim.state.gen_speed),
                        pitch_filtered=beta if self.gain_schedule else None)

    def step(self, state: IBCState, meas: Measurements, params: TurbineParams, dt):
        p = params.pitch
        wf = low_pass(state.speed_filtered, meas.gen_speed, self.speed_filter_hz, dt)
        e = wf - params.generator.rated_gen_speed
        if self.direction == -1:
            e = -e
        if self.gain_schedule:
            if self.schedule is None:
                raise ValueError("IBC(gain_schedule=True) has no schedule yet: bind it to the turbine with "
                                 "ibc.bind(params) (jaxwind.simulate does) or give schedule=...")
            beta_f = low_pass(state.pitch_filtered, meas.pitch_deg, self.schedule_filter_hz, dt)
            scale = schedule_scale(self.schedule, beta_f)
        else:
            beta_f, scale = None, 1.0
        out = jnp.clip(scale * self.kp * e + state.integral_deg, p.min_deg, p.max_deg)
        integral = jnp.clip(state.integral_deg + dt * scale * self.ki * e, p.min_deg, p.max_deg)
        return IBCState(integral, None if self.speed_filter_hz is None else wf, beta_f), out, {}


#: Named variants of the adaptive law (``AdaptivePID.variant``) and the dead-zone of |Z| they use.
ADAPTIVE_VARIANTS = ("paper", "antiwindup", "xi-deadzone", "antiwindup+xi-deadzone")
DEFAULT_XI_DEADZONE = 0.4  # |Z| of a 40 deg steady pitch at KD = 100 (studies/design_defaults.py)


# --------------------------------------------------------------------------------------------
# Nussbaum-type functions (docs/MODEL.md 4.2; paper Definition 1)
# --------------------------------------------------------------------------------------------
def _n_xi2cos(xi):
    return xi**2 * jnp.cos(xi)


def _n_expcos(xi):
    return jnp.exp(0.5 * xi**2) * jnp.cos(0.5 * jnp.pi * xi)


#: Selectable Nussbaum functions N(xi): smooth, even, and their running mean (1/r)*int_0^r N
#: has supremum +inf and infimum -inf (Definition 1). ``"xi2cos"`` is the default [choice].
NUSSBAUM_FUNCTIONS = {
    "xi2cos": _n_xi2cos,  # xi**2*cos(xi)
    "expcos": _n_expcos,  # exp(xi**2/2)*cos(pi*xi/2)
}


#: The first zero of each N above xi (closed form, NumPy or JAX): where xi leaves its lobe.
_NUSSBAUM_ZEROS = {
    "xi2cos": lambda xi: 0.5 * jnp.pi + jnp.pi * jnp.floor((xi - 0.5 * jnp.pi) / jnp.pi + 1.0),
    "expcos": lambda xi: 1.0 + 2.0 * jnp.floor((xi - 1.0) / 2.0 + 1.0),
}
#: |a_hat| beyond which an adaptive PID run is flagged as a runaway (code 8) [choice]: the
#: estimate of the bound of H is O(1) in every valid run of the studies (docs/results/).
A_HAT_LIMIT = 1e6


def nussbaum(xi, kind: str = "xi2cos"):
    """The Nussbaum function ``kind`` at ``xi`` (works on NumPy and JAX arrays)."""
    try:
        f = NUSSBAUM_FUNCTIONS[kind]
    except KeyError:
        raise ValueError(f"unknown Nussbaum function {kind!r}; allowed: {', '.join(NUSSBAUM_FUNCTIONS)}") from None
    return f(xi)


def nussbaum_running_mean(r, kind: str = "xi2cos", n_grid: int = 20001):
    """``(1/r) * integral_0^r N(x) dx`` on a grid of ``r`` values (NumPy, float64, trapezoid rule
    on ``n_grid`` points up to ``max(r)``); the quantity of Definition 1."""
    r = np.asarray(r, dtype=float)
    x = np.linspace(0.0, float(np.max(r)), n_grid)
    y = np.asarray(nussbaum(x, kind), dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(x))])
    return np.interp(r, x, cum) / np.maximum(r, 1e-300)


def nussbaum_lobe_end(xi0, kind: str = "xi2cos", step: float = 1e-3, span: float = 50.0):
    """The first ``xi > xi0`` where ``N(xi) <= 0`` (NumPy; per element of ``xi0``): since ``xi``
    only grows, the controller keeps the sign of ``N(xi0)`` while ``xi`` stays below it. A search
    on a grid of ``step`` over ``span`` from each distinct ``xi0`` (inf when none is found), to the
    grid's resolution."""
    x0 = np.atleast_1d(np.asarray(xi0, dtype=float))
    grid = np.arange(0.0, span, step)
    values, inverse = np.unique(x0.ravel(), return_inverse=True)
    ends = np.full(values.shape, np.inf)
    for i, x in enumerate(values):
        with np.errstate(over="ignore", invalid="ignore"):
            n = np.asarray(nussbaum(x + grid, kind), dtype=float)
        bad = np.nonzero(~(n > 0))[0]
        if bad.size:
            ends[i] = x + grid[bad[0]]
    out = ends[inverse].reshape(x0.shape)
    return out if np.ndim(xi0) else float(out[0])


# --------------------------------------------------------------------------------------------
# Adaptive PID with a Nussbaum gain (docs/MODEL.md 4.2; paper (16)-(20), (37))
# --------------------------------------------------------------------------------------------
class AdaptivePIDState(NamedTuple):
    """Controller state (all per turbine)."""

    integral: object  # integral of the (filtered) rotor-speed error, rad
    xi_offset: object  # xi - xi0 (kept as an offset so float32 keeps the small increments)
    a_hat: object  # estimate of the bound a of H, -
    e_f: object  # low-pass filtered rotor-speed error, rad/s
    de_f: object  # low-pass filtered rotor acceleration, rad/s^2
    beta_f: object  # low-pass filtered pitch (for the pitch-rate estimate in phi_f), deg
    phi: object  # core function phi at the last sample, -
    beta_ref: object  # last pitch reference, deg
    nussbaum_gain: object  # N(xi0 + xi_offset), -: computed once when xi changes, read by the next sample


def _switch_on(value) -> bool:
    """True when an ablation switch (0/1, per turbine or not) is on for any turbine; False if traced."""
    try:
        return bool(np.any(np.asarray(value, dtype=float) != 0))
    except Exception:
        return False


def _rotor_model_coefficients(params: TurbineParams):
    """``a1..a3, b1..b3`` of (8) and ``c1..c4`` of (9) (docs/MODEL.md 4.2)."""
    d = params.drivetrain
    a1 = -(d.shaft_damping + d.rotor_friction) / d.rotor_inertia
    a2 = d.shaft_damping / (d.gear_ratio * d.rotor_inertia)
    a3 = 1.0 / d.rotor_inertia
    b1 = d.efficiency * d.shaft_damping / (d.gear_ratio * d.gen_inertia)
    b2 = -(d.efficiency * d.shaft_damping / d.gear_ratio**2 + d.gen_friction) / d.gen_inertia
    b3 = -1.0 / d.gen_inertia
    return a3, (a1**2 + a2 * b1, a1 * a2 + a2 * b2, a1 * a3, a2 * b3)


def core_function_f(rotor_speed, gen_speed, gen_torque, pitch_deg, pitch_rate_deg, pitch_accel_deg,
                    params: TurbineParams, dta_dbeta_bound):
    """``phi_f`` of eq. (37), from measured signals (broadcasts over turbines).

    ``|c1*wr| + |c2*wg| + |c3*Ng*Tg_max/eta_dt| + |c4*Tg|`` (the drivetrain terms of (9)) plus the
    actuator terms that follow from writing ``dbeta`` of (7) in terms of ``beta_ref``, with ``U``
    the bound of ``|dTa/dbeta|`` (N m/deg) and the nominal ``wn, xi``:
    ``wn*a3*U*|beta|/(2 xi) + a3*U*|ddbeta|/(2 wn xi) + wn*a3*U/(2 xi)`` (the bias term, per unit
    bias) ``+ a3*U*|D(wn xi)|*|dbeta|/(wn xi) + a3*U*|D(wn**2)|*(beta_max - beta_min)/(2 wn xi)``,
    where ``D(wn**2) = wn_HL**2 - wn_N**2`` and ``D(wn xi) = wn_HAC*xi_HAC - wn_N*xi_N``.
    """
    a3, (c1, c2, c3, c4) = _rotor_model_coefficients(params)
    d, p = params.drivetrain, params.pitch
    wn, xi = p.wn_nominal, p.xi_nominal
    au = a3 * dta_dbeta_bound
    d_wn2 = jnp.abs(p.wn_hl**2 - wn**2)
    d_wnxi = jnp.abs(p.wn_hac * p.xi_hac - wn * xi)
    drivetrain = (jnp.abs(c1 * rotor_speed) + jnp.abs(c2 * gen_speed)
                  + jnp.abs(c3 * d.gear_ratio * params.gen_torque_max / d.efficiency)
                  + jnp.abs(c4 * gen_torque))
    actuator = (wn * au * jnp.abs(pitch_deg) / (2 * xi) + au * jnp.abs(pitch_accel_deg) / (2 * wn * xi)
                + wn * au / (2 * xi) + au * d_wnxi * jnp.abs(pitch_rate_deg) / (wn * xi)
                + au * d_wn2 * (p.max_deg - p.min_deg) / (2 * wn * xi))
    return drivetrain + actuator


def rotor_jerk(plant, aero, params: TurbineParams):
    """True ``d(dwr)/dt`` (rad/s^3) of the plant at ``plant`` with the wind held (report only).

    Differentiates ``Jr*dwr = Ta - Kdt*theta - (Br + Bdt)*wr + Bdt*wg/Ng`` along the motion:
    ``dTa = Ta_wr*dwr + Ta_beta*dbeta + Ta_dxt*ddxt`` with the rotor torque's partial derivatives in
    closed form (``aerodynamics.aero_torque_partials``, from ``aero``, the loads at ``plant``: what
    forward-mode derivatives of ``aero_loads`` give, to rounding, without a second pass through Cp),
    plus the drivetrain terms. Also returns ``Ta_beta`` (N m/deg).
    """
    from .aerodynamics import aero_torque_partials
    from .plant import derivatives, PlantInputs

    lim = params.limits
    ta_wr, ta_beta, ta_dxt = aero_torque_partials(
        params.rotor, params.rotor_radius, params.air_density, aero.rel_wind, plant.rotor_speed, plant.pitch_deg,
        aero.tsr, aero.torque, rel_wind_floor=lim.rel_wind_min * 0.2, rotor_speed_floor=lim.rotor_speed_min,
        cp_scale=params.cp_scale)
    z = jnp.zeros_like(plant.rotor_speed)
    inputs = PlantInputs(aero.rel_wind + plant.tower_velocity, plant.pitch_deg, plant.gen_torque, z, z)  # not read below
    der = derivatives(plant, inputs, params, aero)
    d, e = params.drivetrain, params.blade_edge
    if e is None:
        d_ta = ta_wr * der.rotor_speed + ta_beta * der.pitch_deg + ta_dxt * der.tower_velocity
        jerk = (d_ta - d.shaft_stiffness * der.torsion_angle - (d.rotor_friction + d.shaft_damping) * der.rotor_speed
                + d.shaft_damping * der.gen_speed / d.gear_ratio) / d.rotor_inertia
        return jerk, ta_beta
    # with a blade edge mode the hub feels the edge spring, not Ta (plant.rotor_accel)
    d_edge = e.stiffness * der.edge_angle + e.damping * der.edge_rate
    jerk = (d_edge - d.shaft_stiffness * der.torsion_angle - (d.rotor_friction + d.shaft_damping) * der.rotor_speed
            + d.shaft_damping * der.gen_speed / d.gear_ratio) / (d.rotor_inertia - e.modal_inertia)
    return jerk, ta_beta


@pytree_dataclass
class AdaptivePID:
    """Adaptive PID with a Nussbaum gain (docs/MODEL.md 4.2) [paper (16)-(20), (37)].

    Filter (16) ``Z = de + 2*lam*e + lam**2*integral(e)`` with ``e = wr_meas - wr_rated`` (rad/s) and
    ``de = dwr_meas`` (rad/s^2); control (19) ``beta_ref = (lD0 + lD)*N(xi)*Z`` (deg, then clipped to
    the pitch range), ``lD = a_hat*phi**2``; adaptation (20) ``dxi = (lD0 + lD)*Z**2``,
    ``da_hat = -sigma0*a_hat + sigma1*phi**2*Z**2``; core function ``phi = phi_f + |de| + |e| + 1``
    with ``phi_f`` of eq. (37) (``core_function_f``). All states advance by forward Euler after
    the output. The equivalent gains are ``KD = (lD0 + lD)*N(xi)`` deg/(rad/s^2),
    ``KP = 2*lam*KD``, ``KI = lam**2*KD``.

    Design values (defaults found by ``studies/design_defaults.py`` on the credible baseline; how:
    its ``results.md``):

    - ``lam`` (1/s), ``lD0`` (-), ``sigma0`` (1/s), ``sigma1`` (-), ``a_hat0`` (-), ``xi0`` (-, where
      ``N(xi0) > 0``: the sign that raises pitch when the rotor is too fast). Defaults: lam = 0.5,
      xi0 = 30 pi (a peak of ``xi**2*cos(xi)``), lD0 = 100/N(xi0) (an initial derivative gain
      KD = 100 deg/(rad/s^2), so KP = 100 deg/(rad/s) and KI = 25 deg/(rad/s)/s on the rotor side),
      sigma0 = 1, sigma1 = 1e-5, a_hat0 = 0: the only design of the study whose closed loop keeps
      every mode damped from 13 to 25 m/s (a higher KD leaves the tower mode negatively damped near
      rated through the derivative term, a lower one the speed loop too soft). No design of the
      paper's law itself was feasible there (it reverses sign in below-rated dips and, in full
      load, within hours); these are the values of the one feasible design, the
      ``antiwindup+xi-deadzone`` variant's, so that the law and its variants differ only by the law.
    - ``filter_tau_s`` (s, default 0.05): first-order low-pass (backward Euler; 0 = none) on ``e``
      before it enters ``Z``; ``accel_filter_tau_s`` (s, default 0): the same on ``de``. A lag on
      ``de`` destabilises the loop near the drivetrain torsion mode (28 rad/s) [choice, docs/MODEL.md 4.2
      feasibility notes; the study compares them].
    - ``rate_tau_s`` (s, default 0.1): time constant of the filtered derivative of the measured
      pitch that gives the pitch rate in ``phi_f`` (the benchmark measures no pitch rate).
    - ``dta_dbeta_bound`` (N m/deg): ``U`` of (37), the bound of ``|dTa/dbeta|`` over full load
      [choice: 6e5, above the 5.7e5 of docs/MODEL.md section 7 at 25 m/s].

    Variants [choice, marked deviations from the paper's law, which stays the default; docs/MODEL.md 4.2
    findings]: ``antiwindup=True`` freezes ``integral(e)``, ``xi`` and ``a_hat`` while ``beta_ref`` is
    held at its lower limit (the unclipped law below ``pitch.min_deg``, as in a below-rated dip);
    ``xi_deadzone = d`` grows ``xi`` by ``(lD0 + lD)*max(Z**2 - d**2, 0)``, so not while ``|Z| <= d``
    (the slow full-load drift: a steady pitch needs ``Z = beta/KD``, 0.16 at 18 m/s and 0.29 at 25 m/s
    with the default KD = 100; the variants' ``d = 0.4`` is the Z of a 40 deg steady pitch).
    ``AdaptivePID.variant(name)`` names them: ``"paper"``, ``"antiwindup"``, ``"xi-deadzone"``,
    ``"antiwindup+xi-deadzone"``.

    Ablation switches [choice, not part of the paper's law; off by default; docs/results/ablation.md, "What the adaptive
    law contributes"]: ``freeze_xi=True`` keeps ``xi = xi0`` (the Nussbaum gain fixed at ``N(xi0)``),
    ``freeze_a_hat=True`` keeps ``a_hat = a_hat0`` (no adaptation of ``lD``); either composes with the
    variants (study tables and ``--set``: ``freeze_xi = true``). They are 0/1 values rather than static
    options so that the variants of one law share one compiled program (a study of the switches
    compiles once) and a batch may mix them per turbine; off, the step is the law's bit for bit. With both (and the default ``a_hat0 = 0``) the law is a fixed-gain PID on the filtered
    rotor-speed error: ``beta_ref = clip(KD*de + KP*e + KI*integral(e))`` with the matched gains of
    ``matched_pid_gains``: ``KD = lD0*N(xi0)``, ``KP = 2*lam*KD``, ``KI = lam**2*KD`` (rotor side;
    ``tests/test_adaptive_ablation.py`` checks it to round-off against an explicit PID). With
    ``a_hat0 != 0`` and ``a_hat`` frozen the derivative gain still follows ``phi``:
    ``KD(t) = (lD0 + a_hat0*phi(t)**2)*N(xi0)``.

    Flags (``flag_code``): the run is flagged when ``N(xi) <= 0`` (``xi`` left its initial lobe: the
    gain changed sign, code 6; the benchmark's control direction is known, so that is a failure; with
    ``flag_sign_reversal=False`` it is not, for studies of an unknown direction, where finding the
    other sign is the point) or a state is not finite (code 7). The metric ``xi_drift_margin_s`` is
    the time from the start until ``xi`` leaves its lobe: measured (the flag time) or extrapolated
    from the run's mean drift rate (inf when ``xi`` did not grow).

    Options (static): ``nussbaum`` (a key of ``NUSSBAUM_FUNCTIONS``, default ``"xi2cos"``) and
    ``speed_source``: ``"gen_speed"`` (default: ``wr_meas = wg_meas/Ng``; the generator-speed
    sensor's noise is 0.0024 rad/s on the rotor side) or ``"rotor_speed"`` (the rotor-speed
    sensor, noise 0.16 rad/s: with it every design of the study ran away); ``diagnostics``
    (default True): report the proof's quantities (``plant_diagnostics``: the rotor jerk from the
    rotor torque's partial derivatives in closed form, per step).

    The integral starts at ``beta_trim/((lD0 + lD(0))*N(xi0)*lam**2)`` so that the run starts at
    trim. ``aux``: ``z``, ``xi``, ``xi_drift`` (``xi - xi0``), ``a_hat``, ``phi``, ``nussbaum_gain`` (N(xi)), ``kd_eff``
    ((lD0 + lD)*N(xi)); ``plant_diagnostics`` adds the proof's quantities (see there).
    """

    # Defaults: studies/design_defaults.py (the credible baseline, six winds from 11 to 25 m/s, the
    # paper's four scenarios, 3,600 s, noise on; studies/results/design_defaults/results.md).
    lam: float = 0.5  # 1/s
    lD0: float = 100.0 / (30 * np.pi) ** 2  # -, i.e. KD(0) = lD0*N(xi0) = 100 deg/(rad/s^2)
    sigma0: float = 1.0  # 1/s
    sigma1: float = 1e-5  # -
    a_hat0: float = 0.0  # -
    xi0: float = 30 * np.pi  # -, a peak of N = xi**2*cos(xi)
    filter_tau_s: float = 0.05  # s, low-pass on e
    accel_filter_tau_s: float = 0.0  # s, low-pass on de
    rate_tau_s: float = 0.1  # s
    dta_dbeta_bound: float = 6.0e5
    xi_deadzone: Optional[float] = None  # |Z| below which xi does not grow (None: the paper's law)
    nussbaum: str = static_field("xi2cos")
    antiwindup: bool = static_field(False)
    flag_sign_reversal: bool = static_field(True)
    speed_source: str = static_field("gen_speed")
    diagnostics: bool = static_field(True)
    freeze_xi: float = 0.0  # 1 (true): xi held at xi0, N at N(xi0); 0 (false): the law [ablation switch]
    freeze_a_hat: float = 0.0  # 1 (true): a_hat held at a_hat0; 0 (false): the law [ablation switch]
    name: str = static_field("adaptive-pid")

    #: design values that ``jaxwind.tuning`` may tune, with their search ranges [choice]
    tunable = {"lam": (0.05, 5.0), "sigma0": (1e-3, 1e2), "sigma1": (1e-8, 1e-2), "lD0": (1e-3, 1e-1)}
    design_ranges = {"lam": (1e-4, 1e3), "lD0": (1e-6, 1e6), "sigma0": (1e-9, 1e3), "sigma1": (1e-9, 1e6),
                     "xi0": (1e-3, 1e4), "a_hat0": (-1e6, 1e6), "xi_deadzone": (0.0, 1e3)}

    def trim(self, params: TurbineParams, wind_speed, torque):
        """The operating point a run starts from at the initial wind (m/s, ``(n,)``): the closed-loop
        trim (``jaxwind.trim.closed_loop_trim``)."""
        from .trim import closed_loop_trim

        return closed_loop_trim(params, wind_speed, torque)

    @staticmethod
    def variant_options(name: str, xi_deadzone: float = DEFAULT_XI_DEADZONE) -> dict:
        """The options that the named variant sets (``antiwindup``, and ``xi_deadzone`` for the
        dead-zone variants)."""
        if name not in ADAPTIVE_VARIANTS:
            raise ValueError(f"adaptive-pid variant must be one of {list(ADAPTIVE_VARIANTS)}, got {name!r}")
        opts = {"antiwindup": "antiwindup" in name}
        if "xi-deadzone" in name:
            opts["xi_deadzone"] = xi_deadzone
        return opts

    @classmethod
    def variant(cls, name: str, xi_deadzone: float = DEFAULT_XI_DEADZONE, **values) -> "AdaptivePID":
        """A named variant of the law (see the class docstring); ``values`` set design values."""
        return cls(**cls.variant_options(name, xi_deadzone), **values)

    @property
    def variant_name(self) -> str:
        """The variant's name (``ADAPTIVE_VARIANTS``), with ``+freeze-xi``/``+freeze-a_hat`` appended
        when an ablation switch is on."""
        parts = [p for p, on in (("antiwindup", self.antiwindup), ("xi-deadzone", self.xi_deadzone is not None)) if on]
        name = "+".join(parts) or "paper"
        return name + "".join(f"+{p}" for p, on in (("freeze-xi", self.freeze_xi),
                                                   ("freeze-a_hat", self.freeze_a_hat)) if _switch_on(on))

    def matched_pid_gains(self, params: Optional[TurbineParams] = None) -> dict:
        """The fixed-gain PID that the law is with ``xi`` and ``a_hat`` frozen (``a_hat0 = 0``): the
        gains of its initial state, rotor side, ``{"kd": KD deg/(rad/s^2), "kp": KP deg/(rad/s), "ki": KI
        deg/(rad/s)/s}`` with ``KD = (lD0 + a_hat0*phi**2)*N(xi0)`` at ``a_hat0 = 0``, ``KP = 2*lam*KD``,
        ``KI = lam**2*KD`` (eq. (16), (19)); with ``params``, also ``kp_gen``, ``ki_gen``, ``kd_gen``: the
        same gains on the generator-side error ``Ng*e`` and acceleration ``Ng*dwr`` (each divided by the
        gear ratio Ng, the form of ``MFOPID``, which has no low-pass on ``e`` and clamps its integral).
        Raises ``ValueError`` for ``a_hat0 != 0`` (the gain then follows ``phi``: not a fixed PID)."""
        if np.any(np.asarray(self.a_hat0) != 0):
            raise ValueError(f"matched_pid_gains needs a_hat0 = 0 (with a_hat0 = {self.a_hat0} the derivative gain "
                             "(lD0 + a_hat0*phi**2)*N(xi0) follows phi: not a fixed PID)")
        kd = np.asarray(self.lD0, float) * np.asarray(nussbaum(np.asarray(self.xi0, float), self.nussbaum), float)
        lam = np.asarray(self.lam, float)
        out = {"kd": kd, "kp": 2.0 * lam * kd, "ki": lam**2 * kd}
        if params is not None:
            ng = float(params.drivetrain.gear_ratio)
            out.update(kp_gen=out["kp"] / ng, ki_gen=out["ki"] / ng, kd_gen=out["kd"] / ng)
        return {k: (float(v) if np.ndim(v) == 0 else v) for k, v in out.items()}

    @property
    def measured(self):
        speed = ("gen_speed",) if self.speed_source == "gen_speed" else ("gen_speed", "rotor_speed")
        return speed + ("rotor_accel", "gen_torque", "pitch_deg", "pitch_accel_deg")

    def validate(self):
        _check("lam", self.lam, 0.0, lo_open=True, unit="1/s")
        _check("lD0", self.lD0, 0.0, lo_open=True)
        _check("sigma0", self.sigma0, 0.0, lo_open=True, unit="1/s")
        _check("sigma1", self.sigma1, 0.0, lo_open=True)
        _check("a_hat0", self.a_hat0, 0.0)
        _check("filter_tau_s", self.filter_tau_s, 0.0, unit="s")
        _check("accel_filter_tau_s", self.accel_filter_tau_s, 0.0, unit="s")
        _check("rate_tau_s", self.rate_tau_s, 0.0, unit="s")
        _check("dta_dbeta_bound", self.dta_dbeta_bound, 0.0, unit="N m/deg")
        if self.xi_deadzone is not None:
            check_field("controller", "xi_deadzone", self.xi_deadzone, 0.0, unit="(|Z|)", note="or None")
        for sw in ("freeze_xi", "freeze_a_hat"):
            try:
                v = np.asarray(getattr(self, sw), dtype=float)
            except Exception:  # traced
                continue
            if not np.all((v == 0.0) | (v == 1.0)):
                raise ValueError(f"controller field {sw} must be true or false (1 or 0), got {getattr(self, sw)!r}")
        for opt in ("antiwindup", "flag_sign_reversal", "diagnostics"):
            if not isinstance(getattr(self, opt), bool):
                raise ValueError(f"controller field {opt} must be true or false, got {getattr(self, opt)!r}")
        if self.nussbaum not in NUSSBAUM_FUNCTIONS:
            raise ValueError(f"controller field nussbaum must be one of {sorted(NUSSBAUM_FUNCTIONS)}, "
                             f"got {self.nussbaum!r}")
        if self.speed_source not in ("gen_speed", "rotor_speed"):
            raise ValueError(f"controller field speed_source must be 'gen_speed' or 'rotor_speed', "
                             f"got {self.speed_source!r}")
        _check("xi0", self.xi0, unit="-")
        try:
            n0 = np.asarray(nussbaum(np.asarray(self.xi0, dtype=float), self.nussbaum))
        except Exception:  # traced
            return
        if not np.all(np.isfinite(n0) & (n0 > 0)):
            raise ValueError(f"controller field xi0 must give N(xi0) > 0 (finite) for the Nussbaum "
                             f"function {self.nussbaum!r}, got xi0 = {self.xi0}, N = {n0}")

    # ---- signals ---------------------------------------------------------------------------
    def _core(self, e, de, wr, meas, pitch_rate, params):
        phi_f = core_function_f(wr, meas.gen_speed, meas.gen_torque, meas.pitch_deg, pitch_rate,
                                meas.pitch_accel_deg, params, self.dta_dbeta_bound)
        return phi_f + jnp.abs(de) + jnp.abs(e) + 1.0

    def init(self, trim, params):
        st = trim.state
        z = jnp.zeros_like(jnp.asarray(st.rotor_speed))
        meas0 = Measurements(st.rotor_speed, st.gen_speed, z, st.gen_torque, st.pitch_deg, z, z)
        phi0 = self._core(z, z, st.rotor_speed, meas0, z, params)
        n0 = nussbaum(jnp.asarray(self.xi0, z.dtype) + z, self.nussbaum)  # N(xi0)
        gain0 = (self.lD0 + self.a_hat0 * phi0**2) * n0
        beta = jnp.asarray(trim.pitch_deg)
        integral = beta / (gain0 * self.lam**2)
        return AdaptivePIDState(integral=integral, xi_offset=z, a_hat=z + self.a_hat0, e_f=z, de_f=z,
                                beta_f=beta, phi=phi0, beta_ref=beta, nussbaum_gain=n0)

    def step(self, state: AdaptivePIDState, meas: Measurements, params: TurbineParams, dt):
        p = params.pitch
        wr = meas.gen_speed / params.drivetrain.gear_ratio if self.speed_source == "gen_speed" else meas.rotor_speed
        alpha = dt / (self.filter_tau_s + dt)
        alpha_d = dt / (self.accel_filter_tau_s + dt)
        e = state.e_f + alpha * (wr - params.rated_rotor_speed - state.e_f)
        de = state.de_f + alpha_d * (meas.rotor_accel - state.de_f)
        beta_f = state.beta_f + dt / (self.rate_tau_s + dt) * (meas.pitch_deg - state.beta_f)
        pitch_rate = (beta_f - state.beta_f) / dt
        phi = self._core(e, de, wr, meas, pitch_rate, params)
        xi = self.xi0 + state.xi_offset
        gain = self.lD0 + state.a_hat * phi**2  # lD0 + lD
        n_xi = state.nussbaum_gain  # N(xi), from the sample that last changed xi
        z = de + 2.0 * self.lam * e + self.lam**2 * state.integral
        unclipped = gain * n_xi * z
        beta_ref = jnp.clip(unclipped, p.min_deg, p.max_deg)
        z2 = z * z
        grow = z2 if self.xi_deadzone is None else jnp.maximum(z2 - self.xi_deadzone**2, 0.0)
        # the ablation switches: a frozen state keeps its value exactly (xi = xi0, a_hat = a_hat0)
        xi_offset = jnp.where(self.freeze_xi != 0, state.xi_offset, state.xi_offset + dt * gain * grow)
        a_hat = jnp.where(self.freeze_a_hat != 0, state.a_hat,
                          state.a_hat + dt * (-self.sigma0 * state.a_hat + self.sigma1 * phi**2 * z2))
        integral = state.integral + dt * e
        if self.antiwindup:  # held at the lower limit: integral(e), xi and a_hat wait
            held = unclipped <= p.min_deg
            integral = jnp.where(held, state.integral, integral)
            xi_offset = jnp.where(held, state.xi_offset, xi_offset)
            a_hat = jnp.where(held, state.a_hat, a_hat)
        # N of the new xi, once per sample (XLA would otherwise recompute the cosine of N inside each
        # fused kernel that reads the pitch reference)
        new = AdaptivePIDState(
            integral=integral, xi_offset=xi_offset, a_hat=a_hat, e_f=e, de_f=de, beta_f=beta_f, phi=phi,
            beta_ref=beta_ref, nussbaum_gain=nussbaum(self.xi0 + xi_offset, self.nussbaum))
        aux = {"z": z, "xi": xi, "xi_drift": state.xi_offset, "a_hat": state.a_hat, "nussbaum_gain": n_xi,
               "phi": phi, "kd_eff": gain * n_xi}
        return new, beta_ref, aux

    def flag_code(self, state: AdaptivePIDState, pitch_ref_deg):
        """6 where xi has left its initial lobe of N (``N(xi) <= 0``, or xi beyond the first zero of N
        above xi0, so that a step that jumps over whole lobes is caught too: xi only grows), 7 where a
        state or the output is not finite, 8 where ``|a_hat| > A_HAT_LIMIT``, else 0
        (``metrics.FLAG_REASONS``). The tests compare values of the state, so float32 and float64
        flag alike."""
        finite = jnp.isfinite(pitch_ref_deg)
        for leaf in (state.integral, state.xi_offset, state.a_hat, state.phi):
            finite &= jnp.isfinite(leaf)
        xi0 = jnp.asarray(self.xi0, state.xi_offset.dtype)
        xi = xi0 + state.xi_offset
        left = ~(nussbaum(xi, self.nussbaum) > 0) | (xi >= _NUSSBAUM_ZEROS[self.nussbaum](xi0))
        if not self.flag_sign_reversal:
            left = jnp.zeros_like(left)
        runaway = jnp.abs(state.a_hat) > A_HAT_LIMIT
        return jnp.where(~finite, 7, jnp.where(left, 6, jnp.where(runaway, 8, 0))).astype(jnp.int32)

    def derived_metrics(self, metrics, config) -> dict:
        """``xi_drift_margin_s``: the time from the start until xi leaves its initial lobe of N (s),
        measured (the flag time of a sign reversal) or extrapolated from the run's mean drift
        ``xi_drift_final/t`` (inf where xi did not grow); ``xi_lobe_end`` (-)."""
        # the drift from its own state (xi_final - xi0 in float32 would round it to the ulp of xi0)
        drift = np.asarray(metrics["xi_drift_final"], float)
        xi0 = np.broadcast_to(np.asarray(self.xi0, float), drift.shape)
        end = np.asarray(nussbaum_lobe_end(xi0, self.nussbaum), float)
        code = np.asarray(metrics["flag_code"])
        t_run = np.where(code > 0, np.nan_to_num(np.asarray(metrics["flag_time_s"], float), nan=0.0),
                         config.duration_s)
        rate = drift / np.maximum(t_run, config.control_dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            margin = np.where(rate > 0, t_run + (end - xi0 - drift) / rate, np.inf)
        margin = np.where(code == 6, t_run, margin)
        return {"xi_drift_margin_s": margin, "xi_lobe_end": end}

    def margin_used(self, traced, horizon_s: float, required_s: float):
        """The share of the lobe margin of ``xi`` that a run of ``required_s`` would use at the drift
        rate of this one (``horizon_s`` long): ``(xi_T - xi0)/(lobe_end - xi0)*required_s/horizon_s``
        (JAX, per turbine; ``traced`` from ``traced_criteria``; 1 means a drift margin of exactly
        ``required_s``). ``xi0`` must be a concrete value."""
        with jax.ensure_compile_time_eval():  # a constant of the traced objective
            end = np.asarray(nussbaum_lobe_end(np.asarray(self.xi0, float), self.nussbaum), float)
        return traced["xi_drift_final"] / (end - self.xi0) * (required_s / horizon_s)

    def plant_diagnostics(self, state: AdaptivePIDState, meas, plant, aero, params):
        """The proof's quantities from the true plant (report only).

        With ``B = wn_N*a3*Ta_beta/(2*xi_N)`` the nominal control gain of ``beta_ref`` in the rotor
        jerk (the true ``Ta_beta``), ``F + Phi*G + D = ddwr - B*beta_ref`` is what the control does
        not explain; ``af = |ddwr - B*beta_ref|/phi_f`` (Assumption 3) and the noise term
        ``lam**2*|e - e_true| + 2*lam*|de - de_true|`` (the errors of the signals that feed Z,
        filter lag included). Per step: ``a_obs = max(af, 2*lam, lam**2, noise)`` (eq. (18));
        ``z_bound = sqrt(2*c2/c1)`` with ``c1 = min(sigma0, 2*lD0)`` and
        ``c2 = a_obs/4 + sigma0*a_obs**2/(2*sigma1)``; ``speed_error_bound = 2/(e*lam)*z_bound`` (the
        peak gain of ``e = s/(s + lam)**2 * Z``); ``speed_error`` = true ``wr - wr_rated``. The
        metrics ``a_obs_max_abs`` and ``z_bound_max_abs`` are the observed bound of H and the
        theoretical bound of |Z| over the evaluation window, beside ``z_ultimate``. The filter
        dynamics are not part of the paper's analysis.
        """
        from .plant import rotor_accel

        if not self.diagnostics:
            return {}
        jerk, ta_beta = rotor_jerk(plant, aero, params)
        a3, _ = _rotor_model_coefficients(params)
        pp = params.pitch
        b_nom = pp.wn_nominal * a3 * ta_beta / (2 * pp.xi_nominal)
        phi_f = state.phi - jnp.abs(state.de_f) - jnp.abs(state.e_f) - 1.0
        af = jnp.abs(jerk - b_nom * state.beta_ref) / jnp.maximum(phi_f, 1e-12)
        e_true = plant.rotor_speed - params.rated_rotor_speed
        de_true = rotor_accel(plant, aero.torque, params)
        noise = self.lam**2 * jnp.abs(state.e_f - e_true) + 2 * self.lam * jnp.abs(state.de_f - de_true)
        a_obs = jnp.maximum(jnp.maximum(af, noise), jnp.maximum(2 * self.lam, self.lam**2))
        c1 = jnp.minimum(self.sigma0, 2 * self.lD0)
        c2 = a_obs / 4 + self.sigma0 * a_obs**2 / (2 * self.sigma1)
        z_bound = jnp.sqrt(2 * c2 / c1)
        return {"a_obs": a_obs, "z_bound": z_bound, "speed_error_bound": 2.0 / (np.e * self.lam) * z_bound,
                "speed_error": e_true}


# --------------------------------------------------------------------------------------------
# MFO-PID: a fixed-gain PID tuned offline by Moth-Flame Optimization (docs/MODEL.md 4.3)
# --------------------------------------------------------------------------------------------
#: Package file with the MFO-tuned gains (written by ``jaxwind.mfo.tune_mfo``).
MFO_GAINS_FILE = "data/mfo_gains.json"


def load_mfo_gains(path=None) -> dict:
    """The MFO-tuned gains ``{"kp", "ki", "kd", ...}`` from ``path`` or the package's
    ``data/mfo_gains.json`` (see ``jaxwind.mfo.tune_mfo`` for how it was made)."""
    import json
    from importlib import resources

    if path is None:
        text = resources.files("jaxwind").joinpath(MFO_GAINS_FILE).read_text()
        source = f"jaxwind/{MFO_GAINS_FILE}"
    else:
        from pathlib import Path

        text = Path(path).read_text()
        source = str(path)
    data = json.loads(text)
    for k in ("kp", "ki", "kd"):
        if k not in data or not np.isfinite(float(data[k])):
            raise ValueError(f"{source}: missing or non-finite gain {k!r}")
    return data


_MFO_DEFAULT = load_mfo_gains()


class MFOPIDState(NamedTuple):
    integral: object  # integral of the generator-speed error, rad


@pytree_dataclass
class MFOPID:
    """Fixed-gain PID on the generator-speed error, gains by Moth-Flame Optimization (docs/MODEL.md 4.3).

    ``e = wg_meas - wg_rated`` (rad/s), ``de = Ng*dwr_meas`` (rad/s^2, the measured rotor
    acceleration seen on the generator side); ``beta_ref = clip(kp*e + ki*integral(e) + kd*de,
    beta_min, beta_max)`` (deg) with the integral term clamped to the same range (anti-windup, as
    the IBC) and advanced by forward Euler after the output. Defaults: the gains stored in
    ``jaxwind/data/mfo_gains.json`` (objective: the criteria C1-C3 of docs/MODEL.md section 6 on the
    normal scenario relative to the IBC; rerun with ``jaxwind.mfo.tune_mfo`` / ``jaxwind tune-mfo``).
    """

    kp: float = float(_MFO_DEFAULT["kp"])  # deg/(rad/s)
    ki: float = float(_MFO_DEFAULT["ki"])  # deg/(rad/s)/s
    kd: float = float(_MFO_DEFAULT["kd"])  # deg/(rad/s^2)
    name: str = static_field("mfo-pid")

    #: design values that ``jaxwind.tuning`` may tune, with their search ranges [choice]
    tunable = {"kp": (0.5, 50.0), "ki": (0.1, 30.0), "kd": (0.01, 10.0)}
    design_ranges = {"kp": (0.0, 1e3), "ki": (0.0, 1e3), "kd": (0.0, 1e3)}

    measured = ("gen_speed", "rotor_accel")

    def trim(self, params: TurbineParams, wind_speed, torque):
        """The operating point a run starts from at the initial wind (m/s, ``(n,)``): the closed-loop
        trim (``jaxwind.trim.closed_loop_trim``)."""
        from .trim import closed_loop_trim

        return closed_loop_trim(params, wind_speed, torque)

    def validate(self):
        _check("kp", self.kp, 0.0, unit="deg/(rad/s)")
        _check("ki", self.ki, 0.0, lo_open=True, unit="deg/(rad s)")
        _check("kd", self.kd, 0.0, unit="deg/(rad/s^2)")

    def init(self, trim, params):
        return MFOPIDState(integral=jnp.asarray(trim.pitch_deg) / self.ki)

    def step(self, state: MFOPIDState, meas: Measurements, params: TurbineParams, dt):
        p = params.pitch
        e = meas.gen_speed - params.generator.rated_gen_speed
        de = params.drivetrain.gear_ratio * meas.rotor_accel
        out = jnp.clip(self.kp * e + self.ki * state.integral + self.kd * de, p.min_deg, p.max_deg)
        integral = jnp.clip(state.integral + dt * e, p.min_deg / self.ki, p.max_deg / self.ki)
        return MFOPIDState(integral), out, {}


