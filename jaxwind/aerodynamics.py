"""Rotor aerodynamics (docs/MODEL.md 1.1): power and thrust coefficients, torque and thrust.

Functions take an array module ``xp`` (``jax.numpy`` by default, ``numpy`` for the set-up code such
as the trim), broadcast over any leading batch shape, and take pitch in degrees.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple, Optional

import jax.numpy as jnp
import numpy as np

from . import _io

BETZ_CP = 16.0 / 27.0


class FormulaRotor(NamedTuple):
    """The paper's empirical Cp (Appendix B) with actuator-disk thrust.

    ``min_pitch_deg`` [choice]: the formula has a pole at beta = -1 deg (``beta**3 + 1 = 0``) and
    turns meaningless between about -1 and -0.85 deg, where 1/Li changes sign; the formula is
    evaluated at ``max(beta, min_pitch_deg)`` (default 0 deg, where its Cp maximum lies), so a
    pitch below it sees the Cp of ``min_pitch_deg``. Set it to -inf to use the formula as is.
    """

    min_pitch_deg: float = 0.0


class TableRotor(NamedTuple):
    """A tabulated rotor: ``cp[i, j]`` at ``tsr[i]`` and ``pitch_deg[j]``; ``ct`` optional.

    Bilinear interpolation, clamped to the table's edges. Without ``ct`` the actuator-disk
    thrust of the interpolated Cp is used.
    """

    tsr: np.ndarray
    pitch_deg: np.ndarray
    cp: np.ndarray
    ct: Optional[np.ndarray] = None


# --------------------------------------------------------------------------------------------
# Coefficients
# --------------------------------------------------------------------------------------------
def cp_formula(tsr, pitch_deg, xp=jnp):
    """Paper Appendix B (A-5): ``Cp = 0.5176*(116/Li - 0.4*beta - 5)*exp(-21/Li) + 0.0068*lam``.

    ``1/Li = 1/(lam + 0.08*beta) - 0.035/(beta**3 + 1)``. Valid where both denominators are
    positive and 1/Li > 0; callers guard the inputs (see ``FormulaRotor``).
    """
    inv_li = 1.0 / (tsr + 0.08 * pitch_deg) - 0.035 / (pitch_deg**3 + 1.0)
    return 0.5176 * (116.0 * inv_li - 0.4 * pitch_deg - 5.0) * xp.exp(-21.0 * inv_li) + 0.0068 * tsr


def _induction_polynomial(degree: int = 10):
    """Power-basis coefficients (highest first) of the axial induction ``a`` as a polynomial in
    ``s = sqrt(16/27 - Cp)`` on the actuator-disk branch ``a`` in [0, 1/3] (least squares on a fine
    grid of ``a``). In ``s`` the branch is smooth up to the Betz limit, where ``a(Cp)`` itself has
    a square-root singularity that slows any polynomial in ``Cp``."""
    a = np.linspace(0.0, 1.0 / 3.0, 20001)
    c = 4.0 * a * (1.0 - a) ** 2
    s = np.sqrt(np.maximum(BETZ_CP - c, 0.0))
    fit = np.polynomial.Polynomial.fit(s, a, degree, domain=[0.0, math.sqrt(BETZ_CP)])
    return tuple(float(x) for x in fit.convert().coef[::-1])


_INDUCTION_POLY = _induction_polynomial()


def actuator_disk_ct(cp, xp=jnp):
    """Thrust coefficient of the actuator disk that extracts ``cp`` (docs/MODEL.md 1.1 [choice]).

    Solves ``Cp = 4a(1-a)**2`` for the axial induction ``a`` in [0, 1/3], then ``Ct = 4a(1-a)``;
    ``cp`` is clipped into [0, 16/27) first. A degree-10 polynomial in ``sqrt(16/27 - Cp)``
    (``_induction_polynomial``): the error in Ct is below 5e-10 up to Cp = 0.59 against the
    closed-form root ``a = 2/3 - 2/3*cos(arccos(1 - 27*Cp/8)/3)``, with one square root and no
    division (the engine evaluates it at every RK4 stage).
    """
    c = xp.clip(cp, 0.0, BETZ_CP - 1e-6)
    s = xp.sqrt(BETZ_CP - c)
    a = 0.0
    for coef in _INDUCTION_POLY:
        a = a * s + coef
    a = xp.clip(a, 0.0, 1.0 / 3.0)
    return 4.0 * a * (1.0 - a)


def actuator_disk_ct_exact(cp, xp=np):
    """Closed-form actuator-disk thrust (for tests): the cubic's root in [0, 1/3]."""
    c = xp.clip(cp, 0.0, BETZ_CP)
    a = 2.0 / 3.0 - (2.0 / 3.0) * xp.cos(xp.arccos(1.0 - 27.0 * c / 8.0) / 3.0)
    return 4.0 * a * (1.0 - a)


def _interval(grid, x, xp):
    """Index i of the grid interval [g_i, g_{i+1}] holding x (clamped), and the weight in it."""
    n = grid.shape[0]
    xc = xp.clip(x, grid[0], grid[-1])
    i = xp.sum(xc[..., None] >= grid[1:-1], axis=-1) if n > 2 else xp.zeros(xp.shape(xc), "int32")
    lo = xp.take(grid, i)
    hi = xp.take(grid, i + 1)
    w = (xc - lo) / (hi - lo)
    return i, w


def _bilinear(table, tsr_grid, pitch_grid, tsr, pitch_deg, xp):
    i, wi = _interval(tsr_grid, tsr, xp)
    j, wj = _interval(pitch_grid, pitch_deg, xp)
    n_p = pitch_grid.shape[0]
    flat = table.reshape(-1)
    k = i * n_p + j
    c00 = xp.take(flat, k)
    c01 = xp.take(flat, k + 1)
    c10 = xp.take(flat, k + n_p)
    c11 = xp.take(flat, k + n_p + 1)
    return (1 - wi) * ((1 - wj) * c00 + wj * c01) + wi * ((1 - wj) * c10 + wj * c11)


def power_coefficient(rotor, tsr, pitch_deg, xp=jnp):
    """Cp(lam, beta) of a ``FormulaRotor`` or ``TableRotor``."""
    if isinstance(rotor, FormulaRotor):
        return cp_formula(tsr, xp.maximum(pitch_deg, rotor.min_pitch_deg), xp)
    return _bilinear(xp.asarray(rotor.cp), xp.asarray(rotor.tsr), xp.asarray(rotor.pitch_deg),
                     tsr, pitch_deg, xp)


def thrust_coefficient(rotor, tsr, pitch_deg, cp=None, xp=jnp):
    """Ct(lam, beta): the table's, or the actuator-disk thrust of Cp."""
    if isinstance(rotor, TableRotor) and rotor.ct is not None:
        return _bilinear(xp.asarray(rotor.ct), xp.asarray(rotor.tsr), xp.asarray(rotor.pitch_deg),
                         tsr, pitch_deg, xp)
    if cp is None:
        cp = power_coefficient(rotor, tsr, pitch_deg, xp)
    return actuator_disk_ct(cp, xp)


class AeroLoads(NamedTuple):
    torque: object  # Ta, N m
    thrust: object  # Ft, N
    tsr: object  # lam, -
    cp: object  # -
    rel_wind: object  # Vr = Vw - dxt, m/s


def aero_loads(rotor, radius, air_density, wind_speed, tower_velocity, rotor_speed, pitch_deg,
               xp=jnp, rel_wind_floor=0.1, rotor_speed_floor=1e-3, cp_scale=1.0):
    """Aerodynamic torque and thrust (docs/MODEL.md 1.1).

    ``Vr = Vw - dxt``, ``lam = R*wr/Vr``, ``Ta = 0.5*rho*pi*R**3*Vr**2*Cp/lam``,
    ``Ft = 0.5*rho*pi*R**2*Vr**2*Ct``. Vr and wr are floored (the run is flagged by the
    simulator when they leave the valid range) so the formula never yields NaN. ``cp_scale``
    (``TurbineParams.cp_scale``) multiplies the rotor's Cp before the torque and thrust.
    """
    vr = wind_speed - tower_velocity
    vr_s = xp.maximum(vr, rel_wind_floor)
    wr_s = xp.maximum(rotor_speed, rotor_speed_floor)
    tsr = radius * wr_s / vr_s
    cp = cp_scale * power_coefficient(rotor, tsr, pitch_deg, xp)
    ct = thrust_coefficient(rotor, tsr, pitch_deg, cp=cp, xp=xp)
    q = 0.5 * air_density * math.pi * radius**2 * vr_s**2
    torque = q * radius * cp / tsr
    thrust = q * ct
    return AeroLoads(torque, thrust, tsr, cp, vr)


def _max_slope(x, floor, xp):
    """The derivative of ``maximum(x, floor)`` in ``x`` as JAX's forward mode gives it: 1 above the
    floor, 0 below it and 1/2 at a tie (``lax.max`` splits the tangent between equal operands)."""
    return xp.where(x > floor, 1.0, xp.where(x == floor, 0.5, 0.0))


def _clip_slope(x, lo, hi, xp):
    """The derivative of ``clip(x, lo, hi)`` (``minimum(maximum(x, lo), hi)``) in ``x`` as JAX's forward
    mode gives it (1/2 at either edge)."""
    return _max_slope(x, lo, xp) * xp.where(x < hi, 1.0, xp.where(x == hi, 0.5, 0.0))


def _interval_slope(grid, x, xp):
    """``(i, w, dw/dx)`` of ``_interval``: the interval, the weight in it and the weight's derivative."""
    i, w = _interval(grid, x, xp)
    lo = xp.take(grid, i)
    hi = xp.take(grid, i + 1)
    return i, w, _clip_slope(x, grid[0], grid[-1], xp) / (hi - lo)


def power_coefficient_partials(rotor, tsr, pitch_deg, xp=jnp):
    """``(dCp/dlam, dCp/dbeta)`` of ``power_coefficient`` (per deg), analytic: the derivatives that
    ``jax.jvp`` of ``power_coefficient`` gives, to rounding (at the guards and the table's edges with
    JAX's convention: half the slope at a tie, ``_max_slope``).

    Formula rotor, with ``b = max(beta, min_pitch_deg)``, ``x = lam + 0.08*b``, ``1/Li = 1/x -
    0.035/(b**3 + 1)``, ``E = exp(-21/Li)`` and ``g = 116/Li - 0.4*b - 5``:
    ``dCp/d(1/Li) = 0.5176*E*(116 - 21*g)``, ``dCp/dlam = -dCp/d(1/Li)/x**2 + 0.0068`` and
    ``dCp/db = dCp/d(1/Li)*(-0.08/x**2 + 0.105*b**2/(b**3 + 1)**2) - 0.20704*E``. Table rotor: the
    slopes of the bilinear interpolation in its cell (0 outside the table, where it is clamped).
    The expressions of ``cp_formula`` are written alike, so that XLA computes them once for both.
    """
    if isinstance(rotor, FormulaRotor):
        b = xp.maximum(pitch_deg, rotor.min_pitch_deg)
        r = 1.0 / (tsr + 0.08 * b)
        y = b**3 + 1.0
        inv_li = r - 0.035 / y
        e = xp.exp(-21.0 * inv_li)
        dcp_du = 0.5176 * e * (116.0 - 21.0 * (116.0 * inv_li - 0.4 * b - 5.0))
        r2 = r * r
        dcp_dt = 0.0068 - dcp_du * r2
        dcp_db = dcp_du * (0.105 * b**2 / (y * y) - 0.08 * r2) - 0.20704 * e
        return dcp_dt, dcp_db * _max_slope(pitch_deg, rotor.min_pitch_deg, xp)
    table = xp.asarray(rotor.cp)
    tsr_grid, pitch_grid = xp.asarray(rotor.tsr), xp.asarray(rotor.pitch_deg)
    i, wi, dwi = _interval_slope(tsr_grid, tsr, xp)
    j, wj, dwj = _interval_slope(pitch_grid, pitch_deg, xp)
    n_p = pitch_grid.shape[0]
    flat = table.reshape(-1)
    k = i * n_p + j
    c00 = xp.take(flat, k)
    c01 = xp.take(flat, k + 1)
    c10 = xp.take(flat, k + n_p)
    c11 = xp.take(flat, k + n_p + 1)
    d_i = (1 - wj) * (c10 - c00) + wj * (c11 - c01)
    d_j = (1 - wi) * (c01 - c00) + wi * (c11 - c10)
    return d_i * dwi, d_j * dwj


def aero_torque_partials(rotor, radius, air_density, rel_wind, rotor_speed, pitch_deg, tsr, torque, xp=jnp,
                         rel_wind_floor=0.1, rotor_speed_floor=1e-3, cp_scale=1.0):
    """``(dTa/dwr, dTa/dbeta, dTa/ddxt)`` of ``aero_loads``' torque with the wind held (N m s/rad,
    N m/deg, N m s/m), from the loads already computed at the point (``rel_wind`` ``Vr``, ``tsr``
    and ``torque`` of its ``AeroLoads``): the derivatives that ``jax.jvp`` of ``aero_loads``
    gives, to rounding, without a second pass through Cp.

    With ``P = 0.5*rho*pi*R**3*Vr_s**2`` (so ``Ta = P*Cp/lam``) and ``Cp_lam``, ``Cp_beta`` the scaled
    partials of ``power_coefficient_partials``: ``dTa/dwr_s = (P*Cp_lam - Ta)/wr_s``,
    ``dTa/dbeta = P*Cp_beta/lam`` and ``dTa/dVr_s = (3*Ta - P*Cp_lam)/Vr_s``, with ``dVr/ddxt = -1``
    and the floors of ``Vr`` and ``wr`` as ``_max_slope``.
    """
    vr_s = xp.maximum(rel_wind, rel_wind_floor)
    wr_s = xp.maximum(rotor_speed, rotor_speed_floor)
    dcp_dt, dcp_db = power_coefficient_partials(rotor, tsr, pitch_deg, xp)
    p = (0.5 * air_density * math.pi * radius**3) * vr_s**2
    p_cpt = p * (cp_scale * dcp_dt)
    d_wr = (p_cpt - torque) / wr_s * _max_slope(rotor_speed, rotor_speed_floor, xp)
    d_beta = p * (cp_scale * dcp_db) / tsr
    d_dxt = -(3.0 * torque - p_cpt) / vr_s * _max_slope(rel_wind, rel_wind_floor, xp)
    return d_wr, d_beta, d_dxt


# --------------------------------------------------------------------------------------------
# Tables: ROSCO Cp_Ct_Cq text files and long CSV files
# --------------------------------------------------------------------------------------------
def _check_grid(name, grid, source):
    if grid.ndim != 1 or grid.size < 2:
        raise ValueError(f"{source}: {name} must hold at least 2 values, got {grid.size}")
    if not np.all(np.isfinite(grid)) or not np.all(np.diff(grid) > 0):
        raise ValueError(f"{source}: {name} must be finite and strictly increasing")


def _check_table(name, table, shape, source, lo=-2.0, hi=2.0):
    if table.shape != shape:
        raise ValueError(f"{source}: {name} has shape {table.shape}, expected {shape} (tsr x pitch)")
    if not np.all(np.isfinite(table)):
        raise ValueError(f"{source}: {name} holds non-finite values")
    if np.any(table < lo) or np.any(table > hi):
        raise ValueError(f"{source}: {name} values must lie in [{lo}, {hi}]")


def make_table_rotor(tsr, pitch_deg, cp, ct=None, source="table") -> TableRotor:
    """Validate and build a ``TableRotor`` (``cp`` of shape ``(len(tsr), len(pitch_deg))``)."""
    tsr = np.asarray(tsr, dtype=float)
    pitch_deg = np.asarray(pitch_deg, dtype=float)
    cp = np.asarray(cp, dtype=float)
    _check_grid("tsr", tsr, source)
    _check_grid("pitch_deg", pitch_deg, source)
    if np.any(tsr <= 0):
        raise ValueError(f"{source}: tsr values must be > 0")
    _check_table("cp", cp, (tsr.size, pitch_deg.size), source, -100.0, BETZ_CP)
    if ct is not None:
        ct = np.asarray(ct, dtype=float)
        _check_table("ct", ct, (tsr.size, pitch_deg.size), source, -100.0, 100.0)
    if cp.max() <= 0:
        raise ValueError(f"{source}: cp has no positive value")
    return TableRotor(tsr, pitch_deg, cp, ct)


def load_rosco_table(path) -> TableRotor:
    """Read a ROSCO ``Cp_Ct_Cq.*.txt`` performance file (pitch in deg along columns, TSR rows)."""
    path = Path(path)
    source = str(path)
    lines = path.read_text().splitlines()

    def vector_after(marker):
        for n, line in enumerate(lines):
            if line.startswith("#") and marker in line.lower():
                for follow in lines[n + 1:]:
                    if follow.strip():
                        return np.array(follow.split(), dtype=float)
        raise ValueError(f"{source}: no '{marker}' section (not a ROSCO Cp_Ct_Cq file)")

    def matrix_after(marker, n_rows):
        for n, line in enumerate(lines):
            if line.startswith("#") and marker in line.lower():
                rows = [ln for ln in lines[n + 1:] if ln.strip()][:n_rows]
                try:
                    return np.array([r.split() for r in rows], dtype=float)
                except ValueError as exc:
                    raise ValueError(f"{source}: malformed '{marker}' matrix: {exc}") from None
        return None

    try:
        pitch = vector_after("pitch angle vector")
        tsr = vector_after("tsr vector")
    except ValueError as exc:
        if "could not convert" in str(exc):
            raise ValueError(f"{source}: malformed grid vector: {exc}") from None
        raise
    cp = matrix_after("power coefficient", tsr.size)
    if cp is None:
        raise ValueError(f"{source}: no '# Power coefficient' section")
    ct = matrix_after("thrust coefficient", tsr.size)
    return make_table_rotor(tsr, pitch, cp, ct, source)


def load_csv_table(path) -> TableRotor:
    """Read a long CSV (``tsr, pitch_deg, cp`` and optionally ``ct``; ``#`` comments) on a full grid."""
    import pandas as pd

    path = Path(path)
    source = str(path)
    try:
        _io.check_csv_fields(path, source)
        df = pd.read_csv(path, comment="#")
    except ValueError:
        raise
    except Exception as exc:  # pandas parser errors
        raise ValueError(f"{source}: cannot read CSV: {exc}") from None
    df.columns = [c.strip().lower() for c in df.columns]
    for col in ("tsr", "pitch_deg", "cp"):
        if col not in df.columns:
            raise ValueError(f"{source}: missing column {col!r}; columns are {list(df.columns)}")
    cols = ["tsr", "pitch_deg", "cp"] + (["ct"] if "ct" in df.columns else [])
    try:
        df = df[cols].astype(float)
    except ValueError as exc:
        raise ValueError(f"{source}: non-numeric value: {exc}") from None
    tsr = np.unique(df["tsr"].to_numpy())
    pitch = np.unique(df["pitch_deg"].to_numpy())
    if len(df) != tsr.size * pitch.size or df.duplicated(["tsr", "pitch_deg"]).any():
        raise ValueError(
            f"{source}: rows must cover the full tsr x pitch grid once each "
            f"({tsr.size} x {pitch.size} = {tsr.size * pitch.size}), got {len(df)} rows"
        )
    grid = df.pivot(index="tsr", columns="pitch_deg")
    cp = grid["cp"].loc[tsr, pitch].to_numpy()
    ct = grid["ct"].loc[tsr, pitch].to_numpy() if "ct" in cols else None
    return make_table_rotor(tsr, pitch, cp, ct, source)


def load_rotor_table(path) -> TableRotor:
    """Read a rotor table, ROSCO text or long CSV by content."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"rotor table {path} does not exist")
    head = path.read_text()[:4000]
    if "pitch angle vector" in head.lower():
        return load_rosco_table(path)
    return load_csv_table(path)
