"""The batched simulation engine (docs/MODEL.md section 5).

One control step (``control_dt``, 0.01 s by default) does, for every turbine at once, in named
stages: ``wind_stage`` (the wind sample) -> ``sensor_stage`` (true value + the step's noise draws)
-> ``faults.apply_sensors`` (the sensor faults, seen by the controllers only) -> ``control_stage``
(pitch and generator torque controllers, docs/MODEL.md 4.0-4.3) -> ``actuation_stage`` (the faults at
the actuator, eqs. (5)-(6)) -> ``plant_stage`` (``control_dt/dt`` RK4 sub-steps with held inputs and
the state limits) -> ``validity_stage`` and ``freeze_stage`` -> ``plant.plant_outputs`` ->
``criteria_stage`` (and ``record_stage`` when recording). The stages from the sensors to the plant are
``closed_loop_step``, which ``jaxwind.modes`` linearises. The engine knows no fault kind, controller
or wind class by name: faults are registered kinds (``jaxwind.faults``), a run starts from
``controller.trim(...)`` and a wind says whether it is ``deterministic``.

A nested ``lax.scan`` (blocks of steps inside a scan over blocks) runs the horizon; the criteria are
running sums in the carry, the sensor noise of a block is drawn in one pass before its steps
(``noise_stage``), and channels are recorded once per block only when asked, so memory
grows with the number of turbines and not with the horizon. Inside a step the plant state is packed
as one ``(n_states, n)`` array (``plant.pack_state``: 8 states, 10 with a blade edge mode) so that each RK4
stage fuses into few kernels.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from typing import Callable, Dict, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import faults as fl
from . import _stop
from . import metrics as mt
from ._random import seeds_from_keys
from .faults import FaultSpec, no_faults, validate_faults
from .parameters import TurbineParams, default_params, validate_params
from .plant import (Measurements, PlantInputs, PlantOutputs, PlantState, complete_state, loads, measure,
                    pack_state, pitch_motion, plant_outputs, rk4_step_packed, rotor_accel, sensor_noise,
                    unpack_state)
from .rotor_sampling import rotor_wind
from .torque import TorqueController
from .trim import Trim, closed_loop_trim, cut_in_wind_speed, per_turbine, rated_wind_speed
from .wind import ConstantWind

#: Recorded channels (SI units, pitch in degrees), in the order of the trajectory CSV.
CHANNELS = ("wind_speed", "rotor_speed", "gen_speed", "pitch_deg", "pitch_ref_deg", "gen_torque",
            "gen_power", "torsion_rate", "tower_velocity", "tower_position", "pitch_rate_deg",
            "gen_torque_ref", "aero_torque", "tsr", "gen_speed_meas", "pitch_cmd_deg", "shaft_torque",
            "tower_base_moment", "full_load", "pitch_meas_deg", "thrust")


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
    checkpoint: recompute each block, and each step inside it, in the backward pass (nested
        ``jax.checkpoint``) instead of storing every step's intermediates, for gradients through long
        horizons: memory of one carry per block and per step of a block.
    endpoint: the failure endpoint whose times the engine records (``metrics.FailureEndpoint``).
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
    endpoint: mt.FailureEndpoint = mt.FailureEndpoint()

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
        if self.duration_s / self.control_dt > 2**31 - 2:  # the engine counts steps in int32
            raise ValueError(f"duration_s / control_dt must be below 2^31 steps, got {self.duration_s / self.control_dt:.3g}")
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
        if not isinstance(self.endpoint, mt.FailureEndpoint):
            raise ValueError(f"endpoint must be a jaxwind.metrics.FailureEndpoint, got {self.endpoint!r}")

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
    ``channels`` of shape ``(n, n_records)`` at times ``time_s``, in the run's dtype (each turbine's
    history one contiguous row); ``trajectory`` gives one turbine's in float64."""

    metrics: Dict[str, np.ndarray]
    channels: Optional[Dict[str, np.ndarray]]
    time_s: Optional[np.ndarray]
    final_state: PlantState
    trim: Trim
    config: SimConfig
    controller: object = None  # the pitch controller as run (values that depend on the turbine filled in)
    torque: object = None  # the generator torque controller as run (``kopt`` filled in)

    def trajectory(self, turbine: int = 0):
        """The recorded channels of one turbine as a pandas DataFrame (``time_s`` first), float64."""
        import pandas as pd

        if self.channels is None:
            raise ValueError("nothing was recorded: run with SimConfig(record_every_s=...)")
        data = {"time_s": self.time_s}
        order = [k for k in CHANNELS if k in self.channels] + sorted(set(self.channels) - set(CHANNELS))
        data.update({k: np.asarray(self.channels[k][turbine], np.float64) for k in order})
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
    for path, leaf in jax.tree_util.tree_flatten_with_path(faults)[0]:
        name = jax.tree_util.keystr(path)
        # the events (dc_*) of one turbine have shape (K,): only (n, K) tells the batch
        if _leading(leaf) is not None and not (name.startswith(".dc_") and np.ndim(leaf) < 2):
            sizes[f"faults{name}"] = _leading(leaf)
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
        if not hasattr(initial_state, "_fields"):  # a sequence of the eight PlantState fields
            if len(initial_state) != len(PlantState._fields):
                raise ValueError(f"initial_state must be a plant state (jaxwind.PlantState, or the state of a run) "
                                 f"or its {len(PlantState._fields)} fields, got {len(initial_state)} values")
            initial_state = PlantState(*initial_state)
        st = type(initial_state)(*[np.broadcast_to(np.asarray(v, float), (n,)).copy() for v in initial_state])
        st = complete_state(st, params)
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
    if getattr(controller, "closed_loop", True):  # an open-loop controller trims at any wind
        wind0 = start_wind_speed(wind, params, torque, wind0)
    trim = getattr(controller, "trim", None)
    if trim is None:  # a controller written before the trim protocol: the closed-loop trim
        return closed_loop_trim(params, wind0, torque)
    return trim(params, wind0, torque)


#: Runs larger than this many turbine-steps (about a day on a CPU at 2e6 turbine-steps/s) are refused
#: up front unless the environment variable ``JAXWIND_NO_SIZE_CHECK=1`` is set [choice].
MAX_TURBINE_STEPS = 2e11


def physical_memory_bytes() -> float:
    """This machine's physical memory (bytes; inf where it cannot be read)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return float("inf")


def size_check_enabled() -> bool:
    """False where the environment says ``JAXWIND_NO_SIZE_CHECK=1`` (the size checks' override)."""
    return os.environ.get("JAXWIND_NO_SIZE_CHECK") != "1"


def _duration_text(seconds: float) -> str:
    """``seconds`` as a short text in s, min, h or days."""
    for unit, size in (("days", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"


def check_run_size(n: int, config: SimConfig, n_channels: Optional[int] = None) -> None:
    """Refuse, before anything is compiled, a run that would take days (``MAX_TURBINE_STEPS``) or whose
    recorded channels would not fit in half the machine's memory; the message gives the figures and
    how to override (``JAXWIND_NO_SIZE_CHECK=1``)."""
    if not size_check_enabled():
        return
    steps = float(n) * config.n_steps * config.substeps
    override = "set JAXWIND_NO_SIZE_CHECK=1 to run it anyway"
    seconds = estimated_run_seconds(n, config)
    if steps > MAX_TURBINE_STEPS or seconds > MAX_RUN_SECONDS:
        raise ValueError(f"this run is {n} turbine(s) x {config.n_steps * config.substeps:,} RK4 steps (duration_s "
                         f"{config.duration_s:g} s / dt {config.dt:g} s), about {_duration_text(seconds)} on a CPU "
                         f"(the limit is {_duration_text(MAX_RUN_SECONDS)} and {MAX_TURBINE_STEPS:.0e} turbine-steps): "
                         f"shorten duration_s, raise dt or use fewer turbines, or {override}")
    if config.record_every_s is not None:
        k = n_channels if n_channels is not None else len(config.channels or CHANNELS) + 8
        records = math.ceil(config.n_steps / config.steps_per_block)
        need = 2.0 * n * records * k * np.dtype(config.dtype).itemsize  # the device copy and the host copy
        if need > 0.5 * physical_memory_bytes():
            raise ValueError(f"the recorded channels of this run need about {need / 2**30:.3g} GiB "
                             f"({n} turbines x {records:,} records x {k} channels), more than half of this "
                             f"machine's {physical_memory_bytes() / 2**30:.3g} GiB: record less often (record_every_s), "
                             f"fewer channels or turbines, or {override}")


#: The engine's cost on a CPU [measured on the 2-core machine, idle, one device, float32, class-B
#: turbulence with the dynamic-change faults, 100 s, after compilation, set-up included: 8.7e-6 s per
#: control step for 1 turbine, 7.6e-5 s (IBC) and 1.1e-4 s (adaptive PID) for 1000]: one RK4
#: sub-step of a batch of ``n`` turbines on one device takes about ``STEP_COST_S + n *
#: TURBINE_STEP_COST_S`` seconds, about one and a half times the adaptive PID's figures [choice: the
#: estimates err on the long side, for a loaded machine or float64; much more and a long run goes in
#: needlessly many segments, which cost about 10 ms each on 2 devices]. The first term, the fixed cost
#: of a compiled step, dominates a single turbine (which runs ~100x slower per turbine than a batch of
#: 1000), the second a batch.
STEP_COST_S = 1.5e-5
TURBINE_STEP_COST_S = 1.6e-7

#: A run whose estimated time (``estimated_run_seconds``) exceeds this is refused up front [choice:
#: a day], unless ``JAXWIND_NO_SIZE_CHECK=1``.
MAX_RUN_SECONDS = 86400.0

#: The estimated wall time of one compiled segment of a long run (s) [choice]: a run is stopped by
#: Ctrl-C or SIGTERM between two segments, so within about this time (``run_segments``).
SEGMENT_SECONDS = 1.0


def estimated_run_seconds(n: int, config: SimConfig, devices: int = 1) -> float:
    """The estimated wall time (s) of a run of ``n`` turbines on a CPU, split over ``devices``
    devices that run side by side, from the measured costs ``STEP_COST_S`` and
    ``TURBINE_STEP_COST_S`` (compilation not included)."""
    per_device = math.ceil(n / max(int(devices), 1))
    return float(config.n_steps) * config.substeps * (STEP_COST_S + float(per_device) * TURBINE_STEP_COST_S)


def segment_blocks(n: int, config: SimConfig, devices: int = 1) -> int:
    """The blocks per compiled segment of a run of ``n`` turbines over ``devices`` devices: as many
    as take about ``SEGMENT_SECONDS`` (at least one), spread evenly so that the last segment is
    nearly full; the whole horizon (one scan, no segments) when it takes less."""
    n_blocks = int(math.ceil(config.n_steps / config.steps_per_block))
    per_block = estimated_run_seconds(n, config, devices) / config.n_steps * config.steps_per_block
    target = max(1, int(SEGMENT_SECONDS / per_block))
    if target >= n_blocks:
        return n_blocks
    n_segments = int(math.ceil(n_blocks / target))
    return int(math.ceil(n_blocks / n_segments))


def is_deterministic(wind) -> bool:
    """Whether ``wind`` draws nothing at random (its ``deterministic`` attribute; a wind class that
    does not declare it counts as random)."""
    return bool(getattr(wind, "deterministic", False))


def start_wind_speed(wind, params: TurbineParams, torque, wind0):
    """The wind (m/s, ``(n,)``) whose trim a closed-loop run starts from: ``wind0``, except that a wind
    that is not deterministic and starts below the lowest wind with a closed-loop operating point (the
    cut-in with the torque controller's regions, else rated) starts at that wind + 0.01 m/s. [choice]
    A turbulent wind may dip there at t = 0 although its mean is above it; the controllers take it
    from there. A deterministic wind there stays an error of the trim, with the reason. Parameters
    that differ per turbine have a lowest wind each."""
    if is_deterministic(wind):
        return wind0
    groups = per_turbine(params, len(wind0), torque)
    if groups is not None:
        out = np.array(wind0, dtype=float)
        for idx, p, t in groups:
            out[idx] = start_wind_speed(wind, p, t, out[idx])
        return out
    v_rated = rated_wind_speed(params)
    if not np.any(wind0 < v_rated):
        return wind0
    v_low = cut_in_wind_speed(params, torque) if getattr(torque, "regions", False) else v_rated
    return np.maximum(wind0, v_low + 0.01)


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
    """Validate and set up a run (see ``simulate``); the run starts from ``controller.trim(params,
    start_wind_speed(...), torque)`` unless ``initial_state`` is given."""
    config = SimConfig() if config is None else config
    params = default_params() if params is None else params
    wind = ConstantWind() if wind is None else wind
    faults = no_faults() if faults is None else faults
    torque = TorqueController() if torque is None else torque
    if not isinstance(config, SimConfig):
        raise TypeError(f"config must be a SimConfig, got {type(config).__name__}")
    validate_params(params)
    validate_faults(faults)
    faults = fl.with_registered(faults, fl.registered_values(faults))  # () for none, however given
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
    check_run_size(n, config)
    faults = fl.broadcast_faults(faults, n)
    ids = np.arange(n) if turbine_ids is None else np.asarray(turbine_ids)
    if ids.shape != (n,):
        raise ValueError(f"turbine_ids must have shape ({n},), got {ids.shape}")
    dtype = jnp.dtype(config.dtype)
    wind_keys, noise_keys = turbine_keys(key, ids)
    wind_c = _cast(wind, dtype)
    wind_state = wind_c.init(wind_keys, n, config.n_steps, config.control_dt, dtype)
    _, v0 = wind_c.sample(wind_state, jnp.int32(0), config.control_dt)
    v0 = np.asarray(v0, np.float64)
    if v0.ndim == 2:  # sector winds (S, n): the trim sees their rotor average
        if params.rotor_sampling is None:
            raise ValueError("a full-field wind (FieldWind) needs a turbine with rotational sampling "
                             "(params.rotor_sampling), e.g. --turbine nrel5mw")
        v0 = v0.mean(axis=0)
    v0 = np.broadcast_to(v0, (n,))
    trim = _initial_trim(controller, torque, params, v0, initial_state, n, wind)
    return Prepared(config, n, dtype, params, _cast(params, dtype), wind_c, _cast(faults, dtype), trim,
                    wind_state, noise_keys, torque)


class EngineDtypeError(RuntimeError):
    """A component's state changes dtype over one control step (its scan would refuse the run): a
    bug in jaxwind when the component is jaxwind's own (the command line's exit 70)."""


def _component_module(component) -> str:
    return type(component).__module__ or ""


def _nominal_trim(params, wind_speed, n) -> Trim:
    """A stand-in operating point at rated speed and torque (no trim solved: only its dtypes and
    shapes matter to ``check_dtypes``)."""
    def full(v):
        return np.broadcast_to(np.asarray(v, np.float64), (n,)).copy()

    wr, tg = full(params.rated_rotor_speed), full(params.rated_gen_torque)
    z = np.zeros(n)
    pitch = full(5.0)
    state = complete_state(PlantState(wr, full(params.generator.rated_gen_speed), z, z, z, tg, pitch, z), params)
    return Trim(state, full(wind_speed), pitch, tg * full(params.drivetrain.gear_ratio), tg, np.ones(n, bool))


def check_dtypes(controller, torque, params, dtype, control_dt, wind_speed) -> None:
    """Trace (without compiling) one control step of ``controller`` and ``torque`` from their state at
    a stand-in operating point at ``wind_speed`` (m/s) in ``dtype``, as the engine casts it, and raise where a state
    leaf comes out of the step in another dtype (the engine's scan would refuse it, after a study's
    folder is written): ``EngineDtypeError`` for jaxwind's own components, ``TypeError`` naming a
    plugin's component (its author's to fix)."""
    params = default_params() if params is None else params
    torque = bind(torque, params)
    controller = bind(controller, params)
    dtype = jnp.dtype(dtype)
    n = _batch_size(None, {"controller": controller, "torque": torque}, params, ConstantWind(), no_faults())
    trim = _nominal_trim(params, wind_speed, n)
    states = _cast((controller.init(trim, params), torque.init(trim, params)), dtype)
    comps = _cast((controller, torque), dtype)
    p_c = _cast(params, dtype)
    st = trim.state
    power = np.asarray(st.gen_torque) * np.asarray(st.gen_speed)
    meas = _cast(Measurements(st.rotor_speed, st.gen_speed, np.zeros(n), st.gen_torque, st.pitch_deg, np.zeros(n),
                              power), dtype)

    def one_step(comps, states, meas, p):
        (c, t), (cs, ts) = comps, states
        return control_stage(c, t, cs, ts, meas, p, control_dt, n)[:2]

    out = jax.eval_shape(one_step, comps, states, meas, p_c)
    for what, component, before, after in (("pitch controller", controller, states[0], out[0]),
                                           ("torque controller", torque, states[1], out[1])):
        b_leaves = jax.tree_util.tree_flatten_with_path(before)[0]
        a_leaves = jax.tree_util.tree_leaves(after)
        if len(b_leaves) != len(a_leaves):
            continue  # a state that changes its structure: the engine's own message
        bad = [f"{jax.tree_util.keystr(path)} {jnp.result_type(b)} -> {a.dtype}"
               for (path, b), a in zip(b_leaves, a_leaves) if jnp.result_type(b) != a.dtype]
        if not bad:
            continue
        text = (f"the {what} {type(component).__name__} returns its state in another dtype than the run's "
                f"{dtype} after one step: {', '.join(bad[:4])}")
        if _component_module(component).startswith("jaxwind."):
            raise EngineDtypeError(text)
        raise TypeError(f"{text}; cast every state value to the dtype of the state it updates "
                        f"(module {_component_module(component)})")


def _scan(f, carry, xs):
    """``jax.lax.scan``, where a carry whose dtype changes over a step is an ``EngineDtypeError`` (the
    engine's bug, not bad input)."""
    try:
        return jax.lax.scan(f, carry, xs)
    except TypeError as exc:
        if "carry input and carry output must have equal types" in str(exc):
            raise EngineDtypeError(f"the engine's state changes dtype over a step: {exc}") from exc
        raise


def _initial_states(controller, prep: Prepared):
    """Initial (plant, pitch controller, torque controller) states at the trim, cast."""
    ctrl_state = controller.init(prep.trim, prep.params_input)
    torque_state = prep.torque.init(prep.trim, prep.params_input)
    plant = complete_state(prep.trim.state, prep.params_input)
    return _cast((plant, ctrl_state, torque_state), prep.dtype)


def traced_criteria(controller, prep: Prepared, segment_blocks=None):
    """C1, C2, C3, the over-speed and the minimum speed (fractions of rated), the controller's
    ``<aux>_final`` values and the flags as JAX arrays of shape ``(n,)``, differentiable with respect to
    the controller's leaves (use inside ``jax.grad``/``jax.jit``; ``SimConfig(checkpoint=True)``
    keeps the memory of the backward pass bounded).

    ``segment_blocks`` (an int or a per-turbine int array; ``None``: the full gradient): truncated
    backpropagation through time. At the start of every ``segment_blocks``-th block (after the
    first) the states of the plant, of both controllers and of the actuator pass their values on but
    no gradient (``stop_gradient``), so each segment's gradient is that of a run from the forward
    run's state at its start (multiple shooting); the criteria's sums keep their whole gradient.
    The values are those of the plain run."""
    args = _traced_args(controller, prep)
    if segment_blocks is None:
        out = _run_impl(prep.config, *args)
    else:
        carry0, block = _engine(prep.config, *args)
        every = jnp.broadcast_to(jnp.asarray(segment_blocks, jnp.int32), (prep.n,))

        def cut_block(carry, b):
            cut = (b > 0) & (b % jnp.maximum(every, 1) == 0)
            held = (carry.plant, carry.pitch_ctrl, carry.torque_ctrl, carry.drive)
            plant, pitch_ctrl, torque_ctrl, drive = _where_tree(cut, jax.lax.stop_gradient(held), held)
            return block(carry._replace(plant=plant, pitch_ctrl=pitch_ctrl, torque_ctrl=torque_ctrl, drive=drive), b)

        n_blocks = int(math.ceil(prep.config.n_steps / prep.config.steps_per_block))
        carry, _ = _scan(cut_block, carry0, jnp.arange(n_blocks, dtype=jnp.int32))
        out = RunOutput(carry.acc, carry.flag, carry.flag_time_s, carry.plant, None)
    return {**_run_criteria(out, prep), **{f"{k}_final": v for k, v in out.acc.aux_last.items()}}


def _traced_args(controller, prep: Prepared) -> tuple:
    """The engine's arguments after ``config`` for a traced run of ``controller`` on ``prep``."""
    controller = bind(controller, prep.params_input)
    plant0, ctrl_state, torque_state = _initial_states(controller, prep)
    controller, torque = _cast((controller, prep.torque), prep.dtype)
    return (controller, torque, prep.params, prep.wind, prep.faults, plant0, ctrl_state, torque_state,
            prep.wind_state, prep.noise_keys)


def _run_criteria(out, prep: Prepared) -> dict:
    """C1-C3 and the other criteria of a run's accumulators, and its flag (docs/MODEL.md section 6)."""
    g = prep.params.generator
    return {**mt.criteria(out.acc.total, out.acc.maxima, g.rated_power, g.rated_gen_speed, jnp), "flag_code": out.flag}


def traced_channels(controller, prep: Prepared):
    """``(criteria, channels)`` of a run whose ``prep.config`` records (``record_every_s`` set): the
    criteria as :func:`traced_criteria` gives them (full gradient) and the recorded channels
    ``{name: (n_records, n)}`` (the value at the first step of every record interval), as JAX arrays
    differentiable with respect to the controller's leaves (the load histories of
    ``jaxwind.dlc_tuning``)."""
    if prep.config.record_every_s is None:
        raise ValueError("traced_channels: the run records no channel; set SimConfig.record_every_s")
    out = _run_impl(prep.config, *_traced_args(controller, prep))
    return _run_criteria(out, prep), dict(out.records)


# --------------------------------------------------------------------------------------------
# The engine
# --------------------------------------------------------------------------------------------
def simulate(controller, wind=None, *, torque=None, params: Optional[TurbineParams] = None,
             faults: Optional[FaultSpec] = None, config: Optional[SimConfig] = None, key=0,
             initial_state: Optional[PlantState] = None, n_turbines: Optional[int] = None,
             turbine_ids=None, devices=None, on_progress: Optional[Callable[[float], None]] = None) -> SimResult:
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

    A long run goes in compiled segments of about ``SEGMENT_SECONDS`` (``run_segments``): Ctrl-C
    stops it within seconds, and ``on_progress(simulated_s)`` is called after each segment.
    """
    return run_planned(plan_run(controller, wind, torque=torque, params=params, faults=faults, config=config, key=key,
                                initial_state=initial_state, n_turbines=n_turbines, turbine_ids=turbine_ids,
                                devices=devices), on_progress)


class RunPlan(NamedTuple):
    """A batch ready to run (``plan_run``): its inputs checked and cast, the wind synthesised, the
    initial states trimmed, every array placed on its devices. ``run_planned`` runs it."""

    prep: Prepared
    controller: object  # the pitch controller bound to the parameters
    args: tuple  # the arguments of the compiled run (``run_segments``)


def plan_run(controller, wind=None, *, torque=None, params: Optional[TurbineParams] = None,
             faults: Optional[FaultSpec] = None, config: Optional[SimConfig] = None, key=0,
             initial_state: Optional[PlantState] = None, n_turbines: Optional[int] = None,
             turbine_ids=None, devices=None) -> RunPlan:
    """The work of ``simulate`` before its run (same arguments): ``simulate(...)`` is
    ``run_planned(plan_run(...))``. A study runner plans the next chunk while this one runs."""
    prep = prepare(controller, wind, torque=torque, params=params, faults=faults, config=config, key=key,
                   initial_state=initial_state, n_turbines=n_turbines, turbine_ids=turbine_ids)
    n = prep.n
    controller = bind(controller, prep.params_input)
    plant0, ctrl_state, torque_state = _initial_states(controller, prep)
    args = (*_cast((controller, prep.torque), prep.dtype), prep.params, prep.wind, prep.faults,
            plant0, ctrl_state, torque_state)
    wind_state, noise_keys = prep.wind_state, prep.noise_keys
    devs = _pick_devices(devices, n)
    if len(devs) > 1:
        args, wind_state, noise_keys = _shard((args, wind_state, noise_keys), n, devs)
    return RunPlan(prep, controller, (*args, wind_state, noise_keys))


def run_planned(plan: RunPlan, on_progress: Optional[Callable[[float], None]] = None) -> SimResult:
    """Run a ``RunPlan`` (``run_segments``) and gather its ``SimResult``, as ``simulate`` does."""
    prep, controller = plan.prep, plan.controller
    config, n = prep.config, prep.n
    run = run_segments(config, n, plan.args, on_progress)

    p = prep.params_input
    out = mt.finalize(run.acc, p.generator.rated_power, p.generator.rated_gen_speed, config.control_dt)
    flags = np.asarray(run.flag)
    out["flag_code"] = flags
    out["flagged"] = flags > 0
    out["flag_time_s"] = np.where(flags > 0, np.asarray(run.flag_time_s, np.float64), np.nan)
    if hasattr(controller, "derived_metrics"):
        out.update(controller.derived_metrics(out, config))
    out = mt.blank_flagged(out)
    channels = time_s = None
    if run.records is not None:
        nb_valid = int(math.ceil(config.n_steps / config.steps_per_block))
        # (channels, n, n_blocks) on the host in the run's dtype: each channel's turbine history is
        # one contiguous row (what the DELs' rainflow count reads)
        recorded = np.asarray(run.records.array)
        channels = {k: recorded[i, :, :nb_valid] for i, k in enumerate(run.records.keys_)}
        time_s = np.arange(nb_valid) * config.steps_per_block * config.control_dt
    final_np = type(run.plant)(*[np.asarray(v, np.float64) for v in run.plant])
    return SimResult(out, channels, time_s, final_np, prep.trim, config, controller, prep.torque)


def run_segments(config: SimConfig, n: int, args, on_progress: Optional[Callable[[float], None]] = None) -> RunOutput:
    """The compiled run of ``_engine``'s arguments ``args``: one scan over the whole horizon when it
    takes less than ``SEGMENT_SECONDS``, else a Python loop over compiled segments of
    ``segment_blocks`` blocks (one program for all), each finished before the next starts. Ctrl-C
    (``KeyboardInterrupt``) or the exception of a signal handler is raised between two segments,
    so a long run stops within about ``SEGMENT_SECONDS`` and leaves no computation running. The
    figures are those of the whole-horizon scan, bit for bit (tests/test_stopping.py).
    ``on_progress(simulated_s)`` is called after each segment."""
    n_blocks = int(math.ceil(config.n_steps / config.steps_per_block))
    seg = segment_blocks(n, config, device_count(args[5].rotor_speed))
    if seg >= n_blocks:
        return _run(config, *args)
    # placed like the initial plant state (``args[5]``, per turbine), as the segments return it
    carry = _sharded_like(_init(config, *args), args[5].rotor_speed, n)
    records = None
    try:
        for b0 in range(0, n_blocks, seg):
            carry, rec = _segment(config, seg, carry, jnp.int32(b0), *args)
            if rec is not None:
                records = copy_records(records, rec, b0, n_blocks)  # waits for the segment
            else:
                jax.block_until_ready(carry)
            if on_progress is not None:
                on_progress(min(b0 + seg, n_blocks) * config.steps_per_block * config.control_dt)
            _stop.check()  # a stop request that a finaliser swallowed (jaxwind._stop)
    except BaseException:  # stopped (Ctrl-C) right after a dispatch: let that segment end first
        jax.block_until_ready(carry)
        raise
    return RunOutput(carry.acc, carry.flag, carry.flag_time_s, carry.plant, records)


def copy_records(records: Optional["TurbineRecords"], rec: "TurbineRecords", b0: int, n_blocks: int) -> "TurbineRecords":
    """A run's host records (``TurbineRecords`` of ``(channels, n, n_blocks)``, made at the first
    segment) with the records of the segment that starts at block ``b0`` copied in: one copy, shard
    by shard, of rows of whole blocks (the blocks past the horizon left out)."""
    arr = rec.array
    if records is None:
        records = TurbineRecords(rec.keys_, np.empty(arr.shape[:2] + (n_blocks,), arr.dtype))
    buf, width = records.array, min(arr.shape[2], n_blocks - b0)
    for sh in arr.addressable_shards:  # one shard on one device
        buf[sh.index[0], sh.index[1], b0:b0 + width] = np.asarray(sh.data)[:, :, :width]
    return records


def device_count(x) -> int:
    """The devices the array ``x`` is spread over (1 for a host array)."""
    sharding = getattr(x, "sharding", None)
    return len(sharding.device_set) if sharding is not None else 1


def _sharded_like(carry, ref, n):
    """``carry`` with its per-turbine arrays placed as ``ref`` (a per-turbine array) is, when ``ref``
    spans two devices or more: as ``_segment`` returns them, so that the first segment runs the
    same compiled program as the others."""
    if device_count(ref) < 2 or not hasattr(ref.sharding, "mesh"):
        return carry
    return _shard(carry, n, list(ref.sharding.mesh.devices.flat))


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


# --------------------------------------------------------------------------------------------
# The stages of one control step. ``closed_loop_step`` (wind speed given -> sensors -> faults on the
# sensors -> control -> faults at the actuator -> plant) is shared by the engine and the
# linearisation of ``jaxwind.modes``; the engine adds the wind, the noise, the validity check and
# freezing, the outputs and the criteria.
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
    meas: Measurements  # what the controllers saw (noise and sensor faults included)
    pitch_ref_deg: object  # the pitch controller's output, deg
    pitch_cmd_deg: object  # what reaches the actuator, eq. (6), deg
    gen_torque_ref: object  # the torque controller's output after the limits, N m
    full_load: object  # bool, the torque controller's region after this step
    aux: dict  # the pitch controller's aux signals


class StepResult(NamedTuple):
    """What ``closed_loop_step`` returns."""

    plant: object  # the packed plant state (8, n) after the step, not yet checked for validity
    pitch_ctrl: object  # the pitch controller's state after the step
    torque_ctrl: object  # the torque controller's state after the step
    drive: object  # PitchDrive of this step, or () when the controller reads no pitch acceleration
    signals: StepSignals


class ControlOutput(NamedTuple):
    """What the pitch and torque controllers return for one sample, broadcast to the batch."""

    pitch_ctrl: object  # the pitch controller's new state
    torque_ctrl: object  # the torque controller's new state
    pitch_ref_deg: object  # deg, (n,)
    gen_torque_ref: object  # N m, (n,), after the torque limits
    full_load: object  # bool (n,), the torque controller's region after the sample
    aux: dict  # the pitch controller's aux signals


def reads_pitch_accel(controller) -> bool:
    return "pitch_accel_deg" in getattr(controller, "measured", Measurements._fields)


def wind_stage(wind, state, state0, static: bool, k, control_dt, n):
    """``(next wind state, wind speed (n,) m/s)`` at step ``k`` (docs/MODEL.md 3). A ``static`` wind
    (whose state ``sample`` never changes) samples ``state0``, a constant of the loop, and its
    carried state stays ``()``."""
    if static:
        _, v = wind.sample(state0, k, control_dt)
    else:
        state, v = wind.sample(state, k, control_dt)
    # a full-field wind's sector winds are (S, n) (jaxwind.rotor_sampling)
    return state, jnp.broadcast_to(v, (n,) if jnp.ndim(v) < 2 else (v.shape[0], n))


def noise_stage(seeds, k, channels, dtype, on: bool):
    """Standard-normal draws of the steps ``k`` for each measured channel (``None`` with the noise
    off): shape ``k.shape + (n,)``. The engine draws a whole block of steps at once, ``k`` of shape
    ``(steps, 1)``, so that each draw is computed once and stored, instead of being recomputed
    inside every fused kernel of the step that reads the measurement."""
    if not on:
        return None
    return {name: sensor_noise(seeds, k, Measurements._fields.index(name), dtype) for name in channels}


def sensor_stage(plant: PlantState, drive, wind_speed, params: TurbineParams, noise):
    """``(aero, meas)``: the aerodynamic loads at the state and the sensors' reading, true value plus
    noise (docs/MODEL.md 1.6), before any sensor fault. The measured pitch acceleration is the true
    one with the limits acting (docs/MODEL.md 4.2, first finding) when ``drive`` is carried."""
    aero = loads(plant, wind_speed, params)
    d_wr = rotor_accel(plant, aero.torque, params)
    if drive:
        _, dd_beta = pitch_motion(plant, drive.pitch_cmd_deg, drive.wn2, drive.wnxi, params)
    else:
        dd_beta = jnp.zeros_like(d_wr)
    return aero, measure(plant, d_wr, dd_beta, params, noise)


def control_stage(controller, torque, cstate, tstate, meas: Measurements, params: TurbineParams, control_dt,
                  n) -> ControlOutput:
    """One sample of the pitch controller and of the generator torque controller (docs/MODEL.md
    4.0-4.3), both from the same measurements."""
    cstate_new, pitch_ref, aux = controller.step(cstate, meas, params, control_dt)
    tstate_new, tg_ref, full_load = torque.step(tstate, meas, params, control_dt)
    return ControlOutput(cstate_new, tstate_new, jnp.broadcast_to(pitch_ref, (n,)), jnp.broadcast_to(tg_ref, (n,)),
                         jnp.broadcast_to(full_load, (n,)), aux)


def actuation_stage(faults: FaultSpec, pitch_ref_deg, t, params: TurbineParams, n) -> PitchDrive:
    """Faults at the actuator at time ``t``: the command that reaches it (the ``"pitch_command"``
    kinds, eq. (6) ``rho_eff*beta_ref + bias``) and its dynamics (the ``"actuator"`` kinds, eq. (5))."""
    cmd = fl.apply_pitch_command(faults, pitch_ref_deg, t, params)
    dyn = fl.actuator_dynamics(faults, t, params)
    return PitchDrive(jnp.broadcast_to(cmd, (n,)), jnp.broadcast_to(dyn.wn2, (n,)), jnp.broadcast_to(dyn.wnxi, (n,)))


def plant_stage(x, inputs: PlantInputs, params: TurbineParams, dt, n_sub: int, aero=None):
    """``n_sub`` RK4 steps of ``dt`` with the inputs held and the state limits after each (docs/MODEL.md
    5) on the packed state ``(8, n)``; the first step reuses ``aero``, the loads at ``x``."""
    x_new = rk4_step_packed(x, inputs, params, dt, aero)
    if n_sub > 1:
        x_new = jax.lax.fori_loop(1, n_sub, lambda _, s: rk4_step_packed(s, inputs, params, dt), x_new)
    return x_new


def closed_loop_step(controller, torque, params, x, cstate, tstate, drive, wind_speed, faults, t, noise,
                     control_dt, dt, n_sub) -> StepResult:
    """One control step for a batch (docs/MODEL.md 5): sensors (``sensor_stage``), sensor faults
    (``faults.apply_sensors``), pitch and torque control (``control_stage``), the faults at the
    actuator (``actuation_stage``), then ``n_sub`` RK4 steps of ``dt`` (``plant_stage``). ``x`` is the
    packed plant state ``(8, n)``, ``drive`` the ``PitchDrive`` of the last step (or ``()`` when the
    controller reads no pitch acceleration), ``faults`` the (broadcast) ``FaultSpec`` and ``t`` the time
    (s) at the start of the step, ``noise`` a dict of standard-normal draws per measured channel (or
    ``None``). The plant state in the result is not yet checked for validity."""
    n = x.shape[-1]
    plant = unpack_state(x, params)
    if params.rotor_sampling is not None:
        # the blades' winds at the step's azimuth, their mean held over the step as the wind is
        wind_speed = rotor_wind(wind_speed, plant.azimuth, params)
    aero, meas = sensor_stage(plant, drive, wind_speed, params, noise)
    meas = fl.apply_sensors(faults, meas, t, params)
    ctl = control_stage(controller, torque, cstate, tstate, meas, params, control_dt, n)
    act = actuation_stage(faults, ctl.pitch_ref_deg, t, params, n)
    inputs = PlantInputs(wind_speed, act.pitch_cmd_deg, ctl.gen_torque_ref, act.wn2, act.wnxi)
    x_new = plant_stage(x, inputs, params, dt, n_sub, aero)
    signals = StepSignals(aero, meas, ctl.pitch_ref_deg, act.pitch_cmd_deg, ctl.gen_torque_ref, ctl.full_load,
                          ctl.aux)
    return StepResult(x_new, ctl.pitch_ctrl, ctl.torque_ctrl, act if drive else (), signals)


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


def validity_stage(controller, step: StepResult, params: TurbineParams):
    """The flag code of the step (int32 (n,), 0 when valid; ``metrics.FLAG_REASONS``): the controller's
    cause (a sign reversal, a non-finite output) precedes the plant's consequences of the same step."""
    plant_code = _validity(step.plant, step.signals.aero, params)
    if hasattr(controller, "flag_code"):
        ctrl_code = controller.flag_code(step.pitch_ctrl, step.signals.pitch_ref_deg)
    else:
        ctrl_code = jnp.where(jnp.isfinite(step.signals.pitch_ref_deg), 0, 7)
    return jnp.where(ctrl_code > 0, ctrl_code, plant_code).astype(jnp.int32)


def _where_tree(mask, a, b):
    """``where(mask, a, b)`` leaf by leaf, the per-turbine mask broadcast over trailing axes."""
    def one(x, y):
        m = mask.reshape(mask.shape + (1,) * (jnp.ndim(x) - 1)) if jnp.ndim(x) > 1 else mask
        return jnp.where(m, x, y)

    return jax.tree_util.tree_map(one, a, b)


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


def freeze_stage(carry: Carry, step: StepResult, code, alive, in_horizon, t) -> Carry:
    """The carry after the step: a turbine that is valid, in the horizon and not yet flagged takes
    the step; one whose step is invalid is flagged (code and time ``t``) and, like every flagged one,
    stays frozen at its last valid state. The wind and the criteria are left to their stages."""
    # ``newly`` and ``keep`` through a conditional on ``in_horizon``: its operands are computed once and
    # stored, where XLA's fusion would otherwise recompute the whole validity test (the controller's
    # and the plant's: transcendental functions of the new state) inside each select below
    newly, keep = jax.lax.cond(in_horizon, lambda a, c: (a & (c > 0), a & (c == 0)),
                               lambda a, c: (jnp.zeros_like(a), jnp.zeros_like(a)), alive, code)
    flag = jnp.where(newly, code, carry.flag)
    flag_t = jnp.where(newly, t, carry.flag_time_s)
    # field by field (an (n_states, n) array in the carry ran slower: XLA copies it every step)
    plant = type(carry.plant)(*[jnp.where(keep, step.plant[i], f) for i, f in enumerate(carry.plant)])
    return carry._replace(plant=plant, pitch_ctrl=_where_tree(keep, step.pitch_ctrl, carry.pitch_ctrl),
                          torque_ctrl=_where_tree(keep, step.torque_ctrl, carry.torque_ctrl),
                          drive=_where_tree(keep, step.drive, carry.drive), flag=flag, flag_time_s=flag_t)


def observation(plant: PlantState, out: PlantOutputs, params: TurbineParams, full_load, region_switch):
    """What the criteria read at the start of the step (docs/MODEL.md 6): true values, not measured."""
    g, pp = params.generator, params.pitch
    return mt.Observation(
        power_error=out.gen_power - g.rated_power,
        torsion_rate=out.torsion_rate,
        gen_speed_error=plant.gen_speed - g.rated_gen_speed,
        gen_speed=plant.gen_speed,
        pitch_deg=plant.pitch_deg,
        pitch_rate_deg=plant.pitch_rate_deg,
        gen_power=out.gen_power,
        at_pitch_limit=(plant.pitch_deg <= pp.min_deg) | (plant.pitch_deg >= pp.max_deg),
        at_rate_limit=jnp.abs(plant.pitch_rate_deg) >= pp.rate_max_deg * (1 - 1e-6),
        at_torque_limit=(plant.gen_torque >= params.gen_torque_max * (1 - 1e-6))
        | (plant.gen_torque <= params.generator.torque_min),
        full_load=full_load,
        region_switch=region_switch,
        gen_speed_ratio=plant.gen_speed / g.rated_gen_speed,
    )


def criteria_stage(acc, obs, aux, t, config: SimConfig, counted):
    """The running criteria with this step folded in (``metrics.update``): the evaluation and
    ultimate-bound windows by ``t``, only the ``counted`` turbines (alive and in the horizon)."""
    in_eval = t >= config.eval_start_s
    acc = mt.update(acc, obs, aux, in_eval, t >= config.ultimate_start, counted, config.control_dt)
    return mt.update_endpoint(acc, obs, t, counted & in_eval, config.endpoint, config.control_dt)


def record_stage(wind_speed, plant: PlantState, out: PlantOutputs, sig: StepSignals, full_load, aux,
                 channels, dtype):
    """The recorded channels of the step (``CHANNELS`` and the aux signals; only ``channels`` if given)."""
    rec = {
        "wind_speed": wind_speed if jnp.ndim(wind_speed) < 2 else jnp.mean(wind_speed, axis=0),
        "rotor_speed": plant.rotor_speed, "gen_speed": plant.gen_speed,
        "pitch_deg": plant.pitch_deg, "pitch_ref_deg": sig.pitch_ref_deg, "gen_torque": plant.gen_torque,
        "gen_power": out.gen_power, "torsion_rate": out.torsion_rate, "tower_velocity": plant.tower_velocity,
        "tower_position": plant.tower_position, "pitch_rate_deg": plant.pitch_rate_deg,
        "gen_torque_ref": sig.gen_torque_ref, "aero_torque": sig.aero.torque, "tsr": sig.aero.tsr,
        "gen_speed_meas": sig.meas.gen_speed, "pitch_cmd_deg": sig.pitch_cmd_deg,
        "shaft_torque": out.shaft_torque, "tower_base_moment": out.tower_base_moment,
        "full_load": full_load.astype(dtype), "pitch_meas_deg": sig.meas.pitch_deg, "thrust": sig.aero.thrust,
        **aux,
    }
    return rec if channels is None else {k: rec[k] for k in channels}


@jax.tree_util.register_pytree_node_class
class Records(Mapping):
    """The recorded channels of a run, one array ``(..., channels, n)`` (``keys_`` name the channels),
    read like a dict ``{channel: (..., n)}``. The engine writes a step's channels with one update
    of one array instead of one per channel (which, for a single turbine, cost more than its step)."""

    __slots__ = ("keys_", "array")

    def __init__(self, keys, array):
        self.keys_ = tuple(keys)
        self.array = array

    def __getitem__(self, key):
        return self.array[..., self.keys_.index(key), :]

    def __iter__(self):
        return iter(self.keys_)

    def __len__(self):
        return len(self.keys_)

    def tree_flatten(self):
        return (self.array,), self.keys_

    @classmethod
    def tree_unflatten(cls, keys, children):
        return cls(keys, children[0])


@jax.tree_util.register_pytree_node_class
class TurbineRecords(Records):
    """The recorded channels as the compiled programs ``_run`` and ``_segment`` return them, one
    array ``(channels, n, n_blocks)``: each channel's history of a turbine is one row, so that the
    host reads it without a transpose; ``records[key]`` is ``(n, n_blocks)``."""

    __slots__ = ()

    def __getitem__(self, key):
        return self.array[self.keys_.index(key)]


def _turbine_major(rec: Optional[Records]) -> Optional[TurbineRecords]:
    """Records of ``(n_blocks, channels, n)`` turbine-major (``TurbineRecords``); None stays None."""
    return None if rec is None else TurbineRecords(rec.keys_, jnp.transpose(rec.array, (1, 2, 0)))


class RunOutput(NamedTuple):
    """What the compiled run returns."""

    acc: object  # metrics.Accumulator after the last block
    flag: object  # int32 (n,)
    flag_time_s: object  # (n,)
    plant: object  # the final PlantState
    records: object  # Records (n_blocks, channels, n) when recording (TurbineRecords from _run, _segment), else None


def _engine(config: SimConfig, controller, torque, params, wind, faults, plant0, ctrl0, torque0, wind_state0,
            noise_keys):
    """``(carry0, block)``: the initial carry of a run and ``block(carry, b) -> (carry, records)``, the
    ``b``-th block of ``steps_per_block`` control steps (traced; shared by the whole-horizon scan and
    the segments of a long run)."""
    n = plant0.rotor_speed.shape[0]
    dtype = plant0.rotor_speed.dtype
    ts = config.control_dt
    n_steps = config.n_steps
    bsteps = config.steps_per_block
    recording = config.record_every_s is not None
    p = params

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
    drive0 = ()
    if reads_pitch_accel(controller):
        dyn0 = fl.actuator_dynamics(faults, jnp.asarray(0.0, dtype), p)
        drive0 = PitchDrive(plant0.pitch_deg, jnp.broadcast_to(dyn0.wn2, (n,)), jnp.broadcast_to(dyn0.wnxi, (n,)))

    # A wind state that ``sample`` returns unchanged (a precomputed series) stays out of the carry, so
    # the backward pass does not store a copy of it per block (it would dominate the memory).
    probe, _ = wind.sample(wind_state0, jnp.int32(0), ts)
    static_wind = all(a is b for a, b in zip(jax.tree_util.tree_leaves(probe),
                                             jax.tree_util.tree_leaves(wind_state0)))

    # only the channels that the controllers read carry (and cost) noise
    measured = sorted(set(getattr(controller, "measured", Measurements._fields))
                      | set(getattr(torque, "measured", ("gen_speed",))))
    noise_seeds = seeds_from_keys(noise_keys)

    def one_step(carry: Carry, k, noise):
        t = k.astype(dtype) * ts
        wind_state, v = wind_stage(wind, carry.wind, wind_state0, static_wind, k, ts, n)
        step = closed_loop_step(controller, torque, p, pack_state(carry.plant), carry.pitch_ctrl, carry.torque_ctrl,
                                carry.drive, v, faults, t, noise, ts, config.dt, config.substeps)
        sig = step.signals
        aux = sig.aux
        if hasattr(controller, "plant_diagnostics"):
            # report-only quantities that need the true plant (never fed back to the controller)
            aux = {**aux, **controller.plant_diagnostics(carry.pitch_ctrl, sig.meas, carry.plant, sig.aero, p)}
        aux = {kk: jnp.broadcast_to(aux[kk], (n,)).astype(dtype) for kk in aux_keys}

        alive = carry.flag == 0
        in_horizon = k < n_steps
        code = validity_stage(controller, step, p)
        nxt = freeze_stage(carry, step, code, alive, in_horizon, t)

        # outputs and criteria of the state at the start of the step
        out = plant_outputs(carry.plant, p)
        torque_full = getattr(carry.torque_ctrl, "full_load", sig.full_load)
        obs = observation(carry.plant, out, p, torque_full, sig.full_load != torque_full)
        acc = criteria_stage(carry.acc, obs, aux, t, config, alive & in_horizon)
        rec = None
        if recording:
            rec = record_stage(v, carry.plant, out, sig, torque_full, aux, config.channels, dtype)
        return nxt._replace(wind=wind_state, acc=acc), rec

    names = (config.channels if config.channels is not None else CHANNELS + aux_keys) if recording else ()
    if config.checkpoint:
        # Each step recomputed in its own backward step too: the inner scan's backward pass then
        # stores one carry per step instead of every intermediate of the step, and the step's
        # transpose runs on values it has just computed. At 600 s (16 and 128 turbines, IBC) this
        # about halved the CPU time of a reverse-mode gradient (studies/tuning_benchmark.py costs).
        one_step = jax.checkpoint(one_step, prevent_cse=False)

    def block(carry: Carry, b):
        js = jnp.arange(bsteps, dtype=jnp.int32)
        # the block's sensor noise, drawn in one pass ((steps, n) per channel) and read step by step
        noise = noise_stage(noise_seeds, (b * bsteps + js)[:, None], measured, dtype, config.noise)
        if recording:
            def inner(c, xs):
                state, rec = c
                j, nz = xs
                state, r = one_step(state, b * bsteps + j, nz)
                rec = jnp.where(j == 0, jnp.stack([r[kk] for kk in names]), rec)
                return (state, rec), None

            rec0 = jnp.zeros((len(names), n), dtype)
            (carry, rec), _ = _scan(inner, (carry, rec0), (js, noise))
            rec = Records(names, rec)
        else:
            def inner(state, xs):
                j, nz = xs
                state, _ = one_step(state, b * bsteps + j, nz)
                return state, None

            carry, _ = _scan(inner, carry, (js, noise))
            rec = None
        return carry._replace(acc=mt.fold_block(carry.acc)), rec

    if config.checkpoint:
        block = jax.checkpoint(block)
    carry0 = Carry(plant0, ctrl0, torque0, () if static_wind else wind_state0, drive0, mt.init(n, dtype, aux_keys),
                   jnp.zeros((n,), jnp.int32), jnp.zeros((n,), dtype))
    return carry0, block


def _run_impl(config: SimConfig, controller, torque, params, wind, faults, plant0, ctrl0, torque0,
              wind_state0, noise_keys) -> RunOutput:
    """The whole horizon as one scan over its blocks (docs/MODEL.md 5)."""
    carry0, block = _engine(config, controller, torque, params, wind, faults, plant0, ctrl0, torque0, wind_state0,
                            noise_keys)
    n_blocks = int(math.ceil(config.n_steps / config.steps_per_block))
    carry, records = _scan(block, carry0, jnp.arange(n_blocks, dtype=jnp.int32))
    return RunOutput(carry.acc, carry.flag, carry.flag_time_s, carry.plant, records)


def _init_impl(config: SimConfig, *args):
    """The initial carry of a run of ``_engine``'s arguments."""
    return _engine(config, *args)[0]


def _segment_impl(config: SimConfig, n_blocks: int, carry: Carry, b0, *args):
    """Blocks ``b0 .. b0 + n_blocks - 1`` of a run from ``carry`` (``args`` as for ``_engine``): the
    carry after them and their records. Blocks past the horizon change nothing (every step there is
    outside it, as in the last block of a whole-horizon scan)."""
    _, block = _engine(config, *args)
    return _scan(block, carry, b0 + jnp.arange(n_blocks, dtype=jnp.int32))


def _host_run_impl(config: SimConfig, *args) -> RunOutput:
    """``_run_impl`` with its records turbine-major (``TurbineRecords``), as the host reads them."""
    out = _run_impl(config, *args)
    return out._replace(records=_turbine_major(out.records))


def _host_segment_impl(config: SimConfig, n_blocks: int, carry: Carry, b0, *args):
    """``_segment_impl`` with its records turbine-major (``TurbineRecords``)."""
    carry, rec = _segment_impl(config, n_blocks, carry, b0, *args)
    return carry, _turbine_major(rec)


_run = jax.jit(_host_run_impl, static_argnums=(0,))
_init = jax.jit(_init_impl, static_argnums=(0,))
_segment = jax.jit(_host_segment_impl, static_argnums=(0, 1))
