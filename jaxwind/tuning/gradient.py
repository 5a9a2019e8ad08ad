"""What a gradient costs and whether it can be trusted, measured before the tuner spends on it.

- :func:`check_gradient`: on a few training turbines, the cosine between the gradient of each
  candidate precision and segment length and central differences of the objective (float64 where
  64-bit JAX is on); the first candidate, cheapest first, whose cosine reaches the threshold is the
  tuner's (``tune.gradcheck_cosine``).
- :func:`next_batch_size`: the training batch doubles (up to its largest size) while the gradient's
  signal-to-noise ratio (:func:`jaxwind.tuning.objective.gradient_snr`, from the per-turbine gradients of
  one backward pass) is below ``tune.snr_min``.
- :func:`backward_cost`: ``c_b``, the backward pass's cost in forward runs, as the ratio of the
  medians of at least five interleaved timed calls after compilation.
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .batch import Batch
from .objective import per_turbine_value_and_grad, reference_criteria, resolve_gradient_mode, turbine_risk

#: the segment lengths (s) the check tries when ``tune.segment_s`` is not set (None: the full gradient)
CHECK_SEGMENTS_S = (None, 100.0, 20.0)
#: the central differences' step (log units)
CHECK_STEP = 0.05


def cosine(a, b) -> float:
    """The cosine of the angle between ``a`` and ``b`` (0 where either is zero or not finite)."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    ok = np.isfinite(na) and np.isfinite(nb) and na > 0 and nb > 0
    return float(a @ b / (na * nb)) if ok else 0.0


def next_batch_size(n: int, snr: float, snr_min: float, n_max: int) -> int:
    """The training batch's next size: doubled (at most ``n_max``) while ``snr < snr_min``."""
    return min(2 * int(n), int(n_max)) if (not snr >= snr_min) and n < n_max else int(n)


def backward_cost(forward: Callable, gradient: Callable, calls: int = 5, clock: Callable = time.perf_counter) -> dict:
    """``c_b`` of a gradient: ``forward()`` and ``gradient()`` (each blocking until done) are called once
    to compile, then ``calls`` times each, interleaved (so a change of the machine's load hits both);
    ``c_b = median(t_gradient)/median(t_forward) - 1`` (at least 0). Returns ``c_b``, both medians
    (s), every time and the calls' total wall time."""
    if calls < 5:
        raise ValueError(f"backward_cost: calls must be >= 5, got {calls}")
    forward(), gradient()
    tf, tg, cf, cg = [], [], [], []
    t_all = clock()
    for _ in range(int(calls)):
        t0, c0 = clock(), time.process_time()
        forward()
        t1, c1 = clock(), time.process_time()
        gradient()
        t2, c2 = clock(), time.process_time()
        tf.append(t1 - t0)
        tg.append(t2 - t1)
        cf.append(c1 - c0)
        cg.append(c2 - c1)
    mf, mg = float(np.median(tf)), float(np.median(tg))
    mcf, mcg = float(np.median(cf)), float(np.median(cg))
    # the process's CPU time beside the wall time: on a shared machine the steadier of the two
    return {"c_b": max(mg / max(mf, 1e-12) - 1.0, 0.0), "forward_s": mf, "gradient_s": mg,
            "forward_times_s": tf, "gradient_times_s": tg, "calls": int(calls), "wall_s": clock() - t_all,
            "c_b_cpu": max(mcg / max(mcf, 1e-12) - 1.0, 0.0), "forward_cpu_s": mcf, "gradient_cpu_s": mcg}


def _per_copy_risk(b: Batch, X, names, ref_k, spec, segment_s=None, dyn=None):
    k = len(X)
    tr = b.traced({nm: jnp.exp(X[:, i]) for i, nm in enumerate(names)}, segment_s=segment_s, dyn=dyn)
    return turbine_risk(tr, ref_k, spec, b.controller, b.horizon_s).reshape(k, b.n).mean(axis=1)


def central_differences(study, rows, spec_ctrl, horizon_s, spec, names, x, ref, dtype, step=CHECK_STEP):
    """Central differences (step ``step`` in log units) of the mean risk of ``rows`` at ``x``, all ``2d``
    designs in one forward batch of precision ``dtype``; ``ref`` the per-turbine reference."""
    d = len(names)
    E = np.eye(d) * step
    X = np.concatenate([x[None] + E, x[None] - E])
    b = Batch(study, rows, spec_ctrl, horizon_s, copies=2 * d, dtype=dtype)
    ref_k = {k: jnp.tile(jnp.asarray(v, b.prep.dtype), 2 * d) for k, v in ref.items()}
    tr = b.forward({nm: jnp.exp(jnp.asarray(X[:, i], b.prep.dtype)) for i, nm in enumerate(names)})
    r = np.asarray(turbine_risk(tr, ref_k, spec, b.controller, horizon_s), np.float64).reshape(2 * d, -1).mean(axis=1)
    return (r[:d] - r[d:]) / (2 * step)


def segment_gradients(study, rows, spec_ctrl, horizon_s, spec, names, x, ref, dtype, segments: Sequence,
                      mode: str = "reverse"):
    """The gradient of the mean risk of ``rows`` at ``x`` for each segment length of ``segments`` (None:
    the full gradient), all in one batch (one copy per length) of precision ``dtype``, in ``mode``
    (``"forward"`` or ``"reverse"``; the copies are independent, so one pass of either mode gives
    every copy's own gradient, :func:`per_turbine_value_and_grad`): ``(len, d)``."""
    k = len(segments)
    b = Batch(study, rows, spec_ctrl, horizon_s, copies=k, dtype=dtype)
    seg = np.array([2 * horizon_s if s is None else float(s) for s in segments])
    ref_k = {key: jnp.tile(jnp.asarray(v, b.prep.dtype), k) for key, v in ref.items()}
    per_copy = lambda X, dyn: _per_copy_risk(b, X, names, ref_k, spec, seg, dyn)  # noqa: E731
    total = jax.jit(lambda X, dyn: per_turbine_value_and_grad(per_copy, X, dyn, mode=mode)[1])
    X = jnp.asarray(np.repeat(np.asarray(x, float)[None], k, axis=0), b.prep.dtype)
    return np.asarray(total(X, b.dyn), np.float64)


def check_gradient(study, rows, spec_ctrl, horizon_s, spec, names, x, x_ref, dtypes, segments, threshold: float,
                   mode: str = None):
    """The gradient check of the tuner on ``rows`` (a few training turbines) at ``x``: for each precision
    of ``dtypes`` in turn, every segment length of ``segments`` against central differences of the
    objective (float64 where 64-bit JAX is on, else the first of ``dtypes``), the reference of each
    turbine the design ``x_ref`` on it. Stops at the first precision with a candidate whose cosine
    reaches ``threshold``. Returns ``(choice, table)``: the first passing candidate (or, where none
    passes, the one of the largest cosine, with ``passed`` false) and one record per candidate tried
    (``gradient_dtype``, ``segment_s``, ``cosine``, ``passed``, ``gradient_mode``), plus the cost in
    turbine-runs (``table[i]["gradient_runs"]``, ``fd_runs`` in the choice). ``mode``: the gradient's
    mode (default ``spec.gradient_mode`` resolved for ``len(names)`` values): the check tests the
    derivative the tuner will use."""
    mode = resolve_gradient_mode(mode or spec.gradient_mode, len(names))
    fd_dtype = "float64" if jax.config.jax_enable_x64 else dtypes[0]
    dtypes = [d for d in dtypes if d != "float64" or jax.config.jax_enable_x64]
    b_ref = Batch(study, rows, spec_ctrl, horizon_s, dtype=fd_dtype)
    ref = reference_criteria(b_ref.forward({nm: float(np.exp(x_ref[i])) for i, nm in enumerate(names)}))
    fd = central_differences(study, rows, spec_ctrl, horizon_s, spec, names, np.asarray(x, float), ref, fd_dtype)
    segments = [s for s in segments if s is None or s < horizon_s]  # a segment of the whole horizon is the full one
    groups = [segments[:1], segments[1:]] if segments and segments[0] is None else [segments]
    table = []
    for dt in dtypes:  # per precision: the full gradient alone, then every shorter segment in one batch
        for group in (g for g in groups if g):
            grads = segment_gradients(study, rows, spec_ctrl, horizon_s, spec, names, x, ref, dt, group, mode=mode)
            for s, g in zip(group, grads):
                c = cosine(g, fd)
                table.append({"gradient_dtype": dt, "segment_s": s, "cosine": c, "passed": bool(c >= threshold),
                              "gradient_runs": len(rows), "gradient_mode": mode})
            if any(r["passed"] for r in table):
                break
        if any(r["passed"] for r in table):
            break
    passing = [r for r in table if r["passed"]]
    choice = dict(passing[0] if passing else max(table, key=lambda r: r["cosine"]))
    choice.update(fd_dtype=fd_dtype, fd_step=CHECK_STEP, fd_runs=(2 * len(names) + 1) * len(rows), threshold=threshold,
                  turbines=len(rows), fd=[float(v) for v in fd])
    return choice, table
