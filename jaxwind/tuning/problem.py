"""One tuning problem: the controller entry, its design values and their box, the training and held-out
turbines, the horizons, and the unit of the budget (a forward run of the training batch over the full
horizon); plus the evaluators of a training batch that the methods spend it on."""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..study.schema import TuneSpec
from .batch import Batch
from .design import _check_parameters, _get, tunable_parameters
from .objective import clip_turbine_gradients, gradient_snr, per_turbine_value_and_grad, reference_criteria, \
    resolve_gradient_mode, \
    risk, smoothing_offsets, turbine_risk


@dataclasses.dataclass
class Problem:
    """What every method of one ``tune`` call shares (log design values ``x`` of ``names``)."""

    study: object
    spec: TuneSpec
    spec_ctrl: object
    names: tuple
    lower: np.ndarray
    upper: np.ndarray
    x0: np.ndarray
    horizons: tuple
    hold_dur: float
    train_study: object
    hold_study: object
    train_rows: pd.DataFrame
    hold_rows: pd.DataFrame

    @property
    def horizon(self) -> float:
        return float(self.horizons[-1])

    @property
    def n_train(self) -> int:
        return len(self.train_rows)

    def values_of(self, x):
        return {n: jnp.exp(x[..., i]) for i, n in enumerate(self.names)}

    def as_dict(self, x):
        return {n: float(np.exp(x[i])) for i, n in enumerate(self.names)}

    def fe(self, turbines: int, horizon_s: float) -> float:
        """Forward-equivalents of one forward run of ``turbines`` turbines over ``horizon_s``."""
        return turbines * float(horizon_s) / (self.n_train * self.horizon)


def controller_entry(study, spec: TuneSpec):
    """The ``[[controllers]]`` entry ``tune.controller`` names (default the first)."""
    if spec.controller is None:
        return study.controllers[0]
    found = next((s for s in study.controllers if s.label == spec.controller), None)
    if found is None:
        raise ValueError(f"tune.controller: no controller labelled {spec.controller!r}; "
                         f"the study has {[s.label for s in study.controllers]}")
    return found


def make_problem(study, spec: TuneSpec) -> Problem:
    """The problem of ``tune(study, spec)``: checks the parameters and horizons, draws the turbines."""
    from ..study import sample_inputs

    spec_ctrl = controller_entry(study, spec)
    base, torque0 = spec_ctrl.build(), study.torque_controller()
    names = tuple(spec.parameters) or tuple(tunable_parameters(base, torque0))
    box = _check_parameters(names, base, torque0)
    horizons = tuple(spec.horizons_s) or (study.duration_s,)
    if float(horizons[-1]) > study.duration_s:
        raise ValueError(f"tune.horizons_s: the last horizon ({horizons[-1]:g} s) exceeds study.duration_s "
                         f"({study.duration_s:g} s)")
    train_study = dataclasses.replace(study, samples=spec.train_samples, seed=study.seed + 1000 * (spec.seed + 1),
                                      design={})
    hold_study = dataclasses.replace(study, samples=spec.holdout_samples, seed=study.seed + 7919 * (spec.seed + 1) + 1,
                                     design={})
    hold_rows = sample_inputs(hold_study)
    hold_rows["wind_seed"] = hold_rows["wind_seed"] + 10_000_000  # held-out winds and noise differ too
    return Problem(study=study, spec=spec, spec_ctrl=spec_ctrl, names=names,
                   lower=np.log([box[n][0] for n in names]), upper=np.log([box[n][1] for n in names]),
                   x0=np.log([float(_get(base, torque0, n)) for n in names]), horizons=horizons,
                   hold_dur=spec.holdout_duration_s or study.duration_s, train_study=train_study,
                   hold_study=hold_study, train_rows=sample_inputs(train_study), hold_rows=hold_rows)


def fault_ends_s(rows: pd.DataFrame) -> np.ndarray:
    """Per turbine, when its last fault of finite length ends (s; 0 without one): actuator faults
    (``fault_onset_s + fault_duration_s``, default 200 s long), sensor bias and effectiveness loss."""
    n = len(rows)
    end = np.zeros(n)
    kinds = rows["fault_kind"].astype(str).to_numpy() if "fault_kind" in rows else np.full(n, "none")
    for onset, dur, active in (("fault_onset_s", "fault_duration_s", kinds != "none"),
                               ("bias_onset_s", "bias_duration_s", None), ("effectiveness_onset_s",
                                                                            "effectiveness_duration_s", None)):
        if onset not in rows:
            continue
        e = rows[onset].to_numpy(float) + (rows[dur].to_numpy(float) if dur in rows else 200.0)
        if active is None:
            active = np.ones(n, bool)
        end = np.where(active & np.isfinite(e), np.maximum(end, e), end)
    return end


class Start:
    """The starting design on the training batch at every horizon (the references of the risk) and its
    risk at the full horizon; ``forward_s`` one timed forward run after compilation."""

    def __init__(self, P: Problem):
        import time

        self.stages = [Batch(P.train_study, P.train_rows, P.spec_ctrl, h) for h in P.horizons]
        x0 = jnp.asarray(P.x0)
        self.refs = [{k: jnp.asarray(v) for k, v in reference_criteria(b.forward(P.values_of(x0))).items()}
                     for b in self.stages]
        t0 = time.perf_counter()
        traced = jax.block_until_ready(self.stages[-1].forward(P.values_of(x0)))
        self.forward_s = time.perf_counter() - t0
        self.fe = sum(P.fe(P.n_train, h) for h in P.horizons) + 1.0  # the references and the timed run
        self.risk = float(risk(traced, self.refs[-1], P.spec, self.stages[-1].controller, P.horizon))


class Population:
    """Any number of designs on the whole training batch at the full horizon, ``population`` per
    simulation call (one compiled program); each design costs one forward-equivalent."""

    def __init__(self, P: Problem, start: Start):
        k = P.spec.population
        self.k, self.P = k, P
        self.batch = Batch(P.train_study, P.train_rows, P.spec_ctrl, P.horizon, copies=k)
        self.ref = {key: jnp.tile(v, k) for key, v in start.refs[-1].items()}  # candidate-major
        b = self.batch
        self._risk = jax.jit(lambda x, dyn, ref: turbine_risk(b.traced(P.values_of(x), dyn=dyn), ref, P.spec,
                                                              b.controller, P.horizon).reshape(k, -1).mean(axis=1))

    def __call__(self, pop) -> np.ndarray:
        pop = np.atleast_2d(np.asarray(pop, float))
        out = []
        for a in range(0, len(pop), self.k):
            part = pop[a:a + self.k]
            padded = np.concatenate([part, np.repeat(part[-1:], self.k - len(part), axis=0)])
            x = jnp.asarray(padded, self.batch.prep.dtype)
            out.append(np.asarray(self._risk(x, self.batch.dyn, self.ref), np.float64)[:len(part)])
        return np.concatenate(out) if out else np.zeros(0)


class TrainingGradient:
    """The gradient method's objective on the first ``n`` training turbines at horizon ``h``, in
    precision ``dtype`` with segments of ``segment_s``: ``(risk, gradient, snr)`` at ``x``, the gradient
    the mean (or with ``tune.turbine_clip`` the robust mean) of the turbines' own gradients of one
    backward pass and ``snr`` its signal-to-noise ratio (``objective.gradient_snr``); each turbine's
    reference the start on it. One batch and compiled program per ``(h, n)``."""

    def __init__(self, P: Problem, dtype: str, segment_s: Optional[float]):
        if dtype == "float64" and not jax.config.jax_enable_x64:
            raise ValueError("tune.gradient_dtype = 'float64' needs 64-bit JAX: jax.config.update("
                             "'jax_enable_x64', True) before tuning (the command line does it)")
        self.P, self.dtype, self.segment_s = P, dtype, segment_s
        self.mode = resolve_gradient_mode(P.spec.gradient_mode, len(P.names))
        self._cache = {}
        self.fe_references = 0.0  # forward-equivalents of the references of every batch used

    def _get(self, h: float, n: int):
        key = (float(h), int(n))
        if key not in self._cache:
            P = self.P
            b = Batch(P.train_study, P.train_rows.iloc[:n].reset_index(drop=True), P.spec_ctrl, h, dtype=self.dtype)
            ref = {k: jnp.asarray(v) for k, v in reference_criteria(b.forward(P.values_of(jnp.asarray(P.x0)))).items()}
            u = jnp.asarray(smoothing_offsets(n, len(P.names), P.spec.smoothing), b.prep.dtype)
            spec, names, seg = P.spec, P.names, self.segment_s

            def f(x, dyn, ref):
                per = lambda V, dyn, ref: b.turbine_risks(V, names, ref, spec, segment_s=seg, dyn=dyn)  # noqa: E731
                r, G = per_turbine_value_and_grad(per, x[None, :] + u, dyn, ref, mode=self.mode)
                G = clip_turbine_gradients(G, spec.turbine_clip) if spec.turbine_clip else G
                return jnp.mean(r), jnp.mean(G, axis=0), G

            fwd = jax.jit(lambda x, dyn, ref: risk(b.traced(P.values_of(x), dyn=dyn), ref, spec, b.controller, h))
            self._cache[key] = (b, ref, jax.jit(f), fwd)
            self.fe_references += P.fe(n, h)
        return self._cache[key]

    def __call__(self, x, h: float, n: int):
        b, ref, f, _ = self._get(h, n)
        r, g, G = jax.block_until_ready(f(jnp.asarray(x, b.prep.dtype), b.dyn, ref))
        return float(r), np.asarray(g, np.float64), gradient_snr(G)

    def timers(self, x, h: float, n: int):
        """``(forward, gradient)``: zero-argument calls at ``x`` that block until done (``backward_cost``)."""
        b, ref, f, fwd = self._get(h, n)
        xx = jnp.asarray(x, b.prep.dtype)
        return (lambda: jax.block_until_ready(fwd(xx, b.dyn, ref)),
                lambda: jax.block_until_ready(f(xx, b.dyn, ref)))
