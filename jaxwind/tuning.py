"""Tuning of any controller's design values through the simulator, against equal-budget baselines.

Every tunable component declares its design values and their ranges in a class attribute
``tunable = {"field": (low, high), ...}`` (positive values, searched in log space): the pitch
controllers (``AdaptivePID``: lam, sigma0, sigma1, lD0; ``IBC``: kp, ki; ``MFOPID``: kp, ki, kd)
and the torque controller (``TorqueController``: filter_hz, named ``torque.filter_hz`` here). A
user's controller takes part by declaring the same attribute.

The objective (docs/how-to/tuning.md), per turbine ``j`` of a training batch, with each turbine
its own reference (the starting design on the same wind, faults and noise):

    q_jk = C_k(theta; j) / C_k(theta_0; j),                  k = 1, 2, 3
    b_j  = log1p(relu((overspeed_j - m_over)/d)**2) + log1p(relu((m_under - min_speed_j)/d)**2)
           + log1p(relu(u_j - 1)**2)                           (u_j: drift margin used, AdaptivePID)
    r_j  = sum_k w_k s(q_jk) + w_b s(b_j),   s(q) = cap*tanh(q/cap)
    r_j  = r_max = cap*(w_1 + w_2 + w_3 + w_b)                 where turbine j is flagged
    R    = mean_j r_j

The saturation ``s`` bounds what one turbine can contribute (a diverging turbine moves ``R`` by at
most ``r_max/n``) while it stays close to the identity in the healthy range (``s'(1) = 0.96`` at
``cap = 5``), so the gradient is not dominated by the runs near instability; the barrier ``b``
replaces the hard flag by a smooth penalty that grows before it: over-speed above ``m_over`` (10 %
of rated), a rotor slower than ``m_under`` (25 % of rated), and for the adaptive PID the share of
its drift margin that a ``drift_horizon_s`` run would use (``u = (xi_T - xi0)/(lobe_end - xi0) *
drift_horizon_s/T``, the drift margin of docs/concepts/criteria.md as a constraint).

The gradient (``jax.grad`` through the simulation, each block of the scan under ``jax.checkpoint``)
steps by a trust region on the training risk (``step_rule = "trust-region"``: a normalised,
Adam-scaled step whose radius doubles after a step that lowers the risk and shrinks to a third
after one that does not; :func:`minimize_gradient_lockstep`) or by Adam (``"adam"``), non-finite
components zeroed, the log values projected on the box. ``segment_s`` takes the gradient over
segments of the horizon (truncated backpropagation: each segment's gradient is that of a run from
the forward run's state at its start, ``simulation.traced_criteria``'s ``segment_blocks``), which
keeps it informative where the full one explodes over long horizons (turbines that oscillate under
the faults). ``turbine_clip`` replaces the batch's mean gradient by a robust mean of the turbines' own
gradients (:func:`clipped_mean`; the per-turbine gradients are heavy-tailed). Horizons may grow during
the run (``horizons_s``, a curriculum).

Budgets are counted in forward-equivalents: one forward run of the training batch over the full
horizon is 1; a gradient evaluation costs ``1 + c_b``, ``c_b`` the backward pass's cost measured
in the run (its time over the forward's, after compilation); wall times are reported beside. The
baselines see the same training batch and budget: random search (uniform in the log box), CMA-ES
(the ``cma`` package, optional extra ``tune``; initial step ``cma_sigma``), the Moth-Flame
Optimization of the paper (:class:`jaxwind.mfo.MothFlame`) and Optuna's TPE (``optuna``, extra
``tune``), each seeded on its own and evaluating a whole population as one batch of the engine
(ask/tell, so that several runs share a call: :class:`Replicas`,
:func:`minimize_population_lockstep`). Every method starts from, and can return, the starting
design. All are evaluated on held-out samples (other winds, faults and noise) with paired bootstrap
intervals of the per-turbine differences in ``R``, and screened (:func:`screen_designs`: every
closed-loop mode damped at every wind of the study, the held-out over-speed within its limit, the
adaptive PID's drift margin on 3,600 s runs): ``tune`` returns for each method its best design that
passes, or the start, with the reasons in ``tuned.json``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from . import _io
from .analysis import bootstrap_mean
from .study.schema import METHODS, TuneSpec  # the [tune] table, defined with the study schema

#: shares of the budget (%) at which each method's best design so far is also evaluated held-out
CHECKPOINTS = (50, 100)
TORQUE_PREFIX = "torque."


# --------------------------------------------------------------------------------------------
# What can be tuned
# --------------------------------------------------------------------------------------------
def tunable(component) -> Dict[str, tuple]:
    """The design values ``component`` declares as tunable, ``{field: (low, high)}`` (positive)."""
    return dict(getattr(component, "tunable", None) or {})


def tunable_parameters(controller, torque) -> Dict[str, tuple]:
    """The pitch controller's tunable values and the torque controller's as ``torque.<field>``."""
    out = tunable(controller)
    out.update({TORQUE_PREFIX + k: v for k, v in tunable(torque).items()})
    return out


def _check_parameters(names, controller, torque, source="tune.parameters"):
    avail = tunable_parameters(controller, torque)
    bad = [n for n in names if n not in avail]
    if bad or not names:
        raise ValueError(f"{source}: {bad or names} not tunable for the {getattr(controller, 'name', '?')} "
                         f"controller; allowed: {sorted(avail)}")
    for n in names:
        lo, hi = avail[n]
        v = _get(controller, torque, n)
        if v is None or not (np.ndim(v) == 0 and lo <= float(v) <= hi):
            raise ValueError(f"{source}: the starting value of {n} must be a number within its range "
                             f"[{lo:g}, {hi:g}], got {v!r}")
    return {n: avail[n] for n in names}


def _get(controller, torque, name):
    if name.startswith(TORQUE_PREFIX):
        return getattr(torque, name[len(TORQUE_PREFIX):])
    return getattr(controller, name)


def with_values(controller, torque, values: Dict[str, object]):
    """``(controller, torque)`` with the named design values replaced (``torque.<field>`` for the
    torque controller's)."""
    c = {k: v for k, v in values.items() if not k.startswith(TORQUE_PREFIX)}
    t = {k[len(TORQUE_PREFIX):]: v for k, v in values.items() if k.startswith(TORQUE_PREFIX)}
    return (dataclasses.replace(controller, **c) if c else controller,
            dataclasses.replace(torque, **t) if t else torque)


# --------------------------------------------------------------------------------------------
# The [tune] table
# --------------------------------------------------------------------------------------------
def parse_tune(doc: dict, source="study") -> TuneSpec:
    """The ``[tune]`` table of a parsed study document (the study schema parses it; see
    ``jaxwind.study.schema``)."""
    from .study.schema import parse_tune_table

    spec = parse_tune_table(doc, source)
    if spec is None:
        raise ValueError(f"{source}: no [tune] table (see docs/how-to/tuning.md)")
    return spec


# --------------------------------------------------------------------------------------------
# The objective
# --------------------------------------------------------------------------------------------
def _soft(q, cap):
    return cap * jnp.tanh(q / cap)


def barrier(traced: Dict, spec: TuneSpec, controller, horizon_s: float):
    """The smooth barrier ``b_j`` of the module docstring (JAX, per turbine)."""
    d = spec.barrier_scale
    over = jax.nn.relu((traced["max_overspeed"] - spec.overspeed_margin) / d)
    under = jax.nn.relu((spec.underspeed_ratio - traced["min_speed_ratio"]) / d)
    b = jnp.log1p(over**2) + jnp.log1p(under**2)
    if hasattr(controller, "margin_used"):
        u = controller.margin_used(traced, horizon_s, spec.drift_horizon_s)
        b = b + jnp.log1p(jax.nn.relu(u - 1.0) ** 2)
    return b


def turbine_risk(traced: Dict, reference: Dict, spec: TuneSpec, controller, horizon_s: float):
    """``r_j`` of the module docstring: ``traced`` from :func:`jaxwind.simulation.traced_criteria`,
    ``reference`` the per-turbine C1-C3 of the starting design (:func:`reference_criteria`)."""
    terms = [w * _soft(traced[k] / reference[k], spec.cap)
             for k, w in (("C1", spec.w_c1), ("C2", spec.w_c2), ("C3", spec.w_c3))]
    r = sum(terms)
    if spec.w_barrier > 0:
        r = r + spec.w_barrier * _soft(barrier(traced, spec, controller, horizon_s), spec.cap)
    return r if spec.flagged == "criteria" else jnp.where(traced["flag_code"] > 0, spec.r_max, r)


def reference_criteria(traced: Dict) -> Dict[str, np.ndarray]:
    """Per-turbine C1-C3 of the starting design, each turbine its own reference; a turbine that the
    starting design does not finish (flagged) takes the median of the others (or 1 if none)."""
    ok = np.asarray(traced["flag_code"]) == 0
    out = {}
    for k in ("C1", "C2", "C3"):
        v = np.asarray(traced[k], np.float64)
        fill = float(np.median(v[ok])) if ok.any() else 1.0
        v = np.where(ok & (v > 0), v, fill if fill > 0 else 1.0)
        out[k] = v
    return out


def risk(traced, reference, spec, controller, horizon_s):
    """``R``: the mean of :func:`turbine_risk` over the batch."""
    return jnp.mean(turbine_risk(traced, reference, spec, controller, horizon_s))


# --------------------------------------------------------------------------------------------
# A batch of training or held-out turbines
# --------------------------------------------------------------------------------------------
#: the turbines' parameters of the prepared batches by fingerprint: the controllers' set-up (``bind``)
#: needs them as values, so they stay out of the compiled programs' arguments
_PARAMS: Dict[tuple, object] = {}


def _traced(static, dyn, values, blocks):
    from .simulation import traced_criteria

    config, n, dtype, params_key = static
    prep = dyn["prep"]._replace(config=config, n=n, dtype=dtype, params_input=_PARAMS[params_key])
    ctrl, torque = with_values(dyn["controller"], prep.torque, values)
    return traced_criteria(ctrl, prep._replace(torque=torque), segment_blocks=blocks)


_traced_jit = jax.jit(_traced, static_argnums=(0,))


class Batch:
    """Prepared runs of ``rows`` (``copies`` times, candidate-major) for one horizon; ``traced``
    evaluates one design (scalars) or ``copies`` designs (arrays of shape ``(copies,)``). The
    prepared arrays (``dyn``: wind, faults, trim, keys) travel as arguments of the compiled programs
    (``forward``; ``traced(..., dyn=...)`` inside one's own), not as constants baked into them, so a
    program compiles fast and serves every batch of the same shape."""

    def __init__(self, study, rows: pd.DataFrame, spec_ctrl, horizon_s: float, copies: int = 1,
                 dtype: Optional[str] = None):
        from .simulation import prepare
        from .study import build_inputs, sim_config

        self.n, self.copies, self.horizon_s = len(rows), copies, float(horizon_s)
        tiled = pd.concat([rows] * copies, ignore_index=True) if copies > 1 else rows
        inputs = build_inputs(study, tiled, spec_ctrl)
        self.controller, self.torque = inputs.controller, inputs.torque
        self.config = sim_config(study, duration_s=float(horizon_s), loads=False, checkpoint=True,
                                 eval_start_s=min(study.eval_start_s, 0.5 * horizon_s), dtype=dtype or study.dtype)
        self.prep = prepare(inputs.controller, inputs.wind, torque=inputs.torque, faults=inputs.faults,
                            params=inputs.params, config=self.config, key=study.seed,
                            turbine_ids=tiled["wind_seed"].to_numpy())
        from ._pytree import fingerprint

        key = fingerprint(self.prep.params_input)
        _PARAMS[key] = self.prep.params_input
        self.static = (self.prep.config, self.prep.n, self.prep.dtype, key)
        self.dyn = {"prep": self.prep._replace(config=None, n=None, dtype=None, params_input=None),
                    "controller": self.controller}

    def traced(self, values: Dict[str, object], segment_s=None, dyn=None):
        """The traced criteria of the design ``values`` (per copy where ``copies > 1``); ``segment_s``
        (s, a number or one per copy; ``None`` or at least the horizon: the full gradient): the
        gradient over segments of that length (truncated backpropagation,
        ``simulation.traced_criteria``'s ``segment_blocks``); the values do not change. ``dyn``:
        this batch's ``dyn`` as an argument of the caller's compiled function (default: its own,
        then constants of it)."""
        blocks = None
        if segment_s is not None:  # one length, one per copy or one per turbine
            blocks = np.maximum(np.round(np.asarray(segment_s, float) / self.block_s), 1).astype(np.int32)
            if blocks.ndim == 1 and blocks.size == self.copies and self.copies > 1:
                blocks = np.repeat(blocks, self.n)
        if self.copies > 1:
            values = {k: jnp.repeat(jnp.asarray(v), self.n) for k, v in values.items()}
        return _traced(self.static, self.dyn if dyn is None else dyn, values, blocks)

    def turbine_risks(self, V, names, reference, spec: TuneSpec, segment_s=None, dyn=None):
        """:func:`turbine_risk` of every turbine, each running its own design: ``V`` (``(n*copies,
        d)``) the log values of ``names`` per turbine (the argument of
        :func:`per_turbine_value_and_grad`); ``segment_s`` and ``dyn`` as for ``traced``."""
        t = self.traced({nm: jnp.exp(V[:, i]) for i, nm in enumerate(names)}, segment_s=segment_s, dyn=dyn)
        return turbine_risk(t, reference, spec, self.controller, self.horizon_s)

    def forward(self, values: Dict[str, object], segment_s=None):
        """``traced`` compiled, this batch's arrays as arguments (one program per shape)."""
        blocks = None
        if segment_s is not None:  # as in ``traced``
            blocks = np.maximum(np.round(np.asarray(segment_s, float) / self.block_s), 1).astype(np.int32)
            if blocks.ndim == 1 and blocks.size == self.copies and self.copies > 1:
                blocks = np.repeat(blocks, self.n)
        if self.copies > 1:
            values = {k: jnp.repeat(jnp.asarray(v), self.n) for k, v in values.items()}
        values = {k: jnp.asarray(v, self.prep.dtype) for k, v in values.items()}
        return _traced_jit(self.static, self.dyn, values, blocks)

    @property
    def block_s(self) -> float:
        """The length of one block of the scan (s): segments are whole blocks."""
        return self.config.steps_per_block * self.config.control_dt

    @property
    def cost(self) -> float:
        """Turbine-seconds of one evaluation."""
        return self.n * self.copies * self.horizon_s


def smoothing_offsets(n: int, d: int, sigma: float, seed: int = 0) -> np.ndarray:
    """``(n, d)`` offsets in log units for the smoothed gradient (``tune.smoothing``): turbine ``j`` of
    a training batch runs the design ``x + u_j``, ``u_j ~ N(0, sigma^2)`` in antithetic pairs
    (``u_{j+n/2} = -u_j``, so the offsets sum to zero; an odd last turbine gets none). The batch's
    mean risk is then an estimate of the objective smoothed by a Gaussian of width ``sigma``, and its
    gradient (one backward pass, as before) the smoothed objective's: the slope on the scale of the
    steps instead of the turbine paths' fine-scale wiggles (``studies/tuning_benchmark.py``)."""
    if sigma <= 0:
        return np.zeros((n, d))
    u = np.random.default_rng(seed).standard_normal((n // 2, d)) * float(sigma)
    return np.concatenate([u, -u, np.zeros((n % 2, d))])


def per_turbine_value_and_grad(risk_of: Callable, V, *args):
    """``(r, G)``: the per-turbine risks ``r = risk_of(V, *args)`` (``(m,)``) of the per-turbine log
    designs ``V`` (``(m, d)``) and every turbine's own gradient ``G[j] = d r_j / d V[j]`` (``(m, d)``),
    from one backward pass: the turbines of a batch are independent, so the gradient of ``sum_j r_j``
    with respect to ``V[j]`` is turbine ``j``'s alone."""
    r, vjp = jax.vjp(lambda v: risk_of(v, *args), V)
    (G,) = vjp(jnp.ones_like(r))
    return r, G


def clipped_mean(G, clip):
    """The robust mean of per-turbine gradients ``G`` (``(..., n, d)``, over axis ``-2``) behind
    ``tune.turbine_clip``: each turbine's gradient is scaled down to at most ``clip`` times the median
    of the batch's per-turbine norms, and a non-finite one is dropped (zero), before the mean (``clip``
    a number, or an array that broadcasts against ``G``: one factor per batch).

    Why: the per-turbine gradients of the tuning objective are heavy-tailed. A few turbines'
    tangent dynamics grow over the horizon, and their exact pathwise gradients dominate the batch mean
    with a direction that the objective on the scale of a step does not have. At the tuning benchmark's
    poor start (the IBC at kp 0.8, ki 0.15, 64 turbines, 150 s, float64) the median per-turbine norm is
    1.1 and the largest 23 (2,500 at kp 3, ki 0.1); the plain mean's cosine with the central
    differences at 0.1 and 0.3 log units is -1.00 there, the mean clipped at 3x the median's 0.83 and
    0.82 (``studies/results/tuning_benchmark/poorgrad.csv``; docs/results/tuning-benchmark.md)."""
    G = jnp.where(jnp.isfinite(G), G, 0.0)
    norm = jnp.sqrt(jnp.sum(G**2, axis=-1, keepdims=True))
    bound = clip * jnp.median(norm, axis=-2, keepdims=True)
    scale = jnp.where(bound > 0, jnp.minimum(1.0, bound / jnp.maximum(norm, jnp.finfo(G.dtype).tiny)), 1.0)
    return jnp.mean(G * scale, axis=-2)


class Replicas:
    """``R`` training batches (one table of rows each, ``n`` turbines, the same horizon) run side by
    side for lockstep tuning runs: ``value_and_grad(X)`` evaluates run ``i``'s design ``X[i]`` on its
    own batch (one simulation call, one gradient), ``values(X, owner)`` any candidates ``X[j]`` on
    the batch of run ``owner[j]`` (one call of ``R*candidates*n`` turbines; the population methods).
    Each run's risk is :func:`risk` with its own batch's reference (the design ``x0`` on it).
    ``segment_s``: the gradient over segments (``Batch.traced``), one length or one per run;
    ``smoothing``: the smoothed gradient (``smoothing_offsets``; ``value_and_grad``'s value is then the
    smoothed objective's); ``dtype``: the batch's precision (default the study's); ``turbine_clip``:
    the robust mean of the per-turbine gradients (:func:`clipped_mean`; 0: the plain mean), one factor
    or one per run. The
    forward runs share the compiled programs of ``Batch.forward`` (one per batch shape, so a held-out
    set of ``R*candidates*n/k`` turbines evaluated ``k`` designs at a time reuses the candidates')."""

    def __init__(self, study, rows_list, spec_ctrl, horizon_s: float, names, spec, x0, segment_s=None,
                 candidates: int = 8, smoothing: float = 0.0, dtype: Optional[str] = None,
                 turbine_clip: float = 0.0):
        self.rows_list = [r.reset_index(drop=True) for r in rows_list]
        self.R, self.n = len(rows_list), len(rows_list[0])
        if any(len(r) != self.n for r in rows_list):
            raise ValueError("every replica needs the same number of turbines")
        self.study, self.spec_ctrl, self.horizon_s, self.names, self.spec = study, spec_ctrl, float(horizon_s), names, spec
        self.candidates = int(candidates)  # candidates per run and call of ``values``
        self.train = Batch(study, pd.concat(self.rows_list, ignore_index=True), spec_ctrl, horizon_s, dtype=dtype)
        x0 = np.broadcast_to(np.atleast_2d(np.asarray(x0, float)), (self.R, len(names)))
        self.x0 = np.array(x0)
        tr = self.train.forward(self._values(x0, self.n))
        self.reference = {k: jnp.asarray(v) for k, v in reference_criteria(tr).items()}
        self.segment = None if segment_s is None else np.broadcast_to(np.asarray(segment_s, float), (self.R,))
        seg = None if segment_s is None else np.repeat(self.segment, self.n)  # per turbine

        # the smoothed gradient's offsets (``smoothing_offsets``), the same for every run's batch
        offsets = jnp.asarray(np.tile(smoothing_offsets(self.n, len(names), smoothing), (self.R, 1)),
                              self.train.prep.dtype)

        self.turbine_clip = np.broadcast_to(np.asarray(turbine_clip, float), (self.R,)).copy()
        clips = jnp.asarray(self.turbine_clip, self.train.prep.dtype)

        def per_turbine(V, dyn, ref):  # V: every turbine's log design (R*n, d)
            return self.train.turbine_risks(V, names, ref, spec, segment_s=seg, dyn=dyn)

        def total(X, dyn, ref):
            V = jnp.repeat(X, self.n, axis=0) + offsets
            r, G = per_turbine_value_and_grad(per_turbine, V, dyn, ref)
            G = G.reshape(self.R, self.n, -1)
            g = jnp.mean(G, axis=1)
            if self.turbine_clip.any():
                g = jnp.where(clips[:, None] > 0, clipped_mean(G, clips[:, None, None]), g)
            return jnp.mean(r.reshape(self.R, self.n), axis=1), g

        self._vg = jax.jit(total)
        self._pop_batch = None

    def _values(self, X, repeat):
        X = jnp.asarray(X)
        return {nm: jnp.repeat(jnp.exp(X[:, i]), repeat) for i, nm in enumerate(self.names)}

    def _risk(self, traced, ref, k):
        """The mean risk of each of ``k`` consecutive groups of ``n`` turbines (eager, NumPy-sized)."""
        r = turbine_risk({key: jnp.asarray(v) for key, v in traced.items()}, ref, self.spec, self.train.controller,
                         self.horizon_s)
        return np.asarray(r, np.float64).reshape(k, self.n).mean(axis=1)

    def value_and_grad(self, X, stage=0):
        f, g = self._vg(jnp.asarray(X, self.train.prep.dtype), self.train.dyn, self.reference)
        return np.asarray(f, np.float64), np.asarray(g, np.float64)

    def forward(self, X):
        """The risk of every run's design ``X[i]`` on its batch, without the gradient (the same program
        as the reference's; for timing)."""
        return self._risk(self.train.forward(self._values(X, self.n)), self.reference, self.R)

    def values(self, X, owner):
        """The risk of candidate ``X[j]`` on the batch of run ``owner[j]``; calls of at most
        ``candidates`` per run (padded with the run's start), each one simulation of
        ``R*candidates*n`` turbines."""
        X, owner = np.asarray(X, float), np.asarray(owner, int)
        c = self.candidates
        if self._pop_batch is None:
            rows = pd.concat([r for r in self.rows_list for _ in range(c)], ignore_index=True)
            self._pop_batch = Batch(self.study, rows, self.spec_ctrl, self.horizon_s)
            self._pop_ref = {k: jnp.repeat(v.reshape(self.R, self.n), c, axis=0).reshape(-1)
                             for k, v in self.reference.items()}
        out = np.full(len(X), np.nan)
        slots = [list(np.flatnonzero(owner == i)) for i in range(self.R)]
        while any(slots):
            Xs = np.zeros((self.R, c, X.shape[1]))
            take = []
            for i in range(self.R):
                mine, slots[i] = slots[i][:c], slots[i][c:]
                take.append(mine)
                fill = X[mine] if mine else np.zeros((0, X.shape[1]))
                pad = np.repeat(fill[-1:] if mine else self.x0[i:i + 1], c - len(mine), axis=0)
                Xs[i] = np.concatenate([fill, pad]) if len(mine) < c else fill
            tr = self._pop_batch.forward(self._values(Xs.reshape(self.R * c, -1), self.n))
            f = self._risk(tr, self._pop_ref, self.R * c).reshape(self.R, c)
            for i, mine in enumerate(take):
                out[mine] = f[i, :len(mine)]
        return out


# --------------------------------------------------------------------------------------------
# The optimisers (each on a function of the log values)
# --------------------------------------------------------------------------------------------
#: the gradient's step rules: ``trust-region`` (default: a normalised, Adam-scaled step of radius
#: ``trust_radius`` that doubles after each step that lowers the training risk and shrinks to a
#: third after one that does not, the rejected point left) or ``adam`` (fixed learning rate)
STEP_RULES = ("trust-region", "adam")


def minimize_gradient_lockstep(value_and_grad: Callable, x0, lower, upper, evaluations: int,
                               rule="trust-region", learning_rate: float = 0.1, clip_norm: float = 1.0,
                               radius: float = 0.5, radius_max: Optional[float] = None, stage=None,
                               direction: str = "adam"):
    """``R`` independent gradient runs in lockstep: ``value_and_grad(X, stage) -> (f, G)`` evaluates all
    of ``X`` (``(R, d)`` log values) in one call (``f`` ``(R,)``, ``G`` ``(R, d)``); ``evaluations``
    calls in all, the first at ``x0`` (``(d,)`` or ``(R, d)``). ``rule``: one of ``STEP_RULES`` or one
    per run.

    ``"trust-region"``: from the incumbent ``x`` (the best point so far) the next point is
    ``proj(x - r p/|p|)`` with ``p = g/sqrt(v)`` (``g`` the incumbent's gradient, ``v`` the running
    mean of the accepted gradients' squares: Adam's scaling of each coordinate); a point that lowers
    the value becomes the incumbent and ``r`` doubles (up to ``radius_max``, default the box's
    diagonal), otherwise ``r`` shrinks to a third and the incumbent stays. ``direction="gradient"``
    steps along ``p = g`` instead (steepest descent in log units: a coordinate whose derivative is
    small moves little, where Adam's scaling moves every coordinate by about the same amount at
    first). So a start a decade away
    is reached in a few steps (``r`` grows geometrically) and a step that overshoots costs one
    evaluation. ``"adam"``: Adam at ``learning_rate`` with the gradient's global norm clipped to
    ``clip_norm``. Non-finite gradient components are zeroed, non-finite values never accepted,
    points projected on the box. When ``stage(i)`` changes (a longer horizon), the first point of
    the new stage is accepted (values of two horizons do not compare).

    Returns one record per run and evaluation: ``replica``, ``evaluation``, ``x``, ``value``,
    ``grad_norm``, ``finite_grad``, ``accepted`` (it became the incumbent), ``radius``, ``rule`` and
    ``stage``.
    """
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    x = np.atleast_2d(np.asarray(x0, float)).copy()
    n_rep, d = x.shape
    rules = [rule] * n_rep if isinstance(rule, str) else list(rule)
    bad = [q for q in rules if q not in STEP_RULES]
    if bad or len(rules) != n_rep:
        raise ValueError(f"tune.step_rule must be one of {list(STEP_RULES)} (one per run), got {rule!r}")
    trust = np.array([q == "trust-region" for q in rules])
    r_max = float(np.linalg.norm(hi - lo)) if radius_max is None else float(radius_max)
    r = np.full(n_rep, float(radius))
    m, v, v_tr = np.zeros((n_rep, d)), np.zeros((n_rep, d)), np.zeros((n_rep, d))
    inc_x, inc_f, inc_g = x.copy(), np.full(n_rep, np.inf), np.zeros((n_rep, d))
    n_acc = np.zeros(n_rep)
    records = []
    last_stage = None
    for it in range(int(evaluations)):
        s = 0 if stage is None else stage(it)
        f, g = value_and_grad(x, s)
        f = np.asarray(f, np.float64).reshape(n_rep)
        g_raw = np.asarray(g, np.float64).reshape(n_rep, d)
        finite_g = np.isfinite(g_raw).all(axis=1)
        g = np.nan_to_num(g_raw, nan=0.0, posinf=0.0, neginf=0.0)
        new_stage = last_stage is not None and s != last_stage
        last_stage = s
        ok = np.isfinite(f)
        accept = ok & ((f < inc_f) | (new_stage & trust))
        for i in range(n_rep):
            records.append({"replica": i, "evaluation": it, "x": x[i].copy(), "value": float(f[i]),
                            "grad_norm": float(np.linalg.norm(g[i])), "finite_grad": bool(finite_g[i]),
                            "accepted": bool(accept[i]), "radius": float(r[i]) if trust[i] else np.nan,
                            "rule": rules[i], "stage": s})
        # trust region: the incumbent, its radius and the next point
        first = np.isinf(inc_f) & accept
        grow = accept & ~first & ~new_stage
        r = np.where(grow, np.minimum(2.0 * r, r_max), np.where(accept, r, r / 3.0))
        inc_x = np.where(accept[:, None], x, inc_x)
        inc_f = np.where(accept, f, np.where(new_stage & trust, np.inf, inc_f))
        inc_g = np.where(accept[:, None], g, inc_g)
        n_acc = n_acc + accept
        v_tr = np.where(accept[:, None], 0.9 * v_tr + 0.1 * inc_g**2, v_tr)
        p = inc_g / np.sqrt(v_tr / (1.0 - 0.9 ** np.maximum(n_acc, 1))[:, None] + 1e-300)
        p = np.where(inc_g == 0.0, 0.0, p)
        if direction == "gradient":
            p = inc_g
        elif direction != "adam":
            raise ValueError(f"tune.trust_direction must be 'adam' or 'gradient', got {direction!r}")
        norm = np.linalg.norm(p, axis=1, keepdims=True)
        x_tr = np.clip(inc_x + np.where(norm > 0, -r[:, None] * p / np.maximum(norm, 1e-300), 0.0), lo, hi)
        # Adam from the current point
        gn = np.linalg.norm(g, axis=1, keepdims=True)
        gc = g * np.minimum(1.0, clip_norm / np.maximum(gn, 1e-300))
        k = it + 1
        m = 0.9 * m + 0.1 * gc
        v = 0.999 * v + 0.001 * gc**2
        x_adam = np.clip(x - learning_rate * (m / (1 - 0.9**k)) / (np.sqrt(v / (1 - 0.999**k)) + 1e-8), lo, hi)
        x = np.where(trust[:, None], x_tr, x_adam)
    return records


def incumbents(records, budgets, cost: float = 1.0):
    """The best point (lowest value) of each run of ``records`` after ``b`` units of budget for each
    ``b`` of ``budgets``, each evaluation costing ``cost``: ``{(replica, b): (x, value, evaluations)}``.
    Before the first evaluation fits, the first one (the start) is the incumbent."""
    out = {}
    by_rep = {}
    for rec in records:
        by_rep.setdefault(rec["replica"], []).append(rec)
    for i, recs in by_rep.items():
        recs = sorted(recs, key=lambda q: q["evaluation"])
        for b in budgets:
            k = max(1, int(np.floor(b / cost + 1e-9)))
            upto = [q for q in recs[:k] if np.isfinite(q["value"])] or recs[:1]
            best = min(upto, key=lambda q: q["value"])
            out[(i, b)] = (best["x"], best["value"], min(k, len(recs)))
    return out


def minimize_gradient(value_and_grad: Callable, x0, lower, upper, iterations: int, learning_rate: float,
                      clip_norm: float, stage=None, rule: str = "adam", radius: float = 0.5):
    """One run of :func:`minimize_gradient_lockstep` on ``value_and_grad(x, stage)`` of a single
    point ``x`` (``(d,)``): ``iterations`` evaluations. Returns ``(history, x_best)``: the records and
    the best point."""
    def vg(xx, s):
        f, g = value_and_grad(jnp.asarray(xx[0]), s)
        return np.asarray(f).reshape(1), np.asarray(g).reshape(1, -1)

    recs = minimize_gradient_lockstep(vg, x0, lower, upper, iterations, rule, learning_rate, clip_norm, radius,
                                      stage=stage)
    fin = [q for q in recs if np.isfinite(q["value"])] or recs
    return recs, np.asarray(min(fin, key=lambda q: q["value"])["x"])


# ---- population methods as ask/tell (several runs share one simulation call) ----------------
class RandomSearch:
    """Uniform draws in the box, ``population`` per ask."""

    def __init__(self, x0, lower, upper, population: int, seed: int):
        self.lower, self.upper, self.population = np.asarray(lower, float), np.asarray(upper, float), population
        self.rng = np.random.default_rng(seed)

    def ask(self):
        return self.rng.uniform(self.lower, self.upper, size=(self.population, self.lower.size))

    def tell(self, x, f):
        pass


class CMA:
    """CMA-ES (``cma``) from the start, ``population`` per ask; initial step ``sigma`` (log units, the
    same on every coordinate: a local search) or, with ``sigma=None``, a quarter of each side of the
    box (a global one). When the search has converged (one of ``cma``'s termination criteria: the
    step or the spread of the values below 1e-11, flat values, ...) before the budget is spent, it
    restarts from the best point so far with the initial step (``restarts`` counts them), so a small
    population never runs its step size down to nothing."""

    def __init__(self, x0, lower, upper, population: int, seed: int, sigma: Optional[float] = None):
        try:
            import cma
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("tune.methods 'cma' needs the cma package: pip install 'jaxwind[tune]'") from exc
        self._cma = cma
        self.lower, self.upper = np.asarray(lower, float), np.asarray(upper, float)
        self._opts = {"popsize": population, "bounds": [list(self.lower), list(self.upper)], "verbose": -9}
        self._sigma = sigma
        self._seed = int(seed) + 1
        self.restarts = 0
        self.best_x, self.best_f = np.clip(np.asarray(x0, float), self.lower, self.upper), np.inf
        self._start(self.best_x)

    def _start(self, x):
        opts = dict(self._opts, seed=self._seed + 7919 * self.restarts)
        sigma = self._sigma
        if sigma is None:
            opts["CMA_stds"] = list(0.25 * (self.upper - self.lower))
            sigma = 1.0
        # ``cma`` draws from NumPy's global generator (and seeds it in its constructor): each instance
        # keeps that generator's state of its own, so runs in lockstep draw what they draw alone and the
        # caller's global state is left as it was
        outer = np.random.get_state()
        self.es = self._cma.CMAEvolutionStrategy(x, float(sigma), opts)
        self._state = np.random.get_state()
        np.random.set_state(outer)

    def _own_generator(self, fn, *args):
        outer = np.random.get_state()
        np.random.set_state(self._state)
        try:
            return fn(*args)
        finally:
            self._state = np.random.get_state()
            np.random.set_state(outer)

    def tell_start(self, x, f):
        """The start, evaluated before the first ask: the incumbent a restart begins from."""
        if np.isfinite(f):
            self.best_x, self.best_f = np.clip(np.asarray(x, float), self.lower, self.upper), float(f)

    def ask(self):
        if self.es.stop():
            self.restarts += 1
            self._start(self.best_x)
        return np.array(self._own_generator(self.es.ask))

    def tell(self, x, f):
        f = np.asarray(f, float)
        i = int(np.argmin(np.where(np.isfinite(f), f, np.inf)))
        if np.isfinite(f[i]) and f[i] < self.best_f:
            self.best_x, self.best_f = np.asarray(x, float)[i].copy(), float(f[i])
        self._own_generator(self.es.tell, list(np.asarray(x)), [float(v) if np.isfinite(v) else 1e30 for v in f])


class MFO:
    """The paper's Moth-Flame Optimization (:class:`jaxwind.mfo.MothFlame`), ``population`` moths."""

    def __init__(self, x0, lower, upper, population: int, seed: int, generations: int):
        from .mfo import MothFlame

        self.opt = MothFlame(lower, upper, n_moths=population, n_iter=max(int(generations), 1), seed=seed)

    def ask(self):
        return self.opt.ask() if not self.opt.done else None

    def tell(self, x, f):
        self.opt.tell(f)


class TPE:
    """Optuna's tree-structured Parzen estimator (``optuna``, optional extra ``tune``), ``population``
    trials per ask (a constant liar for the pending ones)."""

    def __init__(self, x0, lower, upper, population: int, seed: int, startup: int = 10):
        try:
            import optuna
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("tune.methods 'tpe' needs optuna: pip install 'jaxwind[tune]'") from exc
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.optuna = optuna
        self.lower, self.upper, self.population = np.asarray(lower, float), np.asarray(upper, float), population
        sampler = optuna.samplers.TPESampler(seed=int(seed), n_startup_trials=startup, constant_liar=True,
                                             multivariate=True)
        self.study = optuna.create_study(sampler=sampler)
        self.dist = {f"x{i}": optuna.distributions.FloatDistribution(float(a), float(b))
                     for i, (a, b) in enumerate(zip(self.lower, self.upper))}
        self.pending = []

    def tell_start(self, x, f):
        """The start, evaluated before the first ask, as a finished trial."""
        x = np.clip(np.asarray(x, float), self.lower, self.upper)
        self.study.add_trial(self.optuna.trial.create_trial(
            params={f"x{i}": float(v) for i, v in enumerate(x)}, distributions=self.dist,
            value=float(f) if np.isfinite(f) else 1e30))

    def ask(self):
        self.pending = [self.study.ask(self.dist) for _ in range(self.population)]
        return np.array([[t.params[f"x{i}"] for i in range(self.lower.size)] for t in self.pending])

    def tell(self, x, f):
        for t, v in zip(self.pending, f):
            self.study.tell(t, float(v) if np.isfinite(v) else 1e30)
        self.pending = []


def minimize_population_lockstep(optimizers, values: Callable, evaluations: int, x0=None):
    """Runs of ask/tell ``optimizers`` in lockstep: each round every run asks its candidates (at most
    what is left of ``evaluations``), all are evaluated by one call ``values(X, owner) -> f`` (``owner[j]``:
    the run of candidate ``j``, e.g. ``Replicas.values``) and told back.
    ``x0`` (``(R, d)`` or ``(d,)``, optional) is each run's first evaluation. Returns records
    ``replica``, ``evaluation``, ``x``, ``value`` in evaluation order."""
    n_rep = len(optimizers)
    used = np.zeros(n_rep, int)
    records = []
    if x0 is not None:
        x0 = np.broadcast_to(np.atleast_2d(np.asarray(x0, float)), (n_rep, np.atleast_2d(x0).shape[1]))
        f0 = np.asarray(values(np.asarray(x0), np.arange(n_rep)), float)
        for i in range(n_rep):
            records.append({"replica": i, "evaluation": 0, "x": x0[i].copy(), "value": float(f0[i])})
            if hasattr(optimizers[i], "tell_start"):
                optimizers[i].tell_start(x0[i], f0[i])
        used += 1
    while True:
        asks = []
        for i, opt in enumerate(optimizers):
            left = evaluations - used[i]
            pop = opt.ask() if left > 0 else None
            asks.append(None if pop is None else np.asarray(pop, float))
        if all(a is None for a in asks):
            break
        sizes = [0 if a is None else min(len(a), evaluations - used[i]) for i, a in enumerate(asks)]
        if sum(sizes) == 0:
            break
        allx = np.concatenate([a[:k] for a, k in zip(asks, sizes) if k > 0])
        owner = np.concatenate([np.full(k, i) for i, k in enumerate(sizes) if k > 0])
        f = np.asarray(values(allx, owner), float)
        pos = 0
        for i, (a, k) in enumerate(zip(asks, sizes)):
            if a is None:
                continue
            fi = np.concatenate([f[pos:pos + k], np.full(len(a) - k, np.inf)])  # a cut population: the rest unseen
            pos += k
            for j in range(k):
                records.append({"replica": i, "evaluation": int(used[i]) + j, "x": a[j].copy(), "value": float(fi[j])})
            used[i] += k
            optimizers[i].tell(a, fi)
    return records


def _single(opt_cls, values, x0, lower, upper, evaluations, population, seed, **kw):
    recs = minimize_population_lockstep([opt_cls(x0, lower, upper, population, seed, **kw)],
                                        lambda X, owner: values(X), evaluations, x0=x0)
    return [(q["x"], q["value"]) for q in recs]


def minimize_random(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int):
    """Random search, uniform in the box, ``population`` candidates per call of ``values`` (the
    start ``x0`` first). Returns ``[(x, value)]`` in evaluation order."""
    return _single(RandomSearch, values, x0, lower, upper, evaluations, population, seed)


def minimize_cma(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int,
                 sigma: Optional[float] = None):
    """CMA-ES (``cma``), the start as its mean, an initial step ``sigma`` (log units; default a
    quarter of each side of the box)."""
    return _single(CMA, values, x0, lower, upper, evaluations, population, seed, sigma=sigma)


def minimize_mfo(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int):
    """The Moth-Flame Optimization of the paper (:func:`jaxwind.mfo.mfo`), the start evaluated first."""
    return _single(MFO, values, x0, lower, upper, evaluations, population, seed,
                   generations=max((evaluations - 1) // population, 1))


def minimize_tpe(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int):
    """Optuna's TPE (the start enqueued as its first trial, evaluated first)."""
    return _single(TPE, values, x0, lower, upper, evaluations, population, seed)


# --------------------------------------------------------------------------------------------
# The screen of a tuned design
# --------------------------------------------------------------------------------------------
#: the further designs of a method (by training risk) screened when its best fails
SCREEN_FALLBACKS = 4
#: the most winds of a screen's linearisation (a grid of 1 m/s over the study's winds, thinned to this)
SCREEN_MAX_WINDS = 23


def study_winds(study) -> np.ndarray:
    """The mean winds of a screen (m/s): every 1 m/s over the range the study draws (its ends
    included), at most ``SCREEN_MAX_WINDS``; the study's one wind where it is fixed."""
    from .study.schema import INPUTS

    d = study.inputs.get("wind_speed")
    if d is None or not d.is_random:
        return np.array([float(d.args[0]) if d is not None else float(INPUTS["wind_speed"][0])])
    w = np.asarray(d.sample(np.linspace(0.0, 1.0 - 1e-12, 2001)), float)
    lo, hi = float(w.min()), float(w.max())
    grid = np.unique(np.round(np.r_[lo, np.arange(np.ceil(lo), hi), hi], 6))
    return grid if grid.size <= SCREEN_MAX_WINDS else np.linspace(lo, hi, SCREEN_MAX_WINDS)


def least_damping(study, spec_ctrl, names, xs, winds) -> list:
    """For each design ``xs[k]`` (log values of ``names``): ``(damping, wind, label)`` of its least
    damped closed-loop mode over ``winds`` (``jaxwind.modes``, float64; the adaptive PID's neutral
    mode of ``xi``, its slow drift that the drift margin judges, left out)."""
    from .modes import closed_loop_jacobians, discrete_modes

    xs = np.atleast_2d(np.asarray(xs, float))
    k, w = len(xs), len(winds)
    with jax.enable_x64(True):
        base = spec_ctrl.build()
        torque0 = study.torque_controller()
        vals = {n: np.repeat(np.exp(xs[:, i]), w) for i, n in enumerate(names)}
        ctrl, torque = with_values(base, torque0, vals)
        a, state_names, _ = closed_loop_jacobians(ctrl, np.tile(np.asarray(winds, float), k), torque=torque)
    out = []
    for i in range(k):
        worst = (np.inf, np.nan, "")
        for j in range(w):
            t = discrete_modes(a[i * w + j], 0.01, state_names)
            t = t[t.dominant_state != "pitch_ctrl.xi_offset"]
            r = t.loc[t.damping_ratio.idxmin()]
            if r.damping_ratio < worst[0]:
                worst = (float(r.damping_ratio), float(winds[j]), str(r.label))
        out.append(worst)
    return out


def drift_margins(study, spec_ctrl, names, xs, rows, duration_s: float = 3600.0) -> np.ndarray:
    """The smallest drift margin of ``xi`` (s, ``AdaptivePID.derived_metrics``) of each design
    ``xs[k]`` over ``rows``, each run ``duration_s`` long (all designs in one batch)."""
    from .simulation import simulate
    from .study import build_inputs, sim_config

    xs = np.atleast_2d(np.asarray(xs, float))
    k, n = len(xs), len(rows)
    tiled = pd.concat([rows] * k, ignore_index=True)
    inputs = build_inputs(study, tiled, spec_ctrl)
    vals = {nm: np.repeat(np.exp(xs[:, i]), n) for i, nm in enumerate(names)}
    ctrl, torque = with_values(inputs.controller, inputs.torque, vals)
    cfg = sim_config(study, duration_s=duration_s, loads=False, eval_start_s=min(study.eval_start_s, 0.5 * duration_s))
    res = simulate(ctrl, inputs.wind, torque=torque, faults=inputs.faults, params=inputs.params, config=cfg,
                   key=study.seed, turbine_ids=tiled["wind_seed"].to_numpy())
    return np.asarray(res.metrics["xi_drift_margin_s"], float).reshape(k, n).min(axis=1)


def screen_designs(study, spec, spec_ctrl, names, xs, held_out, start_held_out, drift_rows) -> list:
    """The screen of each design ``xs[k]`` (docs/how-to/tuning.md): (i) every closed-loop mode damped
    (damping ratio > 0) at every wind of :func:`study_winds`; (ii) its largest over-speed on the
    held-out turbines (``held_out[k]``, the criteria of :func:`evaluate_designs`) within
    ``spec.overspeed_margin``, or, where the start already exceeds it, not above the start's, and
    no held-out run flagged; (iii) for a controller with a drift margin (the adaptive PID), a margin
    of at least ``spec.drift_horizon_s`` in every ``drift_rows`` run of 3,600 s. Returns one record
    per design: ``passed``, ``reasons`` and the figures."""
    winds = study_winds(study)
    damp = least_damping(study, spec_ctrl, names, xs, winds)
    start_over = float(np.nanmax(np.asarray(start_held_out["max_overspeed"], float)))
    limit = max(spec.overspeed_margin, start_over)
    has_drift = hasattr(spec_ctrl.build(), "margin_used")
    margins = drift_margins(study, spec_ctrl, names, xs, drift_rows) if has_drift else None
    out = []
    for i, x in enumerate(np.atleast_2d(xs)):
        tr = held_out[i]
        over = float(np.nanmax(np.asarray(tr["max_overspeed"], float)))
        flagged = int(np.sum(np.asarray(tr["flag_code"]) > 0))
        reasons = []
        if not damp[i][0] > 0:
            reasons.append(f"a closed-loop mode is not damped: damping ratio {damp[i][0]:.3g} ({damp[i][2]}) at "
                           f"{damp[i][1]:g} m/s")
        if over > limit + 1e-12:
            reasons.append(f"held-out over-speed {100 * over:.3g} % above the limit {100 * limit:.3g} %")
        if flagged:
            reasons.append(f"{flagged} held-out run(s) flagged")
        rec = {"passed": not reasons, "reasons": reasons, "min_damping_ratio": damp[i][0],
               "least_damped_wind_m_s": damp[i][1], "least_damped_mode": damp[i][2],
               "held_out_max_overspeed": over, "overspeed_limit": limit, "held_out_flagged": flagged,
               "winds_m_s": [float(v) for v in winds]}
        if has_drift:
            m = float(margins[i])
            rec["min_drift_margin_h"] = m / 3600.0
            if not m >= spec.drift_horizon_s:
                reasons.append(f"drift margin {m / 3600:.3g} h below {spec.drift_horizon_s / 3600:g} h "
                               f"(3,600 s runs of {len(drift_rows)} held-out turbines)")
                rec["passed"] = False
        out.append(rec)
    return out


# --------------------------------------------------------------------------------------------
# The tuning run
# --------------------------------------------------------------------------------------------
def tune(study, spec: TuneSpec, out=None, progress: bool = True, holdout_spec: Optional[TuneSpec] = None) -> Dict:
    """Tune the ``spec.controller`` entry of ``study`` by every method of ``spec.methods`` on one
    training batch and budget, then evaluate on held-out samples (module docstring), by the risk of
    ``holdout_spec`` (default ``spec``: another objective may be judged by the same one). Writes
    ``tune_history.csv``, ``tune_evaluation.csv``, ``tune_differences.csv``, ``tuned.json`` and
    ``tune_convergence.png`` to ``out``."""
    from .study import sample_inputs

    if spec.controller is None:
        spec_ctrl = study.controllers[0]
    else:
        spec_ctrl = next((s for s in study.controllers if s.label == spec.controller), None)
        if spec_ctrl is None:
            raise ValueError(f"tune.controller: no controller labelled {spec.controller!r}; "
                             f"the study has {[s.label for s in study.controllers]}")
    base = spec_ctrl.build()
    torque0 = study.torque_controller()
    names = tuple(spec.parameters) or tuple(tunable_parameters(base, torque0))
    box = _check_parameters(names, base, torque0)
    lower = np.log([box[n][0] for n in names])
    upper = np.log([box[n][1] for n in names])
    x0 = np.log([float(_get(base, torque0, n)) for n in names])
    horizons = tuple(spec.horizons_s) or (study.duration_s,)
    horizon = float(horizons[-1])
    if horizon > study.duration_s:
        raise ValueError(f"tune.horizons_s: the last horizon ({horizon:g} s) exceeds study.duration_s "
                         f"({study.duration_s:g} s)")
    hold_dur = spec.holdout_duration_s or study.duration_s

    train_study = dataclasses.replace(study, samples=spec.train_samples, seed=study.seed + 1000 * (spec.seed + 1),
                                      design={})
    hold_study = dataclasses.replace(study, samples=spec.holdout_samples, seed=study.seed + 7919 * (spec.seed + 1) + 1,
                                     design={})
    train_rows = sample_inputs(train_study)
    hold_rows = sample_inputs(hold_study)
    hold_rows["wind_seed"] = hold_rows["wind_seed"] + 10_000_000  # held-out winds and noise differ too

    def values_of(x):
        return {n: jnp.exp(x[..., i]) for i, n in enumerate(names)}

    say = print if progress else (lambda *a, **k: None)
    history = []
    walls = {}
    # ---- the start at every horizon (the references); the forward's time after compilation ------
    stages = [Batch(train_study, train_rows, spec_ctrl, h) for h in horizons]
    refs = []
    for b in stages:
        refs.append({k: jnp.asarray(v) for k, v in reference_criteria(b.forward(values_of(jnp.asarray(x0)))).items()})
    t0 = time.perf_counter()
    start_traced = jax.block_until_ready(stages[-1].forward(values_of(jnp.asarray(x0))))
    t_forward = time.perf_counter() - t0
    fe_start = sum(h / horizon for h in horizons) + 1.0  # forward-equivalents of the references and the timing run
    start_risk = float(risk(start_traced, refs[-1], spec, stages[-1].controller, horizon))
    c_b = np.nan
    if "gradient" in spec.methods:
        t0 = time.perf_counter()
        g_dtype = spec.gradient_dtype or study.dtype
        g_stages, g_refs = stages, refs
        if g_dtype != stages[0].prep.dtype:  # the gradient's runs in their own precision, references alike
            if g_dtype == "float64" and not jax.config.jax_enable_x64:
                raise ValueError("tune.gradient_dtype = 'float64' needs 64-bit JAX: jax.config.update("
                                 "'jax_enable_x64', True) before tuning (the command line does it)")
            g_stages = [Batch(train_study, train_rows, spec_ctrl, h, dtype=g_dtype) for h in horizons]
            g_refs = [{k: jnp.asarray(v) for k, v in reference_criteria(b.forward(values_of(jnp.asarray(x0)))).items()}
                      for b in g_stages]
        u = jnp.asarray(smoothing_offsets(len(train_rows), len(names), spec.smoothing), g_stages[0].prep.dtype)

        def stage_value_and_grad(b):
            """The training risk and its gradient at ``x``: the mean, or with ``tune.turbine_clip`` the
            robust mean (``clipped_mean``), of the turbines' own gradients; with ``tune.smoothing``
            every turbine runs its own offset design ``x + u_j``."""
            def per_turbine(V, dyn, ref):
                return b.turbine_risks(V, names, ref, spec, segment_s=spec.segment_s, dyn=dyn)

            def f(x, dyn, ref):
                r, G = per_turbine_value_and_grad(per_turbine, x[None, :] + u, dyn, ref)
                return jnp.mean(r), (clipped_mean(G, spec.turbine_clip) if spec.turbine_clip else jnp.mean(G, axis=0))

            return jax.jit(f)

        fns = [stage_value_and_grad(b) for b in g_stages]
        per_stage = -(-spec.iterations // len(stages))
        times, seen = [], set()

        def vg(X, s):
            t1 = time.perf_counter()
            f, g = jax.block_until_ready(fns[s](jnp.asarray(X[0], g_stages[s].prep.dtype), g_stages[s].dyn, g_refs[s]))
            times.append((s, time.perf_counter() - t1, s in seen))
            seen.add(s)
            return np.array([float(f)]), np.asarray(g, np.float64)[None]

        recs = minimize_gradient_lockstep(vg, x0, lower, upper, spec.iterations, rule=spec.step_rule,
                                          learning_rate=spec.learning_rate, clip_norm=spec.clip_norm,
                                          radius=spec.trust_radius, direction=spec.trust_direction,
                                          stage=lambda it: min(it // per_stage, len(stages) - 1))
        # c_b, the backward pass's cost in forward runs: from the calls after compilation (scaled to the
        # full horizon; the timing call is not counted in the budget)
        warm = [t * horizon / horizons[s] for s, t, again in times if again]
        if not warm:  # every stage ran once (compilation included): one more call of the last, timed
            vg(np.asarray(recs[-1]["x"] if recs else x0)[None], len(stages) - 1)
            warm = [times[-1][1] * horizon / horizons[-1]]
        t_vg = float(np.median(warm))
        c_b = max(t_vg / max(t_forward, 1e-9) - 1.0, 0.0)
        fe = fe_start
        history.append({"method": "gradient", "forward_equivalents": fe, "risk": start_risk, "full_horizon": True,
                        "grad_norm": np.nan, "finite_grad": True, "accepted": True,
                        **{n: float(np.exp(x0[i])) for i, n in enumerate(names)}})  # the start, evaluated
        say(f"  gradient  fe {fe:7.1f}  risk {start_risk:.4f}  (the start, {horizon:g} s; the steps below at "
            f"horizons {list(horizons)} s, {spec.step_rule}, backward pass {c_b:.2f} forward runs)")
        for q in recs:
            fe += (1.0 + c_b) * horizons[q["stage"]] / horizon
            history.append({"method": "gradient", "forward_equivalents": fe, "risk": q["value"],
                            "full_horizon": q["stage"] == len(stages) - 1, "grad_norm": q["grad_norm"],
                            "finite_grad": q["finite_grad"], "accepted": q["accepted"],
                            **{n: float(np.exp(q["x"][i])) for i, n in enumerate(names)}})
            say(f"  gradient  fe {fe:7.1f}  risk {q['value']:.4f}  "
                + "  ".join(f"{n}={float(np.exp(q['x'][i])):.4g}" for i, n in enumerate(names)))
        walls["gradient"] = time.perf_counter() - t0
        budget = fe
    else:
        budget = float(spec.iterations * spec.population)
    # ---- population methods, each the same budget of forward-equivalents ----------------------
    evaluations = max(int(np.floor(budget + 1e-9)), 2)
    pop_batch = Batch(train_study, train_rows, spec_ctrl, horizon, copies=spec.population)
    ref_full = {k: jnp.tile(v, spec.population) for k, v in refs[-1].items()}  # candidate-major
    pop_risk = jax.jit(lambda x, dyn, ref: turbine_risk(pop_batch.traced(values_of(x), dyn=dyn), ref, spec,
                                                        pop_batch.controller, horizon)
                       .reshape(spec.population, -1).mean(axis=1))

    def pop_values(pop):
        pop = np.asarray(pop, float)
        k = len(pop)
        padded = np.concatenate([pop, np.repeat(pop[-1:], spec.population - k, axis=0)]) if k < spec.population else pop
        return np.asarray(pop_risk(jnp.asarray(padded, pop_batch.prep.dtype), pop_batch.dyn, ref_full), np.float64)[:k]

    runners = {"random": minimize_random, "mfo": minimize_mfo, "tpe": minimize_tpe,
               "cma": lambda *a: minimize_cma(*a, sigma=spec.cma_sigma)}
    for mi, m in enumerate(spec.methods):
        if m == "gradient":
            continue
        t0 = time.perf_counter()
        seed = int(np.random.SeedSequence([spec.seed, mi, 7]).generate_state(1)[0])  # each method its own
        evals = runners[m](pop_values, x0, lower, upper, evaluations, spec.population, seed)
        for i, (x, v) in enumerate(evals):
            history.append({"method": m, "forward_equivalents": float(i + 1), "risk": float(v), "full_horizon": True,
                            **{n: float(np.exp(x[j])) for j, n in enumerate(names)}})
        walls[m] = time.perf_counter() - t0
        best = min(evals, key=lambda t: t[1] if np.isfinite(t[1]) else np.inf)
        say(f"  {m:8s}  {len(evals)} candidates, best training risk {best[1]:.4f}")
    hist_df = pd.DataFrame(history)
    hist_df["simulations"] = hist_df["forward_equivalents"]

    # ---- best design of each method (full-horizon training risk), also part-way --------------
    def ranked(method, upto=np.inf):
        """The method's distinct full-horizon designs up to ``upto`` forward-equivalents, best first."""
        h = hist_df[(hist_df.method == method) & hist_df.full_horizon.astype(bool)
                    & (hist_df.forward_equivalents <= upto + 1e-9) & np.isfinite(hist_df.risk)]
        h = h.sort_values("risk", kind="stable").drop_duplicates(list(names))
        return [np.log([row[n] for n in names]) for _, row in h.iterrows()] or [x0]

    total = float(hist_df.forward_equivalents.max())
    designs = {"start": x0}
    for m in spec.methods:
        for f in CHECKPOINTS:
            designs[f"{m}@{f}"] = ranked(m, total * f / 100)[0]
    # ---- held-out evaluation: every design in one batch -------------------------------------
    hspec = holdout_spec or spec
    labels = list(designs)
    hold_risk, hold_traced = evaluate_designs(hold_study, hold_rows, spec_ctrl, hold_dur, hspec,
                                              np.array([designs[k] for k in labels]), names, chunk=len(labels) - 1)
    hold_risk, hold_traced = list(hold_risk), list(hold_traced)
    # ---- the screen: the best design of each method that passes it, else the start ------------
    returned = {m: f"{m}@100" for m in spec.methods}
    screen_out = {}
    if spec.screen:
        drift_rows = hold_rows.iloc[:spec.screen_turbines]
        t0 = time.perf_counter()
        first = screen_designs(hold_study, hspec, spec_ctrl, names, np.array([designs[k] for k in ["start"] + list(
            returned.values())]), [hold_traced[labels.index(k)] for k in ["start"] + list(returned.values())],
            hold_traced[0], drift_rows)
        start_screen = first[0]
        for m, rec in zip(spec.methods, first[1:]):
            screen_out[m] = {**rec, "returned": "tuned"}
        failing = [m for m in spec.methods if not screen_out[m]["passed"]]
        if failing:  # the next designs of each failing method, by training risk, all in one batch
            cands = {m: [x for x in ranked(m)[1:SCREEN_FALLBACKS + 1]] for m in failing}
            flat = [(m, x) for m in failing for x in cands[m]]
            if flat:
                r2, t2 = evaluate_designs(hold_study, hold_rows, spec_ctrl, hold_dur, hspec,
                                          np.array([x0] + [x for _, x in flat]), names, chunk=len(flat))
                s2 = screen_designs(hold_study, hspec, spec_ctrl, names, np.array([x for _, x in flat]), list(t2[1:]),
                                    t2[0], drift_rows)
            for m in failing:
                pick = next((j for j, (mm, _) in enumerate(flat) if mm == m and s2[j]["passed"]), None)
                first_reasons = screen_out[m]["reasons"]
                if pick is not None:
                    lab = f"{m}@screened"
                    designs[lab] = flat[pick][1]
                    labels.append(lab)
                    hold_risk.append(r2[pick + 1])
                    hold_traced.append(t2[pick + 1])
                    screen_out[m] = {**s2[pick], "returned": "fallback", "tuned_failed": first_reasons}
                    returned[m] = lab
                else:
                    screen_out[m] = {**start_screen, "returned": "start", "tuned_failed": first_reasons,
                                     "note": "no design of this method among its best passed the screen"
                                     + ("" if start_screen["passed"] else "; the start fails it too")}
                    returned[m] = "start"
        screen_out["start"] = start_screen
        walls["screen"] = time.perf_counter() - t0
        for m in spec.methods:
            say(f"  screen {m:8s}: {screen_out[m]['returned']}"
                + (f" ({'; '.join(screen_out[m].get('tuned_failed', []))})" if screen_out[m]['returned'] != 'tuned' else ""))
    evaluation, diffs = [], []
    for i, lab in enumerate(labels):
        tr = hold_traced[i]
        flagged = np.asarray(tr["flag_code"]) > 0
        ok = ~flagged
        row = {"design": lab, "risk": float(np.mean(hold_risk[i])), "flagged": int(flagged.sum()),
               **{f"mean_{k}": float(np.mean(tr[k][ok])) if ok.any() else np.nan for k in ("C1", "C2", "C3")},
               "p95_C3": float(np.percentile(tr["C3"][ok], 95)) if ok.any() else np.nan,
               "max_overspeed": float(np.max(tr["max_overspeed"][ok])) if ok.any() else np.nan,
               **{n: float(np.exp(designs[lab][j])) for j, n in enumerate(names)}}
        evaluation.append(row)
    evaluation = pd.DataFrame(evaluation)
    finals = [f"{m}@100" for m in spec.methods]
    for a in finals:
        for b in ["start"] + [f for f in finals if f != a]:
            d = hold_risk[labels.index(a)] - hold_risk[labels.index(b)]
            mean, lo, hi = bootstrap_mean(d, spec.bootstrap, np.random.default_rng(spec.seed))
            diffs.append({"design": a, "against": b, "mean_difference": mean, "ci_low": lo, "ci_high": hi,
                          "better": bool(hi < 0), "worse": bool(lo > 0)})
    for m, lab in returned.items():
        if lab != f"{m}@100" and lab != "start":
            d = hold_risk[labels.index(lab)] - hold_risk[0]
            mean, lo, hi = bootstrap_mean(d, spec.bootstrap, np.random.default_rng(spec.seed))
            diffs.append({"design": lab, "against": "start", "mean_difference": mean, "ci_low": lo, "ci_high": hi,
                          "better": bool(hi < 0), "worse": bool(lo > 0)})
    diffs = pd.DataFrame(diffs)
    as_dict = lambda x: {n: float(np.exp(x[i])) for i, n in enumerate(names)}  # noqa: E731
    result = {"parameters": list(names), "start": as_dict(x0),
              "tuned": {m: as_dict(designs[returned[m]]) for m in spec.methods},
              "tuned_unscreened": {m: as_dict(designs[f"{m}@100"]) for m in spec.methods},
              "returned": returned, "screen": screen_out if spec.screen else "off (tune.screen = false)",
              "history": hist_df, "evaluation": evaluation, "differences": diffs,
              "budget_fe": total, "budget_simulations": total, "backward_cost_fe": c_b, "forward_s": t_forward,
              "step_rule": spec.step_rule, "segment_s": spec.segment_s,
              "gradient_options": {k: getattr(spec, k) for k in ("trust_radius", "trust_direction", "turbine_clip",
                                                                  "smoothing", "gradient_dtype")},
              "train_samples": spec.train_samples, "holdout_samples": spec.holdout_samples,
              "horizons_s": list(horizons), "holdout_duration_s": hold_dur,
              "wall_s": walls, "controller": spec_ctrl.label}
    if out is not None:
        write_tuning(result, Path(out))
    return result


def evaluate_designs(study, rows, spec_ctrl, duration_s, spec, xs, names, chunk: int = 32):
    """Per-turbine risk (``(K, n)``) and criteria of the designs ``xs`` (``(K, d)`` log values of
    ``names``) on ``rows``, the first design the reference of every turbine's risk; ``chunk`` designs
    and the reference per simulation call (one compiled program for all calls)."""
    xs = np.asarray(xs, float)
    values_of = lambda x: {n: jnp.exp(x[..., i]) for i, n in enumerate(names)}  # noqa: E731
    risks, per = [], []
    for a in range(1, max(len(xs), 2), chunk):
        part = xs[a:a + chunk]
        part = np.concatenate([xs[:1], part, np.repeat(xs[:1], chunk - len(part), axis=0)])
        r, p = _evaluate(study, rows, spec_ctrl, duration_s, spec, part, values_of)
        if a == 1:
            risks.append(r[0])
            per.append(p[0])
        k = min(chunk, len(xs) - a)
        risks += r[1:1 + k]
        per += p[1:1 + k]
    return np.array(risks[:len(xs)]), per[:len(xs)]


def _evaluate(study, rows, spec_ctrl, duration_s, spec, xs, values_of):
    """Per-turbine held-out risk and criteria of each design ``xs[i]`` (log values), the first the
    reference; all designs run as one batch."""
    k = len(xs)
    b = Batch(study, rows, spec_ctrl, duration_s, copies=k)
    traced = b.forward(values_of(jnp.asarray(xs)))
    traced = {key: np.asarray(v).reshape(k, -1) for key, v in traced.items()}
    per = [{key: v[i] for key, v in traced.items()} for i in range(k)]
    ref = {key: jnp.asarray(v) for key, v in reference_criteria(per[0]).items()}
    risks = [np.asarray(turbine_risk({key: jnp.asarray(v) for key, v in p.items()}, ref, spec, b.controller,
                                     duration_s)) for p in per]
    return risks, per


def write_tuning(result, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    _io.write_text(out / "tune_history.csv", result["history"].to_csv(index=False))
    _io.write_text(out / "tune_evaluation.csv", result["evaluation"].to_csv(index=False))
    _io.write_text(out / "tune_differences.csv", result["differences"].to_csv(index=False))
    keep = ("controller", "parameters", "start", "tuned", "tuned_unscreened", "returned", "screen", "budget_fe",
            "budget_simulations", "backward_cost_fe", "forward_s", "step_rule", "segment_s", "gradient_options", "train_samples",
            "holdout_samples", "horizons_s", "holdout_duration_s", "wall_s")
    _io.write_text(out / "tuned.json", json.dumps({k: result[k] for k in keep}, indent=2))
    h = result["history"]
    ev = result["evaluation"].set_index("design")
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for m, g in h.groupby("method", sort=False):
        g = g[g.full_horizon.astype(bool)]
        ax[0].plot(g.simulations, np.minimum.accumulate(g.risk.to_numpy()), "-", drawstyle="steps-post", label=m)
        pts = [(0.0, ev.loc["start", "risk"])] + [(h.simulations.max() * f / 100, ev.loc[f"{m}@{f}", "risk"])
                                                  for f in CHECKPOINTS if f"{m}@{f}" in ev.index]
        ax[1].plot(*zip(*pts), "o-", label=m)
    start_train = h[h.full_horizon.astype(bool)].sort_values("simulations").risk.iloc[0]
    for a, r0 in zip(ax, (start_train, ev.loc["start", "risk"])):
        a.axhline(r0, color="k", lw=0.8, ls=":", label="start (defaults)")
        a.set_xlabel("forward-equivalents used (forward runs of the training batch, backward passes at their measured cost)")
    ax[0].set_ylabel("training risk R, best so far (-)")
    ax[1].set_ylabel("held-out risk R of the best so far (-)")
    ax[0].set_title("training batch")
    ax[1].set_title("held-out batch")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    _io.save_figure(fig, out / "tune_convergence.png", dpi=110)
    plt.close(fig)
