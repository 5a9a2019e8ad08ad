"""Free-wind models (MODEL.md section 3): one rotor-effective wind speed per turbine.

A wind model is a pytree with

- ``n_turbines``: the batch size it implies, or ``None`` when it is shared by all turbines;
- ``validate(duration_s)``: raise ``ValueError`` naming the field if it cannot serve the run;
- ``init(keys, n_turbines, n_steps, dt, dtype) -> state``: set-up (``keys`` are per-turbine PRNG
  keys of shape ``(n,)``), outside the time loop;
- ``sample(state, step, dt) -> (state, wind_speed)``: the speed (m/s) held over control step
  ``step`` (time ``step*dt``), inside the scan.
"""

from __future__ import annotations

from pathlib import Path
from typing import Tuple

import jax.numpy as jnp
import numpy as np

from ._pytree import pytree_dataclass, static_field


def _as_speed(name, value):
    v = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite (m/s), got {value}")
    if np.any(v < 0):
        raise ValueError(f"{name} must be >= 0 m/s, got {value}")
    return v


@pytree_dataclass
class ConstantWind:
    """Constant wind ``wind_speed`` (m/s), a scalar or one value per turbine."""

    wind_speed: float = 18.0

    @property
    def n_turbines(self):
        shape = np.shape(self.wind_speed)
        return shape[0] if shape else None

    def validate(self, duration_s):
        v = _as_speed("wind_speed", self.wind_speed)
        if np.ndim(v) > 1:
            raise ValueError(f"wind_speed must be a scalar or a 1-D array, got shape {np.shape(v)}")

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        return jnp.broadcast_to(jnp.asarray(self.wind_speed, dtype), (n_turbines,))

    def sample(self, state, step, dt):
        return state, state


@pytree_dataclass
class TimeSeriesWind:
    """A wind time series: ``time_s`` (M,) non-decreasing, ``wind_speed`` (M,) or (n, M).

    ``interp`` is ``"linear"`` (straight lines between samples; a repeated time makes a step) or
    ``"hold"`` (each sample held until the next). Steps, ramps and a user's record are all this.
    """

    time_s: np.ndarray
    wind_speed: np.ndarray
    interp: str = static_field("linear")

    @property
    def n_turbines(self):
        shape = np.shape(self.wind_speed)
        return shape[0] if len(shape) == 2 else None

    def validate(self, duration_s):
        t = np.asarray(self.time_s, dtype=float)
        v = _as_speed("wind_speed", self.wind_speed)
        if self.interp not in ("linear", "hold"):
            raise ValueError(f"wind interp must be 'linear' or 'hold', got {self.interp!r}")
        if t.ndim != 1 or t.size < 1:
            raise ValueError("wind time_s must be a 1-D array with at least one sample")
        if v.shape[-1] != t.size or v.ndim > 2:
            raise ValueError(f"wind_speed must have shape (M,) or (n, M) with M = len(time_s) = {t.size}, "
                             f"got {v.shape}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
            raise ValueError("wind time_s must be finite and non-decreasing")
        if t[0] > 0 + 1e-9 or t[-1] < duration_s - 1e-9:
            raise ValueError(
                f"wind time series covers [{t[0]:g}, {t[-1]:g}] s but the run needs [0, {duration_s:g}] s"
            )

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        t = np.asarray(self.time_s, dtype=float)
        if t.size == 1:
            t = np.array([t[0], t[0] + 1.0])
            v = np.stack([np.asarray(self.wind_speed, float)] * 2, axis=-1)
        else:
            v = np.asarray(self.wind_speed, dtype=float)
        # times in units of control steps, so that the comparison with the step index is exact
        tau = np.round(t / dt, 6)
        v = np.broadcast_to(v, (n_turbines, t.size))
        return jnp.asarray(tau, dtype), jnp.asarray(v, dtype)

    def sample(self, state, step, dt):
        tau, v = state
        k = step.astype(tau.dtype)
        i = jnp.clip(jnp.searchsorted(tau, k, side="right") - 1, 0, tau.shape[0] - 2)
        v0 = jnp.take(v, i, axis=1)
        v1 = jnp.take(v, i + 1, axis=1)
        if self.interp == "hold":
            speed = jnp.where(k >= tau[i + 1], v1, v0)
        else:
            t0, t1 = tau[i], tau[i + 1]
            w = jnp.clip((k - t0) / jnp.maximum(t1 - t0, 1e-9), 0.0, 1.0)
            speed = v0 + w * (v1 - v0)
        return state, speed


@pytree_dataclass
class SumWind:
    """The sum of wind models, e.g. a mean profile plus turbulence."""

    components: Tuple

    @property
    def n_turbines(self):
        sizes = {c.n_turbines for c in self.components} - {None}
        if len(sizes) > 1:
            raise ValueError(f"wind components disagree on the number of turbines: {sorted(sizes)}")
        return sizes.pop() if sizes else None

    def validate(self, duration_s):
        if not self.components:
            raise ValueError("SumWind needs at least one component")
        for c in self.components:
            c.validate(duration_s)

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        import jax

        return tuple(c.init(jax.vmap(lambda k, j=j: jax.random.fold_in(k, j))(keys), n_turbines,
                            n_steps, dt, dtype) for j, c in enumerate(self.components))

    def sample(self, state, step, dt):
        speeds, states = [], []
        for c, s in zip(self.components, state):
            s, v = c.sample(s, step, dt)
            states.append(s)
            speeds.append(v)
        return tuple(states), sum(speeds[1:], speeds[0])


def step_wind(times_s, speeds) -> TimeSeriesWind:
    """Piecewise-constant wind: ``speeds[i]`` from ``times_s[i]`` on, the last one forever."""
    t = np.asarray(times_s, float)
    v = np.asarray(speeds, float)
    if t.ndim != 1 or v.shape[-1:] != t.shape or t.size == 0:
        raise ValueError("step_wind needs 1-D times_s and speeds of matching length")
    t = np.append(t, max(1e7, t[-1] + 1.0))
    v = np.concatenate([v, v[..., -1:]], axis=-1)
    return TimeSeriesWind(t, v, interp="hold")


def ramp_wind(t_start, t_end, v_start, v_end, duration_s) -> TimeSeriesWind:
    """Constant ``v_start``, a linear ramp over ``[t_start, t_end]``, then ``v_end``."""
    t = np.array([0.0, t_start, t_end, max(duration_s, t_end)])
    return TimeSeriesWind(t, np.array([v_start, v_start, v_end, v_end], float), interp="linear")


def load_wind_file(path, interp: str = "linear") -> TimeSeriesWind:
    """Read a CSV with columns ``time_s, wind_speed`` (``#`` comments allowed)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"wind file {path} does not exist")
    try:
        df = pd.read_csv(path, comment="#")
    except Exception as exc:
        raise ValueError(f"wind file {path}: cannot read CSV: {exc}") from None
    df.columns = [str(c).strip().lower() for c in df.columns]
    for col in ("time_s", "wind_speed"):
        if col not in df.columns:
            raise ValueError(f"wind file {path}: missing column {col!r} (columns: {list(df.columns)})")
    try:
        t = df["time_s"].astype(float).to_numpy()
        v = df["wind_speed"].astype(float).to_numpy()
    except ValueError as exc:
        raise ValueError(f"wind file {path}: non-numeric value ({exc})") from None
    if t.size == 0:
        raise ValueError(f"wind file {path}: no rows")
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError(f"wind file {path}: column time_s must be finite and non-decreasing")
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f"wind file {path}: column wind_speed must be finite and >= 0 m/s")
    return TimeSeriesWind(t, v, interp=interp)
