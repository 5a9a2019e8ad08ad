"""Tuning of any controller's design values through the simulator, against equal-budget baselines.

Every tunable component declares its design values and their ranges in a class attribute
``tunable = {"field": (low, high), ...}`` (positive values, searched in log space): the pitch
controllers (``AdaptivePID``: lam, sigma0, sigma1, lD0; ``IBC``: kp, ki; ``MFOPID``: kp, ki, kd)
and the torque controller (``TorqueController``: filter_hz, named ``torque.filter_hz`` here). A
user's controller takes part by declaring the same attribute.

The objective (README, "Tuning"), per turbine ``j`` of a training batch, with each turbine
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
drift_horizon_s/T``, the drift margin of README "Failure modes" as a constraint). Horizons may grow
during the run (``horizons_s``, a curriculum), gradients are clipped by their global norm and
non-finite components zeroed (``optax.zero_nans``) before Adam; log values are projected on the
declared box after each step.

Baselines see the same training batch and the same budget, counted in turbine-seconds simulated
(a gradient step over ``n`` turbines and ``h`` seconds costs ``n*h``, as a forward run does; the
backward pass is not counted, and each method's wall time is reported): random search (uniform in
the log box), CMA-ES (the ``cma`` package, optional extra ``tune``) and the Moth-Flame
Optimization of the paper (:func:`jaxwind.mfo.mfo`), each evaluating a whole population as one
batch of the engine. Every method starts from, and can return, the starting design. All are then
evaluated on held-out samples (other winds, faults and noise) with paired bootstrap intervals of the
per-turbine differences in ``R``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from . import _io
from .analysis import bootstrap_mean

METHODS = ("gradient", "random", "cma", "mfo")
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
@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """The ``[tune]`` table of a study file (see the module docstring for the objective)."""

    controller: Optional[str] = None  # label of the [[controllers]] entry; default: the first
    parameters: tuple = ()  # default: every tunable value of that controller
    methods: tuple = METHODS
    iterations: int = 24  # gradient steps
    learning_rate: float = 0.1  # Adam, in natural-log units of the values
    clip_norm: float = 1.0  # global-norm clip of the gradient (log units)
    horizons_s: tuple = ()  # curriculum: the gradient's horizons, growing; default: (duration_s,)
    train_samples: int = 32
    holdout_samples: int = 128
    holdout_duration_s: Optional[float] = None  # default: the study's duration
    population: int = 8  # candidates per batch of the population methods
    w_c1: float = 1.0
    w_c2: float = 1.0
    w_c3: float = 1.0
    w_barrier: float = 1.0
    cap: float = 5.0  # saturation of each term (in units of the starting design's criteria)
    overspeed_margin: float = 0.10  # over-speed (fraction of rated) where the barrier starts
    underspeed_ratio: float = 0.25  # rotor speed (fraction of rated) below which the barrier starts
    barrier_scale: float = 0.05  # fraction of rated speed per unit of the barrier's argument
    drift_horizon_s: float = 86400.0  # the run length the drift margin must cover (AdaptivePID)
    flagged: str = "penalty"  # a flagged turbine's r_j: "penalty" (r_max) or "criteria" (its partial window)
    bootstrap: int = 2000
    seed: int = 0

    def __post_init__(self):
        if self.controller is not None and not isinstance(self.controller, str):
            raise ValueError(f"tune.controller must be a controller label, got {self.controller!r}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ValueError(f"tune.methods must be a non-empty subset of {list(METHODS)}, got {list(self.methods)}")
        for name in ("iterations", "train_samples", "holdout_samples", "population", "bootstrap"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"tune.{name} must be an integer >= 1, got {v!r}")
        if self.population < 2:
            raise ValueError(f"tune.population must be an integer >= 2, got {self.population!r}")
        for name in ("learning_rate", "clip_norm", "cap", "barrier_scale", "drift_horizon_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"tune.{name} must be a finite number > 0, got {v!r}")
        for name in ("w_c1", "w_c2", "w_c3", "w_barrier", "overspeed_margin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"tune.{name} must be a finite number >= 0, got {v!r}")
        if self.flagged not in ("penalty", "criteria"):
            raise ValueError(f"tune.flagged must be 'penalty' or 'criteria', got {self.flagged!r}")
        if not (0 <= self.underspeed_ratio < 1):
            raise ValueError(f"tune.underspeed_ratio must be in [0, 1), got {self.underspeed_ratio!r}")
        h = list(self.horizons_s)
        if any(not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0 for v in h) or h != sorted(h):
            raise ValueError(f"tune.horizons_s must be increasing positive numbers (s), got {h}")
        if self.holdout_duration_s is not None and not (math.isfinite(self.holdout_duration_s)
                                                        and self.holdout_duration_s > 0):
            raise ValueError(f"tune.holdout_duration_s must be a positive number (s), got {self.holdout_duration_s!r}")

    @property
    def r_max(self) -> float:
        return self.cap * (self.w_c1 + self.w_c2 + self.w_c3 + self.w_barrier)


def parse_tune(doc: dict, source="study") -> TuneSpec:
    """The ``[tune]`` table of a parsed study document (the study schema parses it; see
    ``jaxwind.study.schema``)."""
    from .study.schema import parse_tune_table

    spec = parse_tune_table(doc, source)
    if spec is None:
        raise ValueError(f"{source}: no [tune] table (see README, 'Tuning')")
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
class Batch:
    """Prepared runs of ``rows`` (``copies`` times, candidate-major) for one horizon; ``criteria``
    evaluates one design (scalars) or ``copies`` designs (arrays of shape ``(copies,)``)."""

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

    def traced(self, values: Dict[str, object]):
        from .simulation import traced_criteria

        if self.copies > 1:
            values = {k: jnp.repeat(jnp.asarray(v), self.n) for k, v in values.items()}
        ctrl, torque = with_values(self.controller, self.prep.torque, values)
        return traced_criteria(ctrl, self.prep._replace(torque=torque))

    @property
    def cost(self) -> float:
        """Turbine-seconds of one evaluation."""
        return self.n * self.copies * self.horizon_s


# --------------------------------------------------------------------------------------------
# The optimisers (each on a function of the log values)
# --------------------------------------------------------------------------------------------
def minimize_gradient(value_and_grad: Callable, x0, lower, upper, iterations: int, learning_rate: float,
                      clip_norm: float, stage=None):
    """Adam on ``x`` (log values) with global-norm clipping, non-finite components zeroed and a
    projection on ``[lower, upper]``; ``value_and_grad(x, stage)`` for the stage of each step
    (``stage(it)``, default 0). Returns the history of ``(x, value, grad_norm, stage)``."""
    import optax

    opt = optax.chain(optax.zero_nans(), optax.clip_by_global_norm(clip_norm), optax.adam(learning_rate))
    x = jnp.asarray(x0)
    state = opt.init(x)
    lo, hi = jnp.asarray(lower), jnp.asarray(upper)
    history = []
    for it in range(iterations):
        s = 0 if stage is None else stage(it)
        value, grad = value_and_grad(x, s)
        g = np.asarray(grad)
        history.append({"x": np.asarray(x), "value": float(value),
                        "grad_norm": float(np.linalg.norm(np.nan_to_num(g.astype(np.float64)))),
                        "finite_grad": bool(np.all(np.isfinite(g))), "stage": s})
        updates, state = opt.update(grad, state, x)
        x = jnp.clip(optax.apply_updates(x, updates), lo, hi)
    return history, np.asarray(x)


def minimize_random(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int):
    """Random search, uniform in the box, ``population`` candidates per call of ``values`` (the
    start ``x0`` first). Returns ``[(x, value)]`` in evaluation order."""
    rng = np.random.default_rng(seed)
    cands = [np.asarray(x0, float)] + [rng.uniform(lower, upper) for _ in range(evaluations - 1)]
    out = []
    for i in range(0, len(cands), population):
        pop = np.array(cands[i:i + population])
        out += list(zip(pop, values(pop)))
    return out


def minimize_cma(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int):
    """CMA-ES (``cma``), the start as its mean, a step of a quarter of the box."""
    try:
        import cma
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("tune.methods 'cma' needs the cma package: pip install 'jaxwind[tune]'") from exc
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    sigma = 0.25 * float(np.max(upper - lower))
    es = cma.CMAEvolutionStrategy(np.asarray(x0, float), sigma,
                                  {"popsize": population, "bounds": [list(lower), list(upper)],
                                   "seed": seed + 1, "verbose": -9, "CMA_stds": list((upper - lower) / np.max(upper - lower))})
    out = [(np.asarray(x0, float), float(values(np.asarray(x0, float)[None])[0]))]
    while len(out) + population <= evaluations:
        pop = np.array(es.ask())
        f = values(pop)
        es.tell(list(pop), [float(v) if np.isfinite(v) else 1e30 for v in f])
        out += list(zip(pop, f))
    return out


def minimize_mfo(values: Callable, x0, lower, upper, evaluations: int, population: int, seed: int):
    """The Moth-Flame Optimization of the paper (:func:`jaxwind.mfo.mfo`), the start evaluated first."""
    from .mfo import mfo

    out = [(np.asarray(x0, float), float(values(np.asarray(x0, float)[None])[0]))]

    def objective(pop):
        f = values(pop)
        out.extend(zip(np.asarray(pop), f))
        return f

    n_iter = max((evaluations - 1) // population, 1)
    mfo(objective, lower, upper, n_moths=population, n_iter=n_iter, seed=seed)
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
    results = {}
    # ---- gradient ----------------------------------------------------------------------------
    stages = [Batch(train_study, train_rows, spec_ctrl, h) for h in horizons]
    forward = [jax.jit(b.traced) for b in stages]
    refs, used = [], 0.0
    for b, fwd in zip(stages, forward):
        start_traced = fwd(values_of(jnp.asarray(x0)))
        refs.append({k: jnp.asarray(v) for k, v in reference_criteria(start_traced).items()})
        used += b.cost
    ref_cost = used
    start_risk = float(risk(start_traced, refs[-1], spec, stages[-1].controller, horizon))
    if "gradient" in spec.methods:
        t0 = time.perf_counter()
        fns = [jax.jit(jax.value_and_grad(
            lambda x, b=b, ref=ref: risk(b.traced(values_of(x)), ref, spec, b.controller, b.horizon_s)))
            for b, ref in zip(stages, refs)]
        per_stage = -(-spec.iterations // len(stages))

        def vg(x, s):
            return fns[s](x)

        hist, x_last = minimize_gradient(vg, x0, lower, upper, spec.iterations, spec.learning_rate, spec.clip_norm,
                                         stage=lambda it: min(it // per_stage, len(stages) - 1))
        # the last iterate's value at the full horizon (a forward run, counted)
        final_value = float(risk(forward[-1](values_of(jnp.asarray(x_last))), refs[-1], spec,
                                 stages[-1].controller, horizon))
        hist.append({"x": x_last, "value": final_value, "grad_norm": np.nan, "finite_grad": True,
                     "stage": len(stages) - 1})
        used = ref_cost
        history.append({"method": "gradient", "simulations": used / (spec.train_samples * horizon),
                        "risk": start_risk, "full_horizon": True, "grad_norm": np.nan, "finite_grad": True,
                        **{n: float(np.exp(x0[i])) for i, n in enumerate(names)}})  # the start, evaluated
        say(f"  gradient  sims {used / (spec.train_samples * horizon):7.1f}  risk {start_risk:.4f}  (the start, "
            f"{horizon:g} s; the steps below are at horizons {list(horizons)} s)")
        for h in hist:
            used += stages[h["stage"]].cost
            history.append({"method": "gradient", "simulations": used / (spec.train_samples * horizon),
                            "risk": h["value"], "full_horizon": h["stage"] == len(stages) - 1,
                            "grad_norm": h["grad_norm"], "finite_grad": h["finite_grad"],
                            **{n: float(np.exp(h["x"][i])) for i, n in enumerate(names)}})
            say(f"  gradient  sims {used / (spec.train_samples * horizon):7.1f}  risk {h['value']:.4f}  "
                + "  ".join(f"{n}={float(np.exp(h['x'][i])):.4g}" for i, n in enumerate(names)))
        results["gradient"] = {"wall_s": time.perf_counter() - t0}
        budget = used
    else:
        budget = ref_cost + spec.iterations * stages[-1].cost
    # ---- population methods, each the same budget of full-horizon simulations -----------------
    evaluations = max(int(round(budget / stages[-1].cost)), 2)
    pop_batch = Batch(train_study, train_rows, spec_ctrl, horizon, copies=spec.population)
    ref_full = {k: jnp.tile(v, spec.population) for k, v in refs[-1].items()}  # candidate-major
    pop_risk = jax.jit(lambda x: turbine_risk(pop_batch.traced(values_of(x)), ref_full, spec,
                                              pop_batch.controller, horizon)
                       .reshape(spec.population, -1).mean(axis=1))

    def pop_values(pop):
        pop = np.asarray(pop, float)
        k = len(pop)
        padded = np.concatenate([pop, np.repeat(pop[-1:], spec.population - k, axis=0)]) if k < spec.population else pop
        return np.asarray(pop_risk(jnp.asarray(padded)))[:k]

    runners = {"random": minimize_random, "cma": minimize_cma, "mfo": minimize_mfo}
    for m in spec.methods:
        if m == "gradient":
            continue
        t0 = time.perf_counter()
        evals = runners[m](pop_values, x0, lower, upper, evaluations, spec.population, spec.seed)
        for i, (x, v) in enumerate(evals):
            history.append({"method": m, "simulations": float(i + 1),
                            "risk": float(v), "full_horizon": True,
                            **{n: float(np.exp(x[j])) for j, n in enumerate(names)}})
        results[m] = {"wall_s": time.perf_counter() - t0}
        best = min(evals, key=lambda t: t[1] if np.isfinite(t[1]) else np.inf)
        say(f"  {m:8s}  {len(evals)} candidates, best training risk {best[1]:.4f}")
    hist_df = pd.DataFrame(history)

    # ---- best design of each method (full-horizon training risk), also part-way --------------
    def best_of(method, upto=np.inf):
        h = hist_df[(hist_df.method == method) & hist_df.full_horizon & (hist_df.simulations <= upto + 1e-9)]
        if h.empty:
            return x0
        row = h.loc[h.risk.idxmin()]
        return np.log([row[n] for n in names])

    total = float(hist_df.simulations.max())
    designs = {"start": x0}
    for m in spec.methods:
        for f in CHECKPOINTS:
            designs[f"{m}@{f}"] = best_of(m, total * f / 100)
    # ---- held-out evaluation: every design in one population batch per group ------------------
    labels = list(designs)
    hold_risk, hold_traced = _evaluate(hold_study, hold_rows, spec_ctrl, hold_dur, holdout_spec or spec,
                                       np.array([designs[k] for k in labels]), values_of)
    evaluation, diffs = [], []
    for i, lab in enumerate(labels):
        tr = hold_traced[i]
        flagged = tr["flag_code"] > 0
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
    diffs = pd.DataFrame(diffs)
    result = {"parameters": list(names), "start": {n: float(np.exp(x0[i])) for i, n in enumerate(names)},
              "tuned": {m: {n: float(np.exp(designs[f'{m}@100'][i])) for i, n in enumerate(names)}
                        for m in spec.methods},
              "history": hist_df, "evaluation": evaluation, "differences": diffs,
              "budget_simulations": total, "train_samples": spec.train_samples,
              "holdout_samples": spec.holdout_samples, "horizons_s": list(horizons), "holdout_duration_s": hold_dur,
              "wall_s": {m: results[m]["wall_s"] for m in results}, "controller": spec_ctrl.label}
    if out is not None:
        write_tuning(result, Path(out))
    return result


def _evaluate(study, rows, spec_ctrl, duration_s, spec, xs, values_of):
    """Per-turbine held-out risk and criteria of each design ``xs[i]`` (log values), the first the
    reference; all designs run as one batch."""
    k = len(xs)
    b = Batch(study, rows, spec_ctrl, duration_s, copies=k)
    traced = jax.jit(b.traced)(values_of(jnp.asarray(xs)))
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
    keep = ("controller", "parameters", "start", "tuned", "budget_simulations", "train_samples", "holdout_samples",
            "horizons_s", "holdout_duration_s", "wall_s")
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
        a.set_xlabel("simulations used (batch runs of the full horizon)")
    ax[0].set_ylabel("training risk R, best so far (-)")
    ax[1].set_ylabel("held-out risk R of the best so far (-)")
    ax[0].set_title("training batch")
    ax[1].set_title("held-out batch")
    ax[0].legend(fontsize=8)
    fig.tight_layout()
    _io.save_figure(fig, out / "tune_convergence.png", dpi=110)
    plt.close(fig)
