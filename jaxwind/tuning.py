"""Gradient-based tuning of the adaptive PID's design values through the simulator.

The risk objective over a training batch of winds and faults is

    R = mean(C1)/C1_ref + w2*mean(C2)/C2_ref + w3*(1/beta)*log(mean(exp(beta*C3/C3_ref)))

(the last term a smooth surrogate of the upper tail of C3: the mean for beta -> 0, the maximum for
beta -> inf), with the references the values of the package defaults on the same batch. The design
values (``lam, sigma0, sigma1`` and optionally ``lD0``) are optimised in log space, so they stay
positive, by ``optax.adam`` on gradients from ``jax.grad`` through the whole simulation, with
``jax.checkpoint`` on each block of the scan so memory stays bounded.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

TUNABLE = ("lam", "sigma0", "sigma1", "lD0")


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """The ``[tune]`` section of a study file."""

    parameters: tuple = ("lam", "sigma0", "sigma1")
    iterations: int = 20
    learning_rate: float = 0.1
    train_samples: int = 64
    holdout_samples: int = 256
    duration_s: Optional[float] = None  # default: the study's
    w_c2: float = 1.0
    w_c3: float = 1.0
    tail_beta: float = 4.0
    random_search_decades: float = 1.0  # random search: log-uniform within +-this around the defaults
    seed: int = 0

    def __post_init__(self):
        bad = [p for p in self.parameters if p not in TUNABLE]
        if bad or not self.parameters:
            raise ValueError(f"tune.parameters must be a non-empty subset of {TUNABLE}, got {list(self.parameters)}")
        for name in ("iterations", "train_samples", "holdout_samples"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"tune.{name} must be an integer >= 1, got {getattr(self, name)!r}")
        for name in ("learning_rate", "tail_beta", "random_search_decades"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"tune.{name} must be a finite number > 0, got {v!r}")
        for name in ("w_c2", "w_c3"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"tune.{name} must be a finite number >= 0, got {v!r}")


def parse_tune(doc: dict, source="study") -> TuneSpec:
    section = doc.get("tune", {})
    fields = {f.name for f in dataclasses.fields(TuneSpec)}
    bad = set(section) - fields
    if bad:
        raise ValueError(f"{source}: unknown key(s) tune.{sorted(bad)}; allowed: {sorted(fields)}")
    kw = dict(section)
    if "parameters" in kw:
        kw["parameters"] = tuple(kw["parameters"])
    return TuneSpec(**kw)


def risk(metrics: Dict, ref: Dict, spec: TuneSpec):
    """The risk objective of the module docstring (JAX arrays in, a scalar out)."""
    c1 = jnp.mean(metrics["C1"]) / ref["C1"]
    c2 = jnp.mean(metrics["C2"]) / ref["C2"]
    z = spec.tail_beta * metrics["C3"] / ref["C3"]
    tail = (jax.nn.logsumexp(z) - jnp.log(z.shape[0])) / spec.tail_beta
    return c1 + spec.w_c2 * c2 + spec.w_c3 * tail


class Problem:
    """A prepared batch (winds, faults, noise) and the controller whose values are tuned."""

    def __init__(self, study, rows: pd.DataFrame, controller, duration_s=None, checkpoint=True):
        from . import montecarlo as mc
        from .simulation import SimConfig, prepare

        spec = next((s for s in study.controllers if s.kind == "adaptive-pid"), None)
        if spec is None:
            raise ValueError("tune: the study needs an adaptive-pid entry in [[controllers]]")
        _, torque, wind, faults = mc._chunk_inputs(study, rows, spec)
        self.config = SimConfig(duration_s=duration_s or study.duration_s, eval_start_s=study.eval_start_s,
                                dtype="float32" if study.dtype == "float32" else "float64",
                                noise=study.noise, checkpoint=checkpoint)
        self.controller = controller
        self.prep = prepare(controller, wind, torque=torque, faults=faults, config=self.config, key=study.seed,
                            turbine_ids=rows["wind_seed"].to_numpy())

    def criteria(self, values: Dict[str, object]):
        from .simulation import traced_criteria

        return traced_criteria(dataclasses.replace(self.controller, **values), self.prep)


def _values(names, log_x):
    return {n: jnp.exp(log_x[i]) for i, n in enumerate(names)}


def tune(study, spec: TuneSpec, out=None, progress: bool = True) -> Dict:
    """Tune, then evaluate on held-out samples against the defaults, a random search of the same
    number of simulations, the MFO-tuned PID and the IBC. Writes tables and figures to ``out``."""
    import optax

    from . import montecarlo as mc
    from .controllers import IBC, MFOPID, AdaptivePID

    spec_ctrl = next((s for s in study.controllers if s.kind == "adaptive-pid"), None)
    if spec_ctrl is None:
        raise ValueError("tune: the study needs an adaptive-pid entry in [[controllers]]")
    base = AdaptivePID(**spec_ctrl.values)
    names = spec.parameters
    train_study = dataclasses.replace(study, samples=spec.train_samples, seed=study.seed + 1000 * (spec.seed + 1),
                                      design={})
    hold_study = dataclasses.replace(study, samples=spec.holdout_samples, seed=study.seed + 7919 * (spec.seed + 1) + 1,
                                     design={})
    train_rows = mc.sample_inputs(train_study)
    hold_rows = mc.sample_inputs(hold_study)
    hold_rows["wind_seed"] = hold_rows["wind_seed"] + 10_000_000  # held-out winds and noise differ too

    problem = Problem(train_study, train_rows, base, spec.duration_s)
    x0 = jnp.log(jnp.array([float(getattr(base, n)) for n in names]))
    forward = jax.jit(lambda x: problem.criteria(_values(names, x)))
    ref_m = forward(x0)
    ref = {k: jnp.mean(ref_m[k]) for k in ("C1", "C2", "C3")}
    loss = jax.jit(jax.value_and_grad(lambda x: risk(problem.criteria(_values(names, x)), ref, spec)))

    opt = optax.adam(spec.learning_rate)
    state = opt.init(x0)
    x = x0
    history = []
    t0 = time.perf_counter()
    best = (np.inf, x0)
    for it in range(spec.iterations):
        value, grad = loss(x)
        value = float(value)
        g = np.asarray(grad)
        if not np.all(np.isfinite(g)):
            raise FloatingPointError(f"tune: non-finite gradient at iteration {it}: {g}")
        history.append({"iteration": it, "risk": value, "grad_norm": float(np.linalg.norm(g)),
                        "time_s": time.perf_counter() - t0, **{n: float(np.exp(x[i])) for i, n in enumerate(names)}})
        if value < best[0]:
            best = (value, x)
        if progress:
            print(f"  tune {it:3d}: risk {value:.4f}  " + "  ".join(f"{n}={float(np.exp(x[i])):.4g}" for i, n in enumerate(names)))
        updates, state = opt.update(grad, state, x)
        x = optax.apply_updates(x, updates)
    final_value = float(loss(x)[0])
    history.append({"iteration": spec.iterations, "risk": final_value, "grad_norm": np.nan,
                    "time_s": time.perf_counter() - t0, **{n: float(np.exp(x[i])) for i, n in enumerate(names)}})
    if final_value < best[0]:
        best = (final_value, x)
    tuned = {n: float(np.exp(best[1][i])) for i, n in enumerate(names)}

    # random search with the same number of batch simulations (one per gradient step)
    rng = np.random.default_rng(spec.seed)
    risk_fwd = jax.jit(lambda x: risk(problem.criteria(_values(names, x)), ref, spec))
    rs = []
    for _ in range(spec.iterations + 1):
        cand = np.asarray(x0) + rng.uniform(-1, 1, len(names)) * spec.random_search_decades * np.log(10)
        rs.append((float(risk_fwd(jnp.asarray(cand))), cand))
    rs_best = min(rs, key=lambda t: t[0] if np.isfinite(t[0]) else np.inf)
    random_best = {n: float(np.exp(rs_best[1][i])) for i, n in enumerate(names)}

    # held-out evaluation (plain simulate; every candidate sees the same held-out batch)
    import jaxwind as jw

    _, torque_h, wind_h, faults_h = mc._chunk_inputs(hold_study, hold_rows, spec_ctrl)
    cfg_h = problem.config.__class__(duration_s=problem.config.duration_s, eval_start_s=study.eval_start_s,
                                     dtype=problem.config.dtype, noise=study.noise)
    candidates = {
        "defaults": base,
        "gradient-tuned": dataclasses.replace(base, **tuned),
        "random-search": dataclasses.replace(base, **random_best),
        "mfo-pid": MFOPID(),
        "ibc": IBC(),
    }
    rows = []
    ref_h = None
    for label, ctrl in candidates.items():
        r = jw.simulate(ctrl, wind_h, torque=torque_h, faults=faults_h, config=cfg_h, key=study.seed,
                        turbine_ids=hold_rows["wind_seed"].to_numpy())
        m = {k: jnp.asarray(r.metrics[k]) for k in ("C1", "C2", "C3")}
        if ref_h is None:
            ref_h = {k: jnp.mean(m[k]) for k in m}
        rows.append({"controller": label, "risk": float(risk(m, ref_h, spec)),
                     **{f"mean_{k}": float(np.mean(r.metrics[k])) for k in ("C1", "C2", "C3")},
                     "p95_C3": float(np.percentile(r.metrics["C3"], 95)),
                     "flagged": int(np.sum(r.metrics["flagged"])),
                     **({n: float(getattr(ctrl, n)) for n in names} if isinstance(ctrl, AdaptivePID) else {})})
    evaluation = pd.DataFrame(rows)
    result = {"tuned": tuned, "random_search": random_best, "defaults": {n: float(getattr(base, n)) for n in names},
              "history": pd.DataFrame(history), "evaluation": evaluation,
              "simulations_each": spec.iterations + 1, "train_samples": spec.train_samples,
              "holdout_samples": spec.holdout_samples}
    if out is not None:
        _write(result, Path(out))
    return result


def _write(result, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    result["history"].to_csv(out / "tune_history.csv", index=False)
    result["evaluation"].to_csv(out / "tune_evaluation.csv", index=False)
    (out / "tuned.json").write_text(json.dumps({k: result[k] for k in ("tuned", "random_search", "defaults",
                                                                       "simulations_each", "train_samples",
                                                                       "holdout_samples")}, indent=2))
    h = result["history"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(h.iteration, h.risk, "o-")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("training risk (defaults = 1 + w2 + w3)")
    for n in result["tuned"]:
        ax[1].semilogy(h.iteration, h[n], "o-", label=n)
    ax[1].set_xlabel("iteration")
    ax[1].legend()
    ax[1].set_title("design values")
    fig.tight_layout()
    fig.savefig(out / "tune_convergence.png", dpi=110)
    plt.close(fig)
