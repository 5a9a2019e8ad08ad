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


# simulate_numba: the same model as one fused Numba kernel. The kernel's functions are plain Python
# here (numba is imported only when simulate_numba is first called); _numba_setup compiles each with
# numba.njit and rebinds its module-level name to the compiled dispatcher, so that the kernels call
# each other through globals (not closures) and Numba's on-disk cache (cache=True) finds them again in
# a later process. One scalar turbine at a time, in the NumPy code's operation order (no fastmath, the
# same association of every product and sum), so that the two agree to rounding.

_NUMBA_FUNCS = {}  # name -> numba.njit options, in the order they are compiled (callees first)
_NUMBA_READY = False
_prange = range  # numba.prange once compiled


def _numba_function(**options):
    def register(f):
        _NUMBA_FUNCS[f.__name__] = options
        return f
    return register


def _numba_setup():
    global _NUMBA_READY, _prange
    if _NUMBA_READY:
        return
    try:
        import numba
    except ImportError as e:
        raise ImportError("jaxwind.reference.simulate_numba needs Numba: pip install numba "
                          "(or pip install 'jaxwind[bench]')") from e
    module = globals()
    _prange = numba.prange
    for name, options in _NUMBA_FUNCS.items():
        module[name] = numba.njit(cache=True, **options)(module[name])
    _NUMBA_READY = True


@_numba_function()
def _nb_cp(lam, beta):
    b = max(beta, 0.0)
    inv = 1.0 / (lam + 0.08 * b) - 0.035 / (b * b * b + 1.0)  # NumPy's b**3 is pow(b, 3): 1 ulp apart
    return 0.5176 * (116.0 * inv - 0.4 * b - 5.0) * math.exp(-21.0 * inv) + 0.0068 * lam


@_numba_function()
def _nb_ct(c):
    c = min(max(c, 0.0), 16.0 / 27.0)
    a = 2.0 / 3.0 - 2.0 / 3.0 * math.cos(math.acos(1.0 - 27.0 * c / 8.0) / 3.0)
    return 4.0 * a * (1.0 - a)


@_numba_function()
def _nb_rhs(wr, wg, th, xt, vt, tg, beta, db, v, beta_u, tg_ref):
    """``rhs`` for one turbine: the eight derivatives as a tuple."""
    vr = max(v - vt, 0.1)
    lam = R * max(wr, 1e-3) / vr
    c = _nb_cp(lam, beta)
    q = 0.5 * RHO * math.pi * R**2 * (vr * vr)
    ta = q * R * c / lam
    ft = q * _nb_ct(c)
    dwr = (ta - KDT * th - (BR + BDT) * wr + BDT * wg / NG) / JR
    dwg = (ETA_DT * KDT * th / NG + ETA_DT * BDT * wr / NG - (BG + ETA_DT * BDT / NG**2) * wg - tg) / JG
    dth = wr - wg / NG
    dvt = (ft - BT * vt - KT * xt) / MT
    dtg = min(max(AG * (tg_ref - tg), -DTG_MAX), DTG_MAX)
    if (tg >= TG_MAX and dtg > 0) or (tg <= 0 and dtg < 0):
        dtg = 0.0
    rate = min(max(db, -RATE_MAX), RATE_MAX)
    up = beta >= BETA_MAX
    lo = beta <= BETA_MIN
    dbeta = 0.0 if (up and rate > 0) or (lo and rate < 0) else rate
    ddb = -WN**2 * (beta - beta_u) - 2 * WN * XI * db
    if ((db >= RATE_MAX and ddb > 0) or (db <= -RATE_MAX and ddb < 0)
            or (up and ddb > 0 and rate >= 0) or (lo and ddb < 0 and rate <= 0)):
        ddb = 0.0
    return dwr, dwg, dth, vt, dvt, dtg, dbeta, ddb


@_numba_function()
def _nb_turbine(i, x0, v, kp, ki, integ0, use_fixed, fixed, use_pf, a_pitch, use_tf, a_torque, regions, full0,
                kopt, w_up, n_steps, dt, x_out, abs_err, max_err, pg0):
    """Turbine ``i`` over ``n_steps``: the state in local scalars, the outputs written at the end."""
    h2 = 0.5 * dt
    h6 = dt / 6.0
    wr, wg, th, xt, vt, tg, beta, db = (x0[0, i], x0[1, i], x0[2, i], x0[3, i], x0[4, i], x0[5, i],
                                        x0[6, i], x0[7, i])
    vi, kpi, kii, integ, full = v[i], kp[i], ki[i], integ0[i], full0[i]
    i_lo, i_hi = BETA_MIN / kii, BETA_MAX / kii
    wfp = wg
    wft = wg
    sum_err = 0.0
    top_err = 0.0
    for k in range(n_steps):
        pg = ETA_G * wg * tg
        err = abs(pg - P_RATED)
        sum_err += err
        top_err = max(top_err, err)
        if i == 0:
            pg0[k] = pg
        wfp = wfp + a_pitch * (wg - wfp) if use_pf else wg
        wft = wft + a_torque * (wg - wft) if use_tf else wg
        if use_fixed:
            beta_ref = fixed[i]
        else:
            e = wfp - WG_RATED
            beta_ref = min(max(kpi * e + kii * integ, BETA_MIN), BETA_MAX)
            integ = min(max(integ + dt * e, i_lo), i_hi)
        if regions:
            full = wft >= WG_RATED - 15.0 if full else wft >= w_up
            tg_law = P_RATED / (ETA_G * max(wft, 1e-3)) if full else kopt * (wft * wft)
        else:
            tg_law = P_RATED / (ETA_G * max(wft, 1e-3))
        tg_ref = min(max(tg_law, 0.0), TG_MAX)
        a0, a1, a2, a3, a4, a5, a6, a7 = _nb_rhs(wr, wg, th, xt, vt, tg, beta, db, vi, beta_ref, tg_ref)
        b0, b1, b2, b3, b4, b5, b6, b7 = _nb_rhs(
            wr + h2 * a0, wg + h2 * a1, th + h2 * a2, xt + h2 * a3, vt + h2 * a4, tg + h2 * a5,
            beta + h2 * a6, db + h2 * a7, vi, beta_ref, tg_ref)
        c0, c1, c2, c3, c4, c5, c6, c7 = _nb_rhs(
            wr + h2 * b0, wg + h2 * b1, th + h2 * b2, xt + h2 * b3, vt + h2 * b4, tg + h2 * b5,
            beta + h2 * b6, db + h2 * b7, vi, beta_ref, tg_ref)
        d0, d1, d2, d3, d4, d5, d6, d7 = _nb_rhs(
            wr + dt * c0, wg + dt * c1, th + dt * c2, xt + dt * c3, vt + dt * c4, tg + dt * c5,
            beta + dt * c6, db + dt * c7, vi, beta_ref, tg_ref)
        wr = wr + h6 * (a0 + 2 * b0 + 2 * c0 + d0)
        wg = wg + h6 * (a1 + 2 * b1 + 2 * c1 + d1)
        th = th + h6 * (a2 + 2 * b2 + 2 * c2 + d2)
        xt = xt + h6 * (a3 + 2 * b3 + 2 * c3 + d3)
        vt = vt + h6 * (a4 + 2 * b4 + 2 * c4 + d4)
        tg = tg + h6 * (a5 + 2 * b5 + 2 * c5 + d5)
        beta = beta + h6 * (a6 + 2 * b6 + 2 * c6 + d6)
        db = db + h6 * (a7 + 2 * b7 + 2 * c7 + d7)
        beta = min(max(beta, BETA_MIN), BETA_MAX)
        db = min(max(db, -RATE_MAX), RATE_MAX)
        if (beta >= BETA_MAX and db > 0) or (beta <= BETA_MIN and db < 0):
            db = 0.0
        tg = min(max(tg, 0.0), TG_MAX)
    x_out[0, i], x_out[1, i], x_out[2, i], x_out[3, i] = wr, wg, th, xt
    x_out[4, i], x_out[5, i], x_out[6, i], x_out[7, i] = vt, tg, beta, db
    abs_err[i] = sum_err
    max_err[i] = top_err


@_numba_function(parallel=True)
def _nb_kernel_parallel(x0, v, kp, ki, integ0, use_fixed, fixed, use_pf, a_pitch, use_tf, a_torque, regions, full0,
                        kopt, w_up, n_steps, dt, x_out, abs_err, max_err, pg0):
    """The turbines over ``prange`` threads."""
    for i in _prange(x0.shape[1]):
        _nb_turbine(i, x0, v, kp, ki, integ0, use_fixed, fixed, use_pf, a_pitch, use_tf, a_torque, regions, full0,
                    kopt, w_up, n_steps, dt, x_out, abs_err, max_err, pg0)


@_numba_function()
def _nb_kernel_serial(x0, v, kp, ki, integ0, use_fixed, fixed, use_pf, a_pitch, use_tf, a_torque, regions, full0,
                      kopt, w_up, n_steps, dt, x_out, abs_err, max_err, pg0):
    """The turbines one after another in this thread (its own function: its own cache entry)."""
    for i in range(x0.shape[1]):
        _nb_turbine(i, x0, v, kp, ki, integ0, use_fixed, fixed, use_pf, a_pitch, use_tf, a_torque, regions, full0,
                    kopt, w_up, n_steps, dt, x_out, abs_err, max_err, pg0)


def simulate_numba(x0, wind_speed, n_steps, dt=0.01, kp=4.0, ki=1.0, integral0=None, fixed_pitch=None,
                   pitch_filter_hz=None, torque_filter_hz=None, regions=False, full_load0=None, *, parallel=True):
    """``simulate_numpy`` as one fused Numba kernel: the same arguments, model and returned values
    (final state, C1, C3, turbine 0's generator power), one turbine at a time in scalar local state
    (the loop over turbines outside, over ``numba.prange`` threads when ``parallel`` and there is more
    than one turbine; the time loop inside; no arrays per step); both kernels give the same bits. Needs Numba (``pip install numba``, the ``bench`` extra); the kernel
    compiles on the first call and is cached on disk (``cache=True``) for later processes."""
    _numba_setup()
    x = np.array(x0, dtype=np.float64, order="C")
    n = x.shape[1]
    kernel = _nb_kernel_parallel if parallel and n > 1 else _nb_kernel_serial  # one turbine: nothing to share
    n_steps = int(n_steps)

    def per_turbine(a, dtype=np.float64):  # a writable copy: one compiled signature for every caller
        return np.array(np.broadcast_to(np.asarray(a, dtype=dtype), (n,)), dtype=dtype, order="C")

    kp_a, ki_a = per_turbine(kp), per_turbine(ki)
    integ = per_turbine(integral0) if integral0 is not None else x[6] / ki_a
    fixed = per_turbine(0.0 if fixed_pitch is None else fixed_pitch)
    full = np.ones(n, np.bool_) if full_load0 is None else per_turbine(full_load0, np.bool_)
    kopt = optimal_gain()
    w_up = min(WG_RATED, (P_RATED / (ETA_G * kopt)) ** (1.0 / 3.0))
    a_pitch = 0.0 if pitch_filter_hz is None else 1.0 - math.exp(-2 * math.pi * pitch_filter_hz * dt)
    a_torque = 0.0 if torque_filter_hz is None else 1.0 - math.exp(-2 * math.pi * torque_filter_hz * dt)
    x_out, abs_err, max_err = np.empty_like(x), np.empty(n), np.empty(n)
    pg0 = np.empty(n_steps)
    kernel(x, per_turbine(wind_speed), kp_a, ki_a, integ, fixed_pitch is not None, fixed,
           pitch_filter_hz is not None, float(a_pitch), torque_filter_hz is not None, float(a_torque),
           bool(regions), full, float(kopt), float(w_up), n_steps, float(dt), x_out, abs_err, max_err, pg0)
    return x_out, abs_err / n_steps / P_RATED, max_err, pg0
