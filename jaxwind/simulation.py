"""The batched simulation engine (docs/MODEL.md section 5).

One control step (``control_dt``, 0.01 s by default) does, for every turbine at once, in named
stages: wind sample -> sensors (true value + noise) -> pitch controller and generator torque
controller (docs/MODEL.md 4.0-4.3) -> fault application (eq. (6)) -> ``control_dt/dt`` RK4 sub-steps
with held inputs -> state limits -> validity check and freezing -> criteria. The first stages up
to the plant step are ``closed_loop_step``, which ``jaxwind.modes`` linearises. A nested
``lax.scan`` (blocks of steps inside a scan over blocks) runs the horizon; the criteria are
running sums in the carry, and channels are recorded once per block only when asked, so memory
grows with the number of turbines and not with the horizon. Inside a step the plant state is packed
as one ``(8, n)`` array (the ``PlantState`` field order) so that each RK4 stage fuses into few kernels.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Dict, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import metrics as mt
from ._random import seeds_from_keys
from .faults import FaultSpec, actuator_coefficients, no_faults, validate_faults
from .parameters import TurbineParams, default_params, validate_params
from .plant import (Measurements, PlantInputs, PlantState, gen_power, loads, measure, pitch_motion,
                    rk4_step_packed, rotor_accel, sensor_noise)
from .torque import TorqueController
from .trim import Trim, cut_in_wind_speed, operating_point, rated_wind_speed, trim_fixed_pitch
from .wind import ConstantWind, TimeSeriesWind

#: Recorded channels (SI units, pitch in degrees), in the order of the trajectory CSV.
CHANNELS = ("wind_speed", "rotor_speed", "gen_speed", "pitch_deg", "pitch_ref_deg", "gen_torque",
            "gen_power", "torsion_rate", "tower_velocity", "tower_position", "pitch_rate_deg",
            "gen_torque_ref", "aero_torque", "tsr", "gen_speed_meas", "pitch_cmd_deg", "shaft_torque",
            "tower_base_moment", "full_load")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static configuration of a run (hashable; changing it recompiles).

    duration_s: horizon (s), a whole number of control steps.
    dt: RK4 step (s); ``control_dt`` must be a whole multiple of it.
    control_dt: controller sample period (s) [benchmark 0.01].
    record_every_s: interval of the recorded channels (s), ``None`` for criteria only.
    eval_start_s: start of the evaluation window of the criteria (s).
    ultimate_start_s: start of the window of the empirical ultimate bounds (s); ``None`` means the
        last quarter of the evaluation window.
    noise: sensor noise on or off.
    dtype: ``"float32"`` or ``"float64"`` (float64 needs ``jax_enable_x64``).
    block_steps: steps per inner scan when not recording.
    channels: names of the recorded channels (``None``: all of ``CHANNELS`` and the controller's aux).
    checkpoint: recompute each block in the backward pass (``jax.checkpoint``) instead of storing
        every step, for gradients through long horizons.
    """

    duration_s: float = 600.0
    dt: float = 0.01
    control_dt: float = 0.01
    record_every_s: Optional[float] = None
    eval_start_s: float = 0.0
    ultimate_start_s: Optional[float] = None
    noise: bool = True
    dtype: str = "float32"
    block_steps: int = 100
    channels: Optional[tuple] = None
    checkpoint: bool = False

    def __post_init__(self):
        def whole(x, unit, what):
            r = x / unit
            if abs(r - round(r)) > 1e-6 * max(1.0, abs(r)) or round(r) < 1:
                raise ValueError(f"{what} must be a positive whole multiple of {unit:g} s, got {x:g} s")
            return int(round(r))

        for name in ("duration_s", "dt", "control_dt"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite number > 0 s, got {v!r}")
        if self.dt > 0.1:
            raise ValueError(f"dt must be <= 0.1 s (the drivetrain torsion mode is ~28.5 rad/s), got {self.dt}")
        whole(self.control_dt, self.dt, "control_dt")
        whole(self.duration_s, self.control_dt, "duration_s")
        if self.record_every_s is not None:
            whole(self.record_every_s, self.control_dt, "record_every_s")
        if not (0 <= self.eval_start_s < self.duration_s):
            raise ValueError(f"eval_start_s must lie in [0, duration_s = {self.duration_s:g}) s, got {self.eval_start_s}")
        if self.ultimate_start_s is not None and not (0 <= self.ultimate_start_s < self.duration_s):
            raise ValueError(f"ultimate_start_s must lie in [0, {self.duration_s:g}) s, got {self.ultimate_start_s}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        if self.channels is not None:
            if isinstance(self.channels, str) or not all(isinstance(c, str) for c in self.channels):
                raise ValueError(f"channels must be a tuple of channel names, got {self.channels!r}")
            object.__setattr__(self, "channels", tuple(self.channels))
        if not isinstance(self.block_steps, int) or self.block_steps < 1:
            raise ValueError(f"block_steps must be a positive integer, got {self.block_steps!r}")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.control_dt))

    @property
    def substeps(self) -> int:
        return int(round(self.control_dt / self.dt))

    @property
    def steps_per_block(self) -> int:
        if self.record_every_s is not None:
            return int(round(self.record_every_s / self.control_dt))
        return min(self.block_steps, self.n_steps)

    @property
    def ultimate_start(self) -> float:
        if self.ultimate_start_s is not None:
            return self.ultimate_start_s
        return self.eval_start_s + 0.75 * (self.duration_s - self.eval_start_s)


class SimResult(NamedTuple):
    """Per-turbine criteria (``metrics``, arrays of shape ``(n,)``), and, when recording,
    ``channels`` of shape ``(n, n_records)`` at times ``time_s``."""

    metrics: Dict[str, np.ndarray]
    channels: Optional[Dict[str, np.ndarray]]
    time_s: Optional[np.ndarray]
    final_state: PlantState
    trim: Trim
    config: SimConfig
    controller: object = None  # the pitch controller as run (values that depend on the turbine filled in)
    torque: object = None  # the generator torque controller as run (``kopt`` filled in)

    def trajectory(self, turbine: int = 0):
        """The recorded channels of one turbine as a pandas DataFrame (``time_s`` first)."""
        import pandas as pd

        if self.channels is None:
            raise ValueError("nothing was recorded: run with SimConfig(record_every_s=...)")
        data = {"time_s": self.time_s}
        order = [k for k in CHANNELS if k in self.channels] + sorted(set(self.channels) - set(CHANNELS))
        data.update({k: self.channels[k][turbine] for k in order})
        return pd.DataFrame(data)

    def metrics_frame(self):
        """All per-turbine figures as a pandas DataFrame, one row per turbine."""
        import pandas as pd

        return pd.DataFrame({k: np.asarray(v) for k, v in self.metrics.items()})


# --------------------------------------------------------------------------------------------
# Set-up helpers
# --------------------------------------------------------------------------------------------
def _leading(x):
    s = np.shape(x)
    return s[0] if len(s) >= 1 else None


def _batch_size(n_turbines, components, params, wind, faults) -> int:
    """The batch size that every per-turbine input agrees on (``components``: name -> pytree)."""
    sizes = {}
    if wind.n_turbines is not None:
        sizes["wind"] = wind.n_turbines
    b = _leading(faults.bias_deg)
    if b is not None:
        sizes["faults"] = b
    for path, leaf in jax.tree_util.tree_flatten_with_path(params._replace(rotor=None))[0]:
        if _leading(leaf) is not None:
            sizes[f"params{jax.tree_util.keystr(path)}"] = _leading(leaf)
    for name, component in components.items():
        for path, leaf in jax.tree_util.tree_flatten_with_path(component)[0]:
            if _leading(leaf) is not None:
                sizes[f"{name}{jax.tree_util.keystr(path)}"] = _leading(leaf)
    distinct = set(sizes.values()) | ({n_turbines} if n_turbines is not None else set())
    if len(distinct) > 1:
        raise ValueError(f"inconsistent batch sizes: {sizes}" + (f", n_turbines={n_turbines}" if n_turbines else ""))
    n = distinct.pop() if distinct else 1
    if n < 1:
        raise ValueError(f"the batch must hold at least one turbine, got {n}")
    return int(n)


def _broadcast_faults(f: FaultSpec, n: int) -> FaultSpec:
    k = f.n_events
    out = {}
    for name in FaultSpec._fields:
        v = np.asarray(getattr(f, name))
        shape = (n, k) if name.startswith("dc_") else (n,)
        try:
            out[name] = np.broadcast_to(v, shape)
        except ValueError:
            raise ValueError(f"faults.{name} has shape {v.shape}, expected {shape} or broadcastable") from None
    return FaultSpec(**out)


def _cast(tree, dtype):
    def one(x):
        a = jnp.asarray(x)
        if jnp.issubdtype(a.dtype, jnp.floating):
            return a.astype(dtype)
        if jnp.issubdtype(a.dtype, jnp.integer):
            return a.astype(jnp.int32)
        return a

    return jax.tree_util.tree_map(one, tree)


def _make_key(key):
    if isinstance(key, (int, np.integer)):
        return jax.random.key(int(key))
    if jnp.issubdtype(jnp.asarray(key).dtype, jax.dtypes.prng_key):
        return key
    return jax.random.wrap_key_data(jnp.asarray(key, dtype=jnp.uint32))


def turbine_keys(key, turbine_ids):
    """Per-turbine keys ``fold_in(key, id)``: the wind key ``fold_in(., 0)``, noise ``fold_in(., 1)``."""
    key = _make_key(key)
    tk = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.asarray(turbine_ids, jnp.uint32))
    wind_k = jax.vmap(lambda k: jax.random.fold_in(k, 0))(tk)
    noise_k = jax.vmap(lambda k: jax.random.fold_in(k, 1))(tk)
    return wind_k, noise_k


def _initial_trim(controller, torque, params, wind0, initial_state, n, wind=None) -> Trim:
    if initial_state is not None:
        st = PlantState(*[np.broadcast_to(np.asarray(v, float), (n,)).copy() for v in initial_state])
        if not all(np.all(np.isfinite(v)) for v in st):
            raise ValueError("initial_state must be finite")
        lo, hi = np.asarray(params.pitch.min_deg, float), np.asarray(params.pitch.max_deg, float)
        if np.any(st.pitch_deg < lo) or np.any(st.pitch_deg > hi):
            raise ValueError(f"initial_state.pitch_deg must lie within [pitch.min_deg, pitch.max_deg] = "
                             f"[{lo}, {hi}] deg, got {st.pitch_deg}")
        if np.any(st.rotor_speed <= 0):
            raise ValueError(f"initial_state.rotor_speed must be > 0 rad/s, got {st.rotor_speed}")
        full = torque.steady_full_load(st.gen_speed, params) if hasattr(torque, "steady_full_load") else None
        return Trim(st, wind0, st.pitch_deg, np.zeros(n), st.gen_torque, full)
    if controller.trim_mode == "fixed-pitch":
        # a command beyond the actuator's range drives it to its bound: the trim is at the bound
        return trim_fixed_pitch(params, wind0, np.asarray(controller.pitch_deg, float), torque)
    turbulent = not isinstance(wind, (ConstantWind, TimeSeriesWind))
    regions = bool(getattr(torque, "regions", False))
    try:
        v_rated = rated_wind_speed(params)
    except ValueError:  # per-turbine parameters: no shared rated wind; each trim checks itself
        v_rated = None
    if v_rated is not None and np.any(wind0 < v_rated):
        # [choice] a turbulent wind may start below the lowest wind with an operating point although
        # its mean is above it: such a turbine starts at the trim of that wind (the cut-in with the
        # torque controller's regions, else rated) and the controllers take it from there. A
        # deterministic wind there stays an error, with the reason.
        v_low = cut_in_wind_speed(params, torque) if regions else v_rated
        if turbulent:
            wind0 = np.maximum(wind0, v_low + 0.01)
    return operating_point(params, wind0, torque)


class Prepared(NamedTuple):
    """Everything a run needs but the pitch controller's values: validated, broadcast, cast, trimmed."""

    config: SimConfig
    n: int
    dtype: object
    params_input: TurbineParams  # as given (for the controllers' init and the criteria)
    params: TurbineParams  # cast to dtype
    wind: object  # cast to dtype
    faults: FaultSpec  # broadcast and cast
    trim: Trim
    wind_state: object
    noise_keys: object
    torque: object  # the generator torque controller, bound to the turbine and validated


def check_component(component, what: str) -> None:
    """A controller or wind must be a pytree whose leaves are numbers or arrays (it travels into the
    compiled program as an argument); raise ``TypeError`` saying how otherwise."""
    for leaf in jax.tree_util.tree_leaves(component):
        try:
            ok = np.asarray(leaf).dtype.kind in "biuf"
        except Exception:
            ok = hasattr(leaf, "dtype")  # a tracer inside grad or jit
        if not ok:
            raise TypeError(
                f"the {what} {type(component).__name__} must be a pytree whose leaves are numbers or arrays, "
                f"got a leaf of type {type(leaf).__name__}: declare it with @jaxwind.pytree_dataclass (numeric "
                "fields are leaves, options jaxwind.static_field) or register it with jax.tree_util")


def bind(component, params: TurbineParams):
    """``component.bind(params)`` where the component has values that depend on the turbine (the
    torque controller's ``kopt``, the IBC's gain schedule); the component itself otherwise."""
    return component.bind(params) if hasattr(component, "bind") else component


def prepare(controller, wind=None, *, torque=None, params=None, faults=None, config=None, key=0,
            initial_state=None, n_turbines=None, turbine_ids=None) -> Prepared:
    """Validate and set up a run (see ``simulate``); the trim uses ``controller.trim_mode`` and the
    torque controller's steady law."""
    config = SimConfig() if config is None else config
    params = default_params() if params is None else params
    wind = ConstantWind() if wind is None else wind
    faults = no_faults() if faults is None else faults
    torque = TorqueController() if torque is None else torque
    if not isinstance(config, SimConfig):
        raise TypeError(f"config must be a SimConfig, got {type(config).__name__}")
    validate_params(params)
    validate_faults(faults)
    check_component(controller, "pitch controller")
    check_component(torque, "torque controller")
    wind.validate(config.duration_s)
    controller.validate()
    torque.validate()
    torque = bind(torque, params)
    controller = bind(controller, params)
    if config.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("dtype 'float64' needs 64-bit JAX: set JAX_ENABLE_X64=1 or call "
                         "jax.config.update('jax_enable_x64', True) before simulating")
    n = _batch_size(n_turbines, {"controller": controller, "torque": torque}, params, wind, faults)
    faults = _broadcast_faults(faults, n)
    ids = np.arange(n) if turbine_ids is None else np.asarray(turbine_ids)
    if ids.shape != (n,):
        raise ValueError(f"turbine_ids must have shape ({n},), got {ids.shape}")
    dtype = jnp.dtype(config.dtype)
    wind_keys, noise_keys = turbine_keys(key, ids)
    wind_c = _cast(wind, dtype)
    wind_state = wind_c.init(wind_keys, n, config.n_steps, config.control_dt, dtype)
    _, v0 = wind_c.sample(wind_state, jnp.int32(0), config.control_dt)
    v0 = np.broadcast_to(np.asarray(v0, np.float64), (n,))
    trim = _initial_trim(controller, torque, params, v0, initial_state, n, wind)
    return Prepared(config, n, dtype, params, _cast(params, dtype), wind_c, _cast(faults, dtype), trim,
                    wind_state, noise_keys, torque)


def _initial_states(controller, prep: Prepared):
    """Initial (plant, pitch controller, torque controller) states at the trim, cast."""
    ctrl_state = controller.init(prep.trim, prep.params_input)
    torque_state = prep.torque.init(prep.trim, prep.params_input)
    return _cast((prep.trim.state, ctrl_state, torque_state), prep.dtype)


def traced_criteria(controller, prep: Prepared):
    """C1, C2, C3, the over-speed and the minimum speed (fractions of rated), the controller's
    ``<aux>_final`` values and the flags as JAX arrays of shape ``(n,)``, differentiable with respect to
    the controller's leaves (use inside ``jax.grad``/``jax.jit``; ``SimConfig(checkpoint=True)``
    keeps the memory of the backward pass bounded)."""
    controller = bind(controller, prep.params_input)
    plant0, ctrl_state, torque_state = _initial_states(controller, prep)
    controller, torque = _cast((controller, prep.torque), prep.dtype)
    acc, flags, _, _, _ = _run_impl(prep.config, controller, torque, prep.params, prep.wind, prep.faults,
                                    plant0, ctrl_state, torque_state, prep.wind_state, prep.noise_keys)
    total = acc.total
    nstep = jnp.maximum(total["n"], 1.0)
    g = prep.params.generator
    return {
        "C1": total["abs_power_error"] / nstep / g.rated_power,
        "C2": jnp.sqrt(total["torsion_rate_sq"] / nstep + 1e-30),
        "C3": acc.maxima["abs_power_error"],
        "max_overspeed": acc.maxima["gen_speed"] / g.rated_gen_speed - 1.0,
        "min_speed_ratio": -acc.maxima["neg_gen_speed"] / g.rated_gen_speed,
        **{f"{k}_final": v for k, v in acc.aux_last.items()},
        "flag_code": flags,
    }


# --------------------------------------------------------------------------------------------
# The engine
# --------------------------------------------------------------------------------------------
def simulate(controller, wind=None, *, torque=None, params: Optional[TurbineParams] = None,
             faults: Optional[FaultSpec] = None, config: Optional[SimConfig] = None, key=0,
             initial_state: Optional[PlantState] = None, n_turbines: Optional[int] = None,
             turbine_ids=None, devices=None) -> SimResult:
    """Simulate a batch of turbines.

    ``controller`` is the pitch controller; ``torque`` the generator torque controller
    (``TorqueController()`` by default: 1 Hz speed filter, region 1 ``Kopt*w**2`` below rated and
    constant power above; ``TorqueController.as_published()`` for the paper's raw-speed
    constant-power law). The batch size follows from the inputs (any per-turbine leaf of shape
    ``(n,)`` in the controllers, the parameters, the wind or the faults) or from ``n_turbines``.
    ``key`` (an int seed or a PRNG key) and ``turbine_ids`` (default ``arange(n)``) give each
    turbine its own wind and noise keys, so a turbine's randomness does not depend on the batch it
    runs in. Without ``initial_state`` the run starts at the trim of its initial wind
    (``operating_point``: full load from the rated wind up, partial load down to the cut-in).

    ``devices``: the turbine axis is sharded over these devices (a mesh over turbines; results are
    the same as on one device). ``None`` uses all local devices when they divide the batch, else
    one; an int takes that many local devices. Several GPUs are found as they are; a CPU shows its
    cores as devices only if asked before JAX starts (``jaxwind.use_cpu_devices``).
    """
    prep = prepare(controller, wind, torque=torque, params=params, faults=faults, config=config, key=key,
                   initial_state=initial_state, n_turbines=n_turbines, turbine_ids=turbine_ids)
    config, params, n = prep.config, prep.params_input, prep.n
    controller = bind(controller, params)
    plant0, ctrl_state, torque_state = _initial_states(controller, prep)
    args = (*_cast((controller, prep.torque), prep.dtype), prep.params, prep.wind, prep.faults,
            plant0, ctrl_state, torque_state)
    wind_state, noise_keys = prep.wind_state, prep.noise_keys
    devs = _pick_devices(devices, n)
    if len(devs) > 1:
        args, wind_state, noise_keys = _shard((args, wind_state, noise_keys), n, devs)
    acc, flags, flag_t, final, records = _run(config, *args, wind_state, noise_keys)

    p = params
    out = mt.finalize(acc, p.generator.rated_power, p.generator.rated_gen_speed, config.control_dt)
    flags = np.asarray(flags)
    out["flag_code"] = flags
    out["flagged"] = flags > 0
    out["flag_time_s"] = np.where(flags > 0, np.asarray(flag_t, np.float64), np.nan)
    if hasattr(controller, "derived_metrics"):
        out.update(controller.derived_metrics(out, config))
    out = mt.blank_flagged(out)
    channels = time_s = None
    if records is not None:
        nb_valid = int(math.ceil(config.n_steps / config.steps_per_block))
        channels = {k: np.asarray(v, np.float64).T[:, :nb_valid] for k, v in records.items()}
        time_s = np.arange(nb_valid) * config.steps_per_block * config.control_dt
    final_np = PlantState(*[np.asarray(v, np.float64) for v in final])
    return SimResult(out, channels, time_s, final_np, prep.trim, config, controller, prep.torque)


def _pick_devices(devices, n):
    local = jax.local_devices()
    if devices is None:
        return local if (len(local) > 1 and n % len(local) == 0) else local[:1]
    if isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices must lie in [1, {len(local)}] (local devices), got {devices}")
        devs = local[:devices]
    else:
        devs = list(devices)
    if n % len(devs):
        raise ValueError(f"the batch of {n} turbines does not divide over {len(devs)} devices")
    return devs


def _shard(tree, n, devs):
    """Place every per-turbine array with its turbine axis split over ``devs``; the rest replicated."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devs), ("turbines",))

    def put(x):
        if not hasattr(x, "shape"):
            return x
        if x.ndim >= 1 and x.shape[0] == n:
            spec = PartitionSpec("turbines")
        else:
            spec = PartitionSpec()
        return jax.device_put(x, NamedSharding(mesh, spec))

    return jax.tree_util.tree_map(put, tree)


def use_cpu_devices(count: int) -> None:
    """Expose ``count`` CPU devices (e.g. one per core) so that ``simulate`` shards over them.

    Must be called before JAX runs anything (it sets ``jax_num_cpu_devices``); the environment
    variable ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` does the same from outside.
    """
    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError as exc:
        raise RuntimeError("use_cpu_devices must be called before JAX starts its backends "
                           f"(call it right after import): {exc}") from None


def _validity(x_new, aero, params: TurbineParams):
    """0 when the turbine (packed state ``(8, n)`` after the step) is inside the model's valid range,
    else a code of ``FLAG_REASONS``. (The finiteness test is a reduction over the state axis, which
    XLA computes once instead of inside every select that freezes a flagged turbine.)"""
    lim = params.limits
    finite = jnp.all(jnp.isfinite(x_new), axis=0)
    wr = x_new[0]
    over = wr > lim.rotor_speed_max_factor * params.rated_rotor_speed
    stalled = wr <= lim.rotor_speed_min
    return jnp.where(~finite, 1, jnp.where(over, 2, jnp.where(stalled, 5, jnp.where(
        aero.rel_wind < lim.rel_wind_min, 3, jnp.where(aero.tsr > lim.tsr_max, 4, 0))))).astype(jnp.int32)


def _where_tree(mask, a, b):
    """``where(mask, a, b)`` leaf by leaf, the per-turbine mask broadcast over trailing axes."""
    def one(x, y):
        m = mask.reshape(mask.shape + (1,) * (jnp.ndim(x) - 1)) if jnp.ndim(x) > 1 else mask
        return jnp.where(m, x, y)

    return jax.tree_util.tree_map(one, a, b)


# --------------------------------------------------------------------------------------------
# One control step of the closed loop (shared by the engine and the linearisation of modes.py)
# --------------------------------------------------------------------------------------------
class PitchDrive(NamedTuple):
    """The actuator's command and coefficients held over the last step: what the measured pitch
    acceleration needs at the start of the next one (carried only for controllers that read it)."""

    pitch_cmd_deg: object  # deg
    wn2: object  # 1/s^2
    wnxi: object  # 1/s


class StepSignals(NamedTuple):
    """The signals of one control step, at its start."""

    aero: object  # AeroLoads at the state
    meas: Measurements
    pitch_ref_deg: object  # the pitch controller's output, deg
    pitch_cmd_deg: object  # what reaches the actuator, eq. (6), deg
    gen_torque_ref: object  # the torque controller's output after the limits, N m
    full_load: object  # bool, the torque controller's region after this step
    aux: dict  # the pitch controller's aux signals


def reads_pitch_accel(controller) -> bool:
    return "pitch_accel_deg" in getattr(controller, "measured", Measurements._fields)


def closed_loop_step(controller, torque, params, x, cstate, tstate, drive, wind_speed, act, noise,
                     control_dt, dt, n_sub):
    """One control step for a batch (docs/MODEL.md 5): sensors, pitch and torque control, fault
    application (eq. (6): ``beta_u = rho_eff*beta_ref + bias``), then ``n_sub`` RK4 steps of ``dt``
    with the inputs held. ``x`` is the packed plant state ``(8, n)``, ``drive`` the ``PitchDrive`` of
    the last step (or ``()`` when the controller reads no pitch acceleration), ``act`` the actuator
    coefficients now (``faults.actuator_coefficients``), ``noise`` a dict of standard-normal draws per
    measured channel (or ``None``). Returns ``(x_new, cstate_new, tstate_new, drive_new, StepSignals)``;
    ``x_new`` is not yet checked for validity."""
    p = params
    plant = PlantState(*x)
    n = x.shape[-1]
    aero = loads(plant, wind_speed, p)
    d_wr = rotor_accel(plant, aero.torque, p)
    if drive:
        # the true pitch acceleration, with the limits acting (docs/MODEL.md 4.2, first finding)
        _, dd_beta = pitch_motion(plant, drive.pitch_cmd_deg, drive.wn2, drive.wnxi, p)
    else:
        dd_beta = jnp.zeros_like(d_wr)
    meas = measure(plant, d_wr, dd_beta, p, noise)
    cstate_new, pitch_ref, aux = controller.step(cstate, meas, p, control_dt)
    tstate_new, tg_ref, full_load = torque.step(tstate, meas, p, control_dt)
    pitch_ref = jnp.broadcast_to(pitch_ref, (n,))
    tg_ref = jnp.broadcast_to(tg_ref, (n,))
    cmd = act.effectiveness * pitch_ref + act.bias_deg
    wn2 = jnp.broadcast_to(act.wn2, (n,))
    wnxi = jnp.broadcast_to(act.wnxi, (n,))
    inputs = PlantInputs(wind_speed, cmd, tg_ref, wn2, wnxi)
    x_new = rk4_step_packed(x, inputs, p, dt, aero)
    if n_sub > 1:
        x_new = jax.lax.fori_loop(1, n_sub, lambda _, s: rk4_step_packed(s, inputs, p, dt), x_new)
    drive_new = PitchDrive(cmd, wn2, wnxi) if drive else ()
    signals = StepSignals(aero, meas, pitch_ref, cmd, tg_ref, jnp.broadcast_to(full_load, (n,)), aux)
    return x_new, cstate_new, tstate_new, drive_new, signals


class Carry(NamedTuple):
    """The scan carry of the engine."""

    plant: object  # PlantState, each field (n,)
    pitch_ctrl: object  # the pitch controller's state
    torque_ctrl: object  # the torque controller's state
    wind: object  # the wind's state, () when it never changes
    drive: object  # PitchDrive of the last step, or ()
    acc: object  # metrics.Accumulator
    flag: object  # int32 (n,): 0 while valid, else the first flag code (metrics.FLAG_REASONS)
    flag_time_s: object  # (n,): when the flag was raised


def _run_impl(config: SimConfig, controller, torque, params, wind, faults, plant0, ctrl0, torque0,
              wind_state0, noise_keys):
    n = plant0.rotor_speed.shape[0]
    dtype = plant0.rotor_speed.dtype
    ts = config.control_dt
    h = config.dt
    n_sub = config.substeps
    n_steps = config.n_steps
    bsteps = config.steps_per_block
    n_blocks = int(math.ceil(n_steps / bsteps))
    recording = config.record_every_s is not None
    p = params
    pr, gr = p.generator.rated_power, p.generator.rated_gen_speed

    # aux signals of the controller (structure only; traced once, then dropped)
    z0 = jnp.zeros_like(plant0.rotor_speed)
    meas0 = measure(plant0, z0, z0, p)
    _, _, aux0 = controller.step(ctrl0, meas0, p, ts)
    if hasattr(controller, "plant_diagnostics"):
        aux0 = {**aux0, **controller.plant_diagnostics(ctrl0, meas0, plant0, loads(plant0, z0 + 1.0, p), p)}
    aux_keys = tuple(sorted(aux0))
    if recording and config.channels is not None:
        unknown = sorted(set(config.channels) - set(CHANNELS) - set(aux_keys))
        if unknown:
            raise ValueError(f"unknown channel(s) {unknown}; available: {list(CHANNELS) + list(aux_keys)}")
    act0 = actuator_coefficients(faults, p.pitch, jnp.asarray(0.0, dtype))
    drive0 = ()
    if reads_pitch_accel(controller):
        drive0 = PitchDrive(plant0.pitch_deg, jnp.broadcast_to(act0.wn2, (n,)), jnp.broadcast_to(act0.wnxi, (n,)))

    # A wind state that ``sample`` returns unchanged (a precomputed series) stays out of the carry, so
    # the backward pass does not store a copy of it per block (it would dominate the memory).
    probe, _ = wind.sample(wind_state0, jnp.int32(0), ts)
    static_wind = all(a is b for a, b in zip(jax.tree_util.tree_leaves(probe),
                                             jax.tree_util.tree_leaves(wind_state0)))

    # only the channels that the controllers read carry (and cost) noise
    measured = sorted(set(getattr(controller, "measured", Measurements._fields))
                      | set(getattr(torque, "measured", ("gen_speed",))))
    noise_seeds = seeds_from_keys(noise_keys)

    def one_step(carry: Carry, k):
        t = k.astype(dtype) * ts
        # stage: wind
        if static_wind:  # a wind whose state never changes is a constant of the loop, not carried
            wstate = carry.wind
            _, v = wind.sample(wind_state0, k, ts)
        else:
            wstate, v = wind.sample(carry.wind, k, ts)
        v = jnp.broadcast_to(v, (n,))
        # stage: sensor noise, faults, control and plant
        noise = None
        if config.noise:
            noise = {name: sensor_noise(noise_seeds, k, Measurements._fields.index(name), dtype)
                     for name in measured}
        act = actuator_coefficients(faults, p.pitch, t)
        x_new, cstate_new, tstate_new, drive_new, sig = closed_loop_step(
            controller, torque, p, jnp.stack(carry.plant), carry.pitch_ctrl, carry.torque_ctrl, carry.drive, v, act,
            noise, ts, h, n_sub)
        plant = carry.plant
        aux = sig.aux
        if hasattr(controller, "plant_diagnostics"):
            # report-only quantities that need the true plant (never fed back to the controller)
            aux = {**aux, **controller.plant_diagnostics(carry.pitch_ctrl, sig.meas, plant, sig.aero, p)}

        # stage: validity of the plant and of the controller; an invalid turbine is frozen at its
        # last valid state. The controller's cause (a sign reversal, a non-finite state) precedes
        # the plant's consequences of the same step.
        alive = carry.flag == 0
        in_horizon = k < n_steps
        plant_code = _validity(x_new, sig.aero, p)
        if hasattr(controller, "flag_code"):
            ctrl_code = controller.flag_code(cstate_new, sig.pitch_ref_deg)
        else:
            ctrl_code = jnp.where(jnp.isfinite(sig.pitch_ref_deg), 0, 7)
        code = jnp.where(ctrl_code > 0, ctrl_code, plant_code).astype(jnp.int32)
        newly = alive & in_horizon & (code > 0)
        flag = jnp.where(newly, code, carry.flag)
        flag_t = jnp.where(newly, t, carry.flag_time_s)
        keep = alive & (code == 0) & in_horizon
        # field by field (an (8, n) array in the carry ran slower: XLA copies it every step)
        x_next = PlantState(*[jnp.where(keep, x_new[i], carry.plant[i]) for i in range(8)])
        cstate_next = _where_tree(keep, cstate_new, carry.pitch_ctrl)
        tstate_next = _where_tree(keep, tstate_new, carry.torque_ctrl)
        drive_next = _where_tree(keep, drive_new, carry.drive)

        # stage: criteria, of the state at the start of the step
        pg = gen_power(plant, p)
        pp = p.pitch
        torque_full = getattr(carry.torque_ctrl, "full_load", sig.full_load)
        obs = mt.Observation(
            power_error=pg - pr,
            torsion_rate=plant.rotor_speed - plant.gen_speed / p.drivetrain.gear_ratio,
            gen_speed_error=plant.gen_speed - gr,
            gen_speed=plant.gen_speed,
            pitch_deg=plant.pitch_deg,
            pitch_rate_deg=plant.pitch_rate_deg,
            gen_power=pg,
            at_pitch_limit=(plant.pitch_deg <= pp.min_deg) | (plant.pitch_deg >= pp.max_deg),
            at_rate_limit=jnp.abs(plant.pitch_rate_deg) >= pp.rate_max_deg * (1 - 1e-6),
            at_torque_limit=(plant.gen_torque >= p.gen_torque_max * (1 - 1e-6))
            | (plant.gen_torque <= p.generator.torque_min),
            full_load=torque_full,
            region_switch=sig.full_load != torque_full,
        )
        aux_b = {kk: jnp.broadcast_to(aux[kk], (n,)).astype(dtype) for kk in aux_keys}
        acc = mt.update(carry.acc, obs, aux_b, t >= config.eval_start_s, t >= config.ultimate_start,
                        alive & in_horizon, ts)
        rec = None
        if recording:
            rec = {
                "wind_speed": v, "rotor_speed": plant.rotor_speed, "gen_speed": plant.gen_speed,
                "pitch_deg": plant.pitch_deg, "pitch_ref_deg": sig.pitch_ref_deg, "gen_torque": plant.gen_torque,
                "gen_power": pg, "torsion_rate": obs.torsion_rate, "tower_velocity": plant.tower_velocity,
                "tower_position": plant.tower_position, "pitch_rate_deg": plant.pitch_rate_deg,
                "gen_torque_ref": sig.gen_torque_ref, "aero_torque": sig.aero.torque, "tsr": sig.aero.tsr,
                "gen_speed_meas": sig.meas.gen_speed, "pitch_cmd_deg": sig.pitch_cmd_deg,
                # low-speed shaft torque Kdt*theta + Bdt*dtheta (N m); tower-base fore-aft bending
                # moment from the tower's spring and damper force at hub height (N m)
                "shaft_torque": p.drivetrain.shaft_stiffness * plant.torsion_angle
                + p.drivetrain.shaft_damping * obs.torsion_rate,
                "tower_base_moment": p.tower.hub_height * (p.tower.stiffness * plant.tower_position
                                                           + p.tower.damping * plant.tower_velocity),
                "full_load": torque_full.astype(dtype),
            }
            rec.update({kk: aux_b[kk] for kk in aux_keys})
            if config.channels is not None:
                rec = {kk: rec[kk] for kk in config.channels}
        return Carry(x_next, cstate_next, tstate_next, wstate, drive_next, acc, flag, flag_t), rec

    def block(carry: Carry, b):
        if recording:
            def inner(c, j):
                state, rec = c
                state, r = one_step(state, b * bsteps + j)
                rec = jax.tree_util.tree_map(lambda new, old: jnp.where(j == 0, new, old), r, rec)
                return (state, rec), None

            names = config.channels if config.channels is not None else CHANNELS + aux_keys
            rec0 = {kk: jnp.zeros((n,), dtype) for kk in names}
            (carry, rec), _ = jax.lax.scan(inner, (carry, rec0), jnp.arange(bsteps, dtype=jnp.int32))
        else:
            def inner(state, j):
                state, _ = one_step(state, b * bsteps + j)
                return state, None

            carry, _ = jax.lax.scan(inner, carry, jnp.arange(bsteps, dtype=jnp.int32))
            rec = None
        return carry._replace(acc=mt.fold_block(carry.acc)), rec

    if config.checkpoint:
        block = jax.checkpoint(block)
    carry0 = Carry(plant0, ctrl0, torque0, () if static_wind else wind_state0, drive0, mt.init(n, dtype, aux_keys),
                   jnp.zeros((n,), jnp.int32), jnp.zeros((n,), dtype))
    carry, records = jax.lax.scan(block, carry0, jnp.arange(n_blocks, dtype=jnp.int32))
    return carry.acc, carry.flag, carry.flag_time_s, carry.plant, records


_run = jax.jit(_run_impl, static_argnums=(0,))
