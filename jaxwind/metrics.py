"""Per-turbine criteria accumulated in the scan carry (docs/MODEL.md section 6).

Running sums are kept in two levels (a block sum folded into the total once per block), so
float32 sums over 10^5 steps stay accurate; maxima are kept directly. Memory is O(n_turbines).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Dict, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

SUM_KEYS = ("n", "abs_power_error", "torsion_rate_sq", "gen_speed_error_sq", "pitch_travel",
            "gen_power", "gen_power_sq", "pitch", "at_pitch_limit", "at_rate_limit", "at_torque_limit",
            "full_load", "region_switches")
MAX_KEYS = ("abs_power_error", "gen_speed", "abs_pitch_rate", "neg_gen_speed")  # neg: for the minimum

FLAG_REASONS = {
    0: "ok",
    1: "non-finite state",
    2: "rotor over-speed (above limits.rotor_speed_max_factor x rated)",
    3: "relative wind below the valid minimum",
    4: "tip-speed ratio above the valid maximum",
    5: "rotor stalled (speed at or below limits.rotor_speed_min): with the full-load torque law alone "
       "(no partial-load region) this happens when the wind stays below rated",
    6: "the Nussbaum gain changed sign (xi left its initial lobe of N)",
    7: "a controller state or output is not finite",
    8: "an adaptive state beyond its documented limit (the adaptive PID's |a_hat| > controllers.A_HAT_LIMIT)",
}

#: Per-turbine figures that describe the run's performance: NaN for a flagged run (its window was
#: cut short, so a partial figure would mislead); the flags, ``eval_time_s`` and the controller's
#: own statistics (``*_max_abs``, ``*_ultimate``, ``*_final``) stay.
CRITERIA_KEYS = ("C1", "C2", "C3", "gen_speed_rms_error", "max_overspeed", "min_speed_ratio", "pitch_travel_deg",
                 "max_pitch_rate_deg_s", "mean_power", "gen_power_std", "mean_pitch_deg",
                 "time_at_pitch_limit_s", "time_at_rate_limit_s", "time_at_torque_limit_s",
                 "time_full_load_s", "region_switches")


@dataclasses.dataclass(frozen=True)
class FailureEndpoint:
    """The one failure endpoint of every study (``jaxwind.analysis.failure_endpoint`` reads it): a run
    fails at the first of

    - a flag (``flag_time_s``, ``FLAG_REASONS``);
    - the generator speed above ``(1 + overspeed) x rated`` (``overspeed_time_s``; a study's
      ``thresholds.max_overspeed``, default 0.10);
    - in full load only, the generator speed held below ``low_speed_ratio x rated`` for more than
      ``low_speed_hold_s`` (``low_speed_time_s``: the instant the hold passes the limit; the engine
      records it in every region, the analysis counts it only where the wind is above rated).

    The engine records the three times per turbine inside the evaluation window (NaN: never); static
    (part of ``SimConfig``), so a change recompiles.
    """

    overspeed: float = 0.10  # fraction of the rated generator speed
    low_speed_ratio: float = 0.9  # fraction of the rated generator speed
    low_speed_hold_s: float = 60.0  # s

    def __post_init__(self):
        for name, lo, hi in (("overspeed", 0.0, math.inf), ("low_speed_ratio", 0.0, 1.0),
                             ("low_speed_hold_s", 0.0, math.inf)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo < v < hi):
                rng = f"> {lo:g}" if hi == math.inf else f"in ({lo:g}, {hi:g})"
                raise ValueError(f"endpoint field {name} must be a number {rng}, got {v!r}")


#: The times of the failure endpoint that the engine records per turbine (s; NaN: never).
ENDPOINT_KEYS = ("overspeed_time_s", "low_speed_time_s")


def blank_flagged(metrics: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """``metrics`` with the ``CRITERIA_KEYS`` of flagged turbines set to NaN."""
    flagged = np.asarray(metrics["flag_code"]) > 0
    out = dict(metrics)
    for k in CRITERIA_KEYS:
        if k in out:
            out[k] = np.where(flagged, np.nan, np.asarray(out[k], np.float64))
    return out


class Observation(NamedTuple):
    """Signals of one step, at the start of the step (true values, not measured)."""

    power_error: object  # Pg - P_rated, W
    torsion_rate: object  # dtheta = wr - wg/Ng, rad/s
    gen_speed_error: object  # wg - wg_rated, rad/s
    gen_speed: object  # rad/s
    pitch_deg: object
    pitch_rate_deg: object
    gen_power: object  # W
    at_pitch_limit: object  # bool
    at_rate_limit: object  # bool
    at_torque_limit: object  # bool
    full_load: object  # bool: the torque controller in region 2 (full load)
    region_switch: object  # bool: the torque controller changed region at this step
    gen_speed_ratio: object  # wg / wg_rated (-)


@jax.tree_util.register_pytree_node_class
class AuxStats(Mapping):
    """One statistic of every aux signal of a controller, one array ``(n, signals)`` (``keys_`` name
    the signals; None when there is none), read like a dict ``{signal: (n,)}``. The engine updates all the signals' statistic
    with one operation on one array: kept as one array per signal, each was a kernel of its own in
    every step, which recomputed the signal (the adaptive PID's core function, for one) from the
    step's inputs."""

    __slots__ = ("keys_", "array")

    def __init__(self, keys, array):
        self.keys_ = tuple(keys)
        self.array = array

    def __getitem__(self, key):
        return self.array[..., self.keys_.index(key)]

    def __iter__(self):
        return iter(self.keys_)

    def __len__(self):
        return len(self.keys_)

    def tree_flatten(self):
        return (self.array,), self.keys_

    @classmethod
    def tree_unflatten(cls, keys, children):
        return cls(keys, children[0])


class Accumulator(NamedTuple):
    total: Dict[str, object]
    block: Dict[str, object]
    maxima: Dict[str, object]
    aux_max: AuxStats  # max |aux| over the evaluation window
    aux_ult: AuxStats  # max |aux| over the ultimate-bound window
    aux_last: AuxStats  # last value
    endpoint: Dict[str, object]  # FailureEndpoint: first times (s, inf: not yet) and the running low-speed hold (s)


def init(n, dtype, aux_keys=()) -> Accumulator:
    z = jnp.zeros((n,), dtype)
    neg = jnp.full((n,), -jnp.inf, dtype)
    never = jnp.full((n,), jnp.inf, dtype)
    return Accumulator(
        total={k: z for k in SUM_KEYS},
        block={k: z for k in SUM_KEYS},
        maxima={k: neg for k in MAX_KEYS},
        # no array where there is no aux signal (an empty (n, 0) array loses its sharding over devices)
        aux_max=AuxStats(aux_keys, jnp.zeros((n, len(aux_keys)), dtype) if aux_keys else None),
        aux_ult=AuxStats(aux_keys, jnp.zeros((n, len(aux_keys)), dtype) if aux_keys else None),
        aux_last=AuxStats(aux_keys, jnp.zeros((n, len(aux_keys)), dtype) if aux_keys else None),
        endpoint={"overspeed_time_s": never, "low_speed_time_s": never, "low_speed_hold_s": z},
    )


def update(acc: Accumulator, obs: Observation, aux, in_eval, in_ult, alive, dt) -> Accumulator:
    """Fold one step in; ``in_eval``/``in_ult`` are scalar masks, ``alive`` per turbine."""
    w = (alive & in_eval)
    wf = w.astype(obs.gen_power.dtype)
    inc = {
        "n": wf,
        "abs_power_error": wf * jnp.abs(obs.power_error),
        "torsion_rate_sq": wf * obs.torsion_rate**2,
        "gen_speed_error_sq": wf * obs.gen_speed_error**2,
        "pitch_travel": wf * jnp.abs(obs.pitch_rate_deg) * dt,
        "gen_power": wf * obs.gen_power,
        # about the rated power, so that the float32 sum of squares keeps its digits
        "gen_power_sq": wf * (obs.power_error / 1e6) ** 2,
        "pitch": wf * obs.pitch_deg,
        "at_pitch_limit": wf * obs.at_pitch_limit,
        "at_rate_limit": wf * obs.at_rate_limit,
        "at_torque_limit": wf * obs.at_torque_limit,
        "full_load": wf * obs.full_load,
        "region_switches": wf * obs.region_switch,
    }
    block = {k: acc.block[k] + inc[k] for k in SUM_KEYS}
    cand = {"abs_power_error": jnp.abs(obs.power_error), "gen_speed": obs.gen_speed,
            "abs_pitch_rate": jnp.abs(obs.pitch_rate_deg), "neg_gen_speed": -obs.gen_speed}
    maxima = {k: jnp.where(w, jnp.maximum(acc.maxima[k], cand[k]), acc.maxima[k]) for k in MAX_KEYS}
    wu = alive & in_ult
    keys = acc.aux_max.keys_
    aux_max, aux_ult, aux_last = acc.aux_max, acc.aux_ult, acc.aux_last
    if keys:  # every signal's statistic in one operation on (n, signals)
        a = jnp.stack([aux[k] for k in keys], axis=-1)
        mag = jnp.abs(a)
        aux_max = AuxStats(keys, jnp.where(w[..., None], jnp.maximum(aux_max.array, mag), aux_max.array))
        aux_ult = AuxStats(keys, jnp.where(wu[..., None], jnp.maximum(aux_ult.array, mag), aux_ult.array))
        aux_last = AuxStats(keys, jnp.where(alive[..., None], a, aux_last.array))
    return Accumulator(acc.total, block, maxima, aux_max, aux_ult, aux_last, acc.endpoint)


def update_endpoint(acc: Accumulator, obs: Observation, t, counted, endpoint: FailureEndpoint, dt) -> Accumulator:
    """The endpoint's times with the step at ``t`` folded in (``counted``: alive and in the evaluation
    window): the first over-speed above ``1 + endpoint.overspeed``, the hold below
    ``endpoint.low_speed_ratio`` (reset when the speed comes back) and the first time it passes
    ``endpoint.low_speed_hold_s``."""
    e = acc.endpoint
    over = counted & (obs.gen_speed_ratio > 1.0 + endpoint.overspeed) & jnp.isinf(e["overspeed_time_s"])
    slow = obs.gen_speed_ratio < endpoint.low_speed_ratio
    hold = jnp.where(counted, jnp.where(slow, e["low_speed_hold_s"] + dt, 0.0), e["low_speed_hold_s"])
    held = counted & (hold > endpoint.low_speed_hold_s) & jnp.isinf(e["low_speed_time_s"])
    return acc._replace(endpoint={"overspeed_time_s": jnp.where(over, t, e["overspeed_time_s"]),
                                  "low_speed_time_s": jnp.where(held, t, e["low_speed_time_s"]),
                                  "low_speed_hold_s": hold})


def fold_block(acc: Accumulator) -> Accumulator:
    """Add the block sums to the totals and reset them (once per block)."""
    total = {k: acc.total[k] + acc.block[k] for k in SUM_KEYS}
    block = {k: jnp.zeros_like(v) for k, v in acc.block.items()}
    return acc._replace(total=total, block=block)


def safe_sqrt(x, xp=jnp):
    """``sqrt(x)`` for ``x >= 0`` whose gradient at 0 is 0 instead of infinite (NaN stays NaN)."""
    pos = x > 0
    return xp.where(pos, xp.sqrt(xp.where(pos, x, 1.0)), 0.0 * x)


#: The figures of ``criteria``.
CRITERIA = ("C1", "C2", "C3", "max_overspeed", "min_speed_ratio")


def criteria(total, maxima, rated_power, rated_gen_speed, xp=np) -> Dict[str, object]:
    """C1-C3 of eq. (34), the over-speed and the minimum speed from the accumulator's sums ``total``
    and ``maxima`` (docs/MODEL.md 6), with ``xp`` NumPy (the reported figures) or ``jax.numpy`` (traced
    and differentiable, ``simulation.traced_criteria``).

    ``C1 = mean|Pg - P_rated|/P_rated``; ``C2 = RMS(dtheta)`` (rad/s); ``C3 = max|Pg - P_rated|`` (W);
    ``max_overspeed = max(wg)/wg_rated - 1`` and ``min_speed_ratio = min(wg)/wg_rated``. With no step
    in the evaluation window the means divide by one step and the maxima are 0 (not -inf).
    """
    n = total["n"]
    some = n > 0
    steps = xp.maximum(n, 1.0)
    return {
        "C1": total["abs_power_error"] / steps / rated_power,
        "C2": safe_sqrt(total["torsion_rate_sq"] / steps, xp),
        "C3": xp.where(some, maxima["abs_power_error"], 0.0),
        "max_overspeed": xp.where(some, maxima["gen_speed"] / rated_gen_speed - 1.0, 0.0),
        "min_speed_ratio": xp.where(some, -maxima["neg_gen_speed"] / rated_gen_speed, 0.0),
    }


def finalize(acc: Accumulator, rated_power, rated_gen_speed, dt) -> Dict[str, np.ndarray]:
    """The per-turbine figures, as NumPy arrays of shape ``(n,)`` (float64).

    C1-C3, the max over-speed and the minimum generator speed (fractions of rated) from ``criteria``;
    plus the RMS generator-speed error (rad/s), pitch travel (deg), max pitch rate (deg/s), mean power
    (W), its standard deviation (W) and mean pitch (deg), times at the limits (s), the time in full
    load (region 2, s), the number of switches of the torque controller's region and the failure
    endpoint's times ``ENDPOINT_KEYS`` (s, NaN: never; ``FailureEndpoint``).
    """
    t = {k: np.asarray(v, dtype=np.float64) for k, v in acc.total.items()}
    mx = {k: np.asarray(v, dtype=np.float64) for k, v in acc.maxima.items()}
    n = np.maximum(t["n"], 1.0)
    mean_error_mw = (t["gen_power"] / n - np.asarray(rated_power, float)) / 1e6
    crit = criteria(t, mx, np.asarray(rated_power, float), np.asarray(rated_gen_speed, float), np)
    out = {
        "C1": crit["C1"],
        "C2": crit["C2"],
        "C3": crit["C3"],
        "gen_speed_rms_error": np.sqrt(t["gen_speed_error_sq"] / n),
        "max_overspeed": crit["max_overspeed"],
        "min_speed_ratio": crit["min_speed_ratio"],
        "pitch_travel_deg": t["pitch_travel"],
        "max_pitch_rate_deg_s": np.where(t["n"] > 0, mx["abs_pitch_rate"], 0.0),
        "mean_power": t["gen_power"] / n,
        "gen_power_std": 1e6 * np.sqrt(np.maximum(t["gen_power_sq"] / n - mean_error_mw**2, 0.0)),
        "mean_pitch_deg": t["pitch"] / n,
        "time_at_pitch_limit_s": t["at_pitch_limit"] * dt,
        "time_at_rate_limit_s": t["at_rate_limit"] * dt,
        "time_at_torque_limit_s": t["at_torque_limit"] * dt,
        "time_full_load_s": t["full_load"] * dt,
        "region_switches": t["region_switches"],
        "eval_time_s": t["n"] * dt,
    }
    for k in ENDPOINT_KEYS:
        v = np.asarray(acc.endpoint[k], np.float64)
        out[k] = np.where(np.isfinite(v), v, np.nan)
    for k in acc.aux_max:
        out[f"{k}_max_abs"] = np.asarray(acc.aux_max[k], np.float64)
        out[f"{k}_ultimate"] = np.asarray(acc.aux_ult[k], np.float64)
        out[f"{k}_final"] = np.asarray(acc.aux_last[k], np.float64)
    return out
