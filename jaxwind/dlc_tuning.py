"""Tuning against a load case: a design's lifetime DELs, annual energy and over-speed over the whole
IEC DLC 1.2 batch (every wind bin x seeds, all turbines in one simulation), differentiated through
the simulator ([tune.dlc] of a study file, ``jaxwind tune``).

The objective of the pitch controller's log design values ``x`` on a training batch (``train_seeds``
seeds per bin of the study's ``[dlc]``, each bin's seeds ``bin*1000 + 500 + j``, never those of the
held-out DLC), every figure taken after ``settle_s`` as the DLC does (``jaxwind.study.dlc``):

    DEL_c,j   = rainflow DEL (1 Hz, Woehler m_c) of channel c of turbine j
    L_c       = ( sum_b w_b mean_{j in b} DEL_c,j**m_c )**(1/m_c)          (loads.lifetime_del)
    AEP       = 8760 h * availability * sum_b w_b mean_{j in b} P_j        (loads.annual_energy_kwh)
    loss      = 1 - AEP/AEP_0,   g = tau * log sum_j exp(overspeed_j/tau)  (smooth max, >= the max)
    J(x)      = sum_c v_c L_c/L_c,0 - mu log(1 - loss/eps) - mu log((g_max - g)/(g_max - g_0))
    J(x)      = +inf where loss >= eps, g >= g_max or a run is flagged

``w_b`` the bins' Rayleigh/Weibull probabilities (``dlc.bin_weights``), ``v_c`` the ``del_weights``,
``_0`` the untuned design on the same batch, ``eps`` the ``aep_loss_max``, ``g_max`` the
``overspeed_max``, ``mu`` the ``barrier_weight``. Both constraints are interior log barriers: every
design the trust region accepts (``tuning.minimize_gradient_lockstep``, which never accepts a
non-finite value) meets them on the training batch; the held-out DLC checks them on other seeds.

The DEL's gradient. Rainflow counting is piecewise: which samples are reversals and how they pair
into cycles changes only at isolated signals, and between such changes the damage ``sum_i |y_a(i) -
y_b(i)|**m`` is a smooth function of the samples. :func:`rainflow_del` counts the cycles on the host
(the four-point rule on the exact reversals, the residue closed on itself as ``fatpack`` does) and
gives JAX that sum's exact gradient (a ``custom_vjp``: the pairing held fixed), so the objective is
the rainflow DEL itself, not a surrogate; its gradient exists wherever the pairing does not change
(almost everywhere). It differs from the DLC's reported DEL (``loads.damage_equivalent_load``:
``fatpack`` on reversals quantised to 64 classes) by that quantisation only (tests/test_tune_dlc.py).
``del_gradient = "narrowband"`` uses instead the smooth narrow-band spectral estimate
:func:`narrowband_del` (Rayleigh amplitudes at the zero-upcrossing rate; a surrogate, close to the
rainflow DEL for a narrow-band Gaussian load, about 19 % high for a sine at m = 4). Either way every
reported result is the true rainflow DEL of the held-out DLC (``jaxwind.study.dlc.run_dlc``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from . import _io

#: training seeds of bin b are ``b*SEED_STRIDE + TRAIN_SEED_OFFSET + j`` (held-out: ``b*SEED_STRIDE + j``)
TRAIN_SEED_OFFSET = 500
#: the channels each run records for the objective
RECORDED = ("tower_base_moment", "shaft_torque", "gen_power")
#: the DLC's DEL column of each channel and the study field with its Woehler exponent
DEL_COLUMN = {"tower_base_moment": ("del_tower_base_moment", "woehler_tower"),
              "shaft_torque": ("del_shaft_torque", "woehler_shaft")}


# --------------------------------------------------------------------------------------------
# Rainflow counting with the cycles' sample indices (host, NumPy)
# --------------------------------------------------------------------------------------------
def reversal_indices(y) -> np.ndarray:
    """Indices of the reversals of ``y`` (exact values, no classes): the first and last samples and
    every interior turning point, a plateau represented by its first sample."""
    y = np.asarray(y, np.float64)
    if y.size == 0:
        return np.zeros(0, int)
    keep = np.flatnonzero(np.r_[True, np.diff(y) != 0])  # first sample of each plateau
    z = y[keep]
    if z.size < 3:
        return keep[[0, -1]] if z.size == 2 else keep[:1]
    dz = np.diff(z)
    turn = np.flatnonzero(dz[1:] * dz[:-1] < 0) + 1
    return keep[np.r_[0, turn, z.size - 1]]


def _four_point(idx, y):
    """The four-point rule on the reversals ``y[idx]``: (cycles as index pairs, residue indices)."""
    cycles, res = [], []
    for i in idx:
        res.append(i)
        while len(res) >= 4:
            s0, s1, s2, s3 = y[res[-4]], y[res[-3]], y[res[-2]], y[res[-1]]
            d2 = abs(s2 - s1)
            if d2 <= abs(s1 - s0) and d2 <= abs(s3 - s2):
                cycles.append((res[-3], res[-2]))
                del res[-3:-1]
            else:
                break
    return cycles, res


def _join_residue(res, y):
    """The residue followed by itself, with the peak-valley condition kept at the join
    (``fatpack.concatenate_reversals``)."""
    r1, r2 = list(res), list(res)
    d_start, d_end, d_join = y[r2[1]] - y[r2[0]], y[r1[-1]] - y[r1[-2]], y[r2[0]] - y[r1[-1]]
    t1, t2 = d_end * d_start, d_end * d_join
    if t1 > 0 and t2 < 0:
        return r1 + r2
    if t1 > 0:
        return r1[:-1] + r2[1:]
    if t1 < 0 and t2 >= 0:
        return r1 + r2[1:]
    return r1[:-1] + r2


def rainflow_cycles(y) -> np.ndarray:
    """The rainflow cycles of ``y`` as pairs of sample indices ``(k, 2)``: the four-point rule on the
    exact reversals, then on the residue joined with itself (the residue's half cycles closed into
    full cycles, as ``fatpack.find_rainflow_ranges`` does). The ranges are ``|y[a] - y[b]|``."""
    y = np.asarray(y, np.float64)
    idx = reversal_indices(y)
    if idx.size < 2:
        return np.zeros((0, 2), int)
    cycles, res = _four_point(idx, y)
    if len(res) >= 2:
        joined = _join_residue(res, y) if len(res) >= 3 else res + res
        more, _ = _four_point(joined, y)
        cycles += more
    return np.asarray(cycles, int).reshape(-1, 2)


def _del_and_gradient(x, m: float, n_eq: float):
    """Per row of ``x`` ``(n, T)``: the rainflow DEL ``(sum_i S_i**m / n_eq)**(1/m)`` and its gradient
    with respect to the samples (the cycles' pairing held fixed), float64."""
    x = np.asarray(x, np.float64)
    flat = x.reshape(-1, x.shape[-1])
    dels = np.zeros(len(flat))
    grads = np.zeros_like(flat)
    for r, y in enumerate(flat):
        if not np.all(np.isfinite(y)):
            dels[r] = np.nan
            grads[r] = np.nan
            continue
        c = rainflow_cycles(y)
        if len(c) == 0:
            continue
        diff = y[c[:, 0]] - y[c[:, 1]]
        s = np.abs(diff)
        dmg = float(np.sum(s**m))
        if dmg <= 0:
            continue
        d = (dmg / n_eq) ** (1.0 / m)
        dels[r] = d
        # dDEL/dy = DEL/(m*D) * dD/dy,  dD/dy_a = m*|S|**(m-1)*sign(y_a - y_b) = -dD/dy_b
        coef = d / dmg * s ** (m - 1.0) * np.sign(diff)
        np.add.at(grads[r], c[:, 0], coef)
        np.add.at(grads[r], c[:, 1], -coef)
    return dels.reshape(x.shape[:-1]), grads.reshape(x.shape)


def _host_del(x, m, n_eq):
    shapes = (jax.ShapeDtypeStruct(x.shape[:-1], x.dtype), jax.ShapeDtypeStruct(x.shape, x.dtype))

    def cb(xx):
        d, g = _del_and_gradient(xx, m, n_eq)
        return d.astype(xx.dtype), g.astype(xx.dtype)

    return jax.pure_callback(cb, shapes, x, vmap_method="sequential")


@functools.partial(jax.custom_vjp, nondiff_argnums=(1, 2))
def rainflow_del(x, m: float, n_eq: float):
    """The rainflow DEL of each row of ``x`` (``(..., T)``, the load history; same unit),
    ``(sum_i S_i**m / n_eq)**(1/m)`` over the exact rainflow ranges (:func:`rainflow_cycles`); ``m``
    the Woehler exponent, ``n_eq`` the equivalent cycles (the record's length in s: a 1 Hz DEL). Usable
    under ``jax.grad``/``jax.jit``: the gradient is that of the damage sum with the cycles' pairing
    held fixed (exact where the pairing does not change; module docstring)."""
    return _host_del(x, float(m), float(n_eq))[0]


def _rainflow_fwd(x, m, n_eq):
    d, g = _host_del(x, float(m), float(n_eq))
    return d, g


def _rainflow_bwd(m, n_eq, g, ct):
    return (ct[..., None] * g,)


rainflow_del.defvjp(_rainflow_fwd, _rainflow_bwd)


def narrowband_del(x, m: float, dt: float, n_eq: Optional[float] = None):
    """The narrow-band spectral DEL of each row of ``x`` (``(..., T)`` sampled every ``dt`` s): a
    Gaussian narrow-band load has Rayleigh amplitudes of scale ``sigma`` (its standard deviation),
    ranges ``2A`` and ``nu0*T`` cycles at the zero-upcrossing rate ``nu0 = sigma_dx/(2 pi sigma)``
    (Rice), so ``DEL = 2*sqrt(2)*sigma*(nu0*T/n_eq*Gamma(1 + m/2))**(1/m)`` (``n_eq`` default the record
    length ``T``: a 1 Hz DEL). Smooth (pure JAX): a surrogate for the rainflow DEL, exact in the
    narrow-band limit, high by ``2**(1/m)`` for a sine."""
    x = jnp.asarray(x)
    t = x.shape[-1] * dt
    n_eq = t if n_eq is None else n_eq
    xc = x - jnp.mean(x, axis=-1, keepdims=True)
    var = jnp.mean(xc**2, axis=-1)
    dx = jnp.diff(x, axis=-1) / dt
    var_dx = jnp.mean((dx - jnp.mean(dx, axis=-1, keepdims=True)) ** 2, axis=-1)
    tiny = jnp.finfo(x.dtype).tiny
    sigma = jnp.sqrt(jnp.maximum(var, tiny))
    nu0 = jnp.sqrt(jnp.maximum(var_dx, tiny)) / (2 * math.pi * sigma)
    return 2.0 * math.sqrt(2.0) * sigma * (nu0 * t / n_eq * math.gamma(1.0 + m / 2.0)) ** (1.0 / m)


# --------------------------------------------------------------------------------------------
# The batch and its figures
# --------------------------------------------------------------------------------------------
#: the prepared batches' turbine parameters by fingerprint (kept out of the compiled programs'
#: arguments: the controllers' set-up needs them as values; as ``jaxwind.tuning.Batch`` does)
_PARAMS: Dict[tuple, object] = {}


def dlc_rows(study, seeds: int, seed_offset: int) -> pd.DataFrame:
    """The rows of ``study``'s DLC bins with ``seeds`` seeds each, wind seeds shifted by ``seed_offset``."""
    from .study.dlc import dlc_table

    st = dataclasses.replace(study, dlc=dataclasses.replace(study.dlc, seeds=int(seeds), seeds_per_bin=()))
    rows = dlc_table(st)
    rows["wind_seed"] = rows["wind_seed"] + int(seed_offset)
    return rows


class DLCBatch:
    """Prepared runs of DLC ``rows`` for controller ``spec_ctrl``: ``horizon_s`` long, recorded every
    ``record_s`` (``RECORDED``), figures after ``settle_s``. :meth:`figures` gives, for design values
    (scalars), per turbine ``del_<channel>`` (the DLC's 1 Hz DELs), ``mean_power`` (W),
    ``max_overspeed`` (fraction of rated) and ``flag_code``, traceable (inside ``jax.grad``)."""

    def __init__(self, study, rows: pd.DataFrame, spec_ctrl, horizon_s: float, settle_s: float, record_s: float,
                 channels, del_gradient: str = "rainflow", dtype: Optional[str] = None):
        from ._pytree import fingerprint
        from .simulation import prepare
        from .study import build_inputs, sim_config
        from .study.dlc import bin_weights

        self.rows = rows.reset_index(drop=True)
        self.n = len(rows)
        self.horizon_s, self.settle_s, self.record_s = float(horizon_s), float(settle_s), float(record_s)
        self.channels = tuple(channels)
        self.del_gradient = del_gradient
        self.m = {c: float(getattr(study, DEL_COLUMN[c][1])) for c in self.channels}
        st = dataclasses.replace(study, duration_s=float(horizon_s), eval_start_s=float(settle_s))
        inputs = build_inputs(st, self.rows, spec_ctrl)
        self.controller = inputs.controller
        self.config = sim_config(st, duration_s=float(horizon_s), loads=False, checkpoint=True,
                                 eval_start_s=float(settle_s), record_every_s=float(record_s), channels=RECORDED,
                                 dtype=dtype or study.dtype)
        self.prep = prepare(inputs.controller, inputs.wind, torque=inputs.torque, faults=inputs.faults,
                            params=inputs.params, config=self.config, key=study.seed,
                            turbine_ids=self.rows["wind_seed"].to_numpy())
        key = fingerprint(self.prep.params_input)
        _PARAMS[key] = self.prep.params_input
        self.static = (self.prep.config, self.prep.n, self.prep.dtype, key, self.channels, tuple(self.m.items()),
                       del_gradient, self.settle_s, self.record_s)
        self.dyn = {"prep": self.prep._replace(config=None, n=None, dtype=None, params_input=None),
                    "controller": self.controller}
        spec = study.dlc
        n_bins = len(spec.wind_speeds)
        b = self.rows["dlc_bin"].to_numpy(int)
        counts = np.bincount(b, minlength=n_bins)
        if np.any(counts == 0):
            raise ValueError("DLCBatch: every bin needs at least one seed")
        self.bin_mean = (np.eye(n_bins)[:, b] / counts[:, None])  # (bins, n): the mean over a bin's seeds
        self.weights = bin_weights(spec)
        self.availability = float(spec.availability)

    def figures(self, values: Dict[str, object], dyn=None):
        """Per-turbine figures of the design ``values`` (``{name: scalar}``); ``dyn``: this batch's
        arrays as an argument of the caller's compiled function (default its own)."""
        return _figures(self.static, self.dyn if dyn is None else dyn, values)

    def lifetime(self, fig) -> Dict[str, object]:
        """Lifetime DELs ``L_<channel>`` (1 Hz, load unit) and ``aep_mwh`` of per-turbine figures
        (the DLC's aggregation, module docstring); JAX or NumPy inputs."""
        xp = jnp if isinstance(fig["mean_power"], jax.Array) else np
        a, w = xp.asarray(self.bin_mean), xp.asarray(self.weights)
        out = {"aep_mwh": 8760.0 * self.availability * (w @ (a @ fig["mean_power"])) / 1e6}
        for c, m in self.m.items():
            out[f"L_{c}"] = (self.availability * (w @ (a @ fig[f"del_{c}"] ** m))) ** (1.0 / m)
        return out


def _figures(static, dyn, values):
    from .simulation import traced_channels
    from .tuning import with_values

    config, n, dtype, key, channels, ms, del_gradient, settle_s, record_s = static
    prep = dyn["prep"]._replace(config=config, n=n, dtype=dtype, params_input=_PARAMS[key])
    ctrl, torque = with_values(dyn["controller"], prep.torque, values)
    crit, rec = traced_channels(ctrl, prep._replace(torque=torque))
    n_rec = int(math.ceil(config.n_steps / config.steps_per_block))
    k0 = int(round(settle_s / record_s))
    n_eq = config.duration_s - settle_s  # one cycle per second: the DLC's 1 Hz DEL
    out = {"max_overspeed": crit["max_overspeed"], "flag_code": crit["flag_code"],
           "mean_power": jnp.mean(rec["gen_power"][k0:n_rec], axis=0)}
    for c, m in ms:
        x = rec[c][k0:n_rec].T  # (n, T)
        out[f"del_{c}"] = (rainflow_del(x, m, n_eq) if del_gradient == "rainflow"
                           else narrowband_del(x, m, record_s, n_eq))
    return out


# --------------------------------------------------------------------------------------------
# The objective
# --------------------------------------------------------------------------------------------
def smooth_max(x, tau):
    """``tau * log(sum exp(x/tau))``: a smooth upper bound of ``max(x)``, within ``tau*log(n)``."""
    return tau * jax.scipy.special.logsumexp(jnp.asarray(x) / tau)


def objective(life, fig, ref, del_weights, softness: float):
    """``J`` of the module docstring and its terms from a batch's ``life`` (``DLCBatch.lifetime``) and
    per-turbine ``fig``; ``ref``: the untuned design's ``L_<c>``, ``aep_mwh`` and ``g`` (its smooth
    maximum over-speed) and the bounds ``eps`` (AEP loss), ``g_max`` (over-speed) and ``mu`` (barrier
    weight); ``del_weights`` ``((channel, weight), ...)``, ``softness`` the smooth maximum's ``tau``.
    ``+inf`` outside the constraints or with a flagged run."""
    mu, eps, g_max = ref["mu"], ref["eps"], ref["g_max"]
    dels = sum(float(v) * life[f"L_{c}"] / ref[f"L_{c}"] for c, v in del_weights)
    loss = 1.0 - life["aep_mwh"] / ref["aep_mwh"]
    g = smooth_max(fig["max_overspeed"], softness)
    slack_aep = 1.0 - loss / eps
    slack_over = (g_max - g) / (g_max - ref["g"])
    ok = (slack_aep > 0) & (slack_over > 0) & jnp.all(fig["flag_code"] == 0)
    b_aep = -mu * jnp.log(jnp.where(ok, slack_aep, 1.0))
    b_over = -mu * jnp.log(jnp.where(ok, slack_over, 1.0))
    j = jnp.where(ok, dels + b_aep + b_over, jnp.inf)
    return j, {"del_term": dels, "aep_loss": loss, "overspeed_smooth_max": g, "barrier_aep": b_aep,
               "barrier_overspeed": b_over, "feasible": ok}


# --------------------------------------------------------------------------------------------
# The tuning run
# --------------------------------------------------------------------------------------------
def check_dlc_tune(study, spec) -> dict:
    """The resolved settings of a ``[tune.dlc]`` run (one-line errors naming the field)."""
    d = spec.dlc
    if d is None:
        raise ValueError(f"{study.name}: no [tune.dlc] table")
    if study.dlc is None:
        raise ValueError(f"{study.name}: [tune.dlc] tunes against the study's load case; add a [dlc] table (the bins)")
    if study.dlc.kind != "1.2":
        raise ValueError(f"{study.name}: [tune.dlc] needs dlc.kind = '1.2' (fatigue), got {study.dlc.kind!r}")
    if tuple(spec.methods) != ("gradient",):
        raise ValueError(f"{study.name}: tune.methods must be [\"gradient\"] with [tune.dlc] (the DLC objective is "
                         f"tuned by gradients through the batch), got {list(spec.methods)}")
    if not study.loads:
        raise ValueError(f"{study.name}: [tune.dlc] needs loads ([loads] enabled = true): the held-out DLC counts DELs")
    horizon = float(d.horizon_s or study.duration_s)
    settle = float(study.eval_start_s if d.settle_s is None else d.settle_s)
    hold = float(d.holdout_duration_s or horizon)
    record = float(d.record_s or study.loads_sample_s)
    if not settle < horizon:
        raise ValueError(f"{study.name}: tune.dlc.settle_s ({settle:g} s) must be below tune.dlc.horizon_s ({horizon:g} s)")
    if not settle < hold:
        raise ValueError(f"{study.name}: tune.dlc.settle_s ({settle:g} s) must be below tune.dlc.holdout_duration_s "
                         f"({hold:g} s)")
    if horizon - settle < 20 * record:
        raise ValueError(f"{study.name}: tune.dlc.horizon_s - settle_s must hold at least 20 load samples of "
                         f"{record:g} s, got {horizon - settle:g} s")
    if max(d.train_seeds, d.holdout_seeds) > TRAIN_SEED_OFFSET:
        raise ValueError(f"{study.name}: tune.dlc seeds per bin must be at most {TRAIN_SEED_OFFSET}")
    over = float(spec.overspeed_margin if d.overspeed_max is None else d.overspeed_max)
    if not over > 0:
        raise ValueError(f"{study.name}: tune.dlc.overspeed_max must be > 0 (fraction of rated), got {over!r}")
    return {"horizon_s": horizon, "settle_s": settle, "holdout_duration_s": hold, "record_s": record,
            "overspeed_max": over}


class DLCObjective:
    """The objective ``J`` of the module docstring of ``spec`` (a ``TuneSpec`` with ``dlc``) on the training
    batch (``rows``, default ``train_seeds`` seeds per bin of the study's ``[dlc]``, offset by
    ``TRAIN_SEED_OFFSET``), compiled once: :meth:`value_and_grad` of the log design values, for any
    bounds (they are arguments of the program); :meth:`figures` the per-turbine figures and the
    lifetime values. The untuned design (``x0``) is the reference, evaluated at construction."""

    def __init__(self, study, spec, rows: Optional[pd.DataFrame] = None):
        from .tuning import _check_parameters, _get

        self.cfg = check_dlc_tune(study, spec)
        self.spec, self.dspec, self.study = spec, spec.dlc, study
        d = spec.dlc
        from .tuning.problem import controller_entry

        self.spec_ctrl = controller_entry(study, spec)
        base = self.spec_ctrl.build()
        torque0 = study.torque_controller()
        names = tuple(spec.parameters) or tuple(tunable(base))
        if any(n.startswith("torque.") for n in names):
            raise ValueError("tune.parameters: [tune.dlc] tunes the pitch controller's values; the torque "
                             f"controller's ({[n for n in names if n.startswith('torque.')]}) are not supported")
        box = _check_parameters(names, base, torque0)
        self.names = names
        self.lower = np.log([box[n][0] for n in names])
        self.upper = np.log([box[n][1] for n in names])
        self.x0 = np.log([float(_get(base, torque0, n)) for n in names])
        self.channels = tuple(c for c, _ in d.del_weights)
        self.rows = dlc_rows(study, d.train_seeds, TRAIN_SEED_OFFSET) if rows is None else rows
        self.batch = DLCBatch(study, self.rows, self.spec_ctrl, self.cfg["horizon_s"], self.cfg["settle_s"],
                              self.cfg["record_s"], self.channels, d.del_gradient)
        self.dtype = self.batch.prep.dtype
        self._vg = jax.jit(jax.value_and_grad(self._j, has_aux=True))
        t0 = time.perf_counter()
        self.start_fig, self.start_life = self.figures(self.x0)
        self.compile_s = time.perf_counter() - t0
        fig0 = self.start_fig
        if np.any(fig0["flag_code"] > 0):
            raise ValueError(f"tune.dlc: the untuned design has {int(np.sum(fig0['flag_code'] > 0))} flagged "
                             "training run(s); the DLC objective needs every run valid at the start")
        self.g0 = float(smooth_max(jnp.asarray(fig0["max_overspeed"]), d.overspeed_softness))
        if not self.g0 < self.cfg["overspeed_max"]:
            raise ValueError(f"tune.dlc.overspeed_max ({self.cfg['overspeed_max']:g}) must be above the untuned "
                             f"design's over-speed on the training batch ({self.g0:.4g}, smooth maximum): the "
                             "barrier starts inside")

    def _values(self, x):
        return {n: jnp.exp(x[i]) for i, n in enumerate(self.names)}

    def _j(self, x, dyn, ref):
        fig = self.batch.figures(self._values(x), dyn)
        life = self.batch.lifetime(fig)
        j, terms = objective(life, fig, ref, self.dspec.del_weights, self.dspec.overspeed_softness)
        return j, (fig, life, terms)

    def reference(self, aep_loss_max=None, overspeed_max=None, barrier_weight=None) -> dict:
        """The arguments ``ref`` of :func:`objective`: the untuned design's figures and the bounds
        (default those of ``spec.dlc``)."""
        d = self.dspec
        ref = {k: float(v) for k, v in self.start_life.items()}
        ref.update(g=self.g0, eps=float(d.aep_loss_max if aep_loss_max is None else aep_loss_max),
                   g_max=float(self.cfg["overspeed_max"] if overspeed_max is None else overspeed_max),
                   mu=float(d.barrier_weight if barrier_weight is None else barrier_weight))
        return {k: jnp.asarray(v, self.dtype) for k, v in ref.items()}

    def figures(self, x):
        """Per-turbine figures and lifetime values of the log design ``x`` (NumPy), by the compiled
        gradient program (with placeholder references: only the figures are used)."""
        dummy = {**{f"L_{c}": 1.0 for c in self.channels}, "aep_mwh": 1.0, "g": -1.0, "eps": 1.0, "g_max": 1.0,
                 "mu": 1.0}
        dummy = {k: jnp.asarray(v, self.dtype) for k, v in dummy.items()}
        (_, (fig, life, _)), _ = self._vg(jnp.asarray(x, self.dtype), self.batch.dyn, dummy)
        return jax.tree_util.tree_map(np.asarray, (fig, life))

    def value_and_grad(self, x, ref=None):
        """``(J, dJ/dx, record)`` at the log design ``x``; ``ref`` from :meth:`reference` (default its
        defaults); ``record`` holds the design, the lifetime values, the terms and the over-speed."""
        ref = self.reference() if ref is None else ref
        t1 = time.perf_counter()
        (j, (fig, life, terms)), g = self._vg(jnp.asarray(x, self.dtype), self.batch.dyn, ref)
        g = np.asarray(g, np.float64)
        rec = {"J": float(j), "wall_s": time.perf_counter() - t1,
               **{n: float(np.exp(x[i])) for i, n in enumerate(self.names)},
               **{k: float(v) for k, v in life.items()}, **{k: float(v) for k, v in terms.items()},
               "max_overspeed": float(np.max(np.asarray(fig["max_overspeed"]))),
               "flagged": int(np.sum(np.asarray(fig["flag_code"]) > 0)),
               "grad_norm": float(np.linalg.norm(np.nan_to_num(g)))}
        for c in self.channels:
            rec[f"L_{c}_ratio"] = rec[f"L_{c}"] / float(self.start_life[f"L_{c}"])
        rec["aep_loss_pct"] = 100.0 * rec["aep_loss"]
        return float(j), g, rec

    def minimize(self, iterations: Optional[int] = None, ref=None, say=None) -> pd.DataFrame:
        """The trust-region (or Adam) run of ``spec`` on ``J`` from the untuned design
        (``tuning.minimize_gradient_lockstep``): one row per evaluation, ``accepted`` where it became
        the incumbent."""
        from .tuning import minimize_gradient_lockstep

        spec = self.spec
        ref = self.reference() if ref is None else ref
        history = []

        def vg(X, stage):
            j, g, rec = self.value_and_grad(X[0], ref)
            rec = {"evaluation": len(history), **rec}
            history.append(rec)
            if say is not None:
                say(f"  eval {rec['evaluation']:2d}  J {rec['J']:.5f}  "
                    + "  ".join(f"{n}={rec[n]:.4g}" for n in self.names)
                    + f"  DEL ratio {rec[f'L_{self.channels[0]}_ratio']:.4f}  AEP loss {rec['aep_loss_pct']:+.4f} %  "
                      f"over-speed {100 * rec['max_overspeed']:.2f} %  ({rec['wall_s']:.1f} s)")
            return np.array([j]), g[None]

        recs = minimize_gradient_lockstep(vg, self.x0, self.lower, self.upper,
                                          spec.iterations if iterations is None else iterations, rule=spec.step_rule,
                                          learning_rate=spec.learning_rate, clip_norm=spec.clip_norm,
                                          radius=spec.trust_radius)
        hist = pd.DataFrame(history)
        hist["accepted"] = [bool(q["accepted"]) for q in recs]
        return hist


def tune_dlc(study, spec, out=None, progress: bool = True) -> dict:
    """Tune ``spec.controller``'s values ``spec.parameters`` against the study's DLC 1.2 by the
    objective of the module docstring on the training batch (``spec.iterations`` gradient
    evaluations, ``spec.step_rule``), screen the result (its closed-loop modes damped at every bin
    centre, ``tuning.least_damping``; else the next best accepted design, else the start), and run
    the held-out DLC (``holdout_seeds`` other seeds per bin, ``jaxwind.study.dlc.run_dlc``: the true
    rainflow DELs, paired bootstrap intervals over seeds) of the untuned and the tuned design.
    Writes ``tune_dlc_history.csv``, ``tuned.json``, ``train_runs.csv`` and ``holdout/`` to ``out``."""
    from .study.dlc import run_dlc
    from .tuning import least_damping

    cfg = check_dlc_tune(study, spec)
    d = spec.dlc
    say = print if progress else (lambda *a, **k: None)
    walls = {}
    t_all = time.perf_counter()

    # ---- the training batch, the compiled objective and the gradient run ---------------------------
    obj = DLCObjective(study, spec)
    walls["start_compile_and_run_s"] = obj.compile_s
    batch, rows, names, x0, channels = obj.batch, obj.rows, obj.names, obj.x0, obj.channels
    life0, fig0, g0 = obj.start_life, obj.start_fig, obj.g0
    spec_ctrl = obj.spec_ctrl
    say(f"tune-dlc: {len(names)} values {list(names)} of {spec_ctrl.label}; training batch {batch.n} runs "
        f"({len(study.dlc.wind_speeds)} bins x {d.train_seeds} seeds, {cfg['horizon_s']:g} s, settle "
        f"{cfg['settle_s']:g} s); AEP loss <= {100 * d.aep_loss_max:g} %, over-speed <= "
        f"{100 * cfg['overspeed_max']:g} %")
    t0 = time.perf_counter()
    hist = obj.minimize(say=say)
    walls["gradient_s"] = time.perf_counter() - t0
    order = hist[np.isfinite(hist.J)].sort_values("J", kind="stable")
    cands = [np.log([row[n] for n in names]) for _, row in order.iterrows()]

    # ---- the screen: closed-loop modes damped at every bin centre ---------------------------------
    from .tuning import SCREEN_FALLBACKS

    screen = {"passed": None, "note": "off (tune.screen = false)"}
    chosen = cands[0] if cands else x0
    if spec.screen:
        t0 = time.perf_counter()
        winds = np.asarray(study.dlc.wind_speeds, float)
        pool = [c for c in cands[:SCREEN_FALLBACKS + 1]]
        damp = least_damping(study, spec_ctrl, names, np.array([x0] + pool), winds)
        start_d = damp[0]
        pick = next((k for k, dd in enumerate(damp[1:]) if dd[0] > 0), None)
        chosen = pool[pick] if pick is not None else x0
        screen = {"passed": pick is not None, "returned": "tuned" if pick == 0 else
                  ("fallback" if pick is not None else "start"),
                  "min_damping_ratio": damp[1 + pick][0] if pick is not None else start_d[0],
                  "least_damped_wind_m_s": damp[1 + pick][1] if pick is not None else start_d[1],
                  "least_damped_mode": damp[1 + pick][2] if pick is not None else start_d[2],
                  "start_min_damping_ratio": start_d[0], "winds_m_s": winds.tolist()}
        walls["screen_s"] = time.perf_counter() - t0
        say(f"  screen: {screen['returned']} (least damping ratio {screen['min_damping_ratio']:.4f} at "
            f"{screen['least_damped_wind_m_s']:g} m/s)")
    tuned = {n: float(np.exp(chosen[i])) for i, n in enumerate(names)}
    start = {n: float(np.exp(x0[i])) for i, n in enumerate(names)}
    train_best = order.iloc[0].to_dict() if len(order) else {}

    # ---- the per-turbine training figures of the start and the tuned design (true DLC DELs too) ---
    fig1, _ = obj.figures(chosen)
    train_runs = []
    for lab, fig in (("untuned", fig0), ("tuned", fig1)):
        t = rows[["dlc_bin", "dlc_seed", "wind_seed", "wind_speed"]].copy()
        t.insert(0, "design", lab)
        t["mean_power"] = fig["mean_power"]
        t["max_overspeed"] = fig["max_overspeed"]
        t["flag_code"] = fig["flag_code"]
        for c in channels:
            t[f"del_{c}_objective"] = fig[f"del_{c}"]
        train_runs.append(t)
    train_runs = pd.concat(train_runs, ignore_index=True)

    # ---- the held-out DLC of both designs: the true rainflow DELs, paired over seeds -------------
    label = spec_ctrl.label
    tuned_spec = dataclasses.replace(spec_ctrl, label=f"{label}-tuned", values={**spec_ctrl.values, **tuned})
    untuned_spec = dataclasses.replace(spec_ctrl, label=label)
    n_bins = len(study.dlc.wind_speeds)
    hold_study = dataclasses.replace(
        study, controllers=(untuned_spec, tuned_spec), samples=1,
        dlc=dataclasses.replace(study.dlc, seeds=d.holdout_seeds, seeds_per_bin=()),
        duration_s=cfg["holdout_duration_s"], eval_start_s=cfg["settle_s"], chunk_size=n_bins * d.holdout_seeds,
        tune=None)
    res = None
    if out is not None:
        t0 = time.perf_counter()
        say(f"  held-out DLC: {n_bins} bins x {d.holdout_seeds} seeds x 2 designs, {cfg['holdout_duration_s']:g} s")
        res = run_dlc(hold_study, Path(out) / "holdout", progress=progress)
        walls["holdout_s"] = time.perf_counter() - t0
    walls["total_s"] = time.perf_counter() - t_all
    result = {"controller": label, "parameters": list(names), "start": start, "tuned": tuned,
              "tuned_unscreened": {n: float(np.exp(cands[0][i])) for i, n in enumerate(names)} if cands else start,
              "screen": screen, "settings": {**dataclasses.asdict(d), **cfg, "iterations": spec.iterations,
                                              "step_rule": spec.step_rule, "trust_radius": spec.trust_radius,
                                              "train_runs": batch.n, "seed": study.seed},
              "train_start": {k: float(v) for k, v in life0.items()}, "train_start_overspeed_smooth_max": g0,
              "train_best": {k: (float(v) if isinstance(v, (int, float, np.floating, np.integer, bool, np.bool_))
                                 else v) for k, v in train_best.items()},
              "wall_s": walls, "history": hist, "train_runs": train_runs, "holdout": res}
    if out is not None:
        write_dlc_tuning(result, Path(out))
    return result


def tunable(component):
    from .tuning import tunable as _t

    return _t(component)


def holdout_checks(result_or_runs, overspeed_max: float, aep_loss_max: float, paired: Optional[pd.DataFrame] = None,
                   labels=None) -> dict:
    """The constraints on the held-out DLC: the tuned design's AEP loss (paired, with its interval)
    within ``aep_loss_max``, and its largest over-speed within ``overspeed_max``."""
    runs = result_or_runs
    labels = labels or list(runs.controller.unique())
    ref, tun = labels[0], labels[1]
    over = {lab: float(runs[runs.controller == lab].max_overspeed.max()) for lab in (ref, tun)}
    n_over = {lab: int((runs[runs.controller == lab].max_overspeed > overspeed_max).sum()) for lab in (ref, tun)}
    out = {"overspeed_max_allowed": overspeed_max, "max_overspeed": over, "runs_above_limit": n_over,
           "flagged": {lab: int(runs[runs.controller == lab].flagged.sum()) for lab in (ref, tun)}}
    if paired is not None:
        a = paired[(paired.controller == tun) & (paired.figure == "aep_mwh")].iloc[0]
        loss, lo, hi = -float(a.relative), -float(a.relative_high), -float(a.relative_low)
        out.update({"aep_loss": loss, "aep_loss_low": lo, "aep_loss_high": hi, "aep_loss_max": aep_loss_max,
                    "aep_within": bool(loss <= aep_loss_max), "aep_interval_within": bool(hi <= aep_loss_max)})
    out["overspeed_within"] = bool(over[tun] <= overspeed_max)
    return out


def write_dlc_tuning(result, out: Path):
    out.mkdir(parents=True, exist_ok=True)
    _io.write_text(out / "tune_dlc_history.csv", result["history"].to_csv(index=False))
    _io.write_text(out / "train_runs.csv", result["train_runs"].to_csv(index=False))
    keep = {k: result[k] for k in ("controller", "parameters", "start", "tuned", "tuned_unscreened", "screen",
                                   "settings", "train_start", "train_start_overspeed_smooth_max", "train_best",
                                   "wall_s")}
    res = result.get("holdout")
    if res is not None and res.paired is not None:
        keep["holdout_checks"] = holdout_checks(res.runs, result["settings"]["overspeed_max"],
                                                result["settings"]["aep_loss_max"], res.paired)
        result["holdout_checks"] = keep["holdout_checks"]
    _io.write_text(out / "tuned.json", json.dumps(keep, indent=2, default=float))
