"""The 4.8 MW benchmark plant (docs/MODEL.md 1.1-1.6) as pure functions on explicit state.

All functions broadcast over a trailing-free batch: every state field is an array of shape
``(n_turbines,)`` (or a scalar for one turbine), which keeps the turbine axis as the SIMD axis.
"""

from __future__ import annotations

import math
import collections
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ._random import counter_normal
from .aerodynamics import AeroLoads, aero_loads
from .parameters import TurbineParams


#: Standard gravity, m/s^2.
GRAVITY = 9.80665


class PlantState(NamedTuple):
    """Continuous plant state (the benchmark's eight states; ``state_type`` adds the NREL 5-MW model's)."""

    rotor_speed: object  # wr, rad/s
    gen_speed: object  # wg, rad/s
    torsion_angle: object  # theta = theta_r - theta_g/Ng, rad
    tower_position: object  # xt, m (fore-aft, from the unloaded position)
    tower_velocity: object  # dxt, m/s
    gen_torque: object  # Tg, N m
    pitch_deg: object  # beta, deg
    pitch_rate_deg: object  # dbeta, deg/s


#: The states every plant has, in the packed order; a blade edge mode appends ``EDGE_FIELDS``
#: (``edge_angle``: e = theta_b - theta_hub, rad, the blades' collective edgewise rotation; ``edge_rate``:
#: de, rad/s), rotational sampling ``SAMPLING_FIELDS`` (``azimuth``: psi, rad in [0, 2*pi), blade 1's,
#: 0 = up).
CORE_FIELDS = PlantState._fields
EDGE_FIELDS = ("edge_angle", "edge_rate")
SAMPLING_FIELDS = ("azimuth",)
_STATE_TYPES = {CORE_FIELDS: PlantState}


def state_fields(params: TurbineParams) -> tuple:
    """The names of the plant's states for ``params`` (static): ``CORE_FIELDS``, then ``EDGE_FIELDS``
    with a blade edge mode and ``SAMPLING_FIELDS`` with rotational sampling."""
    return (CORE_FIELDS + (EDGE_FIELDS if params.blade_edge is not None else ())
            + (SAMPLING_FIELDS if params.rotor_sampling is not None else ()))


def _type_of(fields: tuple):
    if fields not in _STATE_TYPES:
        extra = fields[len(CORE_FIELDS):]
        name = "PlantState_" + "_".join(extra)
        cls = collections.namedtuple(name, fields, module=__name__)
        cls.__doc__ = (f"The plant state with {', '.join(extra)} after the eight of ``PlantState`` (a NamedTuple: "
                       "``jaxwind.plant.state_type``).")
        _STATE_TYPES[fields] = cls
        globals()[name] = cls  # importable by name, so that pickle (Dask, a process pool) finds it
    return _STATE_TYPES[fields]


for _extra in (EDGE_FIELDS, SAMPLING_FIELDS, EDGE_FIELDS + SAMPLING_FIELDS):
    _type_of(CORE_FIELDS + _extra)


def state_type(params: TurbineParams):
    """The NamedTuple class of the plant state for ``params``: ``PlantState`` for the benchmark's eight
    states, a class with the same eight first and the added states after them otherwise (one class
    per layout, so a state has exactly the fields of its plant)."""
    return _type_of(state_fields(params))


def make_state(**fields):
    """A plant state of the NamedTuple class of its fields (``CORE_FIELDS`` and any added ones)."""
    names = CORE_FIELDS + tuple(f for f in EDGE_FIELDS + SAMPLING_FIELDS if f in fields)
    unknown = set(fields) - set(names)
    if unknown:
        raise ValueError(f"unknown plant state(s) {sorted(unknown)}; allowed: {list(CORE_FIELDS + EDGE_FIELDS + SAMPLING_FIELDS)}")
    return _type_of(names)(**fields)


def with_states(state, **fields):
    """``state`` with the fields ``fields`` set or added (its class follows its fields)."""
    return make_state(**{**state._asdict(), **fields})


def pack_state(state):
    """The state as one ``(n_states, ...)`` array, the fields in order. ``unpack_state(x, params)``
    unpacks it."""
    return jnp.stack(state)


def unpack_state(x, params: TurbineParams):
    """The plant state of a packed ``(n_states, ...)`` array (``pack_state``)."""
    return state_type(params)(*x)


def complete_state(state, params: TurbineParams):
    """``state`` (NumPy, per turbine) with the states that ``params`` adds: without them, a blade edge
    mode starts at rest at the deflection that carries the shaft's torque, ``e = Kdt*theta/Ke`` (its
    steady state), and rotational sampling at azimuth 0. States the turbine does not have are an error."""
    have = set(state._fields)
    want = set(state_fields(params))
    extra = sorted(have - want)
    if extra:
        raise ValueError(f"the plant state has {extra}, which this turbine has not (its states: "
                         f"{list(state_fields(params))})")
    add = {}
    if params.blade_edge is not None:
        if "edge_angle" not in have:
            add["edge_angle"] = params.drivetrain.shaft_stiffness * state.torsion_angle / params.blade_edge.stiffness
        if "edge_rate" not in have:
            add["edge_rate"] = state.torsion_angle * 0.0
    if params.rotor_sampling is not None and "azimuth" not in have:
        add["azimuth"] = state.torsion_angle * 0.0
    return with_states(state, **add) if add else state


class PlantInputs(NamedTuple):
    """Inputs held constant over one step."""

    wind_speed: object  # Vw, m/s (free wind at the rotor)
    pitch_cmd_deg: object  # beta_u = rho_eff*beta_ref + bias, deg (eq. (6))
    gen_torque_ref: object  # Tg_ref after the torque limits, N m
    wn2: object  # actuator wn**2, 1/s^2 (eq. (5) blend)
    wnxi: object  # actuator wn*xi, 1/s


class Measurements(NamedTuple):
    """What the controllers see: true value plus sensor noise (docs/MODEL.md 1.6)."""

    rotor_speed: object  # rad/s
    gen_speed: object  # rad/s
    rotor_accel: object  # rad/s^2
    gen_torque: object  # N m
    pitch_deg: object  # deg
    pitch_accel_deg: object  # deg/s^2
    gen_power: object  # W


def blade_speed(state):
    """The blades' rotational speed (rad/s): the rotor's, plus the edgewise rate with an edge mode."""
    edge_rate = getattr(state, "edge_rate", None)
    return state.rotor_speed if edge_rate is None else state.rotor_speed + edge_rate


def loads(state: PlantState, wind_speed, params: TurbineParams) -> AeroLoads:
    """Aerodynamic torque and thrust at the state (docs/MODEL.md 1.1), at the blades' speed, in the
    rotor's effective wind ``wind_speed`` (n,). With rotational sampling that is the mean of the three
    blades' winds (``rotor_sampling.rotor_wind``), which the engine takes once per control step
    (``simulation.closed_loop_step``) and holds over it, as it holds the wind; sector winds ``(S, n)``
    given here are sampled at the state's azimuth."""
    lim = params.limits
    if params.rotor_sampling is not None and jnp.ndim(wind_speed) == 2:
        from .rotor_sampling import rotor_wind

        wind_speed = rotor_wind(wind_speed, state.azimuth, params)
    return aero_loads(params.rotor, params.rotor_radius, params.air_density, wind_speed,
                      state.tower_velocity, blade_speed(state), state.pitch_deg,
                      rel_wind_floor=lim.rel_wind_min * 0.2,
                      rotor_speed_floor=lim.rotor_speed_min, cp_scale=params.cp_scale)


def rotor_accel(state: PlantState, aero_torque, params: TurbineParams):
    """dwr from (A-3): ``Jr*dwr = Ta - Kdt*theta - (Br + Bdt)*wr + Bdt*wg/Ng``; with a blade edge mode
    the hub's, ``(Jr - J_b)*dwr = Ke*e + Be*de - Kdt*theta - (Br + Bdt)*wr + Bdt*wg/Ng``: the
    aerodynamic torque reaches the hub through the blades' edgewise spring (``edge_accel``)."""
    d, e = params.drivetrain, params.blade_edge
    if e is None:  # (the expression's order kept: the benchmark's figures stay bit-for-bit)
        return (aero_torque - d.shaft_stiffness * state.torsion_angle
                - (d.rotor_friction + d.shaft_damping) * state.rotor_speed
                + d.shaft_damping * state.gen_speed / d.gear_ratio) / d.rotor_inertia
    return (edge_torque(state, params) - d.shaft_stiffness * state.torsion_angle
            - (d.rotor_friction + d.shaft_damping) * state.rotor_speed
            + d.shaft_damping * state.gen_speed / d.gear_ratio) / (d.rotor_inertia - e.modal_inertia)


def edge_torque(state: PlantState, params: TurbineParams):
    """The torque of the blades' edgewise spring and damper on the hub, ``Ke*e + Be*de`` (N m)."""
    e = params.blade_edge
    return e.stiffness * state.edge_angle + e.damping * state.edge_rate


def edge_accel(state: PlantState, aero_torque, d_rotor_speed, params: TurbineParams):
    """dde from the blades' equation ``J_b*(dwr + dde) = Ta - Ke*e - Be*de`` (rad/s^2)."""
    return (aero_torque - edge_torque(state, params)) / params.blade_edge.modal_inertia - d_rotor_speed


def pitch_accel(state: PlantState, pitch_cmd_deg, wn2, wnxi):
    """Unconstrained actuator acceleration: ``ddbeta = -wn2*(beta - beta_u) - 2*wnxi*dbeta``."""
    return -wn2 * (state.pitch_deg - pitch_cmd_deg) - 2.0 * wnxi * state.pitch_rate_deg


def pitch_motion(state: PlantState, pitch_cmd_deg, wn2, wnxi, params: TurbineParams):
    """The actuator's true rate and acceleration ``(dbeta, ddbeta)`` (deg/s, deg/s^2) with the
    position and rate limits acting on the state (docs/MODEL.md 1.5): no motion into a bound, and no
    acceleration past the rate limit. At the rate limit the acceleration is 0, not the
    unconstrained expression of ``pitch_accel`` (docs/MODEL.md 4.2, first finding)."""
    p = params.pitch
    rate = jnp.clip(state.pitch_rate_deg, -p.rate_max_deg, p.rate_max_deg)
    at_max = state.pitch_deg >= p.max_deg
    at_min = state.pitch_deg <= p.min_deg
    d_beta = jnp.where((at_max & (rate > 0)) | (at_min & (rate < 0)), 0.0, rate)
    dd_beta = pitch_accel(state, pitch_cmd_deg, wn2, wnxi)
    dd_beta = jnp.where(((state.pitch_rate_deg >= p.rate_max_deg) & (dd_beta > 0))
                        | ((state.pitch_rate_deg <= -p.rate_max_deg) & (dd_beta < 0))
                        | (at_max & (dd_beta > 0) & (rate >= 0))
                        | (at_min & (dd_beta < 0) & (rate <= 0)), 0.0, dd_beta)
    return d_beta, dd_beta


def derivatives(state: PlantState, inputs: PlantInputs, params: TurbineParams,
                aero: AeroLoads | None = None) -> PlantState:
    """Right-hand side of the plant ODE.

    Tower (A-1):      Mt*ddxt = Ft - Bt*dxt - Kt*xt
    Drivetrain (A-3): Jr*dwr = Ta - Kdt*theta - (Br+Bdt)*wr + Bdt*wg/Ng
                      (with a blade edge mode: ``rotor_accel`` and ``edge_accel``)
                      Jg*dwg = eta_dt*Kdt*theta/Ng + eta_dt*Bdt*wr/Ng - (Bg + eta_dt*Bdt/Ng**2)*wg - Tg
                      dtheta = wr - wg/Ng
    Converter (A-4):  dTg = ag*(Tg_ref - Tg), |dTg| <= rate limit, no motion past the torque limits
    Actuator (5)-(7): ddbeta = -wn2*(beta - beta_u) - 2*wnxi*dbeta, with the position and rate
                      limits acting on the state (no motion into a bound).
    """
    if aero is None:
        aero = loads(state, inputs.wind_speed, params)
    d, g, tw = params.drivetrain, params.generator, params.tower
    ng, eta = d.gear_ratio, d.efficiency
    d_wr = rotor_accel(state, aero.torque, params)
    d_wg = (eta * d.shaft_stiffness * state.torsion_angle / ng
            + eta * d.shaft_damping * state.rotor_speed / ng
            - (d.gen_friction + eta * d.shaft_damping / ng**2) * state.gen_speed
            - state.gen_torque) / d.gen_inertia
    d_theta = state.rotor_speed - state.gen_speed / ng
    d_xt = state.tower_velocity
    d_vt = (aero.thrust - tw.damping * state.tower_velocity - tw.stiffness * state.tower_position) / tw.mass

    tg_max = params.gen_torque_max
    d_tg = jnp.clip(g.bandwidth * (inputs.gen_torque_ref - state.gen_torque),
                    -g.torque_rate_max, g.torque_rate_max)
    d_tg = jnp.where(((state.gen_torque >= tg_max) & (d_tg > 0))
                     | ((state.gen_torque <= g.torque_min) & (d_tg < 0)), 0.0, d_tg)

    d_beta, dd_beta = pitch_motion(state, inputs.pitch_cmd_deg, inputs.wn2, inputs.wnxi, params)
    out = [d_wr, d_wg, d_theta, d_xt, d_vt, d_tg, d_beta, dd_beta]
    if params.blade_edge is not None:
        out += [state.edge_rate, edge_accel(state, aero.torque, d_wr, params)]
    if params.rotor_sampling is not None:
        out += [state.rotor_speed]
    return state_type(params)(*out)


def enforce_limits(state: PlantState, params: TurbineParams) -> PlantState:
    """Project the state onto the actuator and converter limits (docs/MODEL.md 1.4, 1.5).

    Pitch and pitch rate are clamped, and the rate is zeroed where it points into a bound.
    """
    p, g = params.pitch, params.generator
    beta = jnp.clip(state.pitch_deg, p.min_deg, p.max_deg)
    rate = jnp.clip(state.pitch_rate_deg, -p.rate_max_deg, p.rate_max_deg)
    rate = jnp.where(((beta >= p.max_deg) & (rate > 0)) | ((beta <= p.min_deg) & (rate < 0)), 0.0, rate)
    tg = jnp.clip(state.gen_torque, g.torque_min, params.gen_torque_max)
    state = state._replace(pitch_deg=beta, pitch_rate_deg=rate, gen_torque=tg)
    if hasattr(state, "azimuth"):
        state = state._replace(azimuth=jnp.mod(state.azimuth, 2 * math.pi))
    return state


def rk4_step_packed(x, inputs: PlantInputs, params: TurbineParams, dt, aero0: AeroLoads | None = None):
    """RK4 step on the state packed as one ``(n_states, ...)`` array (``pack_state``).

    Packing lets XLA fuse each stage into a few large kernels instead of one per field.
    """

    def f(xs, aero=None):
        return pack_state(derivatives(unpack_state(xs, params), inputs, params, aero))

    k1 = f(x, aero0)
    k2 = f(x + (0.5 * dt) * k1)
    k3 = f(x + (0.5 * dt) * k2)
    k4 = f(x + dt * k3)
    new = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return pack_state(enforce_limits(unpack_state(new, params), params))


def rk4_step(state: PlantState, inputs: PlantInputs, params: TurbineParams, dt,
             aero0: AeroLoads | None = None) -> PlantState:
    """One classical RK4 step of length ``dt`` with held inputs, then the state limits.

    ``aero0``, the loads at ``state``, may be passed in to reuse the measurement's evaluation.
    """
    return unpack_state(rk4_step_packed(pack_state(state), inputs, params, dt, aero0), params)


def gen_power(state: PlantState, params: TurbineParams):
    """Electrical power ``Pg = eta_g*wg*Tg`` (W) [benchmark]."""
    return params.generator.efficiency * state.gen_speed * state.gen_torque


class PlantOutputs(NamedTuple):
    """Quantities computed from the plant state (docs/MODEL.md 1.2-1.4, 6): what the engine records
    and what the criteria read, from this one place."""

    gen_power: object  # Pg = eta_g*wg*Tg, W
    torsion_rate: object  # dtheta = wr - wg/Ng, rad/s
    shaft_torque: object  # low-speed shaft torque Kdt*theta + Bdt*dtheta, N m
    tower_base_moment: object  # fore-aft tower-base bending moment H*(Kt*xt + Bt*dxt) + m_top*g*(xt + x_cm), N m


def plant_outputs(state: PlantState, params: TurbineParams) -> PlantOutputs:
    """The ``PlantOutputs`` of ``state``: power (W), shaft torsion rate (rad/s), low-speed shaft torque
    from the shaft's spring and damper (N m, (A-3)) and the tower-base moment from the tower's spring
    and damper force at hub height (N m, (A-1)) plus the rotor-nacelle's weight at its centre of mass,
    displaced with the tower top (``tower.top_mass`` and ``tower.top_cm_downwind``; ``None`` for the
    benchmark: its moment is the spring and damper's alone)."""
    d, tw = params.drivetrain, params.tower
    torsion_rate = state.rotor_speed - state.gen_speed / d.gear_ratio
    base = tw.hub_height * (tw.stiffness * state.tower_position + tw.damping * state.tower_velocity)
    return PlantOutputs(
        gen_power=gen_power(state, params),
        torsion_rate=torsion_rate,
        shaft_torque=d.shaft_stiffness * state.torsion_angle + d.shaft_damping * torsion_rate,
        tower_base_moment=base if tw.top_mass is None
        else base + tw.top_mass * GRAVITY * (state.tower_position + tw.top_cm_downwind),
    )


def sensor_noise(seeds, step, channel: int, dtype):
    """Standard-normal draws for one sensor channel at one step, one per turbine.

    Counter ``8*step + channel`` of the counter-based generator of ``jaxwind._random`` with the
    turbine's noise seeds (shape ``(2, n)``): a draw depends only on (turbine key, step, channel),
    so it is the same in any batch, block or chunk, and channels nobody reads are not computed.
    """
    return counter_normal(seeds, step.astype(jnp.uint32) * jnp.uint32(8) + jnp.uint32(channel), dtype)


def measure(state: PlantState, d_rotor_speed, d_pitch_rate, params: TurbineParams, noise=None) -> Measurements:
    """Sensor outputs: true value plus ``std * noise[field]`` for each field in the dict ``noise``
    of standard-normal draws (a field without an entry is noise-free)."""
    true = Measurements(state.rotor_speed, state.gen_speed, d_rotor_speed, state.gen_torque,
                        state.pitch_deg, d_pitch_rate, gen_power(state, params))
    if not noise:
        return true
    s = params.sensors
    std = {"rotor_speed": s.rotor_speed, "gen_speed": s.gen_speed, "rotor_accel": s.rotor_accel,
           "gen_torque": s.gen_torque, "pitch_deg": s.pitch_deg, "pitch_accel_deg": s.pitch_accel_deg,
           "gen_power": s.gen_power}
    return true._replace(**{k: getattr(true, k) + std[k] * z for k, z in noise.items()})
