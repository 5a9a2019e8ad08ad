"""Prepared batches of training or held-out turbines: ``Batch`` (one design or ``copies`` designs per
call) and ``Replicas`` (several training batches side by side for runs in lockstep)."""

from __future__ import annotations

from typing import Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..study.schema import TuneSpec
from .design import with_values
from .objective import (clipped_mean, per_turbine_value_and_grad, reference_criteria, resolve_gradient_mode,
                        smoothing_offsets, turbine_risk)


# --------------------------------------------------------------------------------------------
# A batch of training or held-out turbines
# --------------------------------------------------------------------------------------------
#: the turbines' parameters of the prepared batches by fingerprint: the controllers' set-up (``bind``)
#: needs them as values, so they stay out of the compiled programs' arguments
_PARAMS: Dict[tuple, object] = {}


def _traced(static, dyn, values, blocks):
    from ..simulation import traced_criteria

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
        from ..simulation import prepare
        from ..study import build_inputs, sim_config

        self.n, self.copies, self.horizon_s = len(rows), copies, float(horizon_s)
        tiled = pd.concat([rows] * copies, ignore_index=True) if copies > 1 else rows
        inputs = build_inputs(study, tiled, spec_ctrl)
        self.controller, self.torque = inputs.controller, inputs.torque
        self.config = sim_config(study, duration_s=float(horizon_s), loads=False, checkpoint=True,
                                 eval_start_s=min(study.eval_start_s, 0.5 * horizon_s), dtype=dtype or study.dtype)
        self.prep = prepare(inputs.controller, inputs.wind, torque=inputs.torque, faults=inputs.faults,
                            params=inputs.params, config=self.config, key=study.seed,
                            turbine_ids=tiled["wind_seed"].to_numpy())
        from .._pytree import fingerprint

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
    or one per run; ``gradient_mode``: ``"forward"``, ``"reverse"`` or ``"auto"``
    (:func:`per_turbine_value_and_grad`; default ``spec.gradient_mode``). The
    forward runs share the compiled programs of ``Batch.forward`` (one per batch shape, so a held-out
    set of ``R*candidates*n/k`` turbines evaluated ``k`` designs at a time reuses the candidates')."""

    def __init__(self, study, rows_list, spec_ctrl, horizon_s: float, names, spec, x0, segment_s=None,
                 candidates: int = 8, smoothing: float = 0.0, dtype: Optional[str] = None,
                 turbine_clip: float = 0.0, gradient_mode: Optional[str] = None):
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
        self.gradient_mode = mode = resolve_gradient_mode(gradient_mode or spec.gradient_mode, len(names))

        def per_turbine(V, dyn, ref):  # V: every turbine's log design (R*n, d)
            return self.train.turbine_risks(V, names, ref, spec, segment_s=seg, dyn=dyn)

        def total(X, dyn, ref):
            V = jnp.repeat(X, self.n, axis=0) + offsets
            r, G = per_turbine_value_and_grad(per_turbine, V, dyn, ref, mode=mode)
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

