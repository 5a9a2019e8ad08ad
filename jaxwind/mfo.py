"""Moth-Flame Optimization (MFO) and the offline tuning of the MFO-PID (docs/MODEL.md 4.3).

MFO (Mirjalili, Knowledge-Based Systems 89, 2015; used for wind-turbine PID tuning by Ebrahim et
al. 2018): ``n`` moths fly in logarithmic spirals around ``flames``, the best positions found so
far, sorted by fitness; moth ``i`` circles flame ``min(i, n_flames - 1)``, and the number of
flames shrinks linearly from ``n`` to 1 so that the swarm turns from exploring to exploiting:

    D = |F_j - M_i|,  t ~ U(r, 1) with r falling linearly from -1 to -2,
    M_i <- D*exp(b*t)*cos(2*pi*t) + F_j                     (one t per moth and dimension)

:func:`mfo` is pure NumPy and seeded; it hands the whole population to the objective at once, so
an objective built by :func:`pid_objective` evaluates all moths as one batch of turbines (one
:func:`jaxwind.simulate` call per iteration, each moth's gains a per-turbine leaf).

:func:`tune_mfo` reruns the tuning behind ``jaxwind/data/mfo_gains.json``: the objective is the
criteria C1-C3 of docs/MODEL.md section 6 on the normal scenario (no faults, full-load turbulent wind,
sensor noise on, the paper's plant: ``TorqueController.as_published()``), each divided by the
paper IBC's on the same wind and averaged. Regenerate the
package file with ``python -m jaxwind.mfo --out jaxwind/data/mfo_gains.json`` (or the CLI's
``jaxwind tune-mfo``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from . import _io

#: Search box of the MFO-PID gains [choice]: kp deg/(rad/s), ki deg/(rad/s)/s, kd deg/(rad/s^2)
#: (generator side). The IBC's (4, 1, 0) lies inside.
DEFAULT_BOUNDS = {"kp": (0.0, 20.0), "ki": (0.05, 5.0), "kd": (0.0, 5.0)}

#: The scenario wind of the studies [choice]: IEC class-B Kaimal turbulence, rotor-averaged, mean
#: 18 m/s; a wind realisation qualifies as full load when its rotor-effective speed stays within
#: [13.5, 25] m/s over the horizon (the benchmark's torque law holds only in full load).
WIND_MEAN_SPEED = 18.0
WIND_CLASS = "B"
FULL_LOAD_RANGE = (13.5, 25.0)
#: Horizon of the studies (s): the paper's fault scenarios end at 1200 s. Wind realisations are
#: selected as full load over this horizon, whatever the horizon of a tuning run.
STUDY_DURATION_S = 1300.0


class MFOResult(NamedTuple):
    """Outcome of :func:`mfo`.

    ``best_x`` (d,), ``best_f``; ``history`` (n_iter,): the best fitness found up to and including
    each iteration (iteration 0 is the initial population); ``first_best``: the best of the initial
    population; ``population_history`` (n_iter, n): every moth's fitness per iteration;
    ``evaluations``: objective calls (one per iteration, each with the whole population).
    """

    best_x: np.ndarray
    best_f: float
    history: np.ndarray
    first_best: float
    population_history: np.ndarray
    evaluations: int


class MothFlame:
    """Moth-Flame Optimization as ask/tell (so that several runs can share one simulation call):
    ``ask()`` the moths' positions ``(n_moths, d)``, ``tell(fitness)`` their values; ``n_iter``
    generations. :func:`mfo` drives it; the same ``seed`` gives the same sequence."""

    def __init__(self, lower, upper, n_moths: int = 20, n_iter: int = 15, seed: int = 0, spiral_b: float = 1.0):
        lower = np.asarray(lower, dtype=float)
        upper = np.asarray(upper, dtype=float)
        if lower.ndim != 1 or lower.shape != upper.shape or not np.all(upper > lower):
            raise ValueError("mfo: lower and upper must be 1-D of the same length with upper > lower")
        if not np.all(np.isfinite(lower)) or not np.all(np.isfinite(upper)):
            raise ValueError("mfo: the bounds must be finite")
        if int(n_moths) < 2 or int(n_iter) < 1:
            raise ValueError(f"mfo: need n_moths >= 2 and n_iter >= 1, got {n_moths} and {n_iter}")
        self.lower, self.upper, self.n, self.n_iter, self.spiral_b = lower, upper, int(n_moths), int(n_iter), spiral_b
        self.rng = np.random.default_rng(seed)
        self.moths = lower + self.rng.random((self.n, lower.size)) * (upper - lower)
        self.flames = self.flame_fit = None
        self.iteration = 0
        self.history, self.population_history = [], []

    @property
    def done(self) -> bool:
        return self.iteration >= self.n_iter

    def ask(self) -> np.ndarray:
        return self.moths.copy()

    def tell(self, fitness) -> None:
        n = self.n
        fit = np.asarray(fitness, dtype=float).reshape(-1)
        if fit.shape != (n,):
            raise ValueError(f"mfo: the objective must return shape ({n},), got {fit.shape}")
        fit = np.where(np.isfinite(fit), fit, np.inf)
        self.population_history.append(fit.copy())
        if self.flames is None:
            pos, val = self.moths, fit
        else:  # the best n of the previous flames and the current moths become the flames
            pos, val = np.concatenate([self.flames, self.moths]), np.concatenate([self.flame_fit, fit])
        order = np.argsort(val, kind="stable")[:n]
        self.flames, self.flame_fit = pos[order].copy(), val[order].copy()
        self.history.append(self.flame_fit[0])
        self.iteration += 1
        if self.done:
            return
        # position update towards the flames (Mirjalili 2015, eqs. (3.12)-(3.14))
        k, n_iter = self.iteration, self.n_iter
        n_flames = int(round(n - k * (n - 1) / n_iter))
        r = -1.0 - k / n_iter
        t = (r - 1.0) * self.rng.random((n, self.lower.size)) + 1.0
        target = self.flames[np.minimum(np.arange(n), n_flames - 1)]
        dist = np.abs(target - self.moths)
        self.moths = np.clip(dist * np.exp(self.spiral_b * t) * np.cos(2 * np.pi * t) + target, self.lower,
                             self.upper)


def mfo(objective: Callable[[np.ndarray], np.ndarray], lower, upper, n_moths: int = 20,
        n_iter: int = 15, seed: int = 0, spiral_b: float = 1.0) -> MFOResult:
    """Minimise ``objective`` over the box ``[lower, upper]`` by Moth-Flame Optimization.

    ``objective`` maps a population ``(n_moths, d)`` to fitness values ``(n_moths,)`` (non-finite
    values count as +inf). Deterministic for a given ``seed`` (NumPy ``default_rng``).
    """
    opt = MothFlame(lower, upper, n_moths, n_iter, seed, spiral_b)
    while not opt.done:
        opt.tell(objective(opt.ask()))
    history = np.asarray(opt.history)
    return MFOResult(opt.flames[0].copy(), float(opt.flame_fit[0]), history, float(history[0]),
                     np.asarray(opt.population_history), len(opt.population_history))


# --------------------------------------------------------------------------------------------
# The turbine objective
# --------------------------------------------------------------------------------------------
def criteria_score(metrics, reference) -> np.ndarray:
    """Objective of docs/MODEL.md section 6 [choice]: ``(C1/C1_ref + C2/C2_ref + C3/C3_ref)/3`` per
    turbine, +inf where a run was flagged (non-finite or out of the model's range)."""
    score = sum(np.asarray(metrics[k], float) / np.asarray(reference[k], float) for k in ("C1", "C2", "C3")) / 3.0
    return np.where(np.asarray(metrics["flagged"]), np.inf, score)


def full_load_wind_ids(count: int, skip: int = 0, duration_s: float = 1300.0, key: int = 0,
                       full_load=FULL_LOAD_RANGE, max_tries: int = 200, control_dt: float = 0.01):
    """Turbine ids whose realisation of :func:`study_wind` under ``key`` stays within ``full_load``
    (m/s) over ``duration_s``: the ids ``skip .. skip + count - 1`` of the qualifying ones, in
    increasing order (the wind a simulation with ``key`` and ``turbine_ids`` gives the turbine).
    Checked every 0.5 s through the wind model's own ``init``/``sample``."""
    import jax
    import jax.numpy as jnp

    from .simulation import turbine_keys

    wind = study_wind()
    ids = np.arange(max_tries)
    wind_keys, _ = turbine_keys(key, ids)
    n_steps = int(round(duration_s / control_dt))
    state = wind.init(wind_keys, max_tries, n_steps, control_dt, jnp.float32)
    steps = jnp.arange(0, n_steps, max(1, int(round(0.5 / control_dt))), dtype=jnp.int32)
    v = np.asarray(jax.jit(jax.vmap(lambda k: wind.sample(state, k, control_dt)[1]))(steps))
    ok = ids[(v.min(axis=0) >= full_load[0]) & (v.max(axis=0) <= full_load[1])]
    if ok.size < skip + count:
        raise ValueError(f"only {ok.size} of {max_tries} wind realisations stay in full load {full_load} m/s")
    return ok[skip:skip + count]


def study_wind():
    """The turbulent wind model of the studies (one realisation per turbine id)."""
    from .wind import turbulent_wind

    return turbulent_wind(WIND_MEAN_SPEED, WIND_CLASS, rotor_average=True)


def pid_objective(wind_ids, duration_s: float = 600.0, key: int = 0, reference=None, noise: bool = True,
                  params=None, calls: Optional[list] = None, dtype: str = "float32", torque=None):
    """The MFO-PID objective on the normal scenario: ``f(X)`` for a population ``X`` of shape
    ``(P, 3)`` (kp, ki, kd) runs ONE :func:`jaxwind.simulate` with ``P*len(wind_ids)`` turbines
    (each moth on each wind realisation) and returns the mean :func:`criteria_score` per moth.
    ``reference``: the metrics of the paper's IBC (``IBC.paper()``: the same PID structure with
    ``kd = 0``) on the same winds (computed when ``None``). ``torque``: the generator torque
    controller (default: the paper's plant, ``TorqueController.as_published()``, on which the
    packaged gains were tuned). ``calls``, if a
    list, receives the batch size of every simulation (for tests). ``dtype``: of the simulation
    (float32 results depend on the batch size at the level of rounding, which the chaotic closed
    loop can amplify; float64 makes a moth's value independent of its batch)."""
    import jaxwind as jw
    from .controllers import IBC, MFOPID
    from .torque import TorqueController

    torque = TorqueController.as_published() if torque is None else torque
    wind_ids = np.asarray(wind_ids)
    cfg = jw.SimConfig(duration_s=duration_s, noise=noise, dtype=dtype)
    wind = study_wind()
    if reference is None:
        reference = jw.simulate(IBC.paper(), wind, torque=torque, params=params, config=cfg, key=key,
                                turbine_ids=wind_ids, n_turbines=len(wind_ids)).metrics
    m = len(wind_ids)

    def objective(x):
        x = np.asarray(x, dtype=float)
        p = x.shape[0]
        g = np.repeat(x, m, axis=0)  # moth-major: rows i*m .. i*m + m - 1 belong to moth i
        ctrl = MFOPID(kp=g[:, 0], ki=g[:, 1], kd=g[:, 2])
        if calls is not None:
            calls.append(p * m)
        res = jw.simulate(ctrl, wind, torque=torque, params=params, config=cfg, key=key,
                          turbine_ids=np.tile(wind_ids, p))
        ref = {k: np.tile(np.asarray(reference[k]), p) for k in ("C1", "C2", "C3")}
        return criteria_score(res.metrics, ref).reshape(p, m).mean(axis=1)

    return objective, reference


def tune_mfo(out_path=None, seed: int = 0, iterations: int = 12, population: int = 16,
             duration_s: float = 600.0, n_winds: int = 2, key: int = 0, bounds=None) -> dict:
    """Tune the MFO-PID gains; write them as JSON to ``out_path`` (if given) and return the record.

    The objective (:func:`pid_objective`) is evaluated on ``n_winds`` full-load wind realisations
    that the studies do not evaluate on (:func:`full_load_wind_ids` with ``skip=1``: the first
    qualifying id is the paper reproduction's), ``duration_s`` s each, noise on. Deterministic for
    a fixed ``seed`` (MFO) and ``key`` (wind and noise).
    """
    bounds = dict(DEFAULT_BOUNDS if bounds is None else bounds)
    names = ("kp", "ki", "kd")
    lower = np.array([bounds[k][0] for k in names], float)
    upper = np.array([bounds[k][1] for k in names], float)
    t0 = time.time()
    ids = full_load_wind_ids(n_winds, skip=1, duration_s=max(duration_s, STUDY_DURATION_S), key=key)
    objective, ref = pid_objective(ids, duration_s=duration_s, key=key)
    ibc_score = float(np.mean(objective(np.array([[4.0, 1.0, 0.0]]))))
    res = mfo(objective, lower, upper, n_moths=population, n_iter=iterations, seed=seed)
    record = {
        "kp": float(res.best_x[0]), "ki": float(res.best_x[1]), "kd": float(res.best_x[2]),
        "units": {"kp": "deg/(rad/s)", "ki": "deg/(rad/s)/s", "kd": "deg/(rad/s^2)"},
        "objective": res.best_f,
        "objective_definition": "mean over the winds of (C1/C1_IBC + C2/C2_IBC + C3/C3_IBC)/3, "
                                "normal scenario, noise on",
        "ibc_objective": ibc_score,
        "first_population_best": res.first_best,
        "history": [float(h) for h in res.history],
        "settings": {"seed": int(seed), "iterations": int(iterations), "population": int(population),
                     "duration_s": float(duration_s), "key": int(key), "wind_ids": [int(i) for i in ids],
                     "wind": f"turbulent_wind({WIND_MEAN_SPEED}, {WIND_CLASS!r}, rotor_average=True)",
                     "torque": "TorqueController.as_published()", "reference": "IBC.paper()",
                     "bounds": {k: list(map(float, v)) for k, v in bounds.items()}},
        "command": (f"python -m jaxwind.mfo --out jaxwind/data/mfo_gains.json --seed {seed} "
                    f"--iterations {iterations} --population {population} --duration {duration_s:g}"),
        "wall_time_s": round(time.time() - t0, 1),
    }
    if out_path is not None:
        out = Path(out_path)
        out.parent.mkdir(parents=True, exist_ok=True)
        _io.write_text(out, json.dumps(record, indent=2) + "\n")
    return record


def main(argv: Optional[Sequence[str]] = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m jaxwind.mfo", description="Rerun the MFO-PID tuning.")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write (the package's is jaxwind/data/mfo_gains.json)")
    ap.add_argument("--seed", type=int, default=0, help="MFO seed (default 0)")
    ap.add_argument("--iterations", type=int, default=12, help="MFO iterations (default 12)")
    ap.add_argument("--population", type=int, default=16, help="moths (default 16)")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated horizon per evaluation, s (default 600)")
    args = ap.parse_args(argv)
    rec = tune_mfo(args.out, seed=args.seed, iterations=args.iterations, population=args.population,
                   duration_s=args.duration)
    print(f"kp={rec['kp']:.4g} ki={rec['ki']:.4g} kd={rec['kd']:.4g}  objective {rec['objective']:.4f} "
          f"(IBC {rec['ibc_objective']:.4f}, first population {rec['first_population_best']:.4f}) "
          f"in {rec['wall_time_s']} s -> {args.out}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
