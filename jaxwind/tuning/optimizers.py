"""The optimisers, each on a function of the log design values, behind one ask/tell protocol: an
optimiser's ``ask()`` returns the points to evaluate next (``None`` when it is done) and ``tell(x, f)``
(the gradient's rules: ``tell(x, f, g)``) takes their values back. Drivers run several optimisers in
lockstep, so that one simulation call serves them all (``minimize_population_lockstep``,
``minimize_gradient_lockstep``)."""

from __future__ import annotations

import warnings
from typing import Callable, Optional

import jax.numpy as jnp
import numpy as np


# --------------------------------------------------------------------------------------------
# The optimisers (each on a function of the log values)
# --------------------------------------------------------------------------------------------
#: the gradient's step rules: ``trust-region`` (default: a normalised, Adam-scaled step of radius
#: ``trust_radius`` that doubles after each step that lowers the training risk and shrinks to a
#: third after one that does not, the rejected point left) or ``adam`` (fixed learning rate)
STEP_RULES = ("trust-region", "adam")


class GradientSteps:
    """``R`` gradient runs side by side as one ask/tell optimiser: ``ask()`` gives the ``(R, d)`` points
    to evaluate, ``tell(x, f, g)`` takes their values ``(R,)`` and gradients ``(R, d)``. ``rule``: one
    of ``STEP_RULES`` or one per run.

    ``"trust-region"``: from the incumbent ``x`` (the best point so far) the next point is
    ``proj(x - r p/|p|)`` with ``p = g/sqrt(v)`` (``g`` the incumbent's gradient, ``v`` the running
    mean of the accepted gradients' squares: Adam's scaling of each coordinate); a point that lowers
    the value becomes the incumbent and ``r`` doubles (up to ``radius_max``, default the box's
    diagonal), otherwise ``r`` shrinks to a third and the incumbent stays. ``direction="gradient"``
    steps along ``p = g`` instead (steepest descent in log units). So a start a decade away is
    reached in a few steps (``r`` grows geometrically) and a step that overshoots costs one
    evaluation. ``"adam"``: Adam at ``learning_rate`` with the gradient's global norm clipped to
    ``clip_norm``. Non-finite gradient components are zeroed, non-finite values never accepted, points
    projected on the box. ``new_stage()`` (the objective changed: a longer horizon, a larger batch)
    makes the next value told the incumbent's whatever it is (values of two objectives do not
    compare); ``revisit()`` makes the next ask the incumbent itself (to evaluate it anew)."""

    def __init__(self, x0, lower, upper, rule="trust-region", learning_rate: float = 0.1, clip_norm: float = 1.0,
                 radius: float = 0.5, radius_max: Optional[float] = None, direction: str = "adam"):
        self.lo, self.hi = np.asarray(lower, float), np.asarray(upper, float)
        self.x = np.atleast_2d(np.asarray(x0, float)).copy()
        n_rep, d = self.x.shape
        self.rules = [rule] * n_rep if isinstance(rule, str) else list(rule)
        bad = [q for q in self.rules if q not in STEP_RULES]
        if bad or len(self.rules) != n_rep:
            raise ValueError(f"tune.step_rule must be one of {list(STEP_RULES)} (one per run), got {rule!r}")
        if direction not in ("adam", "gradient"):
            raise ValueError(f"tune.trust_direction must be 'adam' or 'gradient', got {direction!r}")
        self.trust = np.array([q == "trust-region" for q in self.rules])
        self.direction, self.learning_rate, self.clip_norm = direction, float(learning_rate), float(clip_norm)
        self.r_max = float(np.linalg.norm(self.hi - self.lo)) if radius_max is None else float(radius_max)
        self.r = np.full(n_rep, float(radius))
        self.m, self.v, self.v_tr = np.zeros((n_rep, d)), np.zeros((n_rep, d)), np.zeros((n_rep, d))
        self.inc_x, self.inc_f, self.inc_g = self.x.copy(), np.full(n_rep, np.inf), np.zeros((n_rep, d))
        self.n_acc, self.k, self._new_stage = np.zeros(n_rep), 0, False

    def ask(self):
        return self.x.copy()

    def new_stage(self):
        self._new_stage = True

    def revisit(self):
        self.x = self.inc_x.copy()

    def tell(self, x, f, g):
        """Returns ``(accepted, finite_grad, grad_norm, radius)`` of this evaluation, per run."""
        n_rep, d = self.x.shape
        f = np.asarray(f, np.float64).reshape(n_rep)
        g_raw = np.asarray(g, np.float64).reshape(n_rep, d)
        finite_g = np.isfinite(g_raw).all(axis=1)
        g = np.nan_to_num(g_raw, nan=0.0, posinf=0.0, neginf=0.0)
        new_stage, self._new_stage = self._new_stage, False
        accept = np.isfinite(f) & ((f < self.inc_f) | (new_stage & self.trust))
        info = (accept, finite_g, np.linalg.norm(g, axis=1), np.where(self.trust, self.r, np.nan))
        first = np.isinf(self.inc_f) & accept
        grow = accept & ~first & ~new_stage
        self.r = np.where(grow, np.minimum(2.0 * self.r, self.r_max), np.where(accept, self.r, self.r / 3.0))
        self.inc_x = np.where(accept[:, None], np.asarray(x, float).reshape(n_rep, d), self.inc_x)
        self.inc_f = np.where(accept, f, np.where(new_stage & self.trust, np.inf, self.inc_f))
        self.inc_g = np.where(accept[:, None], g, self.inc_g)
        self.n_acc = self.n_acc + accept
        self.x = np.where(self.trust[:, None], self._trust_step(accept), self._adam_step(g))
        return info

    def _trust_step(self, accept):
        self.v_tr = np.where(accept[:, None], 0.9 * self.v_tr + 0.1 * self.inc_g**2, self.v_tr)
        p = self.inc_g / np.sqrt(self.v_tr / (1.0 - 0.9 ** np.maximum(self.n_acc, 1))[:, None] + 1e-300)
        p = np.where(self.inc_g == 0.0, 0.0, p)
        if self.direction == "gradient":
            p = self.inc_g
        norm = np.linalg.norm(p, axis=1, keepdims=True)
        step = np.where(norm > 0, -self.r[:, None] * p / np.maximum(norm, 1e-300), 0.0)
        return np.clip(self.inc_x + step, self.lo, self.hi)

    def _adam_step(self, g):
        gn = np.linalg.norm(g, axis=1, keepdims=True)
        gc = g * np.minimum(1.0, self.clip_norm / np.maximum(gn, 1e-300))
        self.k += 1
        self.m = 0.9 * self.m + 0.1 * gc
        self.v = 0.999 * self.v + 0.001 * gc**2
        m_hat, v_hat = self.m / (1 - 0.9**self.k), self.v / (1 - 0.999**self.k)
        return np.clip(self.x - self.learning_rate * m_hat / (np.sqrt(v_hat) + 1e-8), self.lo, self.hi)


def minimize_gradient_lockstep(value_and_grad: Callable, x0, lower, upper, evaluations: int,
                               rule="trust-region", learning_rate: float = 0.1, clip_norm: float = 1.0,
                               radius: float = 0.5, radius_max: Optional[float] = None, stage=None,
                               direction: str = "adam"):
    """``R`` independent gradient runs (:class:`GradientSteps`) in lockstep: ``value_and_grad(X, stage)
    -> (f, G)`` evaluates all of ``X`` (``(R, d)`` log values) in one call (``f`` ``(R,)``, ``G``
    ``(R, d)``); ``evaluations`` calls in all, the first at ``x0`` (``(d,)`` or ``(R, d)``). When
    ``stage(i)`` changes (a longer horizon), the first point of the new stage is accepted.

    Returns one record per run and evaluation: ``replica``, ``evaluation``, ``x``, ``value``,
    ``grad_norm``, ``finite_grad``, ``accepted`` (it became the incumbent), ``radius``, ``rule`` and
    ``stage``."""
    opt = GradientSteps(x0, lower, upper, rule, learning_rate, clip_norm, radius, radius_max, direction)
    records, last_stage = [], None
    for it in range(int(evaluations)):
        s = 0 if stage is None else stage(it)
        if last_stage is not None and s != last_stage:
            opt.new_stage()
        last_stage = s
        x = opt.ask()
        f, g = value_and_grad(x, s)
        f = np.asarray(f, np.float64).reshape(len(x))
        accept, finite_g, gnorm, r = opt.tell(x, f, g)
        for i in range(len(x)):
            records.append({"replica": i, "evaluation": it, "x": x[i].copy(), "value": float(f[i]),
                            "grad_norm": float(gnorm[i]), "finite_grad": bool(finite_g[i]),
                            "accepted": bool(accept[i]), "radius": float(r[i]), "rule": opt.rules[i], "stage": s})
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
        from ..mfo import MothFlame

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



def quasi_random_starts(x0, lower, upper, k: int, seed: int = 0) -> np.ndarray:
    """``k`` starting designs ``(k, d)`` for a multi-start: the start ``x0`` first, then ``k - 1``
    points of a scrambled Sobol sequence (``scipy.stats.qmc``) in the box ``[lower, upper]`` (log
    values), so the candidates cover the box evenly with few points."""
    from scipy.stats import qmc

    x0, lo, hi = np.asarray(x0, float), np.asarray(lower, float), np.asarray(upper, float)
    if k <= 1:
        return x0[None].copy()
    with warnings.catch_warnings():  # a prefix of the sequence; its balance at powers of 2 is not needed here
        warnings.simplefilter("ignore", UserWarning)
        u = qmc.Sobol(d=x0.size, scramble=True, seed=int(seed)).random(k - 1)
    return np.vstack([x0[None], lo + u * (hi - lo)])
