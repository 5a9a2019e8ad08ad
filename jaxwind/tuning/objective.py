"""The tuning objective (the package docstring): each turbine's risk ``r_j`` against its own reference
(the starting design on the same wind, faults and noise), the smooth barrier, and the per-turbine
gradients of one backward pass with their robust mean, their smoothing and their noise."""

from __future__ import annotations

from typing import Callable, Dict

import jax
import jax.numpy as jnp
import numpy as np

from ..study.schema import TuneSpec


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


#: ``gradient_mode = "auto"`` differentiates forward (tangents beside the run) up to this many design
#: values, in reverse (one backward pass) above: at 600 s under the faults (16 turbines) the forward
#: mode's value-and-gradient call took 0.5-0.7 of the reverse mode's CPU time at 2 values (the IBC,
#: five variants; 0.9 with segments) and 1.07 at 21 (the scheduled IBC)
#: (studies/results/tuning_benchmark/costs.csv).
FORWARD_MODE_MAX_VALUES = 8
GRADIENT_MODES = ("auto", "forward", "reverse")


def resolve_gradient_mode(mode: str, n_values: int) -> str:
    """``"forward"`` or ``"reverse"``: ``mode`` itself, or for ``"auto"`` the forward mode up to
    ``FORWARD_MODE_MAX_VALUES`` design values."""
    if mode not in GRADIENT_MODES:
        raise ValueError(f"tune.gradient_mode must be one of {list(GRADIENT_MODES)}, got {mode!r}")
    if mode == "auto":
        return "forward" if n_values <= FORWARD_MODE_MAX_VALUES else "reverse"
    return mode


def per_turbine_value_and_grad(risk_of: Callable, V, *args, mode: str = "reverse"):
    """``(r, G)``: the per-turbine risks ``r = risk_of(V, *args)`` (``(m,)``) of the per-turbine log
    designs ``V`` (``(m, d)``) and every turbine's own gradient ``G[j] = d r_j / d V[j]`` (``(m, d)``).
    The turbines of a batch are independent, so ``d r_j / d V[k] = 0`` for ``k != j``, and either
    mode gives every turbine's own gradient at once:

    - ``"reverse"``: one backward pass of ``sum_j r_j`` (a vector-Jacobian product with ones);
    - ``"forward"``: ``d`` Jacobian-vector products, the tangent of design value ``i`` set to 1 on
      every turbine (``jax.vmap`` over the ``d`` directions, so the run is computed once and the
      tangents ride beside it): no stored trajectory, memory flat in the horizon, and cheaper than
      the backward pass while ``d`` is small (``resolve_gradient_mode``).

    Both are the same derivative up to rounding (tests/test_gradient_modes.py)."""
    f = lambda v: risk_of(v, *args)  # noqa: E731
    if mode == "forward":
        d = V.shape[-1]

        def along(e):
            return jax.jvp(f, (V,), (jnp.broadcast_to(e, V.shape),))

        r, dr = jax.vmap(along, out_axes=(None, 0))(jnp.eye(d, dtype=V.dtype))
        return r, dr.T
    if mode != "reverse":
        raise ValueError(f"gradient mode must be 'forward' or 'reverse', got {mode!r}")
    r, vjp = jax.vjp(f, V)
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
    return jnp.mean(clip_turbine_gradients(G, clip), axis=-2)


def clip_turbine_gradients(G, clip):
    """The per-turbine gradients of :func:`clipped_mean` after the clip (``(..., n, d)``): a non-finite
    one zeroed, each scaled down to at most ``clip`` times the median of the batch's norms."""
    G = jnp.where(jnp.isfinite(G), G, 0.0)
    norm = jnp.sqrt(jnp.sum(G**2, axis=-1, keepdims=True))
    bound = clip * jnp.median(norm, axis=-2, keepdims=True)
    scale = jnp.where(bound > 0, jnp.minimum(1.0, bound / jnp.maximum(norm, jnp.finfo(G.dtype).tiny)), 1.0)
    return G * scale


def gradient_snr(G) -> float:
    """The signal-to-noise ratio of the mean of the per-turbine gradients ``G`` (``(n, d)``, one
    backward pass; :func:`per_turbine_value_and_grad`): the length of the true mean gradient in units
    of the length of its standard error ``se`` (``std(G, ddof=1)/sqrt(n)`` per component), estimated
    as ``sqrt(max(|g|^2/|se|^2 - 1, 0))`` with ``g`` the batch mean: ``|g|^2`` overstates the signal's
    square by about ``|se|^2`` (the noise's own length), which the ``- 1`` removes, so a batch of pure
    noise reads near 0 instead of near 1. Non-finite rows are left out; below two rows it is 0."""
    G = np.asarray(G, np.float64)
    G = G[np.isfinite(G).all(axis=1)]
    if len(G) < 2:
        return 0.0
    noise2 = float(np.sum(np.var(G, axis=0, ddof=1)) / len(G))
    signal2 = float(np.sum(G.mean(axis=0) ** 2))
    if noise2 <= 0:
        return np.inf if signal2 > 0 else 0.0
    return float(np.sqrt(max(signal2 / noise2 - 1.0, 0.0)))


