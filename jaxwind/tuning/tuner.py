"""The tuner: spends one budget of forward-equivalents on every method of ``tune.methods`` (the
gradient's budget, ``gradient_method.run_gradient``, is every other method's), evaluates each method's
best design on held-out turbines, screens it (``screen.screen_designs``) and writes the tables."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, Optional

import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..analysis import bootstrap_mean
from ..study.schema import TuneSpec
from .batch import Batch
from .gradient_method import run_gradient
from .objective import reference_criteria, turbine_risk
from .optimizers import minimize_cma, minimize_mfo, minimize_random, minimize_tpe
from .problem import Population, Problem, Start, fault_ends_s, make_problem
from .report import write_tuning
from .screen import SCREEN_FALLBACKS, screen_designs

#: shares of the budget (%) at which each method's best design so far is also evaluated held-out
CHECKPOINTS = (50, 100)


def _population_methods(P: Problem, pop: Population, budget: float, history: list, walls: dict, say):
    """Every population method of ``tune.methods``, each ``floor(budget)`` evaluations of its own seed."""
    spec = P.spec
    evaluations = max(int(np.floor(budget + 1e-9)), 2)
    runners = {"random": minimize_random, "mfo": minimize_mfo, "tpe": minimize_tpe,
               "cma": lambda *a: minimize_cma(*a, sigma=spec.cma_sigma)}
    for mi, m in enumerate(spec.methods):
        if m == "gradient":
            continue
        t0 = time.perf_counter()
        seed = int(np.random.SeedSequence([spec.seed, mi, 7]).generate_state(1)[0])  # each method its own
        evals = runners[m](pop, P.x0, P.lower, P.upper, evaluations, spec.population, seed)
        walls[m] = time.perf_counter() - t0
        for i, (x, v) in enumerate(evals):
            history.append({"method": m, "phase": "search", "forward_equivalents": float(i + 1), "risk": float(v),
                            "full_horizon": True, "comparable": bool(np.isfinite(v)), "train_turbines": P.n_train,
                            "wall_s": walls[m] * (i + 1) / len(evals), **P.as_dict(x)})
        best = min(evals, key=lambda t: t[1] if np.isfinite(t[1]) else np.inf)
        say(f"  {m:8s}  {len(evals)} candidates, best training risk {best[1]:.4f}")


def _gradient_history(P: Problem, rows: list) -> list:
    """The gradient's rows of ``tune_history.csv`` (one per evaluation; see ``gradient_method``)."""
    out = []
    for r in rows:
        out.append({"method": "gradient", "phase": r["phase"], "forward_equivalents": r["forward_equivalents"],
                    "risk": r["risk"], "full_horizon": r["horizon_s"] == P.horizon, "comparable": r["comparable"],
                    "train_turbines": r["turbines"], "horizon_s": r["horizon_s"], "snr": r.get("snr", np.nan),
                    "grad_norm": r.get("grad_norm", np.nan), "finite_grad": r.get("finite_grad", True),
                    "accepted": r.get("accepted", r["phase"] != "gradient check"),
                    "gradcheck": r.get("gradcheck", ""), "gradcheck_cosine": r.get("gradcheck_cosine", np.nan),
                    "wall_s": r["wall_s"], **P.as_dict(r["x"])})
    return out


def ranked(P: Problem, hist: pd.DataFrame, method: str, upto=np.inf):
    """The method's distinct comparable designs (the final horizon and batch) up to ``upto``
    forward-equivalents, best training risk first; the start where there is none."""
    h = hist[(hist.method == method) & hist.comparable.astype(bool) & (hist.forward_equivalents <= upto + 1e-9)
             & np.isfinite(hist.risk)]
    h = h.sort_values("risk", kind="stable").drop_duplicates(list(P.names))
    return [np.log([row[n] for n in P.names]) for _, row in h.iterrows()] or [P.x0]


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


class HeldOut:
    """The held-out designs by label, their per-turbine risks and criteria (``evaluate_designs``)."""

    def __init__(self, P: Problem, hspec: TuneSpec, designs: Dict[str, np.ndarray]):
        self.P, self.hspec = P, hspec
        self.designs = dict(designs)
        self.labels = list(designs)
        r, t = evaluate_designs(P.hold_study, P.hold_rows, P.spec_ctrl, P.hold_dur, hspec,
                                np.array([designs[k] for k in self.labels]), P.names, chunk=len(self.labels) - 1)
        self.risk, self.traced = list(r), list(t)

    def add(self, label, x, risk, traced):
        self.designs[label] = x
        self.labels.append(label)
        self.risk.append(risk)
        self.traced.append(traced)

    def of(self, label):
        i = self.labels.index(label)
        return self.risk[i], self.traced[i]


def _screen_fallbacks(P: Problem, hold: HeldOut, hist, failing, screen_out, returned, start_screen, drift_rows):
    """The next designs of each failing method, by training risk, screened in one batch."""
    flat = [(m, x) for m in failing for x in ranked(P, hist, m)[1:SCREEN_FALLBACKS + 1]]
    if flat:
        r2, t2 = evaluate_designs(P.hold_study, P.hold_rows, P.spec_ctrl, P.hold_dur, hold.hspec,
                                  np.array([P.x0] + [x for _, x in flat]), P.names, chunk=len(flat))
        s2 = screen_designs(P.hold_study, hold.hspec, P.spec_ctrl, P.names, np.array([x for _, x in flat]),
                            list(t2[1:]), t2[0], drift_rows)
    for m in failing:
        pick = next((j for j, (mm, _) in enumerate(flat) if mm == m and s2[j]["passed"]), None)
        first_reasons = screen_out[m]["reasons"]
        if pick is not None:
            lab = f"{m}@screened"
            hold.add(lab, flat[pick][1], r2[pick + 1], t2[pick + 1])
            screen_out[m] = {**s2[pick], "returned": "fallback", "tuned_failed": first_reasons}
            returned[m] = lab
        else:
            screen_out[m] = {**start_screen, "returned": "start", "tuned_failed": first_reasons,
                             "note": "no design of this method among its best passed the screen"
                             + ("" if start_screen["passed"] else "; the start fails it too")}
            returned[m] = "start"


def _screen(P: Problem, hold: HeldOut, hist, walls, say):
    """``(returned, screen_out)``: each method's returned design label and the screen's records."""
    spec = P.spec
    returned = {m: f"{m}@100" for m in spec.methods}
    if not spec.screen:
        return returned, {}
    drift_rows = P.hold_rows.iloc[:spec.screen_turbines]
    t0 = time.perf_counter()
    labels = ["start"] + list(returned.values())
    first = screen_designs(P.hold_study, hold.hspec, P.spec_ctrl, P.names, np.array([hold.designs[k] for k in labels]),
                           [hold.of(k)[1] for k in labels], hold.of("start")[1], drift_rows)
    start_screen, screen_out = first[0], {m: {**rec, "returned": "tuned"} for m, rec in zip(spec.methods, first[1:])}
    failing = [m for m in spec.methods if not screen_out[m]["passed"]]
    if failing:
        _screen_fallbacks(P, hold, hist, failing, screen_out, returned, start_screen, drift_rows)
    screen_out["start"] = start_screen
    walls["screen"] = time.perf_counter() - t0
    for m in spec.methods:
        say(f"  screen {m:8s}: {screen_out[m]['returned']}"
            + (f" ({'; '.join(screen_out[m].get('tuned_failed', []))})" if screen_out[m]['returned'] != 'tuned' else ""))
    return returned, screen_out


def _evaluation_table(P: Problem, hold: HeldOut) -> pd.DataFrame:
    rows = []
    for lab in hold.labels:
        r, tr = hold.of(lab)
        ok = ~(np.asarray(tr["flag_code"]) > 0)
        rows.append({"design": lab, "risk": float(np.mean(r)), "flagged": int((~ok).sum()),
                     **{f"mean_{k}": float(np.mean(tr[k][ok])) if ok.any() else np.nan for k in ("C1", "C2", "C3")},
                     "p95_C3": float(np.percentile(tr["C3"][ok], 95)) if ok.any() else np.nan,
                     "max_overspeed": float(np.max(tr["max_overspeed"][ok])) if ok.any() else np.nan,
                     **P.as_dict(hold.designs[lab])})
    return pd.DataFrame(rows)


def _differences(P: Problem, hold: HeldOut, returned) -> pd.DataFrame:
    """Paired bootstrap intervals of the per-turbine held-out risk: every final design against the
    start and the others, a screened fallback against the start."""
    finals = [f"{m}@100" for m in P.spec.methods]
    pairs = [(a, b) for a in finals for b in ["start"] + [f for f in finals if f != a]]
    pairs += [(lab, "start") for m, lab in returned.items() if lab not in (f"{m}@100", "start")]
    out = []
    for a, b in pairs:
        d = hold.of(a)[0] - hold.of(b)[0]
        mean, lo, hi = bootstrap_mean(d, P.spec.bootstrap, np.random.default_rng(P.spec.seed))
        out.append({"design": a, "against": b, "mean_difference": mean, "ci_low": lo, "ci_high": hi,
                    "better": bool(hi < 0), "worse": bool(lo > 0)})
    return pd.DataFrame(out)


def _result(P: Problem, hist, hold, returned, screen_out, walls, grad_info, start) -> dict:
    spec, ends = P.spec, fault_ends_s(P.train_rows)
    methods = spec.methods
    return {"parameters": list(P.names), "start": P.as_dict(P.x0),
            "tuned": {m: P.as_dict(hold.designs[returned[m]]) for m in methods},
            "tuned_unscreened": {m: P.as_dict(hold.designs[f"{m}@100"]) for m in methods},
            "returned": returned, "screen": screen_out if spec.screen else "off (tune.screen = false)",
            "history": hist, "evaluation": _evaluation_table(P, hold), "differences": _differences(P, hold, returned),
            "budget_fe": float(hist.forward_equivalents.max()), "budget_simulations": float(hist.forward_equivalents.max()),
            "backward_cost_fe": grad_info.get("c_b", np.nan), "backward_cost": grad_info.get("backward_cost"),
            "forward_s": start.forward_s, "step_rule": spec.step_rule, "segment_s": spec.segment_s,
            "gradient_check": grad_info.get("gradient_check"), "gradient_start": grad_info.get("start"),
            "gradient_train_turbines": grad_info.get("final_train_turbines"),
            "gradient_mode": grad_info.get("gradient_mode"),
            "gradient_options": {k: getattr(spec, k) for k in ("trust_radius", "trust_direction", "turbine_clip",
                                                                "smoothing", "gradient_dtype", "starts", "snr_min",
                                                                "batch_min", "gradcheck_cosine", "gradient_mode")},
            "train_samples": spec.train_samples, "holdout_samples": spec.holdout_samples,
            "horizons_s": list(P.horizons), "holdout_duration_s": P.hold_dur,
            "faults_end_within_horizon": float(np.mean(ends <= P.horizon)), "latest_fault_end_s": float(ends.max()),
            "wall_s": walls, "controller": P.spec_ctrl.label}


def tune(study, spec: TuneSpec, out=None, progress: bool = True, holdout_spec: Optional[TuneSpec] = None) -> Dict:
    """Tune the ``spec.controller`` entry of ``study`` by every method of ``spec.methods`` on one
    training batch and budget, then evaluate on held-out samples (the package docstring), by the risk
    of ``holdout_spec`` (default ``spec``: another objective may be judged by the same one). Writes
    ``tune_history.csv``, ``tune_evaluation.csv``, ``tune_differences.csv``, ``tuned.json`` and
    ``tune_convergence.png`` to ``out``."""
    P = make_problem(study, spec)
    say = print if progress else (lambda *a, **k: None)
    history, walls, grad_info = [], {}, {}
    start = Start(P)
    pop = Population(P, start)
    if "gradient" in spec.methods:
        rows, grad_info = run_gradient(P, start, pop, say)
        walls["gradient"] = grad_info["wall_s"]
        history += _gradient_history(P, rows)
        budget = history[-1]["forward_equivalents"]
    else:
        budget = float(spec.iterations * spec.population)
    _population_methods(P, pop, budget, history, walls, say)
    hist = pd.DataFrame(history)
    hist["simulations"] = hist["forward_equivalents"]
    total = float(hist.forward_equivalents.max())
    designs = {"start": P.x0, **{f"{m}@{f}": ranked(P, hist, m, total * f / 100)[0]
                                 for m in spec.methods for f in CHECKPOINTS}}
    hold = HeldOut(P, holdout_spec or spec, designs)
    returned, screen_out = _screen(P, hold, hist, walls, say)
    result = _result(P, hist, hold, returned, screen_out, walls, grad_info, start)
    if out is not None:
        write_tuning(result, Path(out))
    return result
