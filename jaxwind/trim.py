"""Steady operating points (trim) at the initial wind (MODEL.md section 7).

Set-up code in float64 NumPy, vectorised over turbines. At steady state ``wr = wg/Ng``, the
tower rests at ``xt = Ft/Kt``, ``Kdt*theta = Ta - Br*wr`` and the generator torque satisfies
``Tg = eta_dt*(Ta - Br*wr)/Ng - Bg*Ng*wr`` [derived].
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .aerodynamics import aero_loads
from .parameters import TurbineParams
from .plant import PlantState


class Trim(NamedTuple):
    """A steady operating point of every turbine (NumPy arrays of shape ``(n,)``)."""

    state: PlantState
    wind_speed: np.ndarray  # m/s
    pitch_deg: np.ndarray  # deg
    aero_torque: np.ndarray  # N m
    gen_torque_ref: np.ndarray  # N m


def _np_params(params: TurbineParams) -> TurbineParams:
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=float), params)


def _aero_np(p, wind, rotor_speed, pitch):
    return aero_loads(p.rotor, p.rotor_radius, p.air_density, wind, 0.0, rotor_speed, pitch, xp=np)


def torque_law_np(p, gen_speed):
    """Full-load torque law ``Tg_ref = P_rated/(eta_g*wg)`` clipped to the torque limits."""
    g = p.generator
    return np.clip(g.rated_power / (g.efficiency * gen_speed), g.torque_min, p.gen_torque_max)


def required_aero_torque(p, rotor_speed, gen_torque):
    """Aerodynamic torque that holds ``rotor_speed`` steady against ``gen_torque``."""
    d = p.drivetrain
    return d.gear_ratio / d.efficiency * (gen_torque + d.gen_friction * d.gear_ratio * rotor_speed) \
        + d.rotor_friction * rotor_speed


def _state(p, wind, wr, pitch, tg):
    d = p.drivetrain
    aero = _aero_np(p, wind, wr, pitch)
    theta = (aero.torque - d.rotor_friction * wr) / d.shaft_stiffness
    xt = aero.thrust / p.tower.stiffness
    z = np.zeros_like(wr)
    st = PlantState(wr, wr * d.gear_ratio, theta, xt, z, tg, pitch, z)
    return st, aero


def _bisect(f, lo, hi, n_iter=80):
    flo = f(lo)
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        fm = f(mid)
        left = np.sign(fm) == np.sign(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


def trim_rated(params: TurbineParams, wind_speed) -> Trim:
    """Closed-loop trim: rated generator speed, and the pitch on the feathering branch that
    balances the aerodynamic torque (the largest root in [pitch.min_deg, pitch.max_deg]).

    Raises ``ValueError`` when the wind is below rated (no pitch gives enough power).
    """
    p = _np_params(params)
    wind = np.atleast_1d(np.asarray(wind_speed, dtype=float))
    wr = np.broadcast_to(p.rated_rotor_speed, wind.shape).astype(float)
    tg = np.broadcast_to(torque_law_np(p, wr * p.drivetrain.gear_ratio), wind.shape).astype(float)
    ta_req = required_aero_torque(p, wr, tg)

    def resid(beta):
        return _aero_np(p, wind, wr, beta).torque - ta_req

    lo_lim = np.broadcast_to(p.pitch.min_deg, wind.shape).astype(float)
    hi_lim = np.broadcast_to(p.pitch.max_deg, wind.shape).astype(float)
    grid = np.linspace(0.0, 1.0, 721)
    # scan down from the feathered end; the first upward crossing is the feathering-branch root
    lo = np.full(wind.shape, np.nan)
    hi = np.full(wind.shape, np.nan)
    prev_b = hi_lim.copy()
    prev_r = resid(prev_b)
    found = prev_r >= 0  # already enough torque at the feathered end: no full-load trim either
    at_end = found.copy()
    for s in grid[::-1][1:]:
        b = lo_lim + s * (hi_lim - lo_lim)
        r = resid(b)
        new = (~found) & (r >= 0) & (prev_r < 0)
        lo = np.where(new, b, lo)
        hi = np.where(new, prev_b, hi)
        found |= new
        prev_b, prev_r = b, r
    bad = ~found | at_end
    if np.any(bad):
        v = wind[bad][0]
        raise ValueError(
            f"wind_speed {v:.3g} m/s at t=0 has no full-load trim at rated speed (the rotor cannot "
            "reach rated power at any pitch, or exceeds it fully feathered); closed-loop "
            "controllers start in full load: use a wind above rated (about 12.75 m/s for the "
            "benchmark rotor) or give an initial state"
        )
    beta = _bisect(resid, lo, hi)
    state, aero = _state(p, wind, wr, beta, tg)
    return Trim(state, wind, beta, aero.torque, tg)


def rated_wind_speed(params: TurbineParams) -> float:
    """The lowest wind (m/s) with a full-load trim at rated speed (about 12.75 m/s for the benchmark
    rotor): below it no pitch gives rated power. Shared parameters only."""
    p = _np_params(params)
    if any(np.ndim(v) for v in __import__("jax").tree_util.tree_leaves(p._replace(rotor=None))):
        raise ValueError("rated_wind_speed needs parameters shared by the batch")
    wr = np.array([float(p.rated_rotor_speed)])
    ta_req = required_aero_torque(p, wr, torque_law_np(p, wr * p.drivetrain.gear_ratio))
    betas = np.linspace(float(p.pitch.min_deg), min(float(p.pitch.max_deg), 30.0), 301)

    def deficit(v):  # the best torque over pitch at wind v, minus the required torque
        ta = _aero_np(p, np.full(betas.shape, v), np.full(betas.shape, wr[0]), betas).torque
        return ta.max() - ta_req[0]

    lo, hi = 3.0, 40.0
    if deficit(hi) < 0:
        raise ValueError("the rotor cannot reach rated power below 40 m/s")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if deficit(mid) < 0 else (lo, mid)
    return hi


def trim_fixed_pitch(params: TurbineParams, wind_speed, pitch_deg) -> Trim:
    """Open-loop trim: at the given pitch, the equilibrium rotor speed nearest rated, with the
    full-load torque law acting on the generator."""
    p = _np_params(params)
    wind = np.atleast_1d(np.asarray(wind_speed, dtype=float))
    beta = np.broadcast_to(np.clip(np.asarray(pitch_deg, dtype=float), p.pitch.min_deg, p.pitch.max_deg),
                           wind.shape).astype(float)
    ng = p.drivetrain.gear_ratio
    wr_rated = np.broadcast_to(p.rated_rotor_speed, wind.shape).astype(float)

    def resid(wr):
        tg = torque_law_np(p, wr * ng)
        return _aero_np(p, wind, wr, beta).torque - required_aero_torque(p, wr, tg)

    best = np.full(wind.shape, np.nan)
    best_lo = np.full(wind.shape, np.nan)
    best_hi = np.full(wind.shape, np.nan)
    fracs = np.linspace(0.05, 3.0, 1200)
    prev_w = fracs[0] * wr_rated
    prev_r = resid(prev_w)
    for f in fracs[1:]:
        w = f * wr_rated
        r = resid(w)
        cross = np.sign(r) != np.sign(prev_r)
        dist = np.abs(0.5 * (w + prev_w) - wr_rated)
        take = cross & ~(dist >= np.abs(np.nan_to_num(best, nan=np.inf) - wr_rated))
        best = np.where(take, 0.5 * (w + prev_w), best)
        best_lo = np.where(take, prev_w, best_lo)
        best_hi = np.where(take, w, best_hi)
        prev_w, prev_r = w, r
    if np.any(np.isnan(best)):
        i = int(np.argmax(np.isnan(best)))
        raise ValueError(
            f"no equilibrium rotor speed between 0.05 and 3 x rated for pitch_deg {beta[i]:.3g} "
            f"at wind_speed {wind[i]:.3g} m/s; choose another fixed pitch or give an initial state"
        )
    wr = _bisect(resid, best_lo, best_hi)
    tg = torque_law_np(p, wr * ng)
    state, aero = _state(p, wind, wr, beta, tg)
    return Trim(state, wind, beta, aero.torque, tg)
