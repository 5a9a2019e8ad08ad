"""The screen of a tuned design (docs/how-to/tuning.md): every closed-loop mode damped at every wind of the
study, the held-out over-speed within its limit, and the adaptive PID's drift margin on 3,600 s runs."""

from __future__ import annotations

import jax
import numpy as np
import pandas as pd

from .design import with_values


# --------------------------------------------------------------------------------------------
# The screen of a tuned design
# --------------------------------------------------------------------------------------------
#: the further designs of a method (by training risk) screened when its best fails
SCREEN_FALLBACKS = 4
#: the most winds of a screen's linearisation (a grid of 1 m/s over the study's winds, thinned to this)
SCREEN_MAX_WINDS = 23


def study_winds(study) -> np.ndarray:
    """The mean winds of a screen (m/s): every 1 m/s over the range the study draws (its ends
    included), at most ``SCREEN_MAX_WINDS``; the study's one wind where it is fixed."""
    from ..study.schema import INPUTS

    d = study.inputs.get("wind_speed")
    if d is None or not d.is_random:
        return np.array([float(d.args[0]) if d is not None else float(INPUTS["wind_speed"][0])])
    w = np.asarray(d.sample(np.linspace(0.0, 1.0 - 1e-12, 2001)), float)
    lo, hi = float(w.min()), float(w.max())
    grid = np.unique(np.round(np.r_[lo, np.arange(np.ceil(lo), hi), hi], 6))
    return grid if grid.size <= SCREEN_MAX_WINDS else np.linspace(lo, hi, SCREEN_MAX_WINDS)


def least_damping(study, spec_ctrl, names, xs, winds) -> list:
    """For each design ``xs[k]`` (log values of ``names``): ``(damping, wind, label)`` of its least
    damped closed-loop mode over ``winds`` (``jaxwind.modes``, float64; the adaptive PID's neutral
    mode of ``xi``, its slow drift that the drift margin judges, left out)."""
    from ..modes import closed_loop_jacobians, discrete_modes

    xs = np.atleast_2d(np.asarray(xs, float))
    k, w = len(xs), len(winds)
    with jax.enable_x64(True):
        base = spec_ctrl.build()
        torque0 = study.torque_controller()
        vals = {n: np.repeat(np.exp(xs[:, i]), w) for i, n in enumerate(names)}
        ctrl, torque = with_values(base, torque0, vals)
        a, state_names, _ = closed_loop_jacobians(ctrl, np.tile(np.asarray(winds, float), k), torque=torque)
    out = []
    for i in range(k):
        worst = (np.inf, np.nan, "")
        for j in range(w):
            t = discrete_modes(a[i * w + j], 0.01, state_names)
            t = t[t.dominant_state != "pitch_ctrl.xi_offset"]
            r = t.loc[t.damping_ratio.idxmin()]
            if r.damping_ratio < worst[0]:
                worst = (float(r.damping_ratio), float(winds[j]), str(r.label))
        out.append(worst)
    return out


def drift_margins(study, spec_ctrl, names, xs, rows, duration_s: float = 3600.0) -> np.ndarray:
    """The smallest drift margin of ``xi`` (s, ``AdaptivePID.derived_metrics``) of each design
    ``xs[k]`` over ``rows``, each run ``duration_s`` long (all designs in one batch)."""
    from ..simulation import simulate
    from ..study import build_inputs, sim_config

    xs = np.atleast_2d(np.asarray(xs, float))
    k, n = len(xs), len(rows)
    tiled = pd.concat([rows] * k, ignore_index=True)
    inputs = build_inputs(study, tiled, spec_ctrl)
    vals = {nm: np.repeat(np.exp(xs[:, i]), n) for i, nm in enumerate(names)}
    ctrl, torque = with_values(inputs.controller, inputs.torque, vals)
    cfg = sim_config(study, duration_s=duration_s, loads=False, eval_start_s=min(study.eval_start_s, 0.5 * duration_s))
    res = simulate(ctrl, inputs.wind, torque=torque, faults=inputs.faults, params=inputs.params, config=cfg,
                   key=study.seed, turbine_ids=tiled["wind_seed"].to_numpy())
    return np.asarray(res.metrics["xi_drift_margin_s"], float).reshape(k, n).min(axis=1)


def screen_designs(study, spec, spec_ctrl, names, xs, held_out, start_held_out, drift_rows) -> list:
    """The screen of each design ``xs[k]`` (docs/how-to/tuning.md): (i) every closed-loop mode damped
    (damping ratio > 0) at every wind of :func:`study_winds`; (ii) its largest over-speed on the
    held-out turbines (``held_out[k]``, the criteria of :func:`evaluate_designs`) within
    ``spec.overspeed_margin``, or, where the start already exceeds it, not above the start's, and
    no held-out run flagged; (iii) for a controller with a drift margin (the adaptive PID), a margin
    of at least ``spec.drift_horizon_s`` in every ``drift_rows`` run of 3,600 s. Returns one record
    per design: ``passed``, ``reasons`` and the figures."""
    winds = study_winds(study)
    damp = least_damping(study, spec_ctrl, names, xs, winds)
    start_over = float(np.nanmax(np.asarray(start_held_out["max_overspeed"], float)))
    limit = max(spec.overspeed_margin, start_over)
    has_drift = hasattr(spec_ctrl.build(), "margin_used")
    margins = drift_margins(study, spec_ctrl, names, xs, drift_rows) if has_drift else None
    out = []
    for i, x in enumerate(np.atleast_2d(xs)):
        tr = held_out[i]
        over = float(np.nanmax(np.asarray(tr["max_overspeed"], float)))
        flagged = int(np.sum(np.asarray(tr["flag_code"]) > 0))
        reasons = []
        if not damp[i][0] > 0:
            reasons.append(f"a closed-loop mode is not damped: damping ratio {damp[i][0]:.3g} ({damp[i][2]}) at "
                           f"{damp[i][1]:g} m/s")
        if over > limit + 1e-12:
            reasons.append(f"held-out over-speed {100 * over:.3g} % above the limit {100 * limit:.3g} %")
        if flagged:
            reasons.append(f"{flagged} held-out run(s) flagged")
        rec = {"passed": not reasons, "reasons": reasons, "min_damping_ratio": damp[i][0],
               "least_damped_wind_m_s": damp[i][1], "least_damped_mode": damp[i][2],
               "held_out_max_overspeed": over, "overspeed_limit": limit, "held_out_flagged": flagged,
               "winds_m_s": [float(v) for v in winds]}
        if has_drift:
            m = float(margins[i])
            rec["min_drift_margin_h"] = m / 3600.0
            if not m >= spec.drift_horizon_s:
                reasons.append(f"drift margin {m / 3600:.3g} h below {spec.drift_horizon_s / 3600:g} h "
                               f"(3,600 s runs of {len(drift_rows)} held-out turbines)")
                rec["passed"] = False
        out.append(rec)
    return out

