"""Tuning of any controller's design values through the simulator, against equal-budget baselines.

Every tunable component declares its design values and their ranges in a class attribute
``tunable = {"field": (low, high), ...}`` (positive values, searched in log space): the pitch
controllers (``AdaptivePID``: lam, sigma0, sigma1, lD0; ``IBC``: kp, ki; ``MFOPID``: kp, ki, kd)
and the torque controller (``TorqueController``: filter_hz, named ``torque.filter_hz`` here). A
user's controller takes part by declaring the same attribute.

The objective (docs/how-to/tuning.md), per turbine ``j`` of a training batch, with each turbine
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
drift_horizon_s/T``, the drift margin of docs/concepts/criteria.md as a constraint).

The gradient (through the simulation: in forward mode, one tangent per design value carried beside
the run, up to ``objective.FORWARD_MODE_MAX_VALUES`` values, else in reverse mode, one backward pass
with each block of the scan and each step in it recomputed under ``jax.checkpoint``;
``gradient_mode``, :func:`per_turbine_value_and_grad`) steps by a trust region on the training risk (``step_rule = "trust-region"``: a normalised,
Adam-scaled step whose radius doubles after a step that lowers the risk and shrinks to a third
after one that does not; :func:`minimize_gradient_lockstep`) or by Adam (``"adam"``), non-finite
components zeroed, the log values projected on the box. ``segment_s`` takes the gradient over
segments of the horizon (truncated backpropagation: each segment's gradient is that of a run from
the forward run's state at its start, ``simulation.traced_criteria``'s ``segment_blocks``), which
keeps it informative where the full one explodes over long horizons (turbines that oscillate under
the faults). ``turbine_clip`` replaces the batch's mean gradient by a robust mean of the turbines' own
gradients (:func:`clipped_mean`; the per-turbine gradients are heavy-tailed). Horizons may grow during
the run (``horizons_s``, a curriculum).

Before it steps, the gradient method starts from the best of ``starts`` quasi-random designs
(``optimizers.quasi_random_starts``, one batch), checks its own gradient on ``gradcheck_turbines``
turbines against central differences and picks the precision and segment length whose cosine
reaches ``gradcheck_cosine`` (``gradient.check_gradient``), and its training batch grows from
``batch_min`` turbines (doubling, up to ``train_samples``) while the gradient's signal-to-noise ratio
from the per-turbine gradients of one backward pass is below ``snr_min`` (``gradient_method``).

Budgets are counted in forward-equivalents: one forward run of the ``train_samples`` training
turbines over the full horizon is 1; a gradient evaluation of ``m`` turbines over ``h`` costs
``(1 + c_b) m h/(N H)``, ``c_b`` the backward pass's cost in forward runs, the ratio of the medians
of ``cost_calls`` (at least 5) interleaved timed calls after compilation (``gradient.backward_cost``);
the multi-start's designs and the gradient check are counted too, and every row of
``tune_history.csv`` carries its wall time, a second budget. The
baselines see the same training batch and budget: random search (uniform in the log box), CMA-ES
(the ``cma`` package, optional extra ``tune``; initial step ``cma_sigma``), the Moth-Flame
Optimization of the paper (:class:`jaxwind.mfo.MothFlame`) and Optuna's TPE (``optuna``, extra
``tune``), each seeded on its own and evaluating a whole population as one batch of the engine
(ask/tell, so that several runs share a call: :class:`Replicas`,
:func:`minimize_population_lockstep`). Every method starts from, and can return, the starting
design. All are evaluated on held-out samples (other winds, faults and noise) with paired bootstrap
intervals of the per-turbine differences in ``R``, and screened (:func:`screen_designs`: every
closed-loop mode damped at every wind of the study, the held-out over-speed within its limit, the
adaptive PID's drift margin on 3,600 s runs): ``tune`` returns for each method its best design that
passes, or the start, with the reasons in ``tuned.json``.

The package, by concept (as optax splits its library):

- ``design``: what can be tuned (``tunable``, ``with_values``) and the ``[tune]`` table;
- ``objective``: the risk, its barrier and reference, the per-turbine gradients, their robust mean,
  smoothing and signal-to-noise ratio;
- ``batch``: prepared training and held-out batches (``Batch``, ``Replicas``);
- ``optimizers``: every method behind one ask/tell protocol (``GradientSteps`` for the gradient's step
  rules, ``RandomSearch``, ``CMA``, ``MFO``, ``TPE``) and the drivers that run them in lockstep;
- ``gradient``: the gradient check, the batch-size rule and the backward pass's cost;
- ``problem``, ``gradient_method``, ``tuner``: the tuner that spends one budget on every method;
- ``screen``: the screen of a tuned design; ``report``: the files a run writes.
"""

from __future__ import annotations

from ..study.schema import METHODS, TuneSpec  # the [tune] table, defined with the study schema
from .batch import _PARAMS, Batch, Replicas, _traced, _traced_jit  # noqa: F401
from .design import TORQUE_PREFIX, _check_parameters, _get, parse_tune, tunable, tunable_parameters, with_values  # noqa: F401
from .gradient import CHECK_SEGMENTS_S, backward_cost, check_gradient, cosine, next_batch_size
from .objective import (_soft, barrier, clip_turbine_gradients, clipped_mean, gradient_snr,  # noqa: F401
                        per_turbine_value_and_grad, reference_criteria, risk, smoothing_offsets, turbine_risk)
from .optimizers import (CMA, MFO, STEP_RULES, TPE, GradientSteps, RandomSearch, incumbents, minimize_cma,
                         minimize_gradient, minimize_gradient_lockstep, minimize_mfo, minimize_population_lockstep,
                         minimize_random, minimize_tpe, quasi_random_starts)
from .report import write_tuning
from .screen import SCREEN_FALLBACKS, SCREEN_MAX_WINDS, drift_margins, least_damping, screen_designs, study_winds
from .tuner import CHECKPOINTS, evaluate_designs, tune

__all__ = ["METHODS", "TuneSpec", "Batch", "Replicas", "TORQUE_PREFIX", "parse_tune", "tunable", "tunable_parameters",
           "with_values", "CHECK_SEGMENTS_S", "backward_cost", "check_gradient", "cosine", "next_batch_size", "barrier",
           "clip_turbine_gradients", "clipped_mean", "gradient_snr", "per_turbine_value_and_grad",
           "reference_criteria", "risk", "smoothing_offsets", "turbine_risk", "CMA", "MFO", "STEP_RULES", "TPE",
           "GradientSteps", "RandomSearch", "incumbents", "minimize_cma", "minimize_gradient",
           "minimize_gradient_lockstep", "minimize_mfo", "minimize_population_lockstep", "minimize_random",
           "minimize_tpe", "quasi_random_starts", "write_tuning", "SCREEN_FALLBACKS", "SCREEN_MAX_WINDS",
           "drift_margins", "least_damping", "screen_designs", "study_winds", "CHECKPOINTS", "evaluate_designs", "tune"]
