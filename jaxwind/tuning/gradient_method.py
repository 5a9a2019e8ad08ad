"""The gradient method of ``tune``, in four steps that each spend part of its budget:

1. **multi-start** (``tune.starts``): the start and ``starts - 1`` quasi-random designs of the box
   (``optimizers.quasi_random_starts``) on the whole training batch as one population batch, each
   counted as one forward-equivalent; the best is where the gradient starts (``starts = 1``: the start);
2. **gradient check** (``tune.gradient_check``): on ``gradcheck_turbines`` training turbines at the full
   horizon, the cosine of each precision and segment length's gradient against central differences
   (``gradient.check_gradient``); the first that reaches ``gradcheck_cosine`` is used;
3. **descent** (``tune.iterations`` gradient evaluations, :class:`optimizers.GradientSteps`): the
   training batch starts at ``batch_min`` turbines and doubles, up to ``train_samples``, whenever the
   gradient's signal-to-noise ratio is below ``snr_min`` (``gradient.next_batch_size``); the incumbent is
   then evaluated again on the larger batch (values of two batches do not compare);
4. **accounting**: ``c_b`` from ``gradient.backward_cost`` (five interleaved timed calls after
   compilation) at the final batch, each evaluation of ``m`` turbines over ``h`` costing
   ``(1 + c_b) m h / (N H)`` forward-equivalents (``N`` = ``train_samples``, ``H`` the full horizon).
"""

from __future__ import annotations

import time

import numpy as np

from .gradient import CHECK_SEGMENTS_S, backward_cost, check_gradient, next_batch_size
from .objective import resolve_gradient_mode
from .optimizers import GradientSteps, quasi_random_starts
from .problem import Population, Problem, Start, TrainingGradient


def multistart(P: Problem, start: Start, pop: Population):
    """``(x, rows)``: the best of the start and ``tune.starts - 1`` quasi-random designs (one batch)."""
    X = quasi_random_starts(P.x0, P.lower, P.upper, P.spec.starts, seed=P.spec.seed)
    f = np.r_[start.risk, pop(X[1:])] if len(X) > 1 else np.array([start.risk])
    rows = [{"phase": "multistart", "x": X[i], "risk": float(f[i]), "turbines": P.n_train, "horizon_s": P.horizon,
             "runs": 0.0 if i == 0 else 1.0, "gradient": False} for i in range(len(X))]
    best = int(np.argmin(np.where(np.isfinite(f), f, np.inf)))
    return X[best], rows


def choose_gradient(P: Problem, x):
    """``(choice, table, rows)``: the gradient check at ``x`` (or, with ``tune.gradient_check = false``,
    the configured precision and segments unchecked)."""
    spec, dtype = P.spec, P.spec.gradient_dtype or P.study.dtype
    if not spec.gradient_check:
        return {"gradient_dtype": dtype, "segment_s": spec.segment_s, "cosine": np.nan, "passed": None,
                "gradient_mode": resolve_gradient_mode(spec.gradient_mode, len(P.names))}, [], []
    dtypes = [spec.gradient_dtype] if spec.gradient_dtype else list(dict.fromkeys([P.study.dtype, "float64"]))
    segments = [spec.segment_s] if spec.segment_s is not None else list(CHECK_SEGMENTS_S)
    rows = P.train_rows.iloc[:min(spec.gradcheck_turbines, P.n_train)].reset_index(drop=True)
    choice, table = check_gradient(P.train_study, rows, P.spec_ctrl, P.horizon, spec, P.names, x, P.x0, dtypes,
                                   segments, spec.gradcheck_cosine)
    n = len(rows)
    cost = [{"phase": "gradient check", "x": x, "risk": np.nan, "turbines": n, "horizon_s": P.horizon,
             "runs": float(choice["fd_runs"]) / n, "gradient": False,
             "gradcheck": f"central differences ({choice['fd_dtype']}, step {choice['fd_step']:g})"}]
    cost += [{"phase": "gradient check", "x": x, "risk": np.nan, "turbines": n, "horizon_s": P.horizon, "runs": 1.0,
              "gradient": True, "gradcheck": f"{r['gradient_dtype']} segments {r['segment_s']}",
              "gradcheck_cosine": r["cosine"]} for r in table]
    return choice, table, cost


def descend(P: Problem, obj: TrainingGradient, x):
    """``tune.iterations`` evaluations of the step rule from ``x``, the batch growing by the SNR rule;
    one record per evaluation (``x``, ``risk``, ``turbines``, ``horizon_s``, ``snr``, ``accepted``, ...)."""
    spec = P.spec
    opt = GradientSteps(x, P.lower, P.upper, rule=spec.step_rule, learning_rate=spec.learning_rate,
                        clip_norm=spec.clip_norm, radius=spec.trust_radius, direction=spec.trust_direction)
    per_stage = -(-spec.iterations // len(P.horizons))
    n, stage, out = min(spec.batch_min, P.n_train), 0, []
    for it in range(spec.iterations):
        s = min(it // per_stage, len(P.horizons) - 1)
        if s != stage:
            stage = s
            opt.new_stage()
        xi = opt.ask()[0]
        t0 = time.perf_counter()
        f, g, snr = obj(xi, P.horizons[s], n)
        accepted, finite, gnorm, _ = opt.tell(xi[None], [f], g[None])
        out.append({"phase": "step", "x": xi, "risk": f, "turbines": n, "horizon_s": P.horizons[s], "runs": 1.0,
                    "gradient": True, "snr": snr, "accepted": bool(accepted[0]), "finite_grad": bool(finite[0]),
                    "grad_norm": float(gnorm[0]), "stage": s, "eval_s": time.perf_counter() - t0})
        grown = next_batch_size(n, snr, spec.snr_min, P.n_train)
        if grown != n:  # the incumbent again, on the larger batch
            n = grown
            opt.new_stage()
            opt.revisit()
    return out


def run_gradient(P: Problem, start: Start, pop: Population, say):
    """The gradient method: ``(rows, info)``, its history rows (``forward_equivalents`` counted from
    the first row's ``start.fe``) and what it chose and measured."""
    t0 = time.perf_counter()
    x, rows = multistart(P, start, pop) if P.spec.starts > 1 else (P.x0, [])
    for r in rows:
        r["wall_s"] = time.perf_counter() - t0
    choice, table, check_rows = choose_gradient(P, x)
    t_check = time.perf_counter() - t0
    for r in check_rows:
        r["wall_s"] = t_check
    say(f"  gradient  start {P.as_dict(x)} (best of {max(P.spec.starts, 1)}); gradient check: "
        + ", ".join(f"{r['gradient_dtype']}/{r['segment_s']} cos {r['cosine']:.3f}" for r in table)
        + f" -> {choice['gradient_dtype']}, segments {choice['segment_s']}, {choice['gradient_mode']} mode")
    obj = TrainingGradient(P, choice["gradient_dtype"], choice["segment_s"])
    steps = descend(P, obj, x)
    for r in steps:
        r["gradient_mode"] = obj.mode
    for r, t in zip(steps, np.cumsum([q["eval_s"] for q in steps])):
        r["wall_s"] = t_check + t
    last = steps[-1]
    timing = backward_cost(*obj.timers(last["x"], P.horizon, last["turbines"]), calls=P.spec.cost_calls)
    c_b = timing["c_b"]
    fe, hist = start.fe, [{"phase": "start", "x": P.x0, "risk": start.risk, "turbines": P.n_train,
                           "horizon_s": P.horizon, "runs": 0.0, "gradient": False, "wall_s": 0.0}]
    fe += obj.fe_references
    for r in rows[1:] + check_rows + steps:
        fe += r["runs"] * P.fe(r["turbines"], r["horizon_s"]) * ((1.0 + c_b) if r["gradient"] else 1.0)
        hist.append({**r, "forward_equivalents": fe})
    hist[0]["forward_equivalents"] = start.fe
    final = (P.horizon, last["turbines"])
    for r in hist:  # the rows whose risks compare with the final incumbent's (``ranked``)
        r["comparable"] = (r["horizon_s"], r["turbines"]) == final and np.isfinite(r["risk"])
    for r in (q for q in hist if q["phase"] == "step"):
        say(f"  gradient  fe {r['forward_equivalents']:7.1f}  risk {r['risk']:.4f}  n {r['turbines']:3d}  "
            f"snr {r['snr']:.2f}  " + "  ".join(f"{k}={v:.4g}" for k, v in P.as_dict(r["x"]).items()))
    info = {"gradient_check": {**choice, "candidates": table}, "backward_cost": timing, "c_b": c_b,
            "gradient_mode": obj.mode,
            "start": P.as_dict(x), "final_train_turbines": int(last["turbines"]), "wall_s": time.perf_counter() - t0}
    return hist, info
