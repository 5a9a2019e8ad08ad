"""Steady operating points (trim) at the initial wind (docs/MODEL.md 4.0 and section 7).

Set-up code in float64 NumPy, vectorised over turbines. At steady state ``wr = wg/Ng``, the
tower rests at ``xt = Ft/Kt``, ``Kdt*theta = Ta - Br*wr`` and the generator torque satisfies
``Tg = eta_dt*(Ta - Br*wr)/Ng - Bg*Ng*wr`` [derived], with ``Tg`` the torque controller's steady law.

- Full load (``trim_rated``): rated speed and the pitch on the feathering branch that balances the
  aerodynamic torque, from the rated wind (about 12.75 m/s) up.
- Partial load (``trim_partial_load``): the pitch at its lower limit (where the pitch controllers
  sit in region 1) and the speed at which the region-1 law ``Kopt*wg**2`` balances the rotor.
- ``operating_point`` picks one of the two by the wind; ``cut_in_wind_speed`` is the lowest wind
  with a partial-load operating point.

Every pitch controller has ``trim(params, wind_speed, torque) -> Trim``, the operating point a run
starts from: ``closed_loop_trim`` for the closed-loop controllers, ``trim_fixed_pitch`` for a fixed pitch.
"""

from __future__ import annotations

import collections
import copy
from typing import NamedTuple, Optional

import numpy as np

from ._pytree import fingerprint
from .aerodynamics import aero_loads, power_coefficient
from .parameters import TurbineParams
from .plant import PlantState, with_states


class Trim(NamedTuple):
    """A steady operating point of every turbine (NumPy arrays of shape ``(n,)``)."""

    state: PlantState
    wind_speed: np.ndarray  # m/s
    pitch_deg: np.ndarray  # deg
    aero_torque: np.ndarray  # N m
    gen_torque_ref: np.ndarray  # N m
    full_load: Optional[np.ndarray] = None  # bool: region 2 of the torque controller (None: full load)


def _np_params(params: TurbineParams) -> TurbineParams:
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=float), params)


def _default_torque(torque, params):
    from .torque import TorqueController

    torque = TorqueController() if torque is None else torque
    return torque.bind(params) if hasattr(torque, "bind") else torque


def _aero_np(p, wind, rotor_speed, pitch):
    return aero_loads(p.rotor, p.rotor_radius, p.air_density, wind, 0.0, rotor_speed, pitch, xp=np,
                      cp_scale=p.cp_scale)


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
    if p.blade_edge is not None:  # the edge spring carries the aerodynamic torque
        st = with_states(st, edge_angle=aero.torque / p.blade_edge.stiffness, edge_rate=z)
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


def _best_pitch(torque_at, lo, hi, n=721, rounds=3):
    """The pitch in [lo, hi] (per turbine) that maximises ``torque_at(beta)``: a grid search refined
    ``rounds`` times around its best point (to about 1e-7 of the range)."""
    a, b = lo.astype(float), hi.astype(float)
    best = a
    for _ in range(rounds):
        grid = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
        vals = torque_at(grid)  # (n, m): the turbine axis broadcasts
        k = np.argmax(vals, axis=0)
        cols = np.arange(a.size)
        best = grid[k, cols]
        step = (b - a) / (n - 1)
        a, b = np.maximum(lo, best - step), np.minimum(hi, best + step)
    return best


def trim_rated(params: TurbineParams, wind_speed) -> Trim:
    """Closed-loop trim in full load: rated generator speed, and the pitch on the feathering branch
    that balances the aerodynamic torque (the largest root in [pitch.min_deg, pitch.max_deg]).
    The torque at rated speed is the rated torque under either full-load law.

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
    # just above the rated wind the residual is positive only in a narrow band around the pitch of
    # maximum torque, which the scan may step over: bracket the root from that pitch upwards
    missed = ~found & ~at_end
    if np.any(missed):
        idx = np.nonzero(missed)[0]
        sub = lambda x: x[idx]  # noqa: E731
        p_sub = p
        w_sub, wr_sub, req_sub = sub(wind), sub(wr), sub(ta_req)
        best = _best_pitch(lambda b: _aero_np(p_sub, w_sub, wr_sub, b).torque, sub(lo_lim), sub(hi_lim))
        # (within 1e-7 of the required torque: at the rated wind itself the two searches of the
        # maximum differ by that much on the kink of a bilinear table)
        ok = _aero_np(p_sub, w_sub, wr_sub, best).torque - req_sub >= -1e-7 * np.abs(req_sub)
        step = (sub(hi_lim) - sub(lo_lim)) / (grid.size - 1)
        upper = np.minimum(best + step, sub(hi_lim))
        lo[idx] = np.where(ok, best, lo[idx])
        hi[idx] = np.where(ok, upper, hi[idx])
        found[idx] = ok
    bad = ~found | at_end
    if np.any(bad):
        v = wind[bad][0]
        raise ValueError(
            f"wind_speed {v:.3g} m/s at t=0 has no full-load trim at rated speed (the rotor cannot "
            "reach rated power at any pitch, or exceeds it fully feathered); with the full-load torque "
            "law alone (regions off) closed-loop controllers start in full load: use a wind above rated "
            "(about 12.75 m/s for the benchmark rotor), the torque controller's regions, or an initial state"
        )
    beta = _bisect(resid, lo, hi)
    state, aero = _state(p, wind, wr, beta, tg)
    return Trim(state, wind, beta, aero.torque, tg, np.ones(wind.shape, bool))


_RATED_CACHE: dict = {}


def rated_wind_speed(params: TurbineParams) -> float:
    """The lowest wind (m/s) with a full-load trim at rated speed (about 12.75 m/s for the benchmark
    rotor): below it no pitch gives rated power. Shared parameters only."""
    p = _np_params(params)
    if any(np.ndim(v) for v in __import__("jax").tree_util.tree_leaves(p._replace(rotor=None))):
        raise ValueError("rated_wind_speed needs parameters shared by the batch")
    key = fingerprint(params)
    if key not in _RATED_CACHE:
        if len(_RATED_CACHE) > 64:
            _RATED_CACHE.clear()
        _RATED_CACHE[key] = _rated_wind_speed(p)
    return _RATED_CACHE[key]


def _rated_wind_speed(p) -> float:
    wr = np.array([float(p.rated_rotor_speed)])
    ta_req = required_aero_torque(p, wr, torque_law_np(p, wr * p.drivetrain.gear_ratio))
    lo_b = np.array([float(p.pitch.min_deg)])
    hi_b = np.array([min(float(p.pitch.max_deg), 30.0)])

    def deficit(v):  # the best torque over pitch at wind v, minus the required torque
        ta = lambda b: _aero_np(p, np.array([v]), wr, b).torque  # noqa: E731
        return float(ta(_best_pitch(ta, lo_b, hi_b, n=301))[0] - ta_req[0])

    lo, hi = 3.0, 40.0
    if deficit(hi) < 0:
        raise ValueError("the rotor cannot reach rated power below 40 m/s")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if deficit(mid) < 0 else (lo, mid)
    return hi


# --------------------------------------------------------------------------------------------
# Partial load (region 1 of the torque controller)
# --------------------------------------------------------------------------------------------
#: Rotor-speed grid of the partial-load search, as fractions of the rated rotor speed.
_SPEED_GRID = np.concatenate([np.linspace(0.005, 0.2, 40), np.linspace(0.2, 1.3, 441)[1:]])


def min_operating_tsr(params: TurbineParams) -> float:
    """The lowest tip-speed ratio of a partial-load operating point: half that of the maximum torque
    coefficient ``Cq = Cp/lam`` at the lower pitch limit (6.75 for the formula rotor). It separates
    the rotor's operating branch (whose fold sets the cut-in, at lam near 5) from the creeping
    equilibria near lam = 1, which the formula's ``0.0068*lam`` term alone holds (outside its range)."""
    p = _np_params(params)
    lam = np.linspace(0.5, 20.0, 3901)
    cq = power_coefficient(p.rotor, lam, np.full(lam.shape, float(np.min(p.pitch.min_deg))), xp=np) / lam
    return 0.5 * float(lam[int(np.argmax(cq))])


def _partial_load_root(p, torque, wind, pitch):
    """The highest stable equilibrium rotor speed at ``pitch`` under the steady torque law (rad/s;
    NaN where none), with the residual function."""
    ng = p.drivetrain.gear_ratio
    wr_rated = np.broadcast_to(p.rated_rotor_speed, wind.shape).astype(float)

    def resid(wr):
        tg = torque.steady_torque(wr * ng, p, np)
        return _aero_np(p, wind, wr, pitch).torque - required_aero_torque(p, wr, tg)

    w = _SPEED_GRID[:, None] * wr_rated[None, :]
    r = np.stack([resid(wi) for wi in w])  # (grid, n)
    # a stable root: the residual falls through zero as the speed rises; take the highest one
    cross = (r[:-1] >= 0) & (r[1:] < 0)
    has = cross.any(axis=0)
    top = np.where(has, cross.shape[0] - 1 - np.argmax(cross[::-1], axis=0), 0)
    cols = np.arange(wind.size)
    lo = w[top, cols]
    hi = w[top + 1, cols]
    root = _bisect(resid, lo, hi, n_iter=60)
    return np.where(has, root, np.nan)


def trim_partial_load(params: TurbineParams, wind_speed, torque=None) -> Trim:
    """Partial-load trim (region 1): the pitch at ``pitch.min_deg`` and the highest stable rotor
    speed at which the torque controller's steady law balances the rotor (power balance
    ``eta_g*Tg*wg = Pa - losses``). Raises ``ValueError`` below the cut-in wind speed."""
    p = _np_params(params)
    torque = _default_torque(torque, params)
    wind = np.atleast_1d(np.asarray(wind_speed, dtype=float))
    pitch = np.broadcast_to(p.pitch.min_deg, wind.shape).astype(float)
    wr = _partial_load_root(p, torque, wind, pitch)
    lam_min = min_operating_tsr(params)
    bad = ~np.isfinite(wr) | (p.rotor_radius * np.nan_to_num(wr) / np.maximum(wind, 1e-9) < lam_min)
    if np.any(bad):
        v = wind[bad][0]
        raise ValueError(
            f"wind_speed {v:.3g} m/s at t=0 is below the cut-in wind speed "
            f"{cut_in_wind_speed(params, torque):.3g} m/s of this turbine: below it the region-1 torque law and "
            f"the drivetrain friction leave no operating point (a stable equilibrium at a tip-speed ratio "
            f">= {lam_min:.2f}); start at a higher wind or give an initial state")
    ng = p.drivetrain.gear_ratio
    tg = torque.steady_torque(wr * ng, p, np)
    state, aero = _state(p, wind, wr, pitch, tg)
    return Trim(state, wind, pitch, aero.torque, tg, torque.steady_full_load(wr * ng, p))


_CUT_IN_CACHE: dict = {}


def cut_in_wind_speed(params: TurbineParams, torque=None) -> float:
    """The cut-in wind speed (m/s): ``limits.cut_in_wind_speed`` (3 m/s [choice]) or, where the rotor
    needs more, the lowest wind with a partial-load operating point (``min_operating_tsr``): the
    fold of the operating branch, where the drivetrain friction takes all the rotor can give.
    Shared parameters only."""
    p = _np_params(params)
    if any(np.ndim(v) for v in __import__("jax").tree_util.tree_leaves(p._replace(rotor=None))):
        raise ValueError("cut_in_wind_speed needs parameters shared by the batch")
    torque = _default_torque(torque, params)
    key = fingerprint((params, torque))
    if key not in _CUT_IN_CACHE:
        if len(_CUT_IN_CACHE) > 64:
            _CUT_IN_CACHE.clear()
        _CUT_IN_CACHE[key] = _cut_in(p, params, torque)
    return _CUT_IN_CACHE[key]


def _cut_in(p, params, torque) -> float:
    lam_min = min_operating_tsr(params)
    pitch = np.array([float(p.pitch.min_deg)])

    def operating(v):
        wind = np.array([v])
        wr = _partial_load_root(p, torque, wind, pitch)[0]
        return bool(np.isfinite(wr) and p.rotor_radius * wr / v >= lam_min)

    floor = float(p.limits.cut_in_wind_speed)
    if operating(floor):
        return floor
    lo, hi = floor, rated_wind_speed(params)
    if not operating(hi):
        raise ValueError(f"the turbine has no partial-load operating point up to the rated wind {hi:.3g} m/s")
    for _ in range(30):  # to about 1e-8 m/s
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if operating(mid) else (mid, hi)
    return hi


def per_turbine(params: TurbineParams, n: int, torque=None):
    """The distinct turbines of a batch whose parameters (or torque controller values) differ per
    turbine: a list of ``(indices, params, torque)`` with shared (scalar) values in each group, or
    ``None`` when the whole batch shares them. The rotor is shared by every batch."""
    import jax

    def columns(tree):
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        arrays = [np.asarray(x, dtype=float) for x in leaves]
        return arrays, treedef

    p_cols, p_def = columns(params._replace(rotor=None))
    t_cols, t_def = columns(torque) if torque is not None else ([], None)
    if not any(a.ndim for a in p_cols + t_cols):
        return None
    for a in p_cols + t_cols:
        if a.ndim > 1 or (a.ndim == 1 and a.shape[0] != n):
            raise ValueError(f"per-turbine parameters must have shape ({n},), got {a.shape}")
    table = np.stack([np.broadcast_to(a, (n,)) for a in p_cols + t_cols], axis=1)
    uniq, inverse = np.unique(table, axis=0, return_inverse=True)
    groups = []
    for g, row in enumerate(uniq):
        vals = [float(v) for v in row]
        p_g = jax.tree_util.tree_unflatten(p_def, vals[:len(p_cols)])._replace(rotor=params.rotor)
        t_g = jax.tree_util.tree_unflatten(t_def, vals[len(p_cols):]) if torque is not None else None
        groups.append((np.nonzero(inverse.ravel() == g)[0], p_g, t_g))
    return groups


def _scatter_trims(n, parts) -> Trim:
    """One ``Trim`` of ``n`` turbines from ``(indices, Trim)`` parts."""
    first = parts[0][1]

    def gather(get):
        vals = [get(t) for _, t in parts]
        if any(v is None for v in vals):
            return None
        out = np.empty(n, dtype=np.asarray(vals[0]).dtype)
        for (idx, _), v in zip(parts, vals):
            out[idx] = v
        return out

    state = type(first.state)(*[gather(lambda t, i=i: t.state[i]) for i in range(len(first.state))])
    return Trim(state, *[gather(lambda t, i=i: t[i]) for i in range(1, len(first))])


def operating_point(params: TurbineParams, wind_speed, torque=None) -> Trim:
    """The closed-loop trim at each wind: full load (``trim_rated``) from the rated wind up, partial
    load (``trim_partial_load``) below it when the torque controller has its regions; without them
    a wind below rated is an error (the full-load law has no operating point there). Parameters
    that differ per turbine are trimmed turbine group by turbine group."""
    wind = np.atleast_1d(np.asarray(wind_speed, dtype=float))
    groups = per_turbine(params, wind.shape[0], torque)
    if groups is not None:
        return _scatter_trims(wind.shape[0], [(idx, operating_point(p, wind[idx], t)) for idx, p, t in groups])
    torque = _default_torque(torque, params)
    if not getattr(torque, "regions", False):
        return trim_rated(params, wind)
    v_rated = rated_wind_speed(params)
    full = wind >= v_rated
    if full.all():
        return trim_rated(params, wind)
    if not full.any():
        return trim_partial_load(params, wind, torque)
    a = trim_rated(params, np.where(full, wind, np.max(wind[full])))  # placeholders where partial
    b = trim_partial_load(params, np.where(full, v_rated - 1e-3, wind), torque)

    def pick(x, y):
        return None if x is None else np.where(full, x, y)

    return Trim(type(a.state)(*[pick(x, y) for x, y in zip(a.state, b.state)]), wind,
                *[pick(x, y) for x, y in zip(a[2:], b[2:])])


#: Closed-loop trims already computed, by the digest of their arguments (most recent last; a study
#: trims each chunk once for all its controllers, which share the turbine, wind and torque controller).
_TRIM_CACHE: "collections.OrderedDict" = collections.OrderedDict()
TRIM_CACHE_SIZE = 8  # entries; one per chunk in flight is enough [choice]


def closed_loop_trim(params: TurbineParams, wind_speed, torque=None) -> Trim:
    """The trim a closed-loop pitch controller starts from (its ``trim`` method; docs/MODEL.md 4.0):
    ``operating_point`` at the initial wind ``wind_speed`` (m/s, shape ``(n,)``) under the torque
    controller's steady law. A pure function of its arguments' values, so the last few are kept
    (``TRIM_CACHE_SIZE``) and a repeated call returns a copy of the stored trim (the controllers of
    a study chunk share one)."""
    wind = np.atleast_1d(np.asarray(wind_speed, dtype=float))
    key = fingerprint((params, torque, wind))
    hit = _TRIM_CACHE.get(key)
    if hit is None:
        hit = operating_point(params, wind, torque)
        _TRIM_CACHE[key] = hit
        while len(_TRIM_CACHE) > TRIM_CACHE_SIZE:
            _TRIM_CACHE.popitem(last=False)
    else:
        _TRIM_CACHE.move_to_end(key)
    return copy.deepcopy(hit)  # the caller may write into its arrays


def trim_fixed_pitch(params: TurbineParams, wind_speed, pitch_deg, torque=None) -> Trim:
    """Open-loop trim: at the given pitch, the equilibrium rotor speed nearest rated under the torque
    controller's steady law (``TorqueController.steady_torque``)."""
    p = _np_params(params)
    torque = _default_torque(torque, params)
    wind = np.atleast_1d(np.asarray(wind_speed, dtype=float))
    beta = np.broadcast_to(np.clip(np.asarray(pitch_deg, dtype=float), p.pitch.min_deg, p.pitch.max_deg),
                           wind.shape).astype(float)
    ng = p.drivetrain.gear_ratio
    wr_rated = np.broadcast_to(p.rated_rotor_speed, wind.shape).astype(float)

    def resid(wr):
        tg = torque.steady_torque(wr * ng, p, np)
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
    tg = torque.steady_torque(wr * ng, p, np)
    state, aero = _state(p, wind, wr, beta, tg)
    return Trim(state, wind, beta, aero.torque, tg, torque.steady_full_load(wr * ng, p))


# --------------------------------------------------------------------------------------------
# Sensitivity of the aerodynamic torque to pitch along the full-load trim (docs/MODEL.md 4.1, 7)
# --------------------------------------------------------------------------------------------
def _aero_pitch_slope(p, wind, wr, beta, h=1e-4):
    """dTa/dbeta (N m/deg) by a central difference at (wind, wr, beta)."""
    return (_aero_np(p, wind, wr, beta + h).torque - _aero_np(p, wind, wr, beta - h).torque) / (2 * h)


def trim_pitch_sensitivity(params: TurbineParams, pitch_deg):
    """``(wind_speed, dTa/dbeta)`` of the full-load trim whose pitch is ``pitch_deg``: the wind (m/s)
    at which the rotor at rated speed and that pitch gives the torque of rated power, and the slope
    of the aerodynamic torque there (N m/deg, negative: the control direction). NaN where no wind up
    to 80 m/s gives it. Shared parameters (NumPy, set-up)."""
    p = _np_params(params)
    beta = np.atleast_1d(np.asarray(pitch_deg, dtype=float))
    wr = np.full(beta.shape, float(p.rated_rotor_speed))
    ta_req = required_aero_torque(p, wr, torque_law_np(p, wr * p.drivetrain.gear_ratio))

    def resid(v):
        return _aero_np(p, v, wr, beta).torque - ta_req

    lo = np.full(beta.shape, 0.9 * rated_wind_speed(params))
    hi = np.full(beta.shape, 80.0)
    ok = (resid(lo) < 0) & (resid(hi) > 0)
    v = _bisect(resid, lo, hi, n_iter=60)
    slope = _aero_pitch_slope(p, v, wr, beta)
    return np.where(ok, v, np.nan), np.where(ok, slope, np.nan)


def full_load_speed_loop(params: TurbineParams, pitch_deg):
    """``(wind_speed, A, B)`` of the rigid rotor's speed loop along the full-load trim whose pitch is
    ``pitch_deg`` (the model ROSCO's gain schedules are tuned on, Abbas et al., Wind Energ. Sci. 7,
    2022: ``J dw/dt = A dw + B dbeta``): ``A`` the slope of the aerodynamic torque less the drivetrain
    friction with the rotor speed (N m s/rad, negative: aerodynamic damping) at rated speed and the
    trim's wind, ``B`` its slope with the pitch (N m/rad). NaN where there is no full-load trim
    (``trim_pitch_sensitivity``). Shared parameters (NumPy, set-up)."""
    p = _np_params(params)
    beta = np.atleast_1d(np.asarray(pitch_deg, dtype=float))
    wind, slope_deg = trim_pitch_sensitivity(params, beta)
    wr = np.full(beta.shape, float(p.rated_rotor_speed))
    h = 1e-4 * wr
    v = np.where(np.isfinite(wind), wind, 10.0)
    d_ta = (_aero_np(p, v, wr + h, beta).torque - _aero_np(p, v, wr - h, beta).torque) / (2 * h)
    d = p.drivetrain
    a = d_ta - d.rotor_friction - d.gear_ratio**2 / d.efficiency * d.gen_friction
    return wind, np.where(np.isfinite(wind), a, np.nan), slope_deg * (180.0 / np.pi)


def operating_pitch_range(params: TurbineParams):
    """``(lo_deg, hi_deg, v_hi)``: the pitch range where the turbine operates in full load, from its
    trim at rated wind to that at the cut-out ``limits.cut_out_wind_speed`` ``v_hi`` (m/s), or at the
    highest wind below it with a full-load trim (a rotor table of limited pitch range). Shared
    parameters (NumPy, set-up)."""
    v_rated = rated_wind_speed(params)
    lo = float(trim_rated(params, [v_rated + 1e-3]).pitch_deg[0])
    v_hi = float(np.asarray(params.limits.cut_out_wind_speed, float))
    for v in np.linspace(v_hi, v_rated + 1e-3, 25):
        try:
            return lo, float(trim_rated(params, [v]).pitch_deg[0]), float(v)
        except ValueError:
            continue
    return lo, lo, v_rated
