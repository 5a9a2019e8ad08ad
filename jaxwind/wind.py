"""Free-wind models (docs/MODEL.md section 3): one rotor-effective wind speed per turbine.

A wind model is a pytree with

- ``n_turbines``: the batch size it implies, or ``None`` when it is shared by all turbines;
- ``validate(duration_s)``: raise ``ValueError`` naming the field if it cannot serve the run;
- ``init(keys, n_turbines, n_steps, dt, dtype) -> state``: set-up (``keys`` are per-turbine PRNG
  keys of shape ``(n,)``), outside the time loop;
- ``sample(state, step, dt) -> (state, wind_speed)``: the speed (m/s) held over control step
  ``step`` (time ``step*dt``), inside the scan.

Deterministic profiles: :class:`ConstantWind`, :class:`TimeSeriesWind` (steps, ramps, a user's
record), :class:`GustWind` (the IEC extreme operating gust shape), and :class:`SumWind` of any of
them. Turbulence (IEC 61400-1 ed. 3 normal turbulence model, Kaimal spectrum; docs/MODEL.md section 3),
zero-mean components to add to a mean profile:

- :class:`KaimalTurbulence`: spectral synthesis (inverse real FFT, random phases, optional
  Rayleigh amplitudes) on a coarse grid, linearly interpolated to the control step;
- :class:`FilterTurbulence`: white noise drawn inside the scan and shaped by a rational filter
  (a state-space fit of the Kaimal spectrum, or the benchmark's second-order filter); memory does
  not grow with the horizon.

Both can be rotor-averaged with the disk coherence of docs/MODEL.md section 3. :func:`turbulent_wind`
builds "mean + turbulence" from an IEC class or a turbulence intensity. Each turbine's series is
a function of its own key only (bit-identical whatever batch or chunk it runs in): all
per-turbine set-up runs either in one fixed-shape compiled program per chunk of turbines or in
host float64 code once per distinct parameter set, never in code whose shape depends on the batch
(XLA may compile the same elementwise formula differently for different shapes, e.g. a scalar
broadcast against a batch, and differ in the last bit); ``sample`` is elementwise along the
turbine axis with sums in a fixed order (checked bit-identical for batches of 1 to 1,000).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import NamedTuple, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _io
from ._pytree import fingerprint, pytree_dataclass, static_field
from ._random import counter_normal, seeds_from_keys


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
    #: draws nothing at random (the engine's start: a deterministic wind below the lowest operating
    #: point is an error, a random one starts at it)
    deterministic = True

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
    deterministic = True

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
                f"wind time_s covers [{t[0]:g}, {t[-1]:g}] s but the run needs [0, {duration_s:g}] s: "
                f"time_s must start at <= 0 s and end at >= duration_s = {duration_s:g} s"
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
    def deterministic(self) -> bool:
        return all(getattr(c, "deterministic", False) for c in self.components)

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


@pytree_dataclass
class FieldWind:
    """A full-field wind as the blades sample it (``jaxwind.rotor_sampling``): ``time_s`` (M,) and
    ``sector_speed`` (S, M) or (n, S, M), m/s: sector ``j`` is the wind along a blade pointing at
    azimuth ``2*pi*j/S`` (0 = up), the area-weighted mean of the field on it (``field_sector_winds``).
    ``sample`` returns ``(S, n)``, linear in time; the turbine needs ``params.rotor_sampling``. Its
    rotor average (the mean over the sectors) is what a rigid-disk model would see."""

    time_s: np.ndarray
    sector_speed: np.ndarray
    deterministic = True

    @property
    def n_turbines(self):
        shape = np.shape(self.sector_speed)
        return shape[0] if len(shape) == 3 else None

    def validate(self, duration_s):
        t = np.asarray(self.time_s, dtype=float)
        v = _as_speed("sector_speed", self.sector_speed)
        if t.ndim != 1 or t.size < 2:
            raise ValueError("wind time_s must be a 1-D array with at least two samples")
        if v.ndim not in (2, 3) or v.shape[-1] != t.size or v.shape[-2] < 3:
            raise ValueError(f"sector_speed must have shape (S, M) or (n, S, M) with S >= 3 sectors and "
                             f"M = len(time_s) = {t.size}, got {v.shape}")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError("wind time_s must be finite and increasing")
        if t[0] > 1e-9 or t[-1] < duration_s - 1e-9:
            raise ValueError(f"wind time_s covers [{t[0]:g}, {t[-1]:g}] s but the run needs [0, {duration_s:g}] s")

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        t = np.asarray(self.time_s, dtype=float)
        v = np.asarray(self.sector_speed, dtype=float)
        v = np.broadcast_to(v, (n_turbines,) + v.shape[-2:])
        return jnp.asarray(np.round(t / dt, 6), dtype), jnp.asarray(v, dtype)

    def sample(self, state, step, dt):
        tau, v = state
        k = step.astype(tau.dtype)
        i = jnp.clip(jnp.searchsorted(tau, k, side="right") - 1, 0, tau.shape[0] - 2)
        w = jnp.clip((k - tau[i]) / jnp.maximum(tau[i + 1] - tau[i], 1e-9), 0.0, 1.0)
        v0 = jnp.take(v, i, axis=2)
        v1 = jnp.take(v, i + 1, axis=2)
        return state, jnp.transpose(v0 + w * (v1 - v0))


#: Sectors and radial stations of ``field_sector_winds`` (5 deg; stations at the midpoints of equal
#: annuli' radii from 10 % of the radius to the tip).
FIELD_SECTORS = 72
FIELD_STATIONS = 9


def field_sector_winds(field, rotor_radius_m, n_sectors: int = FIELD_SECTORS, n_stations: int = FIELD_STATIONS,
                       source=""):
    """``(S, nt)``: a TurbSim field's u (``openfast.TurbSimField``) along a blade pointing at each of
    ``n_sectors`` azimuths (0 = up, then towards +y), the mean of bilinear samples at ``n_stations``
    radii between 0.1 R and R weighted by their radius (area weights: the mean over the sectors is the
    disk average)."""
    y, z = np.asarray(field.y_m, float), np.asarray(field.z_m, float)
    if y.size < 2 or z.size < 2:
        raise ValueError(f"wind file {source}: a field needs at least 2x2 grid points for rotational sampling")
    r = float(rotor_radius_m)
    edges = np.linspace(0.1 * r, r, n_stations + 1)
    radii = 0.5 * (edges[1:] + edges[:-1])
    weights = radii / radii.sum()
    psi = 2 * np.pi * np.arange(n_sectors) / n_sectors
    py = radii[None, :] * np.sin(psi)[:, None]
    pz = field.hub_height_m + radii[None, :] * np.cos(psi)[:, None]
    if py.min() < y[0] - 1e-6 or py.max() > y[-1] + 1e-6 or pz.min() < z[0] - 1e-6 or pz.max() > z[-1] + 1e-6:
        raise ValueError(f"wind file {source}: the rotor (radius {r:g} m at {field.hub_height_m:g} m) reaches beyond "
                         f"the grid (y in [{y[0]:g}, {y[-1]:g}] m, z in [{z[0]:g}, {z[-1]:g}] m)")
    iy = np.clip(np.searchsorted(y, py) - 1, 0, y.size - 2)
    iz = np.clip(np.searchsorted(z, pz) - 1, 0, z.size - 2)
    wy = np.clip((py - y[iy]) / (y[iy + 1] - y[iy]), 0.0, 1.0)
    wz = np.clip((pz - z[iz]) / (z[iz + 1] - z[iz]), 0.0, 1.0)
    u = np.asarray(field.u_m_s, float)  # (nt, ny, nz)
    out = np.zeros((n_sectors, u.shape[0]))
    for dy_, fy in ((0, 1 - wy), (1, wy)):
        for dz_, fz in ((0, 1 - wz), (1, wz)):
            vals = u[:, iy + dy_, iz + dz_]  # (nt, S, stations)
            out += np.einsum("tsk,sk,k->st", vals, fy * fz, weights)
    return out


#: Azimuths and radii of ``iec_field_wind``'s points (a polar grid on the rotor disk: 24 sectors of 15
#: deg, 3 radii at the midpoints of equal-width annuli from 0.1 R to R) and its time step (s): the
#: field resolves 12P in azimuth and 2.5 Hz in time.
IEC_FIELD_SECTORS = 24
IEC_FIELD_RADII = 3
IEC_FIELD_DT = 0.2


def _iec_field_factors(mean_speed, points, n_freq, dt, length_scale):
    """``(n_freq, P, P)``: the lower Cholesky factors of the cross-spectral matrices of IEC 61400-1
    ed. 3 (Kaimal u spectrum over the unit variance, exponential coherence ``exp(-12*sqrt((f*d/V)**2 +
    (0.12*d/Lc)**2))``, ``Lc = length_scale``) at the points ``(P, 2)`` (m), per rFFT frequency of a
    record of ``2*(n_freq - 1)`` samples of ``dt``, in (m/s)^2/Hz for sigma = 1."""
    n = 2 * (n_freq - 1)
    f = np.fft.rfftfreq(n, dt)
    d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    psd = 4.0 * length_scale / mean_speed / (1.0 + 6.0 * f * length_scale / mean_speed) ** (5.0 / 3.0)
    coh = np.exp(-12.0 * np.sqrt((f[:, None, None] * d / mean_speed) ** 2 + (0.12 * d / length_scale) ** 2))
    m = psd[:, None, None] * coh
    m[0] = 0.0
    m += 1e-12 * np.eye(len(points))[None] * np.maximum(psd, 1e-12)[:, None, None]
    return np.linalg.cholesky(m)


def iec_field_wind(mean_speed, turbulence="B", *, duration_s, key=0, rotor_radius=63.0, hub_height=90.0,
                   shear_exponent=0.2, ti=None, length_scale=340.2) -> FieldWind:
    """jaxwind's own full-field turbulence as the blades sample it, a ``FieldWind`` (one per turbine).

    Veers' method on a polar grid of the rotor (``IEC_FIELD_SECTORS`` azimuths x ``IEC_FIELD_RADII``
    radii): at each frequency, the cross-spectral matrix of the IEC 61400-1 ed. 3 normal turbulence
    model (Kaimal u spectrum, ``sigma`` of the class or ``ti``; the exponential coherence with
    ``Lc = 8.1*42 m``, ``length_scale``) factored by Cholesky, times unit complex Gaussians of the
    turbine's own key, then an inverse rFFT; plus the mean ``V*(z/H)**alpha`` (the normal wind profile,
    ``shear_exponent``). Each sector wind is the radius-weighted mean over the radii of its azimuth (as
    ``field_sector_winds`` does for a TurbSim field). ``mean_speed`` per turbine or one for all (m/s);
    ``key`` an int or PRNG key: turbine ``i``'s field depends on ``fold_in(key, i)`` only."""
    v = np.atleast_1d(np.asarray(mean_speed, dtype=float))
    if v.ndim != 1 or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"mean_speed must be finite and > 0 m/s, got {mean_speed!r}")
    if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be a finite number > 0 s, got {duration_s!r}")
    sigma = _sigma_from(v, turbulence if ti is None else None, ti)
    n_t = int(math.ceil(duration_s / IEC_FIELD_DT)) + 2
    n_t += n_t % 2
    n_freq = n_t // 2 + 1
    edges = np.linspace(0.1 * rotor_radius, rotor_radius, IEC_FIELD_RADII + 1)
    radii = 0.5 * (edges[1:] + edges[:-1])
    psi = 2 * np.pi * np.arange(IEC_FIELD_SECTORS) / IEC_FIELD_SECTORS
    y = (radii[None, :] * np.sin(psi)[:, None]).ravel()
    z = (radii[None, :] * np.cos(psi)[:, None]).ravel()  # above the hub
    points = np.stack([y, z], axis=-1)
    weights = radii / radii.sum()
    profile = ((hub_height + z) / hub_height) ** shear_exponent
    base = jax.random.key(int(key)) if isinstance(key, (int, np.integer)) else key
    df = 1.0 / (n_t * IEC_FIELD_DT)
    out = np.empty((v.size, IEC_FIELD_SECTORS, n_t))
    factors = {}
    for i in range(v.size):
        if v[i] not in factors:
            factors[v[i]] = _iec_field_factors(v[i], points, n_freq, IEC_FIELD_DT, length_scale)
        h = factors[v[i]]
        seed = np.asarray(jax.random.key_data(jax.random.fold_in(base, i))).astype(np.uint64)
        rng = np.random.default_rng(seed)
        xi = (rng.standard_normal((n_freq, len(points))) + 1j * rng.standard_normal((n_freq, len(points)))) / math.sqrt(2)
        spec = np.einsum("fpq,fq->fp", h, xi) * math.sqrt(df / 2.0) * n_t
        u = np.fft.irfft(spec, n=n_t, axis=0)  # (n_t, P), unit sigma
        u *= sigma[i]
        field = v[i] * profile[None, :] + u
        out[i] = np.einsum("tsk,k->st", field.reshape(n_t, IEC_FIELD_SECTORS, IEC_FIELD_RADII), weights)
    if np.any(out < 0):
        raise ValueError("iec_field_wind: the along-wind speed falls below 0 m/s; use a lower turbulence")
    return FieldWind(np.arange(n_t) * IEC_FIELD_DT, out if v.size > 1 else out[0])


def turbsim_field_wind(path, rotor_radius_m) -> FieldWind:
    """A ``FieldWind`` of a TurbSim full-field ``.bts`` file (``field_sector_winds``), its time axis
    the file's from 0 (as ``turbsim_wind``)."""
    from .openfast import read_turbsim_bts

    path = Path(path)
    if path.suffix.lower() != ".bts":
        raise ValueError(f"wind file {path}: rotational sampling needs a TurbSim full-field .bts file")
    field = read_turbsim_bts(path)
    sectors = field_sector_winds(field, rotor_radius_m, source=path)
    if np.any(sectors < 0):
        raise ValueError(f"wind file {path}: the along-wind speed on the rotor falls below 0 m/s")
    return FieldWind(np.asarray(field.time_s, float), sectors)


def turbsim_wind(path, interp: str = "linear", *, rotor_radius_m=None):
    """A ``TimeSeriesWind`` of a TurbSim file: ``.hh`` -> its hub-height u (``HubHeightWind.u_m_s``);
    ``.bts`` -> the u at the hub point, or with ``rotor_radius_m`` the mean over the rotor disk
    (``bts_rotor_average``). The time axis is the file's: OpenFAST's InflowWind moves a non-periodic
    full field past the rotor so that its hub sees the same series delayed by half the grid width over
    uHub; jaxwind starts it at 0."""
    from .openfast import bts_hub_wind, bts_rotor_average, read_turbsim_bts, read_turbsim_hh

    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".hh":
        if rotor_radius_m is not None:
            raise ValueError(f"wind file {path}: a hub-height file holds one point; rotor_radius_m (a rotor average) "
                             "needs a full-field .bts file")
        hh = read_turbsim_hh(path)
        t, u = hh.time_s, hh.u_m_s
    elif ext == ".bts":
        field = read_turbsim_bts(path)
        t = field.time_s
        u = bts_hub_wind(field, path) if rotor_radius_m is None else bts_rotor_average(field, rotor_radius_m, path)
    else:
        raise ValueError(f"wind file {path}: a TurbSim file ends in .hh or .bts, got {path.suffix!r}")
    if np.any(u < 0):
        raise ValueError(f"wind file {path}: the along-wind speed falls below 0 m/s ({u.min():.3g} m/s at "
                         f"{t[int(np.argmin(u))]:g} s); jaxwind's rotor needs wind onto it")
    return TimeSeriesWind(t, u, interp=interp)


def load_wind_folder(folder, interp: str = "linear", *, pattern: Optional[str] = None,
                     rotor_radius_m=None):
    """A batch ``TimeSeriesWind`` (``wind_speed`` of shape ``(n, M)``) from a folder of wind files, one per
    turbine in the sorted order of their names: every ``.hh``, ``.bts`` and ``.csv`` file (or those
    matching ``pattern``, e.g. ``"*.bts"``), each read by ``load_wind_file``. All must share
    one time axis. Returns ``(wind, paths)``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"wind folder {folder} does not exist or is not a folder")
    if pattern is None:
        paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in (".hh", ".bts", ".csv"))
    else:
        paths = sorted(p for p in folder.glob(pattern) if p.is_file())
    if not paths:
        raise ValueError(f"wind folder {folder}: no wind file ({pattern or '*.hh, *.bts, *.csv'})")
    kw = {} if rotor_radius_m is None else {"rotor_radius_m": rotor_radius_m}
    winds = [load_wind_file(p, interp=interp, **kw) for p in paths]
    t0 = np.asarray(winds[0].time_s, float)
    for p, w in zip(paths[1:], winds[1:]):
        t = np.asarray(w.time_s, float)
        if t.shape != t0.shape or not np.allclose(t, t0, rtol=0, atol=1e-6):
            raise ValueError(f"wind folder {folder}: {p.name} has {t.size} samples over [{t[0]:g}, {t[-1]:g}] s, but "
                             f"{paths[0].name} has {t0.size} over [{t0[0]:g}, {t0[-1]:g}] s; the files of a batch "
                             "must share one time axis")
    speeds = np.stack([np.asarray(w.wind_speed, float).reshape(-1) for w in winds])
    return TimeSeriesWind(t0, speeds, interp=interp), paths


def load_wind_file(path, interp: str = "linear", *, rotor_radius_m=None) -> TimeSeriesWind:
    """Read a wind file by its extension: ``.hh`` (TurbSim hub-height file) and ``.bts`` (TurbSim
    binary full field; the hub point, or with ``rotor_radius_m`` the mean over the rotor disk) through
    ``turbsim_wind``; anything else as a CSV with columns ``time_s, wind_speed``
    (``#`` comments allowed)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"wind file {path} does not exist")
    if path.suffix.lower() in (".hh", ".bts"):
        return turbsim_wind(path, interp=interp, rotor_radius_m=rotor_radius_m)
    if rotor_radius_m is not None:
        raise ValueError(f"wind file {path}: rotor_radius_m (a rotor average) needs a TurbSim full-field .bts file, "
                         "a CSV holds one series")
    try:
        _io.check_csv_fields(path, f"wind file {path}")
        df = pd.read_csv(path, comment="#")
    except ValueError:
        raise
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


# ============================================================================================
# IEC 61400-1 ed. 3 normal turbulence (docs/MODEL.md section 3)
# ============================================================================================
#: Reference turbulence intensity Iref of the turbulence categories (IEC 61400-1 ed. 3, table 1).
IEC_IREF = {"A": 0.16, "B": 0.14, "C": 0.12}
#: Reference wind speed Vref (m/s) of the turbine classes (IEC 61400-1 ed. 3, table 1).
IEC_VREF = {"I": 50.0, "II": 42.5, "III": 37.5}
#: Benchmark rotor radius R (m) and hub height (m) [benchmark; docs/MODEL.md 1.7, 3].
DEFAULT_ROTOR_RADIUS = 57.5
DEFAULT_HUB_HEIGHT = 87.0


def _real(name, value, unit, lo=None, hi=None, lo_open=True, hi_open=False):
    """``value`` as a float64 array, finite and inside the stated range, else a ValueError."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number ({unit}), got {value!r}") from None
    if v.ndim > 1:
        raise ValueError(f"{name} must be a scalar or one value per turbine (shape (n,)), got shape {v.shape}")
    rng = (("(" if lo_open else "[") + ("-inf" if lo is None else f"{lo:g}") + ", "
           + ("inf" if hi is None else f"{hi:g}") + (")" if hi_open or hi is None else "]"))
    bad = ~np.isfinite(v)
    if lo is not None:
        bad |= (v <= lo) if lo_open else (v < lo)
    if hi is not None:
        bad |= (v >= hi) if hi_open else (v > hi)
    if np.any(bad):
        shown = v if v.ndim == 0 else v[bad][:3]
        raise ValueError(f"{name} must be finite and in {rng} {unit}, got {shown}")
    return v


def _common_size(fields):
    """The common leading size of the per-turbine fields, ``None`` if all are scalars."""
    sizes = {name: np.shape(v)[0] for name, v in fields.items() if np.ndim(v) == 1}
    if len(set(sizes.values())) > 1:
        raise ValueError(f"per-turbine wind fields disagree on the number of turbines: {sizes}")
    return next(iter(sizes.values())) if sizes else None


def iec_sigma(mean_speed, turbulence="A"):
    """Normal-turbulence standard deviation ``sigma1 = Iref*(0.75*V + 5.6)`` (m/s).

    IEC 61400-1 ed. 3 eq. (11); docs/MODEL.md section 3. ``mean_speed`` V (m/s) > 0, ``turbulence``
    one of ``'A'`` (Iref 0.16), ``'B'`` (0.14), ``'C'`` (0.12).
    """
    v = _real("mean_speed", mean_speed, "m/s", lo=0.0)
    if not isinstance(turbulence, str) or turbulence.upper() not in IEC_IREF:
        raise ValueError(f"turbulence class must be one of 'A', 'B', 'C' (IEC 61400-1 ed. 3), got {turbulence!r}")
    return IEC_IREF[turbulence.upper()] * (0.75 * v + 5.6)


def iec_length_scale(hub_height=DEFAULT_HUB_HEIGHT):
    """Kaimal integral scale of the longitudinal component ``L = 8.1*Lambda1`` (m).

    ``Lambda1 = 0.7*min(z_hub, 60 m)`` (IEC 61400-1 ed. 3, 6.3 and annex B); 340.2 m at the
    benchmark's 87 m hub. The same value is the coherence scale ``Lc`` of the IEC coherence.
    """
    z = _real("hub_height", hub_height, "m", lo=0.0)
    return 8.1 * 0.7 * np.minimum(z, 60.0)


def kaimal_psd(f, mean_speed, sigma, length_scale=340.2):
    """One-sided Kaimal PSD ``S(f) = 4*sigma**2*(L/V)/(1 + 6*f*L/V)**(5/3)`` (m^2/s^2/Hz).

    docs/MODEL.md section 3 (IEC 61400-1 ed. 3 annex B). ``f`` in Hz (any shape); the parameters are
    scalars or arrays that broadcast against ``f``. Its integral over f >= 0 is ``sigma**2``.
    """
    f = np.asarray(f, float)
    tl = np.asarray(length_scale, float) / np.asarray(mean_speed, float)
    return 4.0 * np.asarray(sigma, float) ** 2 * tl * (1.0 + 6.0 * f * tl) ** (-5.0 / 3.0)


# --------------------------------------------------------------------------------------------
# Rotor averaging: the disk coherence (docs/MODEL.md section 3)
# --------------------------------------------------------------------------------------------
# The IEC coherence of the longitudinal component between two points a distance r apart is
# Coh(r, f) = exp(-12*sqrt((f*r/V)**2 + (0.12*r/Lc)**2)). Averaged over a disk of radius R, the
# rotor-effective spectrum is S(f)*gamma2(f) with gamma2(f) = int_0^2R p(r) Coh(r, f) dr and
# p(r) the density of the distance between two uniform points of the disk. With u = r/(2R),
# p(r) dr = q(u) du, q(u) = (16/pi)*u*(arccos(u) - u*sqrt(1 - u**2)), so that
# gamma2(f) = G(a), G(a) = int_0^1 q(u) exp(-a*u) du, a = 24*R*sqrt((f/V)**2 + (0.12/Lc)**2):
# a single function of one variable, tabulated once (log-log, 64 points per decade) by
# Gauss-Legendre quadrature on panels graded towards u = 0 (where exp(-a u) concentrates for large
# a) and u = 1 (where q has its (1-u)**1.5 branch point). G(0) = 1; G(a) -> 8/a**2 for large a.
_DISK_LOG_A = (-6.0, 7.0, 64)  # log10 range and points per decade of the table


def _disk_chord_density(u):
    u = np.clip(u, 0.0, 1.0)
    return 16.0 / np.pi * u * (np.arccos(u) - u * np.sqrt(np.clip(1.0 - u * u, 0.0, None)))


def _disk_average_quadrature(a):
    """``G(a)`` by graded-panel Gauss-Legendre quadrature (float64, ``a`` of any shape)."""
    xg, wg = np.polynomial.legendre.leggauss(12)
    edges = np.concatenate([[0.0], np.geomspace(2.0 ** -34, 0.5, 34),
                            1.0 - np.geomspace(0.5, 2.0 ** -24, 24)[1:], [1.0]])
    lo, hi = edges[:-1], edges[1:]
    u = 0.5 * (lo + hi)[:, None] + 0.5 * (hi - lo)[:, None] * xg[None, :]
    w = 0.5 * (hi - lo)[:, None] * wg[None, :]
    a = np.asarray(a, float)
    return np.sum(w * _disk_chord_density(u) * np.exp(-a[..., None, None] * u), axis=(-2, -1))


@functools.lru_cache(maxsize=1)
def _disk_table():
    lo, hi, per = _DISK_LOG_A
    log_a = np.linspace(lo, hi, int(round((hi - lo) * per)) + 1) * np.log(10.0)
    log_g = np.log(_disk_average_quadrature(np.exp(log_a)))
    for arr in (log_a, log_g):
        arr.setflags(write=False)
    return log_a, log_g


def disk_coherence(f, mean_speed, rotor_radius=DEFAULT_ROTOR_RADIUS, coherence_scale=340.2):
    """Rotor-averaging factor ``gamma2(f)`` (-) of the IEC coherence over a disk (docs/MODEL.md 3).

    The rotor-effective one-sided spectrum is ``kaimal_psd(f, ...)*gamma2(f)``. ``f`` in Hz,
    ``mean_speed`` V (m/s), ``rotor_radius`` R (m), ``coherence_scale`` Lc (m, IEC 8.1*Lambda1).
    """
    log_a, log_g = _disk_table()
    f = np.asarray(f, float)
    a = 24.0 * np.asarray(rotor_radius, float) * np.sqrt(
        (f / np.asarray(mean_speed, float)) ** 2 + (0.12 / np.asarray(coherence_scale, float)) ** 2)
    return np.exp(np.interp(np.log(np.maximum(a, 1e-300)), log_a, log_g))


# ============================================================================================
# Spectral synthesis: KaimalTurbulence
# ============================================================================================
_CHUNK = 32  # turbines per compiled set-up program (fixed, so a turbine's numbers never depend on n)


def _grid_factor(grid_dt, dt):
    """Control steps per synthesis-grid interval: ``grid_dt`` rounded to a whole multiple of dt."""
    return max(1, int(round(grid_dt / dt)))


def _interp_response(k, n_grid, factor):
    """Power response of linear interpolation by ``factor`` at grid bin ``k`` (numpy or jnp).

    Sampling the straight lines between grid points at the control step is a discrete filter of
    amplitude response ``sin(pi k/N)/(M sin(pi k/(N M)))`` at grid frequency ``k/(N*grid_dt)``.
    """
    xp = jnp if isinstance(k, jax.Array) else np
    if factor == 1:
        return xp.ones_like(k)
    u = np.pi * k / n_grid
    safe = xp.where(k == 0, 1.0, u)
    amp = xp.where(k == 0, 1.0, xp.sin(safe) / (factor * xp.sin(safe / factor)))
    return amp * amp


@functools.partial(jax.jit, static_argnames=("n_grid", "factor", "dt", "gaussian", "rotor_average"))
def _kaimal_chunk(keys, mean_speed, sigma, length_scale, coherence_scale, rotor_radius, log_a, log_g,
                  *, n_grid, factor, dt, gaussian, rotor_average):
    """Grid series ``(C, n_grid)`` of a fixed-size chunk of turbines (one program for every chunk)."""

    def one(key, v, s, ls, lc, rr):
        dtype = v.dtype
        n_bins = n_grid // 2 + 1
        grid_dt = factor * dt
        k = jnp.arange(n_bins, dtype=dtype)
        f = k / (n_grid * grid_dt)
        tl = ls / v
        # variance of bin k: S(f_k)*df, Kaimal S of docs/MODEL.md 3, times gamma2 when rotor-averaged
        power = 4.0 * s * s * tl * jnp.exp((-5.0 / 3.0) * jnp.log1p(6.0 * f * tl)) / (n_grid * grid_dt)
        if rotor_average:
            a = 24.0 * rr * jnp.sqrt((f / v) ** 2 + (0.12 / lc) ** 2)
            power = power * jnp.exp(jnp.interp(jnp.log(a), log_a, log_g))
        # pre-emphasis that cancels the interpolation's loss on every synthesised bin
        amp = jnp.sqrt(power) / _interp_response(k, n_grid, factor)
        keep = (k > 0) & (2 * k < n_grid)  # no mean, no (real-only) Nyquist bin
        amp = jnp.where(keep, amp, 0.0)
        if gaussian:
            z = jax.random.normal(key, (2, n_bins), dtype)
            coef = amp * (z[0] + 1j * z[1])  # Rayleigh amplitude, uniform phase: E|c|^2 = 2 amp^2
        else:
            phase = (2.0 * np.pi) * jax.random.uniform(key, (n_bins,), dtype)
            coef = (np.sqrt(2.0) * amp) * jnp.exp(1j * phase)
        # irfft(X)[n] = (1/N)(X_0 + 2 Re sum_k X_k e^{2 pi i k n/N}); X_k = (N/2) c_k gives
        # x[n] = sum_k Re(c_k e^{2 pi i k n/N}), of variance sum_k amp_k^2
        return jnp.fft.irfft(coef * (n_grid / 2.0), n=n_grid)

    return jax.vmap(one)(keys, mean_speed, sigma, length_scale, coherence_scale, rotor_radius)


class _SynthesisCache:
    """The last few synthesised wind states by the digest of their inputs (model values and options,
    the turbines' key data, horizon, step, dtype), up to ``max_bytes`` in all [choice: 1 GiB]. The
    states are immutable JAX arrays, shared by whoever asks again with the same inputs. Keys that
    cannot be read (traced) are not cached."""

    def __init__(self, max_entries=4, max_bytes=2**30):
        import collections

        self.max_entries, self.max_bytes = max_entries, max_bytes
        self.store = collections.OrderedDict()

    def key(self, model, keys, n_turbines, n_steps, dt, dtype):
        try:
            data = np.asarray(jax.random.key_data(keys))
        except Exception:  # a tracer, or keys that are not JAX keys
            return None
        return fingerprint((model, data.astype(np.float64))) + (
            data.dtype.str, int(n_turbines), int(n_steps), float(dt), jnp.dtype(dtype).str)

    def get(self, key):
        if key is None or key not in self.store:
            return None
        self.store.move_to_end(key)
        return self.store[key][0]

    def put(self, key, state):
        size = sum(int(getattr(x, "nbytes", 0)) for x in jax.tree_util.tree_leaves(state))
        if key is None or size > self.max_bytes:
            return state
        self.store[key] = (state, size)
        while len(self.store) > self.max_entries or sum(v[1] for v in self.store.values()) > self.max_bytes:
            self.store.popitem(last=False)
        return state

    def clear(self):
        self.store.clear()


_SYNTHESIS = _SynthesisCache()


def _chunked_keys(keys, start, count):
    idx = np.minimum(np.arange(start, start + _CHUNK), count - 1)
    return keys[idx], idx


class _TurbulenceBatch:
    """The batch size implied by the common per-turbine fields of a turbulence model."""

    _FIELDS = ("mean_speed", "sigma", "length_scale", "coherence_scale", "rotor_radius")
    deterministic = False

    @property
    def n_turbines(self):
        return _common_size({k: getattr(self, k) for k in self._FIELDS})


def _turbulence_fields(model):
    """The validated common fields of a turbulence model (all > 0), by name."""
    units = {"mean_speed": "m/s", "sigma": "m/s", "length_scale": "m", "coherence_scale": "m", "rotor_radius": "m"}
    return {k: _real(k, getattr(model, k), u, lo=0.0) for k, u in units.items()}


class KaimalState(NamedTuple):
    """State of :class:`KaimalTurbulence`: the periodic grid series ``(n, N + 1)`` (m/s), turbine
    axis first (the engine shards it); column N repeats column 0 so that interpolation across
    the period needs no modulo."""

    series: jax.Array


@pytree_dataclass
class KaimalTurbulence(_TurbulenceBatch):
    """Zero-mean Kaimal turbulence by spectral synthesis (docs/MODEL.md section 3, IEC 61400-1 ed. 3).

    Fields (scalars or one value per turbine, shape ``(n,)``): ``mean_speed`` V (m/s, > 0; it
    sets the time scale L/V and the coherence, the mean itself is added by another component),
    ``sigma`` (m/s, > 0: the standard deviation of the continuous spectrum, IEC sigma1),
    ``length_scale`` L (m, Kaimal 8.1*Lambda1, 340.2 m at an 87 m hub), ``coherence_scale`` Lc
    (m, IEC 8.1*Lambda1) and ``rotor_radius`` R (m) for rotor averaging. Options: ``gaussian``
    (Rayleigh amplitudes: a Gaussian process whose sample variance scatters from record to record;
    default ``False``: deterministic amplitudes, random phases only), ``rotor_average`` (multiply
    the spectrum by the disk coherence gamma2(f)), ``grid_dt`` (s, synthesis grid, default 0.1).

    Discretisation: the run's horizon is covered by one period of ``N = ceil(n_steps/M)`` grid
    points, ``M = round(grid_dt/dt)`` control steps apart. Bin k (frequency ``k/(N M dt)``,
    ``0 < k < N/2``) gets variance ``S(f_k)*df`` (times gamma2); the amplitudes are divided by
    the known response of linear interpolation, so that the series the controller sees (the grid
    interpolated linearly at every control step) has exactly the target spectrum on every bin up
    to the grid Nyquist frequency (5 Hz at 0.1 s, well above the 1 Hz band that matters to pitch
    control); the images above it add ~0.2 % to the variance. A record shorter than about
    10 L/V holds only 90-95 % of sigma**2 (no energy below 1/duration): the target of a test is
    :meth:`expected_sample_variance`, not sigma**2. Memory: ``(N + 1)*n`` values, i.e. 4 bytes
    (float32) per turbine per 0.1 s: 56 MB for 1,000 turbines x 1,400 s.
    """

    mean_speed: float
    sigma: float
    length_scale: float = 340.2
    coherence_scale: float = 340.2
    rotor_radius: float = DEFAULT_ROTOR_RADIUS
    gaussian: bool = static_field(False)
    rotor_average: bool = static_field(False)
    grid_dt: float = static_field(0.1)

    def _checked(self):
        vals = _turbulence_fields(self)
        if not isinstance(self.grid_dt, (int, float)) or not (0 < self.grid_dt <= 0.5):
            raise ValueError(f"grid_dt must be in (0, 0.5] s (grid Nyquist >= 1 Hz), got {self.grid_dt!r}")
        for opt in ("gaussian", "rotor_average"):
            if not isinstance(getattr(self, opt), (bool, np.bool_)):
                raise ValueError(f"{opt} must be True or False, got {getattr(self, opt)!r}")
        _common_size(vals)
        return vals

    def validate(self, duration_s):
        self._checked()

    def _params(self, n):
        vals = self._checked()
        return {k: np.broadcast_to(v, (n,)).astype(np.float64) for k, v in vals.items()}

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        """The grid series of every turbine; a pure function of the arguments' values, so the last
        ones are kept (``_SynthesisCache``: the controllers of a study chunk share one wind)."""
        key = _SYNTHESIS.key(self, keys, n_turbines, n_steps, dt, dtype)
        hit = _SYNTHESIS.get(key)
        if hit is None:
            hit = _SYNTHESIS.put(key, self._synthesise(keys, n_turbines, n_steps, dt, dtype))
        return hit

    def _synthesise(self, keys, n_turbines, n_steps, dt, dtype):
        dtype = jnp.dtype(dtype)
        p = self._params(n_turbines)
        m = _grid_factor(self.grid_dt, dt)
        n_grid = max(4, -(-int(n_steps) // m))
        nbytes = (n_grid + 1) * n_turbines * dtype.itemsize
        if nbytes > 16 * 2**30:
            raise ValueError(
                f"spectral turbulence for {n_turbines} turbines x {n_steps * dt:g} s would hold "
                f"{nbytes / 2**30:.1f} GiB: use FilterTurbulence (model='filter'), a coarser grid_dt, "
                "or fewer turbines per run")
        out = np.empty((n_turbines, n_grid + 1), dtype)
        # drawn and synthesised in float64 whatever the run's dtype, then cast: a seed gives the same
        # wind in float32 and float64 (to float32 rounding)
        with jax.enable_x64(True):
            log_a, log_g = (jnp.asarray(t, jnp.float64) for t in _disk_table())
            args = [jnp.asarray(p[k], jnp.float64) for k in self._FIELDS]
            for start in range(0, n_turbines, _CHUNK):
                kc, idx = _chunked_keys(keys, start, n_turbines)
                chunk = _kaimal_chunk(kc, *[a[idx] for a in args], log_a, log_g, n_grid=n_grid, factor=m,
                                      dt=float(dt), gaussian=bool(self.gaussian),
                                      rotor_average=bool(self.rotor_average))
                cnt = min(_CHUNK, n_turbines - start)
                out[start:start + cnt, :n_grid] = np.asarray(chunk)[:cnt]
        out[:, n_grid] = out[:, 0]
        return KaimalState(jnp.asarray(out))

    def sample(self, state, step, dt):
        x = state.series
        n_grid = x.shape[1] - 1
        m = _grid_factor(self.grid_dt, dt)
        i = step // m
        w = (step - i * m).astype(x.dtype) / m
        cols = jax.lax.dynamic_slice_in_dim(x, i % n_grid, 2, axis=1)
        return state, cols[:, 0] + w * (cols[:, 1] - cols[:, 0])

    # ---------------------------------------------------------------- diagnostics (host, float64)
    def psd(self, f):
        """Analytic one-sided target spectrum (m^2/s^2/Hz) at ``f`` (Hz): Kaimal, times gamma2
        when rotor-averaged. Shape ``f.shape`` for scalar fields, ``(n,) + f.shape`` otherwise."""
        p = self._checked()
        f = np.asarray(f, float)
        col = (lambda v: v[..., None]) if self.n_turbines is not None else (lambda v: v)
        s = kaimal_psd(f, col(p["mean_speed"]), col(p["sigma"]), col(p["length_scale"]))
        if self.rotor_average:
            s = s * disk_coherence(f, col(p["mean_speed"]), col(p["rotor_radius"]), col(p["coherence_scale"]))
        return s

    def line_variances(self, n_steps, dt):
        """Frequencies (Hz, shape (K,)) and variances (m^2/s^2, (n or 1, K)) of the synthesised
        bins of a run of ``n_steps`` control steps of ``dt``: ``S(f_k)*df`` (times gamma2)."""
        m = _grid_factor(self.grid_dt, dt)
        n_grid = max(4, -(-int(n_steps) // m))
        k = np.arange(n_grid // 2 + 1)
        f = k / (n_grid * m * dt)
        s = np.atleast_2d(self.psd(f)) / (n_grid * m * dt)
        s[:, (k == 0) | (2 * k >= n_grid)] = 0.0
        return f, s

    def expected_sample_variance(self, duration_s, dt):
        """Expected sample variance (ddof 0, m^2/s^2) of a record of ``duration_s`` sampled at the
        control step ``dt``, exact for this discretisation (grid, pre-emphasis, interpolation):
        the 'discrete target' of the spectrum. Shape ``(n,)`` or scalar."""
        n_steps = int(round(duration_s / dt))
        m = _grid_factor(self.grid_dt, dt)
        n_grid = max(4, -(-n_steps // m))
        f, var = self.line_variances(n_steps, dt)
        k = np.arange(f.size)
        coarse = var / _interp_response(k, n_grid, m) ** 2  # variance of each grid component
        theta = 2.0 * np.pi * k / n_grid
        w = np.arange(m) / m
        b = (1.0 - w)[None, :] + w[None, :] * np.exp(1j * theta)[:, None]  # (K, M) within-interval
        nf, rem = divmod(n_steps, m)
        counts = np.where(np.arange(m) < rem, nf + 1, nf)
        mean_sq = (np.abs(b) ** 2 * counts).sum(1) / n_steps
        e = np.exp(1j * theta)
        with np.errstate(invalid="ignore", divide="ignore"):
            geo = np.where(np.abs(1.0 - e) > 1e-300, (1.0 - e ** nf) / (1.0 - e), nf)
        mean_h = (geo * b.sum(1) + e ** nf * b[:, :rem].sum(1)) / n_steps
        out = (coarse * (mean_sq - np.abs(mean_h) ** 2)).sum(-1)
        return out if self.n_turbines is not None else out[0]


# ============================================================================================
# Rational-filter turbulence: FilterTurbulence
# ============================================================================================
def _fit_log_power(x, target, n_poles, n_zeros, corner, iters=300):
    """Least-squares fit of ``log|H(j 2 pi x)|**2`` to ``target`` with real poles and zeros:
    ``|H|**2 = K prod(1 + (w/z)**2)/prod(1 + (w/p)**2)``, ``w = 2 pi x`` (Levenberg-Marquardt in
    log p, log z, log K; start: poles and zeros interlaced from ``corner`` to ``x[-1]``)."""
    w = 2.0 * np.pi * np.asarray(x, float)
    nodes = np.linspace(np.log(2.0 * np.pi * corner), np.log(w[-1]), n_poles + n_zeros)
    theta = np.concatenate([nodes[0::2][:n_poles], nodes[1::2][:n_zeros], [target[0]]])

    def model(th):
        rp = (w[:, None] / np.exp(th[:n_poles])) ** 2
        rz = (w[:, None] / np.exp(th[n_poles:n_poles + n_zeros])) ** 2
        val = th[-1] + np.log1p(rz).sum(1) - np.log1p(rp).sum(1)
        jac = np.concatenate([2 * rp / (1 + rp), -2 * rz / (1 + rz), np.ones((w.size, 1))], 1)
        return val, jac

    val, jac = model(theta)
    res = val - target
    cost, lam = res @ res, 1e-2
    for _ in range(iters):
        a, g = jac.T @ jac, jac.T @ res
        improved = False
        for _ in range(40):
            step = np.linalg.solve(a + lam * (np.diag(np.diag(a)) + 1e-9 * np.eye(a.shape[0])), -g)
            v2, j2 = model(theta + step)
            r2 = v2 - target
            if r2 @ r2 < cost:
                improved = cost - r2 @ r2 > 1e-14 * cost
                theta, jac, res, cost, lam = theta + step, j2, r2, r2 @ r2, max(lam * 0.3, 1e-10)
                break
            lam *= 5.0
        if not improved:
            break
    poles, zeros = np.sort(np.exp(theta[:n_poles])), np.sort(np.exp(theta[n_poles:n_poles + n_zeros]))
    return poles, zeros, float(np.exp(theta[-1])), float(np.abs(res).max())


@functools.lru_cache(maxsize=1)
def _kaimal_fit():
    """State-space fit of the Kaimal spectrum in x = f*L/V: |H(j 2 pi x)|**2 ~ 2/(1 + 6x)**(5/3)
    (6 real poles, 5 zeros, x in [1e-3, 300]); a fixed, dimensionless set of numbers."""
    x = np.geomspace(1e-3, 300.0, 400)
    poles, zeros, gain, _ = _fit_log_power(x, np.log(2.0) - 5.0 / 3.0 * np.log1p(6.0 * x), 6, 5, 1.0 / 6.0)
    xb = 2.0 * np.pi * np.geomspace(1e-3, 120.0, 300)
    fit = np.log(gain) + np.log1p((xb[:, None] / zeros) ** 2).sum(1) - np.log1p((xb[:, None] / poles) ** 2).sum(1)
    err = np.abs(fit - (np.log(2.0) - 5.0 / 3.0 * np.log1p(6.0 * xb / (2.0 * np.pi)))).max()
    if err > np.log(1.02):  # pragma: no cover - a fixed target; guards a numerical regression
        raise RuntimeError(f"Kaimal filter fit failed (max error {np.expm1(err):.1%})")
    return poles, zeros, gain


_DISK_RATIO_RANGE = (0.003, 3.0)


@functools.lru_cache(maxsize=256)
def _disk_fit(ratio):
    """Fit of the disk coherence gamma2 in y = f*R/V for ``ratio`` = R/Lc: |H(j 2 pi y)|**2 ~
    G(24 sqrt(y**2 + (0.12 ratio)**2)) (3 real poles, 2 zeros, y in [1e-4, 50])."""
    y = np.geomspace(1e-4, 50.0, 400)
    target = np.log(_disk_average_quadrature(24.0 * np.sqrt(y**2 + (0.12 * ratio) ** 2)))
    corner = y[np.argmin(np.abs(target - (target[0] + np.log(0.5))))]
    poles, zeros, gain, err = _fit_log_power(y, target, 3, 2, corner)
    if err > np.log(1.05):  # pragma: no cover - the validated ratio range fits to < 2.5 %
        raise ValueError(f"rotor_radius/coherence_scale = {ratio:g}: disk-coherence filter fit failed")
    return poles, zeros, gain


def _residues(poles, zeros, gain):
    """Partial fractions of ``gain*prod(1 + s/z)/prod(1 + s/p)`` = ``sum r_i/(s + p_i)``."""
    r = np.empty_like(poles)
    for i, p in enumerate(poles):
        others = np.delete(poles, i)
        r[i] = gain * p * np.prod(1.0 - p / zeros) / np.prod(1.0 - p / others)
    return r


_FILTER_SHAPES = ("kaimal", "benchmark")


class FilterState(NamedTuple):
    """State of :class:`FilterTurbulence`: modal states ``x`` (m/s), their one-step decay ``a``,
    input gains ``b`` and output weights ``c``, all ``(m, n)`` (mode first: every operation of
    :meth:`FilterTurbulence.sample` is elementwise along the turbine axis, which keeps each
    turbine's numbers independent of the batch size and fuses into one loop; a sharded engine
    keeps these few rows replicated); ``seeds``, two uint32 ``(n,)`` arrays of the white noise."""

    x: jax.Array
    a: jax.Array
    b: jax.Array
    c: jax.Array
    seeds: Tuple


@pytree_dataclass
class FilterTurbulence(_TurbulenceBatch):
    """Zero-mean turbulence from white noise and a rational filter, generated inside the scan.

    docs/MODEL.md section 3. The memory per turbine is a handful of states, whatever the horizon.
    Fields as :class:`KaimalTurbulence` (``mean_speed`` V m/s, ``sigma`` m/s, ``length_scale`` L m,
    ``coherence_scale`` Lc m, ``rotor_radius`` R m; scalars or per turbine). ``shape``:

    - ``'kaimal'``: a 6-pole, 5-zero real-pole fit of the Kaimal spectrum in x = f*L/V
      (within 1.6 % of it for 1e-3 <= x <= 120, i.e. 0.002-1 Hz for V >= 3 m/s), computed once;
    - ``'benchmark'``: the benchmark's second-order rational "Kaimal" filter
      ``(m1 T s + 1)/((T s + 1)(m2 T s + 1))``, ``T = L/(2 pi V)``; the benchmark uses L = 600 m and
      TI 12 %; its coefficients are not available, so [choice] ``m1 = lead_ratio = 0.4``,
      ``m2 = lag_ratio = 0.25`` (the Nichita et al. 2002 form).

    ``rotor_average`` appends a 3-pole, 2-zero fit of the disk coherence gamma2 (within 2.5 %, for
    R/Lc in [0.003, 3]) driven by the turbulence stage. Discretisation: exact zero-order hold of
    each stage at the control step (the white noise, one standard normal per step from
    ``counter_normal`` with counter = step, is held over the step; so is each stage's input). The
    first stage is scaled so that its stationary variance is exactly ``sigma**2``, and the state
    starts in its stationary distribution (drawn with counters 2**32 - 1 - j). :meth:`psd` is
    the exact spectrum of the generated sequence.
    """

    mean_speed: float
    sigma: float
    length_scale: float = 340.2
    coherence_scale: float = 340.2
    rotor_radius: float = DEFAULT_ROTOR_RADIUS
    shape: str = static_field("kaimal")
    rotor_average: bool = static_field(False)
    lead_ratio: float = static_field(0.4)
    lag_ratio: float = static_field(0.25)

    def _checked(self):
        vals = _turbulence_fields(self)
        if self.shape not in _FILTER_SHAPES:
            raise ValueError(f"filter shape must be one of {_FILTER_SHAPES}, got {self.shape!r}")
        if not isinstance(self.rotor_average, (bool, np.bool_)):
            raise ValueError(f"rotor_average must be True or False, got {self.rotor_average!r}")
        if self.shape == "benchmark":
            m2 = float(_real("lag_ratio", self.lag_ratio, "-", lo=0.0, hi=1.0, hi_open=True))
            m1 = float(_real("lead_ratio", self.lead_ratio, "-", lo=0.0))
            if abs(m1 - m2) < 1e-6 * m2:
                raise ValueError(f"lead_ratio must differ from lag_ratio, got {m1} and {m2}")
        if self.rotor_average:
            ratio = vals["rotor_radius"] / vals["coherence_scale"]
            lo, hi = _DISK_RATIO_RANGE
            if np.any((ratio < lo) | (ratio > hi)):
                raise ValueError(f"rotor_radius/coherence_scale must be in [{lo:g}, {hi:g}] for the "
                                 f"rotor-averaging filter, got {ratio}")
        _common_size(vals)
        return vals

    def validate(self, duration_s):
        self._checked()

    @property
    def n_states(self):
        return (6 if self.shape == "kaimal" else 2) + (3 if self.rotor_average else 0)

    def _stage_sizes(self):
        return ((6 if self.shape == "kaimal" else 2),) + ((3,) if self.rotor_average else ())

    # -------- design (host, float64, once per distinct parameter set)
    def _continuous(self, v, s, ls, lc, rr):
        """Continuous stages ``[(poles 1/s, residues)]``, ``sum r/(s + p)`` each; the first one
        has unit-intensity white noise as input and the turbulence (m/s) as output."""
        if self.shape == "kaimal":
            nu = v / ls  # x = f L/V: s_tilde = s/nu
            p, z, k = _kaimal_fit()
            stage1 = (nu * p, nu * _residues(p, z, s * np.sqrt(k / nu)))
        else:
            t = ls / (2.0 * np.pi * v)
            m1, m2 = float(self.lead_ratio), float(self.lag_ratio)
            p = np.array([1.0 / t, 1.0 / (m2 * t)])
            r = _residues(p, np.array([1.0 / (m1 * t)]), 1.0)
            var = np.sum(r[:, None] * r[None, :] / (p[:, None] + p[None, :]))
            stage1 = (p, r * s / np.sqrt(var))
        stages = [stage1]
        if self.rotor_average:
            nu = v / rr  # y = f R/V
            p, z, k = _disk_fit(float(rr / lc))
            stages.append((nu * p, nu * _residues(p, z, np.sqrt(k))))
        return stages

    def _discrete(self, params, dt):
        """Exact ZOH discretisation at ``dt`` of one parameter set: (a, b, c, A, B, C, P)."""
        s = params[1]
        stages = self._continuous(*params)
        a, b, c, sizes = [], [], [], []
        for j, (p, r) in enumerate(stages):
            a.append(np.exp(-p * dt))
            gain = -np.expm1(-p * dt) / p
            b.append(gain / np.sqrt(dt) if j == 0 else gain)  # unit-intensity noise held over dt
            c.append(r)
            sizes.append(p.size)
        m = sum(sizes)
        big_a = np.zeros((m, m))
        big_b = np.zeros(m)
        off = np.cumsum([0] + sizes)
        for j in range(len(stages)):
            sl = slice(off[j], off[j + 1])
            big_a[sl, sl] = np.diag(a[j])
            if j > 0:  # stage j is driven by the output of stage j-1, held over the step
                big_a[sl, off[j - 1]:off[j]] = np.outer(b[j], c[j - 1])
        big_b[:sizes[0]] = b[0]

        def lyap(bb):
            vec = np.linalg.solve(np.eye(m * m) - np.kron(big_a, big_a), np.outer(bb, bb).ravel())
            cov = vec.reshape(m, m)
            return 0.5 * (cov + cov.T)

        cov = lyap(big_b)
        c1 = np.zeros(m)
        c1[:sizes[0]] = c[0]
        scale = s / np.sqrt(c1 @ cov @ c1)  # stationary variance of the first stage = sigma**2
        b[0] = b[0] * scale  # scales every state, so the covariance by scale**2
        big_b = big_b * scale
        cov = cov * scale**2
        big_c = np.zeros(m)
        big_c[off[-2]:] = c[-1]
        return np.concatenate(a), np.concatenate(b), np.concatenate(c), big_a, big_b, big_c, cov

    def _unique_params(self, n):
        vals = self._checked()
        table = np.stack([np.broadcast_to(vals[k], (n,)) for k in self._FIELDS], axis=1).astype(np.float64)
        uniq, inverse = np.unique(table, axis=0, return_inverse=True)
        return uniq, inverse.reshape(-1)

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        dtype = jnp.dtype(dtype)
        uniq, inverse = self._unique_params(n_turbines)
        m = self.n_states
        coef = np.empty((len(uniq), 3, m))
        roots = np.empty((len(uniq), m, m))
        for u, row in enumerate(uniq):
            a, b, c, _, _, _, cov = self._discrete(tuple(float(x) for x in row), float(dt))
            coef[u] = a, b, c
            lam, vec = np.linalg.eigh(cov)
            roots[u] = vec * np.sqrt(np.clip(lam, 0.0, None))[None, :]  # cov = root @ root.T
        seeds = seeds_from_keys(keys)
        seeds = (seeds[0], seeds[1])
        z = np.stack([np.asarray(counter_normal(seeds, jnp.uint32(0xFFFFFFFF - j), dtype), np.float64)
                      for j in range(m)])
        root_t = roots[inverse]  # (n, m, m)
        x0 = np.zeros((m, n_turbines))
        for j in range(m):  # elementwise float64 products, so each turbine's numbers stand alone
            x0 = x0 + root_t[:, :, j].T * z[j]
        cf = coef[inverse]  # (n, 3, m)

        def cast(arr):
            return jnp.asarray(np.ascontiguousarray(arr), dtype)

        return FilterState(cast(x0), cast(cf[:, 0].T), cast(cf[:, 1].T), cast(cf[:, 2].T), seeds)

    def sample(self, state, step, dt):
        x, a, b, c, seeds = state
        drive = counter_normal(seeds, step, x.dtype)  # unit white noise, held over the step
        new, off = [], 0
        for size in self._stage_sizes():
            sl = slice(off, off + size)
            # this stage's output from its modal states, summed in a fixed order (a reduction
            # may be vectorised differently for different batch sizes, and differ in the last bit)
            y = c[off] * x[off]
            for i in range(off + 1, off + size):
                y = y + c[i] * x[i]
            new.append(a[sl] * x[sl] + b[sl] * drive)
            drive = y  # the next stage's input
            off += size
        x_next = new[0] if len(new) == 1 else jnp.concatenate(new, axis=0)
        return FilterState(x_next, a, b, c, seeds), drive

    # ---------------------------------------------------------------- diagnostics (host, float64)
    def _per_turbine(self, fn):
        n = self.n_turbines
        uniq, inverse = self._unique_params(1 if n is None else n)
        vals = [fn(tuple(float(x) for x in row)) for row in uniq]
        out = np.stack([vals[i] for i in inverse])
        return out if n is not None else out[0]

    def psd(self, f, dt):
        """Exact one-sided spectrum (m^2/s^2/Hz) at ``f`` (Hz) of the sequence generated at step
        ``dt``: ``2*dt*|H_d(exp(2 pi i f dt))|**2`` of the discretised filter chain."""
        f = np.asarray(f, float)

        def one(params):
            zinv = np.exp(-2j * np.pi * f * dt)
            a, b, c, *_ = self._discrete(params, dt)
            h, off = 1.0, 0
            for size in self._stage_sizes():
                sl = slice(off, off + size)
                h = h * np.sum(c[sl] * b[sl] * zinv[..., None] / (1.0 - a[sl] * zinv[..., None]), -1)
                off += size
            return 2.0 * dt * np.abs(h) ** 2

        return self._per_turbine(one)

    def continuous_psd(self, f):
        """One-sided spectrum (m^2/s^2/Hz) of the continuous filter chain, ``2|H(2 pi i f)|**2``
        (first stage scaled to variance sigma**2 in continuous time)."""
        f = np.asarray(f, float)

        def one(params):
            s = 2j * np.pi * f[..., None]
            h = 1.0
            for p, r in self._continuous(*params):
                h = h * np.sum(r / (s + p), -1)
            return 2.0 * np.abs(h) ** 2

        return self._per_turbine(one)

    def stationary_variance(self, dt):
        """Stationary variance (m^2/s^2) of the generated sequence at step ``dt``."""
        return self._per_turbine(lambda p: (lambda d: d[5] @ d[6] @ d[5])(self._discrete(p, dt)))

    def expected_sample_variance(self, duration_s, dt):
        """Expected sample variance (ddof 0, m^2/s^2) of a record of ``duration_s`` at step ``dt``:
        ``gamma_0 - var(mean)``, from the exact autocovariance ``C A^tau P C^T``."""
        n = int(round(duration_s / dt))

        def one(params):
            _, _, _, big_a, _, big_c, cov = self._discrete(params, dt)
            block = 256
            powers = [np.eye(big_a.shape[0])]
            for _ in range(block - 1):
                powers.append(big_a @ powers[-1])
            powers = np.stack(powers)  # A^0 .. A^(block-1)
            jump = big_a @ powers[-1]
            v = cov @ big_c
            acov = []
            for _ in range(-(-n // block)):
                acov.append(np.einsum("i,kij,j->k", big_c, powers, v))
                v = jump @ v
            g = np.concatenate(acov)[:n]
            tau = np.arange(1, n)
            var_mean = (g[0] + 2.0 * np.sum((1.0 - tau / n) * g[1:])) / n
            return g[0] - var_mean

        return self._per_turbine(one)


# ============================================================================================
# The IEC extreme operating gust
# ============================================================================================
def _eog_shape(tau, xp=np):
    return -0.37 * xp.sin(3.0 * np.pi * tau) * (1.0 - xp.cos(2.0 * np.pi * tau))


#: Extremes of the EOG shape -0.37 sin(3 pi tau)(1 - cos(2 pi tau)) on [0, 1] (per unit V_gust).
_EOG_MIN, _EOG_MAX = float(_eog_shape(np.linspace(0, 1, 20001)).min()), 0.74


@pytree_dataclass
class GustWind:
    """The IEC extreme operating gust shape, as a deviation from the mean (m/s).

    IEC 61400-1 ed. 3 eq. (18): ``dV(t) = -0.37*v_gust*sin(3 pi tau)*(1 - cos(2 pi tau))`` with
    ``tau = (t - start_s)/period_s`` in [0, 1], zero outside; a dip, a rise to ``+0.74*v_gust`` at
    mid-gust and a dip. ``v_gust`` (m/s, >= 0), ``start_s`` (s, >= 0), ``period_s`` T (s, IEC
    10.5). Add it to a mean profile with :class:`SumWind` (or use :func:`iec_eog`).
    """

    v_gust: float
    start_s: float = 0.0
    period_s: float = 10.5
    deterministic = True

    @property
    def n_turbines(self):
        return _common_size({"v_gust": self.v_gust, "start_s": self.start_s, "period_s": self.period_s})

    def validate(self, duration_s):
        _real("v_gust", self.v_gust, "m/s", lo=0.0, lo_open=False)
        _real("start_s", self.start_s, "s", lo=0.0, lo_open=False)
        _real("period_s", self.period_s, "s", lo=0.0)
        self.n_turbines

    def init(self, keys, n_turbines, n_steps, dt, dtype):
        return ()

    def sample(self, state, step, dt):
        t = step.astype(jnp.asarray(self.v_gust).dtype) * dt
        tau = (t - self.start_s) / self.period_s
        inside = (tau >= 0) & (tau <= 1)
        return state, jnp.where(inside, self.v_gust * _eog_shape(jnp.clip(tau, 0.0, 1.0), jnp), 0.0)


#: The largest explicit turbulence intensity sigma/V accepted (``check_ti``): the IEC 61400-1 normal
#: turbulence model's largest over the study wind range (class A+, Iref = 0.18, at 3 m/s: 0.47); above
#: it the Gaussian rotor wind of docs/MODEL.md section 3 falls below zero (mean - 2 sigma) more than 2 %
#: of the time, which the model (wind onto the rotor) does not represent.
TI_MAX = 0.5


def check_ti(value, name: str = "ti"):
    """``value`` (a scalar or one per turbine) as a float64 array if it is a turbulence intensity
    sigma/V in (0, ``TI_MAX``], else a one-line ``ValueError`` naming ``name`` and that range. The one
    rule of ``--ti``, a study's ``inputs.ti`` and ``turbulent_wind(ti=...)``."""
    return _real(name, value, "(turbulence intensity sigma/V)", lo=0.0, hi=TI_MAX)


def _sigma_from(mean_speed, turbulence, ti):
    if ti is not None and turbulence is not None:
        raise ValueError("give either a turbulence class (turbulence='A'|'B'|'C') or ti, not both")
    v = _real("mean_speed", mean_speed, "m/s", lo=0.0)
    if ti is not None:
        return check_ti(ti) * v
    return iec_sigma(v, "A" if turbulence is None else turbulence)


def iec_eog_amplitude(mean_speed, turbine_class="I", turbulence=None, ti=None,
                      hub_height=DEFAULT_HUB_HEIGHT, rotor_diameter=2 * DEFAULT_ROTOR_RADIUS):
    """EOG magnitude ``V_gust = min(1.35*(V_e1 - V_hub), 3.3*sigma1/(1 + 0.1*D/Lambda1))`` (m/s).

    IEC 61400-1 ed. 3 eq. (17): ``V_e1 = 0.8*1.4*Vref`` (Vref 50/42.5/37.5 m/s for classes
    I/II/III), ``sigma1`` of the normal turbulence model at the hub speed (class A/B/C, default A,
    or ``ti``), ``Lambda1 = 0.7*min(z_hub, 60)`` m, ``D`` the rotor diameter (m).
    """
    if turbine_class not in IEC_VREF:
        raise ValueError(f"turbine_class must be one of 'I', 'II', 'III', got {turbine_class!r}")
    v = _real("mean_speed", mean_speed, "m/s", lo=0.0)
    sigma1 = _sigma_from(v, turbulence, ti)
    lam1 = 0.7 * np.minimum(_real("hub_height", hub_height, "m", lo=0.0), 60.0)
    d = _real("rotor_diameter", rotor_diameter, "m", lo=0.0)
    v_e1 = 0.8 * 1.4 * IEC_VREF[turbine_class]
    return np.maximum(np.minimum(1.35 * (v_e1 - v), 3.3 * sigma1 / (1.0 + 0.1 * d / lam1)), 0.0)


def iec_eog(mean_speed, start_s=0.0, *, turbine_class="I", turbulence=None, ti=None,
            hub_height=DEFAULT_HUB_HEIGHT, rotor_diameter=2 * DEFAULT_ROTOR_RADIUS, period_s=10.5) -> SumWind:
    """Constant ``mean_speed`` (m/s) with the IEC extreme operating gust from ``start_s`` (s).

    IEC 61400-1 ed. 3, 6.3.2.2: magnitude from :func:`iec_eog_amplitude`, shape :class:`GustWind`
    over ``period_s`` = 10.5 s. Raises if the dip would take the wind below 0 m/s.
    """
    v = _real("mean_speed", mean_speed, "m/s", lo=0.0)
    vg = iec_eog_amplitude(v, turbine_class, turbulence, ti, hub_height, rotor_diameter)
    _real("start_s", start_s, "s", lo=0.0, lo_open=False)
    _real("period_s", period_s, "s", lo=0.0)
    if np.any(v + _EOG_MIN * vg < 0):
        raise ValueError(f"mean_speed {v} m/s is too low for a gust of {vg} m/s (the dip goes below 0 m/s)")
    return SumWind((ConstantWind(v), GustWind(vg, start_s, period_s)))


# ============================================================================================
# Convenience: mean + turbulence
# ============================================================================================
_WIND_MODELS = ("spectral", "filter")


def turbulent_wind(mean_speed, turbulence=None, ti=None, *, model="spectral", rotor_average=False,
                   hub_height=DEFAULT_HUB_HEIGHT, rotor_radius=DEFAULT_ROTOR_RADIUS, gaussian=False,
                   grid_dt=0.1, filter_shape="kaimal", length_scale=None) -> SumWind:
    """Constant mean wind plus IEC 61400-1 ed. 3 normal turbulence (docs/MODEL.md section 3).

    ``mean_speed`` V (m/s, > 0; scalar or per turbine). Turbulence: an IEC class ``turbulence``
    'A' | 'B' | 'C' (``sigma = Iref*(0.75 V + 5.6)``; class A when neither is given) or an
    explicit turbulence intensity ``ti`` in (0, ``TI_MAX`` = 0.5] (``sigma = ti*V``, ``check_ti``), not both. ``model``:
    'spectral' (:class:`KaimalTurbulence`; ``gaussian`` and ``grid_dt`` apply) or 'filter'
    (:class:`FilterTurbulence` with ``filter_shape`` 'kaimal' or 'benchmark'). ``rotor_average``
    applies the disk coherence of a rotor of ``rotor_radius`` (m). ``length_scale`` L (m)
    defaults to the IEC 8.1*0.7*min(hub_height, 60) (340.2 m at 87 m), or 600 m for the
    benchmark filter; the coherence scale is always the IEC one.
    """
    if model not in _WIND_MODELS:
        raise ValueError(f"wind model must be one of {_WIND_MODELS}, got {model!r}")
    if model == "spectral" and filter_shape != "kaimal":
        raise ValueError(f"filter_shape={filter_shape!r} needs model='filter' (the spectral model is Kaimal)")
    v = _real("mean_speed", mean_speed, "m/s", lo=0.0)
    sigma = _sigma_from(v, turbulence, ti)
    lc = iec_length_scale(hub_height)
    if length_scale is None:
        length_scale = 600.0 if (model == "filter" and filter_shape == "benchmark") else lc
    ls = _real("length_scale", length_scale, "m", lo=0.0)
    rr = _real("rotor_radius", rotor_radius, "m", lo=0.0)
    if model == "spectral":
        turb = KaimalTurbulence(v, sigma, ls, lc, rr, gaussian=bool(gaussian), rotor_average=bool(rotor_average),
                                grid_dt=float(grid_dt))
    else:
        turb = FilterTurbulence(v, sigma, ls, lc, rr, shape=filter_shape, rotor_average=bool(rotor_average))
    turb.validate(0.0)
    return SumWind((ConstantWind(v), turb))
