"""An independent NumPy implementation of the plant and the IBC, written directly from docs/MODEL.md.

It shares no code with the JAX engine (its own Cp, closed-form actuator-disk Ct, RK4 and limits)
and steps all turbines together in a Python time loop, as a user would write by hand. The tests use
it as an independent solution and ``studies/bench_engine.py`` as the speed baseline. No noise,
no faults: constant per-turbine wind, the IBC with fixed gains (or a fixed pitch), optionally with
a first-order speed filter, and the torque controller of docs/MODEL.md 4.0 (speed filter, region 1
``Kopt*wf**2`` and the constant-power law with the benchmark's switching) or the constant-power law
on the raw speed alone.
"""

from __future__ import annotations

import math

import numpy as np

# docs/MODEL.md 1.7 and the [choice] values of 1.2, 1.4, 1.5
R, RHO = 57.5, 1.225
JR, JG, KDT, BDT, BR, BG = 55e6, 390.0, 2.7e9, 775.49, 7.11, 45.6
NG, ETA_DT, ETA_G = 95.0, 0.97, 0.98
P_RATED, WG_RATED = 4.8e6, 162.0
TG_RATED = P_RATED / (ETA_G * WG_RATED)
TG_MAX, DTG_MAX, AG = 1.2 * TG_RATED, 15e3, 50.0
MT = 4.0e5
KT = MT * (2 * math.pi * 0.32) ** 2
BT = 2 * 0.01 * MT * 2 * math.pi * 0.32
WN, XI = 11.11, 0.6
BETA_MIN, BETA_MAX, RATE_MAX = -2.0, 90.0, 8.0


def cp(lam, beta):
    b = np.maximum(beta, 0.0)  # jaxwind's documented floor of the formula's pitch (FormulaRotor)
    inv = 1.0 / (lam + 0.08 * b) - 0.035 / (b**3 + 1.0)
    return 0.5176 * (116.0 * inv - 0.4 * b - 5.0) * np.exp(-21.0 * inv) + 0.0068 * lam


def ct(c):
    c = np.clip(c, 0.0, 16.0 / 27.0)
    a = 2.0 / 3.0 - 2.0 / 3.0 * np.cos(np.arccos(1.0 - 27.0 * c / 8.0) / 3.0)
    return 4.0 * a * (1.0 - a)


def rhs(x, v, beta_u, tg_ref):
    """x rows: wr, wg, theta, xt, vt, tg, beta, dbeta."""
    wr, wg, th, xt, vt, tg, beta, db = x
    vr = np.maximum(v - vt, 0.1)
    lam = R * np.maximum(wr, 1e-3) / vr
    c = cp(lam, beta)
    q = 0.5 * RHO * math.pi * R**2 * vr**2
    ta = q * R * c / lam
    ft = q * ct(c)
    dwr = (ta - KDT * th - (BR + BDT) * wr + BDT * wg / NG) / JR
    dwg = (ETA_DT * KDT * th / NG + ETA_DT * BDT * wr / NG - (BG + ETA_DT * BDT / NG**2) * wg - tg) / JG
    dth = wr - wg / NG
    dvt = (ft - BT * vt - KT * xt) / MT
    dtg = np.clip(AG * (tg_ref - tg), -DTG_MAX, DTG_MAX)
    dtg = np.where(((tg >= TG_MAX) & (dtg > 0)) | ((tg <= 0) & (dtg < 0)), 0.0, dtg)
    rate = np.clip(db, -RATE_MAX, RATE_MAX)
    up, lo = beta >= BETA_MAX, beta <= BETA_MIN
    dbeta = np.where((up & (rate > 0)) | (lo & (rate < 0)), 0.0, rate)
    ddb = -WN**2 * (beta - beta_u) - 2 * WN * XI * db
    ddb = np.where(((db >= RATE_MAX) & (ddb > 0)) | ((db <= -RATE_MAX) & (ddb < 0))
                   | (up & (ddb > 0) & (rate >= 0)) | (lo & (ddb < 0) & (rate <= 0)), 0.0, ddb)
    return np.stack([dwr, dwg, dth, vt, dvt, dtg, dbeta, ddb])


def optimal_gain():
    """Kopt = eta_dt*0.5*rho*pi*R**5*Cp_max/(lam_opt**3*Ng**3) from this module's Cp (grid search)."""
    lam = np.linspace(4.0, 12.0, 8001)
    k = int(np.argmax(cp(lam, 0.0)))
    lam = np.linspace(lam[k] - 1e-3, lam[k] + 1e-3, 20001)  # to 1e-7 around the coarse maximum
    c = cp(lam, 0.0)
    k = int(np.argmax(c))
    return ETA_DT * 0.5 * RHO * math.pi * R**5 * c[k] / (lam[k] ** 3 * NG**3)


def simulate_numpy(x0, wind_speed, n_steps, dt=0.01, kp=4.0, ki=1.0, integral0=None, fixed_pitch=None,
                   pitch_filter_hz=None, torque_filter_hz=None, regions=False, full_load0=None):
    """Step ``x0`` (8, n) for ``n_steps`` with the IBC (or a fixed pitch); returns the final state,
    C1 and C3 over the run, and the generator-power history of turbine 0. ``pitch_filter_hz`` and
    ``torque_filter_hz`` low-pass the speed that each controller reads (``None``: raw); ``regions``
    switches between ``Kopt*wf**2`` and constant power (hysteresis 15 rad/s), starting in full load
    where ``full_load0`` says (default: everywhere)."""
    x = np.array(x0, dtype=float)
    integ = np.array(integral0, dtype=float) if integral0 is not None else x[6] / ki
    abs_err = np.zeros(x.shape[1])
    max_err = np.zeros(x.shape[1])
    pg0 = np.empty(n_steps)
    kopt = optimal_gain()
    w_up = min(WG_RATED, (P_RATED / (ETA_G * kopt)) ** (1.0 / 3.0))
    full = np.ones(x.shape[1], bool) if full_load0 is None else np.array(full_load0, bool)
    wf_pitch = x[1].copy()
    wf_torque = x[1].copy()
    a_pitch = 0.0 if pitch_filter_hz is None else 1.0 - math.exp(-2 * math.pi * pitch_filter_hz * dt)
    a_torque = 0.0 if torque_filter_hz is None else 1.0 - math.exp(-2 * math.pi * torque_filter_hz * dt)
    for k in range(n_steps):
        wg = x[1]
        pg = ETA_G * wg * x[5]
        abs_err += np.abs(pg - P_RATED)
        max_err = np.maximum(max_err, np.abs(pg - P_RATED))
        pg0[k] = pg[0]
        wf_pitch = wg if pitch_filter_hz is None else wf_pitch + a_pitch * (wg - wf_pitch)
        wf_torque = wg if torque_filter_hz is None else wf_torque + a_torque * (wg - wf_torque)
        if fixed_pitch is None:
            e = wf_pitch - WG_RATED
            beta_ref = np.clip(kp * e + ki * integ, BETA_MIN, BETA_MAX)
            integ = np.clip(integ + dt * e, BETA_MIN / ki, BETA_MAX / ki)
        else:
            beta_ref = np.broadcast_to(fixed_pitch, wg.shape)
        if regions:
            full = np.where(full, wf_torque >= WG_RATED - 15.0, wf_torque >= w_up)
            tg_law = np.where(full, P_RATED / (ETA_G * np.maximum(wf_torque, 1e-3)), kopt * wf_torque**2)
        else:
            tg_law = P_RATED / (ETA_G * np.maximum(wf_torque, 1e-3))
        tg_ref = np.clip(tg_law, 0.0, TG_MAX)
        k1 = rhs(x, wind_speed, beta_ref, tg_ref)
        k2 = rhs(x + 0.5 * dt * k1, wind_speed, beta_ref, tg_ref)
        k3 = rhs(x + 0.5 * dt * k2, wind_speed, beta_ref, tg_ref)
        k4 = rhs(x + dt * k3, wind_speed, beta_ref, tg_ref)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x[6] = np.clip(x[6], BETA_MIN, BETA_MAX)
        x[7] = np.clip(x[7], -RATE_MAX, RATE_MAX)
        x[7] = np.where(((x[6] >= BETA_MAX) & (x[7] > 0)) | ((x[6] <= BETA_MIN) & (x[7] < 0)), 0.0, x[7])
        x[5] = np.clip(x[5], 0.0, TG_MAX)
    return x, abs_err / n_steps / P_RATED, max_err, pg0
