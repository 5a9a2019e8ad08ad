"""The batched simulation engine (MODEL.md section 5).

One control step (``control_dt``, 0.01 s by default) does, for every turbine at once:
wind sample -> sensors (true value + noise) -> pitch controller and torque law -> fault
coefficients -> ``control_dt/dt`` RK4 sub-steps with held inputs -> state limits -> validity
check -> criteria. A nested ``lax.scan`` (blocks of steps inside a scan over blocks) runs the
horizon; the criteria are running sums in the carry, and channels are recorded once per block
only when asked, so memory grows with the number of turbines and not with the horizon.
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
from .controllers import full_load_torque
from .faults import FaultSpec, actuator_coefficients, no_faults, validate_faults
from .parameters import TurbineParams, default_params, validate_params
from .plant import (Measurements, PlantInputs, PlantState, gen_power, loads, measure, pitch_accel,
                    rk4_step, rotor_accel, sensor_noise)
from .trim import Trim, rated_wind_speed, trim_fixed_pitch, trim_rated
from .wind import ConstantWind, TimeSeriesWind

#: Recorded channels (SI units, pitch in degrees), in the order of the trajectory CSV.
CHANNELS = ("wind_speed", "rotor_speed", "gen_speed", "pitch_deg", "pitch_ref_deg", "gen_torque",
            "gen_power", "torsion_rate", "tower_velocity", "tower_position", "pitch_rate_deg",
            "gen_torque_ref", "aero_torque", "tsr", "gen_speed_meas", "pitch_cmd_deg", "shaft_torque",
            "tower_base_moment")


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


def _batch_size(n_turbines, controller, params, wind, faults) -> int:
    sizes = {}
    if wind.n_turbines is not None:
        sizes["wind"] = wind.n_turbines
    b = _leading(faults.bias_deg)
    if b is not None:
        sizes["faults"] = b
    for path, leaf in jax.tree_util.tree_flatten_with_path(params._replace(rotor=None))[0]:
        if _leading(leaf) is not None:
            sizes[f"params{jax.tree_util.keystr(path)}"] = _leading(leaf)
    for path, leaf in jax.tree_util.tree_flatten_with_path(controller)[0]:
        if _leading(leaf) is not None:
            sizes[f"controller{jax.tree_util.keystr(path)}"] = _leading(leaf)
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


def _initial_trim(controller, params, wind0, initial_state, n, wind=None) -> Trim:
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
        return Trim(st, wind0, st.pitch_deg, np.zeros(n), st.gen_torque)
    if controller.trim_mode == "fixed-pitch":
        return trim_fixed_pitch(params, wind0, np.asarray(controller.pitch_deg, float))
    if not isinstance(wind, (ConstantWind, TimeSeriesWind)):
        # [choice] a turbulent wind may start below rated although its mean is in full load: such a
        # turbine starts at the trim of the rated wind speed (the nearest full-load operating point)
        # and the controller takes it from there. A deterministic wind below rated stays an error.
        try:
            v_rated = rated_wind_speed(params)
        except ValueError:
            v_rated = None
        if v_rated is not None:
            wind0 = np.maximum(wind0, v_rated + 0.01)
    return trim_rated(params, wind0)


class Prepared(NamedTuple):
    """Everything a run needs but the controller's values: validated, broadcast, cast, trimmed."""

    config: SimConfig
    n: int
    dtype: object
    params_input: TurbineParams  # as given (for the controller's init and the criteria)
    params: TurbineParams  # cast to dtype
    wind: object  # cast to dtype
    faults: FaultSpec  # broadcast and cast
    trim: Trim
    wind_state: object
    noise_keys: object


def prepare(controller, wind=None, *, params=None, faults=None, config=None, key=0,
            initial_state=None, n_turbines=None, turbine_ids=None) -> Prepared:
    """Validate and set up a run (see ``simulate``); the trim uses ``controller.trim_mode``."""
    config = SimConfig() if config is None else config
    params = default_params() if params is None else params
    wind = ConstantWind() if wind is None else wind
    faults = no_faults() if faults is None else faults
    if not isinstance(config, SimConfig):
        raise TypeError(f"config must be a SimConfig, got {type(config).__name__}")
    validate_params(params)
    validate_faults(faults)
    wind.validate(config.duration_s)
    controller.validate()
    if config.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("dtype 'float64' needs 64-bit JAX: set JAX_ENABLE_X64=1 or call "
                         "jax.config.update('jax_enable_x64', True) before simulating")
    n = _batch_size(n_turbines, controller, params, wind, faults)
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
    trim = _initial_trim(controller, params, v0, initial_state, n, wind)
    return Prepared(config, n, dtype, params, _cast(params, dtype), wind_c, _cast(faults, dtype), trim,
                    wind_state, noise_keys)


def traced_criteria(controller, prep: Prepared):
    """C1, C2, C3 (and the flags) as JAX arrays of shape ``(n,)``, differentiable with respect to
    the controller's leaves (use inside ``jax.grad``/``jax.jit``; ``SimConfig(checkpoint=True)``
    keeps the memory of the backward pass bounded)."""
    ctrl_state = controller.init(prep.trim, prep.params_input)
    controller, ctrl_state = _cast((controller, ctrl_state), prep.dtype)
    acc, flags, _, _, _ = _run_impl(prep.config, controller, prep.params, prep.wind, prep.faults,
                                    _cast(prep.trim.state, prep.dtype), ctrl_state, prep.wind_state,
                                    prep.noise_keys)
    total = acc.total
    nstep = jnp.maximum(total["n"], 1.0)
    g = prep.params.generator
    return {
        "C1": total["abs_power_error"] / nstep / g.rated_power,
        "C2": jnp.sqrt(total["torsion_rate_sq"] / nstep + 1e-30),
        "C3": acc.maxima["abs_power_error"],
        "flag_code": flags,
    }


# --------------------------------------------------------------------------------------------
# The engine
# --------------------------------------------------------------------------------------------
def simulate(controller, wind=None, *, params: Optional[TurbineParams] = None,
             faults: Optional[FaultSpec] = None, config: Optional[SimConfig] = None, key=0,
             initial_state: Optional[PlantState] = None, n_turbines: Optional[int] = None,
             turbine_ids=None, devices=None) -> SimResult:
    """Simulate a batch of turbines.

    The batch size follows from the inputs (any per-turbine leaf of shape ``(n,)`` in the
    controller, the parameters, the wind or the faults) or from ``n_turbines``. ``key`` (an int
    seed or a PRNG key) and ``turbine_ids`` (default ``arange(n)``) give each turbine its own wind
    and noise keys, so a turbine's randomness does not depend on the batch it runs in. Without
    ``initial_state`` the run starts at the trim of its initial wind.

    ``devices``: the turbine axis is sharded over these devices (a mesh over turbines; results are
    the same as on one device). ``None`` uses all local devices when they divide the batch, else
    one; an int takes that many local devices. Several GPUs are found as they are; a CPU shows its
    cores as devices only if asked before JAX starts (``jaxwind.use_cpu_devices``).
    """
    prep = prepare(controller, wind, params=params, faults=faults, config=config, key=key,
                   initial_state=initial_state, n_turbines=n_turbines, turbine_ids=turbine_ids)
    config, params, n = prep.config, prep.params_input, prep.n
    ctrl_state = controller.init(prep.trim, params)
    args = _cast((controller, params, prep.wind, prep.faults, prep.trim.state, ctrl_state), prep.dtype)
    wind_state, noise_keys = prep.wind_state, prep.noise_keys
    devs = _pick_devices(devices, n)
    if len(devs) > 1:
        args, wind_state, noise_keys = _shard((args, wind_state, noise_keys), n, devs)
    acc, flags, flag_t, final, records = _run(config, *args, wind_state, noise_keys)
    trim = prep.trim

    p = params
    out = mt.finalize(acc, p.generator.rated_power, p.generator.rated_gen_speed, config.control_dt)
    flags = np.asarray(flags)
    out["flag_code"] = flags
    out["flagged"] = flags > 0
    out["flag_time_s"] = np.where(flags > 0, np.asarray(flag_t, np.float64), np.nan)
    channels = time_s = None
    if records is not None:
        nb_valid = int(math.ceil(config.n_steps / config.steps_per_block))
        channels = {k: np.asarray(v, np.float64).T[:, :nb_valid] for k, v in records.items()}
        time_s = np.arange(nb_valid) * config.steps_per_block * config.control_dt
    final_np = PlantState(*[np.asarray(v, np.float64) for v in final])
    return SimResult(out, channels, time_s, final_np, trim, config)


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


def _validity(new: PlantState, aero, params: TurbineParams):
    """0 when the turbine is inside the model's valid range, else a code of ``FLAG_REASONS``."""
    lim = params.limits
    finite = jnp.ones(new.rotor_speed.shape, bool)
    for v in new:
        finite &= jnp.isfinite(v)
    wr = new.rotor_speed
    over = wr > lim.rotor_speed_max_factor * params.rated_rotor_speed
    stalled = wr <= lim.rotor_speed_min
    return jnp.where(~finite, 1, jnp.where(over, 2, jnp.where(stalled, 5, jnp.where(
        aero.rel_wind < lim.rel_wind_min, 3, jnp.where(aero.tsr > lim.tsr_max, 4, 0))))).astype(jnp.int32)


def _where_tree(mask, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(mask, x, y), a, b)




def _run_impl(config: SimConfig, controller, params, wind, faults, plant0, ctrl0, wind_state0, noise_keys):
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
    meas0 = measure(plant0, jnp.zeros_like(plant0.rotor_speed), jnp.zeros_like(plant0.rotor_speed), p)
    _, _, aux0 = controller.step(ctrl0, meas0, p, ts)
    if hasattr(controller, "plant_diagnostics"):
        aux0 = {**aux0, **controller.plant_diagnostics(ctrl0, meas0, plant0, loads(plant0, jnp.ones_like(plant0.rotor_speed), p), p)}
    aux_keys = tuple(sorted(aux0))
    if recording and config.channels is not None:
        unknown = sorted(set(config.channels) - set(CHANNELS) - set(aux_keys))
        if unknown:
            raise ValueError(f"unknown channel(s) {unknown}; available: {list(CHANNELS) + list(aux_keys)}")
    act0 = actuator_coefficients(faults, p.pitch, jnp.asarray(0.0, dtype))
    inputs0 = PlantInputs(jnp.zeros((n,), dtype), plant0.pitch_deg, plant0.gen_torque,
                          jnp.broadcast_to(act0.wn2, (n,)), jnp.broadcast_to(act0.wnxi, (n,)))

    # A wind state that ``sample`` returns unchanged (a precomputed series) stays out of the carry, so
    # the backward pass does not store a copy of it per block (it would dominate the memory).
    probe, _ = wind.sample(wind_state0, jnp.int32(0), ts)
    static_wind = all(a is b for a, b in zip(jax.tree_util.tree_leaves(probe),
                                             jax.tree_util.tree_leaves(wind_state0)))

    # only the channels that the controller and the torque law read carry (and cost) noise
    measured = sorted(set(getattr(controller, "measured", Measurements._fields)) | {"gen_speed"})
    noise_seeds = seeds_from_keys(noise_keys)

    def one_step(carry, k):
        plant, cstate, wstate, prev_in, acc, flag, flag_t = carry
        t = k.astype(dtype) * ts
        if static_wind:  # a wind whose state never changes is a constant of the loop, not carried
            _, v = wind.sample(wind_state0, k, ts)
        else:
            wstate, v = wind.sample(wstate, k, ts)
        v = jnp.broadcast_to(v, (n,))
        aero = loads(plant, v, p)
        d_wr = rotor_accel(plant, aero.torque, p)
        dd_beta = pitch_accel(plant, prev_in.pitch_cmd_deg, prev_in.wn2, prev_in.wnxi)
        noise = None
        if config.noise:
            noise = {name: sensor_noise(noise_seeds, k, Measurements._fields.index(name), dtype)
                     for name in measured}
        meas = measure(plant, d_wr, dd_beta, p, noise)
        cstate_new, pitch_ref, aux = controller.step(cstate, meas, p, ts)
        if hasattr(controller, "plant_diagnostics"):
            # report-only quantities that need the true plant (never fed back to the controller)
            aux = {**aux, **controller.plant_diagnostics(cstate, meas, plant, aero, p)}
        pitch_ref = jnp.broadcast_to(pitch_ref, (n,))
        tg_ref = full_load_torque(meas.gen_speed, p)
        act = actuator_coefficients(faults, p.pitch, t)
        cmd = act.effectiveness * pitch_ref + act.bias_deg
        inputs = PlantInputs(v, cmd, tg_ref, jnp.broadcast_to(act.wn2, (n,)), jnp.broadcast_to(act.wnxi, (n,)))
        new = rk4_step(plant, inputs, p, h, aero)
        if n_sub > 1:
            new = jax.lax.fori_loop(1, n_sub, lambda _, s: rk4_step(s, inputs, p, h), new)

        alive = flag == 0
        in_horizon = k < n_steps
        code = _validity(new, aero, p)
        newly = alive & in_horizon & (code > 0)
        flag = jnp.where(newly, code, flag)
        flag_t = jnp.where(newly, t, flag_t)
        keep = alive & (code == 0) & in_horizon
        plant_next = _where_tree(keep, new, plant)
        cstate_next = _where_tree(keep, cstate_new, cstate) if jax.tree_util.tree_leaves(cstate) else cstate_new

        pg = gen_power(plant, p)
        pp = p.pitch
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
        )
        aux_b = {kk: jnp.broadcast_to(aux[kk], (n,)).astype(dtype) for kk in aux_keys}
        acc = mt.update(acc, obs, aux_b, t >= config.eval_start_s, t >= config.ultimate_start,
                        alive & in_horizon, ts)
        rec = None
        if recording:
            rec = {
                "wind_speed": v, "rotor_speed": plant.rotor_speed, "gen_speed": plant.gen_speed,
                "pitch_deg": plant.pitch_deg, "pitch_ref_deg": pitch_ref, "gen_torque": plant.gen_torque,
                "gen_power": pg, "torsion_rate": obs.torsion_rate, "tower_velocity": plant.tower_velocity,
                "tower_position": plant.tower_position, "pitch_rate_deg": plant.pitch_rate_deg,
                "gen_torque_ref": tg_ref, "aero_torque": aero.torque, "tsr": aero.tsr,
                "gen_speed_meas": meas.gen_speed, "pitch_cmd_deg": cmd,
                # low-speed shaft torque Kdt*theta + Bdt*dtheta (N m); tower-base fore-aft bending
                # moment from the tower's spring and damper force at hub height (N m)
                "shaft_torque": p.drivetrain.shaft_stiffness * plant.torsion_angle
                + p.drivetrain.shaft_damping * obs.torsion_rate,
                "tower_base_moment": p.tower.hub_height * (p.tower.stiffness * plant.tower_position
                                                           + p.tower.damping * plant.tower_velocity),
            }
            rec.update({kk: aux_b[kk] for kk in aux_keys})
            if config.channels is not None:
                rec = {kk: rec[kk] for kk in config.channels}
        return (plant_next, cstate_next, wstate, inputs, acc, flag, flag_t), rec

    def block(carry, b):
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
        plant, cstate, wstate, prev_in, acc, flag, flag_t = carry
        return (plant, cstate, wstate, prev_in, mt.fold_block(acc), flag, flag_t), rec

    if config.checkpoint:
        block = jax.checkpoint(block)
    acc0 = mt.init(n, dtype, aux_keys)
    carry0 = (plant0, ctrl0, () if static_wind else wind_state0, inputs0, acc0, jnp.zeros((n,), jnp.int32), jnp.zeros((n,), dtype))
    carry, records = jax.lax.scan(block, carry0, jnp.arange(n_blocks, dtype=jnp.int32))
    plant, _, _, _, acc, flag, flag_t = carry
    return acc, flag, flag_t, plant, records


_run = jax.jit(_run_impl, static_argnums=(0,))
