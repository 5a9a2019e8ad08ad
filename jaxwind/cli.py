"""Command line: a thin layer over the public API (``jaxwind --help``)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np


def _number(name, positive=False):
    """An argparse type: a finite float (``> 0`` if ``positive``), with an error naming the flag."""

    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(v) or (positive and v <= 0):
            need = "a finite number > 0" if positive else "finite"
            raise argparse.ArgumentTypeError(f"{name} must be {need}, got {text!r}")
        return v

    return parse


def _positive(name):
    return _number(name, positive=True)


def _finite(name):
    return _number(name)


def _number_or_none(name, positive=True):
    """An argparse type: a finite number (``> 0`` if ``positive``) or ``none`` (-> None)."""
    number = _number(name, positive=positive)

    def parse(text):
        if text.strip().lower() in ("none", "raw", "off"):
            return None
        return number(text)

    return parse


def _add_controller_options(p):
    """Options that choose and configure the pitch and torque controllers (simulate, modes)."""
    from .controllers import CONTROLLERS
    from .torque import FULL_LOAD_LAWS

    c = p.add_argument_group("pitch controller")
    c.add_argument("--controller", choices=sorted(CONTROLLERS), default="ibc",
                   help="pitch controller (default: ibc, the credible baseline IBC)")
    c.add_argument("--pitch-deg", type=_finite("--pitch-deg"), default=None,
                   help="fixed-pitch command in deg (default: the trim pitch of the initial wind)")
    c.add_argument("--kp", type=_number("--kp"), default=None, help="ibc/mfo-pid proportional gain, deg/(rad/s)")
    c.add_argument("--ki", type=_positive("--ki"), default=None, help="ibc/mfo-pid integral gain, deg/(rad/s)/s")
    c.add_argument("--kd", type=_number("--kd"), default=None, help="mfo-pid derivative gain, deg/(rad/s^2)")
    c.add_argument("--pitch-filter-hz", type=_number_or_none("--pitch-filter-hz"), default=argparse.SUPPRESS,
                   help="ibc: low-pass corner on the speed the pitch loop reads, Hz, or 'none' for the raw "
                        "sensor (default 1)")
    c.add_argument("--gain-schedule", action=argparse.BooleanOptionalAction, default=None,
                   help="ibc: scale kp, ki with dTa/dbeta along the trim (default: on)")
    c.add_argument("--schedule-reference", choices=("benchmark", "rotor"), default=None,
                   help="ibc: normalise the schedule to the benchmark's dTa/dbeta at 18 m/s (default: kp, ki "
                        "keep their loop gain on any rotor) or to the rotor's own")
    for name, unit in (("lam", "1/s"), ("lD0", "-"), ("sigma0", "1/s"), ("sigma1", "-")):
        c.add_argument(f"--{name}", type=_positive(f"--{name}"), default=None,
                       help=f"adaptive-pid design value {name} ({unit}; default: the package default)")
    from .controllers import ADAPTIVE_VARIANTS, DEFAULT_XI_DEADZONE

    c.add_argument("--variant", choices=ADAPTIVE_VARIANTS, default=None,
                   help="adaptive-pid: the paper's law (default) or a variant with anti-windup at the lower "
                        "pitch limit and/or a dead-zone of |Z| on the growth of xi")
    c.add_argument("--xi-deadzone", type=_positive("--xi-deadzone"), default=None,
                   help=f"adaptive-pid: the dead-zone of |Z| of the xi-deadzone variants (default {DEFAULT_XI_DEADZONE:g})")
    t = p.add_argument_group("generator torque controller (docs/MODEL.md 4.0)")
    t.add_argument("--torque-law", choices=FULL_LOAD_LAWS, default=None,
                   help="full-load law (default: constant-power)")
    t.add_argument("--torque-filter-hz", type=_number_or_none("--torque-filter-hz"), default=argparse.SUPPRESS,
                   help="low-pass corner on the speed the torque law reads, Hz, or 'none' (default 1)")
    t.add_argument("--no-regions", action="store_true", default=None,
                   help="the full-load law at every speed (no region 1; the paper's plant)")
    t.add_argument("--friction-compensation", action="store_true", default=None,
                   help="region 1: subtract the drivetrain friction from Kopt*w**2")
    t.add_argument("--kopt", type=_positive("--kopt"), default=None,
                   help="region-1 gain, N m s^2 (default: from the rotor in use)")
    t.add_argument("--drivetrain-damper", type=_number("--drivetrain-damper", positive=True), nargs="?",
                   const=1000.0, default=None, metavar="K",
                   help="add the drivetrain damper of gain K N m s/rad (default K 1000)")
    p.add_argument("--as-published", action="store_true",
                   help="the paper's plant and IBC: constant-power law on the raw speed at every operating "
                        "point, fixed-gain IBC on the raw speed (the pitch- and torque-controller options override it)")
    p.add_argument("--rotor-table", type=Path, default=None,
                   help="rotor Cp/Ct table (ROSCO Cp_Ct_Cq text or long CSV) instead of the formula")


def _add_run_options(p, *, default_duration):
    from .faults import PAPER_SCENARIOS

    _add_controller_options(p)
    w = p.add_mutually_exclusive_group()
    w.add_argument("--wind-speed", type=_finite("--wind-speed"), default=None,
                   help="constant (mean) wind speed, m/s (default 18)")
    w.add_argument("--wind-file", type=Path, default=None,
                   help="CSV with columns time_s, wind_speed")
    p.add_argument("--wind-interp", choices=("linear", "hold"), default="linear",
                   help="how a wind file is read between samples (default: linear)")
    p.add_argument("--turbulence", choices=("off", "A", "B", "C"), default="off",
                   help="IEC 61400-1 normal turbulence class around --wind-speed (default: off)")
    p.add_argument("--ti", type=_positive("--ti"), default=None,
                   help="explicit turbulence intensity in (0, 1] (overrides the class)")
    p.add_argument("--wind-model", choices=("spectral", "filter"), default="spectral",
                   help="turbulence synthesis: Kaimal spectrum by inverse FFT, or a shaping filter in the scan")
    p.add_argument("--rotor-average", action=argparse.BooleanOptionalAction, default=True,
                   help="turbulence as the rotor-effective wind (disk coherence), what the lumped rotor and "
                        "its controllers see (default); --no-rotor-average for the hub-point wind")
    p.add_argument("--faults", choices=PAPER_SCENARIOS, default="none",
                   help="fault scenario of the paper (docs/MODEL.md section 2)")
    p.add_argument("--duration", type=_positive("--duration"), default=default_duration, help="horizon, s")
    p.add_argument("--dt", type=_positive("--dt"), default=0.01, help="RK4 step, s (default 0.01)")
    p.add_argument("--control-dt", type=_positive("--control-dt"), default=None,
                   help="controller sample period, s (default 0.01, or --dt if larger)")
    p.add_argument("--no-noise", action="store_true", help="switch the sensor noise off")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and wind keys")
    p.add_argument("--record-every", type=_positive("--record-every"), default=None,
                   help="interval of the trajectory rows, s (default: every control step)")
    p.add_argument("--eval-start", type=float, default=0.0, help="start of the criteria window, s")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float64")
    p.add_argument("--out", type=Path, required=True, help="output folder")


def _params(args):
    import jaxwind as jw

    params = jw.default_params()
    if args.rotor_table is not None:
        params = params._replace(rotor=jw.load_rotor_table(args.rotor_table))
    return params


def _torque(args):
    """The generator torque controller of the options."""
    import jaxwind as jw

    kw = {}
    if args.torque_law is not None:
        kw["law"] = args.torque_law
    base = jw.TorqueController.as_published(**kw) if args.as_published else jw.TorqueController(**kw)
    values = {}
    if hasattr(args, "torque_filter_hz"):
        values["filter_hz"] = args.torque_filter_hz
    if args.no_regions:
        values["regions"] = False
    if args.friction_compensation:
        values["friction_compensation"] = True
    if args.kopt is not None:
        values["kopt"] = args.kopt
    if args.drivetrain_damper is not None:
        values["damper_gain"] = args.drivetrain_damper
    import dataclasses

    return dataclasses.replace(base, **values)


def _controller(args, params, torque, v0):
    """The pitch controller of the options; ``v0`` (m/s) gives a fixed pitch its default."""
    import jaxwind as jw
    from .controllers import CONTROLLERS

    kind = args.controller
    given = {k: getattr(args, k) for k in ("kp", "ki", "kd", "lam", "lD0", "sigma0", "sigma1")
             if getattr(args, k) is not None}
    accepts = {k: set(getattr(cls, "tunable", {})) for k, cls in CONTROLLERS.items()}
    bad = sorted(set(given) - accepts[kind])
    if bad:
        owners = sorted({k for k, names in accepts.items() if set(bad) & names})
        raise ValueError(f"--{'/--'.join(bad)} apply to --controller {'/'.join(owners)} only, not {kind}")
    adaptive_only = [f for f, v in (("--variant", args.variant is not None),
                                    ("--xi-deadzone", args.xi_deadzone is not None)) if v]
    if adaptive_only and kind != "adaptive-pid":
        raise ValueError(f"{'/'.join(adaptive_only)} apply to --controller adaptive-pid only")
    ibc_only = [f for f, v in (("--pitch-filter-hz", hasattr(args, "pitch_filter_hz")),
                               ("--gain-schedule", args.gain_schedule is not None),
                               ("--schedule-reference", args.schedule_reference is not None)) if v]
    if ibc_only and kind != "ibc":
        raise ValueError(f"{'/'.join(ibc_only)} apply to --controller ibc only")
    if kind == "fixed-pitch":
        pitch = args.pitch_deg
        lo, hi = float(params.pitch.min_deg), float(params.pitch.max_deg)
        if pitch is not None and not lo <= pitch <= hi:
            raise ValueError(f"--pitch-deg {pitch:g} is outside the actuator's range [pitch.min_deg, "
                             f"pitch.max_deg] = [{lo:g}, {hi:g}] deg")
        if pitch is None:
            pitch = float(jw.operating_point(params, [v0], torque).pitch_deg[0])
        return jw.FixedPitch(pitch_deg=pitch)
    if args.pitch_deg is not None:
        raise ValueError("--pitch-deg applies to --controller fixed-pitch only")
    if kind == "ibc":
        values = dict(given)
        if hasattr(args, "pitch_filter_hz"):
            values["speed_filter_hz"] = args.pitch_filter_hz
        if args.gain_schedule is not None:
            values["gain_schedule"] = args.gain_schedule
        if args.schedule_reference is not None:
            values["schedule_reference"] = args.schedule_reference
        return jw.IBC.paper(**values) if args.as_published else jw.IBC(**values)
    if kind == "adaptive-pid" and (args.variant is not None or args.xi_deadzone is not None):
        name = args.variant or "xi-deadzone"
        if args.xi_deadzone is not None and "xi-deadzone" not in name:
            raise ValueError(f"--xi-deadzone applies to the xi-deadzone variants, not --variant {name}")
        kw = {} if args.xi_deadzone is None else {"xi_deadzone": args.xi_deadzone}
        return jw.AdaptivePID.variant(name, **kw, **given)
    return CONTROLLERS[kind](**given)


def _build(args):
    """Controller, torque controller, wind, params, faults and config from parsed arguments."""
    import jaxwind as jw

    params = _params(args)
    turbulent = args.turbulence != "off" or args.ti is not None
    if args.wind_file is not None:
        if turbulent:
            raise ValueError("--turbulence/--ti take their mean from --wind-speed, not from --wind-file")
        wind = jw.load_wind_file(args.wind_file, interp=args.wind_interp)
        v0 = float(np.asarray(wind.wind_speed).reshape(-1)[0])
    else:
        v0 = 18.0 if args.wind_speed is None else args.wind_speed
        if v0 < 0:
            raise ValueError(f"--wind-speed must be >= 0 m/s, got {v0}")
        if turbulent:
            wind = jw.turbulent_wind(v0, turbulence=None if args.ti is not None else args.turbulence, ti=args.ti,
                                     model=args.wind_model, rotor_average=args.rotor_average)
        else:
            wind = jw.ConstantWind(v0)
    torque = _torque(args)
    controller = _controller(args, params, torque, v0)
    faults = jw.paper_faults(args.faults)
    control_dt = args.control_dt if args.control_dt is not None else max(0.01, args.dt)
    record = args.record_every if args.record_every is not None else control_dt
    config = jw.SimConfig(duration_s=args.duration, dt=args.dt, control_dt=control_dt,
                          record_every_s=record, eval_start_s=args.eval_start,
                          noise=not args.no_noise, dtype=args.dtype)
    return controller, torque, wind, params, faults, config


def describe(component) -> dict:
    """A component's settings for the record (JSON-ready): its dataclass fields, a long table as
    its size."""
    import dataclasses

    out = {"class": type(component).__name__}
    if not dataclasses.is_dataclass(component):
        return out
    for f in dataclasses.fields(component):
        v = getattr(component, f.name)
        if isinstance(v, tuple):
            out[f.name] = f"computed ({len(v[-1]) if v and isinstance(v[-1], tuple) else len(v)} points)"
        elif v is None or isinstance(v, (bool, str)):
            out[f.name] = v
        else:
            a = np.asarray(v, dtype=float)
            out[f.name] = float(a) if a.ndim == 0 else a.tolist()
    return out


def _json_number(v):
    """A float for JSON: None for NaN (a flagged run's criteria), "inf"/"-inf" for infinities."""
    v = float(v)
    if math.isnan(v):
        return None
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def _write_outputs(result, out: Path, extra: dict, stem: str = ""):
    from .metrics import FLAG_REASONS

    out.mkdir(parents=True, exist_ok=True)
    df = result.trajectory(0)
    df.to_csv(out / f"trajectory{stem}.csv", index=False, float_format="%.10g")
    m = {k: _json_number(v[0] if np.ndim(v) else v) for k, v in result.metrics.items()}
    m["flagged"] = bool(m["flagged"])
    m["flag_code"] = int(m["flag_code"])
    m["flag_reason"] = FLAG_REASONS[m["flag_code"]]
    full = result.trim.full_load
    doc = {**{k: m[k] for k in ("C1", "C2", "C3")}, "metrics": m,
           "trim": {"wind_speed": float(result.trim.wind_speed[0]),
                    "pitch_deg": float(result.trim.pitch_deg[0]),
                    "rotor_speed": float(result.trim.state.rotor_speed[0]),
                    "gen_speed": float(result.trim.state.gen_speed[0]),
                    "full_load": True if full is None else bool(full[0])},
           "pitch_controller": describe(result.controller), "torque_controller": describe(result.torque),
           "config": {k: getattr(result.config, k) for k in
                      ("duration_s", "dt", "control_dt", "record_every_s", "eval_start_s", "noise", "dtype")},
           **extra}
    (out / f"metrics{stem}.json").write_text(json.dumps(doc, indent=2))
    return df, m


def _summary(label, m, wall):
    if m["flagged"]:
        return (f"{label}: FLAGGED at {m['flag_time_s']:.2f} s: {m['flag_reason']}; a flagged run has no "
                f"criteria (null in metrics.json)  ({wall:.1f} s)")
    rate = m["time_at_rate_limit_s"] / max(m["eval_time_s"], 1e-12)
    return (f"{label}: C1={m['C1']:.4g}  C2={m['C2']:.4g} rad/s  C3={m['C3']:.4g} W  "
            f"pitch at its rate limit {100 * rate:.1f} % of the time  ({wall:.1f} s)")


def cmd_simulate(args):
    import jaxwind as jw

    controller, torque, wind, params, faults, config = _build(args)
    t0 = time.perf_counter()
    result = jw.simulate(controller, wind, torque=torque, params=params, faults=faults, config=config, key=args.seed)
    wall = time.perf_counter() - t0
    _, m = _write_outputs(result, args.out, {"controller": args.controller, "faults": args.faults,
                                             "seed": args.seed, "wall_time_s": wall})
    print(_summary(args.controller, m, wall))
    print(f"wrote {args.out / 'trajectory.csv'} and {args.out / 'metrics.json'}")
    return 0


_DEMO_WIND = ([0.0, 300.0, 650.0, 950.0, 1250.0], [16.0, 19.0, 15.0, 21.0, 17.0])
_DEMO_ZOOM_S = (1000.0, 1020.0)  # 20 s inside the high-air-content fault


def _demo_figure(df, m, title, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 11), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[3.4, 1.3])
    ax = top.subplots(4, 1, sharex=True)
    for a in ax[:-1]:
        a.tick_params(labelbottom=False)
    ax[0].plot(df.time_s, df.wind_speed, lw=0.8)
    ax[0].set_ylabel("wind (m/s)")
    ax[1].plot(df.time_s, df.gen_speed, lw=0.6)
    ax[1].axhline(162.0, color="k", lw=0.8)
    ax[1].set_ylabel("generator speed (rad/s)")
    ax[2].plot(df.time_s, df.pitch_deg, lw=0.6, label="pitch")
    ax[2].plot(df.time_s, df.pitch_ref_deg, lw=0.4, alpha=0.5, label="reference")
    ax[2].set_ylabel("pitch (deg)")
    ax[2].legend(loc="upper right")
    ax[3].plot(df.time_s, df.gen_power / 1e6, lw=0.6)
    ax[3].axhline(4.8, color="k", lw=0.8)
    ax[3].set_ylabel("power (MW)")
    ax[3].set_xlabel("time (s)")
    for a in ax:
        for lo, hi in ((400, 600), (700, 900), (1000, 1200)):
            a.axvspan(lo, hi, color="tab:red", alpha=0.08)
        a.axvspan(*_DEMO_ZOOM_S, color="tab:green", alpha=0.25)
    zoom = bottom.subplots()
    w = (df.time_s >= _DEMO_ZOOM_S[0]) & (df.time_s <= _DEMO_ZOOM_S[1])
    zoom.plot(df.time_s[w], df.gen_speed[w], lw=0.8, color="tab:blue", label="generator speed")
    zoom.set_ylabel("generator speed (rad/s)", color="tab:blue")
    zoom.set_xlabel("time (s), zoom on the green band")
    z2 = zoom.twinx()
    z2.plot(df.time_s[w], df.torsion_rate[w], lw=0.8, color="tab:red", label="torsion rate")
    z2.set_ylabel("torsion rate (rad/s)", color="tab:red")
    if m["flagged"]:
        figures = f"FLAGGED at {m['flag_time_s']:.1f} s: {m['flag_reason']}"
    else:
        rate = m["time_at_rate_limit_s"] / max(m["eval_time_s"], 1e-12)
        figures = (f"C1={m['C1']:.3g}, C2={m['C2']:.3g} rad/s, C3={m['C3'] / 1e3:.0f} kW, rate limit "
                   f"{100 * rate:.1f} % of the time")
    top.suptitle(f"{title}\nactuator dynamic change PW/HL/HAC (red): {figures}", fontsize=10)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def cmd_demo(args):
    """The credible baseline (IBC and torque controller) on the paper's dynamic-change scenario in
    full-load wind steps, and the same run with the paper's raw-speed constant-power law."""
    import jaxwind as jw

    wind = jw.step_wind(*_DEMO_WIND)
    config = jw.SimConfig(duration_s=args.duration, record_every_s=0.05, dtype="float64")
    faults = jw.paper_faults("dynamic-change")
    runs = (("", "credible baseline: IBC (1 Hz speed filter, gain schedule), torque controller (1 Hz filter, "
                 "regions)", jw.IBC(), jw.TorqueController()),
            ("_as_published", "as published: fixed-gain IBC and constant-power law on the raw 100 Hz speed",
             jw.IBC.paper(), jw.TorqueController.as_published()))
    for stem, title, ctrl, torque in runs:
        t0 = time.perf_counter()
        result = jw.simulate(ctrl, wind, torque=torque, faults=faults, config=config, key=args.seed)
        wall = time.perf_counter() - t0
        df, m = _write_outputs(result, args.out, {"controller": "ibc", "faults": "dynamic-change",
                                                  "seed": args.seed, "wall_time_s": wall}, stem=stem)
        _demo_figure(df, m, title, args.out / f"demo{stem}.png")
        print(_summary(title.split(":")[0], m, wall))
    print(f"wrote {args.out / 'demo.png'} (the baseline) and demo_as_published.png, with trajectory*.csv and "
          f"metrics*.json, in {args.out}")
    return 0


def _wind_list(text):
    """``START:STOP:STEP`` (inclusive), a comma-separated list, or one speed (m/s)."""
    try:
        if ":" in text:
            parts = [float(x) for x in text.split(":")]
            if len(parts) != 3 or parts[2] <= 0 or parts[1] < parts[0]:
                raise ValueError
            n = int(math.floor((parts[1] - parts[0]) / parts[2] + 1e-9)) + 1
            values = parts[0] + parts[2] * np.arange(n)
        else:
            values = np.array([float(x) for x in text.split(",")])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--wind-speed must be START:STOP:STEP (STEP > 0), a comma-separated list or one number, got {text!r}") from None
    if not np.all(np.isfinite(values)) or np.any(values <= 0) or values.size > 2000:
        raise argparse.ArgumentTypeError(f"--wind-speed values must be finite, > 0 m/s and at most 2000, got {text!r}")
    return values


def cmd_modes(args):
    import jax

    import jaxwind as jw
    from .modes import campbell_figure, modes

    params = _params(args)
    torque = _torque(args)
    winds = args.wind_speed
    v_low = jw.cut_in_wind_speed(params, torque) if torque.regions else jw.rated_wind_speed(params)
    skipped = winds[winds < v_low]
    winds = winds[winds >= v_low]
    if skipped.size:
        why = "below the cut-in wind speed" if torque.regions else "below rated without the torque regions"
        print(f"skipped {skipped.size} wind speed(s) {why} ({v_low:.3g} m/s): {', '.join(f'{v:g}' for v in skipped)}")
    if winds.size == 0:
        raise ValueError(f"no wind speed at or above {v_low:.3g} m/s to linearise at")
    controller = _controller(args, params, torque, float(winds[0]))
    if args.controller == "fixed-pitch" and args.pitch_deg is None:
        raise ValueError("modes of a fixed pitch need --pitch-deg (one pitch for every wind)")
    jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    table = modes(controller, winds, torque=torque, params=params, control_dt=args.control_dt, dt=args.dt)
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    table.to_csv(args.out / "modes.csv", index=False, float_format="%.8g")
    label = f"{args.controller}{' as published' if args.as_published else ''}"
    campbell_figure(table, args.out / "campbell.png", title=f"closed-loop modes: {label}")
    (args.out / "modes.json").write_text(json.dumps({
        "pitch_controller": describe(jw.simulation.bind(controller, params)),
        "torque_controller": describe(torque.bind(params)), "control_dt": args.control_dt, "dt": args.dt,
        "wind_speeds": [float(v) for v in winds], "wall_time_s": wall}, indent=2))
    print(f"{len(table)} modes at {winds.size} wind speeds in {wall:.1f} s")
    for name in ("torsion", "tower"):
        sel = table[table.label == name].groupby("wind_speed").damping_ratio.min()
        if len(sel):
            worst = sel.idxmin()
            print(f"  {name}: damping ratio {sel.min():+.4f} (at {worst:g} m/s) to {sel.max():+.4f}")
    bad = table[table.damping_ratio < 0]
    if len(bad):
        where = ", ".join(f"{r.label} {r.frequency_hz:.2f} Hz at {r.wind_speed:g} m/s ({r.damping_ratio:+.4f})"
                          for r in bad.itertuples())
        print(f"UNSTABLE (negative damping): {where}")
    else:
        print("every mode is damped (damping ratio > 0)")
    print(f"wrote {args.out / 'modes.csv'}, campbell.png and modes.json")
    return 0


def cmd_mc(args):
    from . import montecarlo as mc

    study = mc.load_study(args.study)  # validated before anything is written
    if args.chunk_size is not None:
        import dataclasses

        if args.chunk_size < 1:
            raise ValueError(f"--chunk-size must be >= 1, got {args.chunk_size}")
        study = dataclasses.replace(study, chunk_size=args.chunk_size)
    dask = args.dask_scheduler if args.dask_scheduler is not None else args.dask_local
    if args.dask_local is not None and args.dask_local < 1:
        raise ValueError(f"--dask-local must be >= 1 workers, got {args.dask_local}")
    if dask is None and args.jax_cache is not None:
        raise ValueError("--jax-cache applies to --dask-scheduler or --dask-local only")
    if dask is not None:
        try:
            mc.import_distributed()
        except ImportError as exc:
            raise ValueError(str(exc)) from None
    t0 = time.perf_counter()
    path = mc.run_study(study, args.out, progress=not args.no_progress, max_chunks=args.max_chunks,
                        dask=dask, compilation_cache=args.jax_cache)
    wall = time.perf_counter() - t0
    if path is None:
        print(f"stopped after {args.max_chunks} new chunk(s) in {wall:.0f} s; rerun the same command to resume")
        return 0
    print(f"{study.samples} samples x {len(study.controllers)} controllers in {wall:.0f} s; wrote {path}")
    print(f"next: jaxwind report {args.out}")
    return 0


def cmd_report(args):
    from .analysis import write_report

    path = write_report(args.dir)
    print(f"wrote {path} and {path.with_suffix('.html')}")
    return 0


def _read_doc(path):
    from .montecarlo import tomllib

    try:
        return tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None


def cmd_sweep(args):
    from . import montecarlo as mc
    from . import sensitivity as sens

    study = mc.load_study(args.study)
    doc = _read_doc(args.study)
    if "sweep" not in doc and "sobol" not in doc:
        raise ValueError(f"{args.study}: needs a [sweep] and/or a [sobol] section")
    t0 = time.perf_counter()
    if "sweep" in doc:
        spec, axes = sens.parse_sweep(doc, study, str(args.study))
        res = sens.run_sweep(study, spec, axes, args.out, progress=not args.no_progress)
        print(f"sweep: {len(res)} runs ({res.grid_point.nunique()} grid points x {study.samples} samples); "
              f"wrote {args.out / 'sweep.parquet'}, sweep_summary.csv, sweep.png")
    if "sobol" in doc:
        sec = dict(doc["sobol"])
        bad = set(sec) - {"controller", "base_samples", "figures"}
        if bad:
            raise ValueError(f"{args.study}: unknown key(s) sobol.{sorted(bad)}; allowed: controller, base_samples, figures")
        n = int(sec.get("base_samples", 256))
        if n < 2 or n & (n - 1):
            raise ValueError(f"sobol.base_samples must be a power of 2 >= 2, got {n}")
        table = sens.run_sobol(study, sec.get("controller"), n, args.out,
                               figures=tuple(sec.get("figures", ("C1", "C2", "C3"))), progress=not args.no_progress)
        print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(f"wrote {args.out / 'sobol.csv'} and sobol.png")
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


def cmd_tune(args):
    from . import montecarlo as mc
    from .tuning import parse_tune, tune

    study = mc.load_study(args.study)
    spec = parse_tune(_read_doc(args.study), str(args.study))
    t0 = time.perf_counter()
    res = tune(study, spec, args.out, progress=not args.no_progress)
    ev = res["evaluation"]
    finals = ev[ev.design.isin(["start"] + [f"{m}@100" for m in spec.methods])]
    print(finals.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    d = res["differences"]
    print(d[d.against == "start"].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"tuned ({time.perf_counter() - t0:.0f} s): {res['tuned']}; wrote {args.out}")
    return 0


def cmd_tune_mfo(args):
    from .mfo import tune_mfo

    if args.iterations < 1 or args.population < 2:
        raise ValueError("--iterations must be >= 1 and --population >= 2")
    t0 = time.perf_counter()
    res = tune_mfo(out_path=args.out, seed=args.seed, iterations=args.iterations, population=args.population,
                   duration_s=args.duration)
    print(f"MFO: kp={res['kp']:.5g} deg/(rad/s), ki={res['ki']:.5g} deg/(rad/s)/s, kd={res['kd']:.5g} deg/(rad/s^2); "
          f"objective {res['objective']:.5g} (IBC = {res['ibc_objective']:.5g}, first population "
          f"{res['first_population_best']:.5g})")
    print(f"wrote {args.out} ({time.perf_counter() - t0:.0f} s); jaxwind/data/mfo_gains.json holds the packaged gains")
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="jaxwind", description=__doc__ and "Stress-test wind-turbine pitch controllers.")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="simulate one turbine and write trajectory.csv and metrics.json")
    _add_run_options(s, default_duration=600.0)
    s.set_defaults(func=cmd_simulate)
    d = sub.add_parser("demo", help="the credible baseline and the paper's plant on the paper's fault scenario; "
                                    "writes figures and metrics")
    d.add_argument("--out", type=Path, default=Path("jaxwind-demo"))
    d.add_argument("--duration", type=_positive("--duration"), default=1400.0)
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=cmd_demo)
    mo = sub.add_parser("modes", help="closed-loop modes (frequency, damping) at the trim of each wind: "
                                      "modes.csv and a Campbell-style figure")
    _add_controller_options(mo)
    mo.add_argument("--wind-speed", type=_wind_list, default=_wind_list("4:25:0.5"),
                    help="wind speeds, m/s: START:STOP:STEP (inclusive), a list a,b,c or one value (default 4:25:0.5)")
    mo.add_argument("--dt", type=_positive("--dt"), default=0.01, help="RK4 step, s (default 0.01)")
    mo.add_argument("--control-dt", type=_positive("--control-dt"), default=0.01,
                    help="controller sample period, s (default 0.01)")
    mo.add_argument("--out", type=Path, required=True, help="output folder")
    mo.set_defaults(func=cmd_modes)
    m = sub.add_parser("mc", help="run (or resume) a Monte Carlo study file (TOML)")
    m.add_argument("study", type=Path, help="study file, see studies/*.toml")
    m.add_argument("--out", type=Path, required=True, help="output folder (results.parquet, chunks/)")
    m.add_argument("--chunk-size", type=int, default=None, help="turbines per compiled chunk (overrides the file)")
    m.add_argument("--max-chunks", type=int, default=None, help="stop after this many new chunks")
    m.add_argument("--no-progress", action="store_true", help="no progress bar")
    dk = m.add_mutually_exclusive_group()
    dk.add_argument("--dask-scheduler", metavar="ADDRESS", default=None,
                    help="run the chunks on the Dask cluster of this scheduler (pip install 'jaxwind[dask]')")
    dk.add_argument("--dask-local", metavar="N", type=int, default=None,
                    help="run the chunks on a local Dask cluster of N worker processes")
    m.add_argument("--jax-cache", metavar="DIR", type=Path, default=None,
                   help="persistent compilation cache of the Dask workers (default: OUT/.jax_cache)")
    m.set_defaults(func=cmd_mc)
    sw = sub.add_parser("sweep", help="design-value grids ([sweep]) and Sobol indices ([sobol]) of a study file")
    sw.add_argument("study", type=Path)
    sw.add_argument("--out", type=Path, required=True)
    sw.add_argument("--no-progress", action="store_true")
    sw.set_defaults(func=cmd_sweep)
    tu = sub.add_parser("tune", help="tune a controller's design values ([tune] of a study file): gradients "
                                     "through the simulator against random search, CMA-ES and MFO of the same budget")
    tu.add_argument("study", type=Path)
    tu.add_argument("--out", type=Path, required=True)
    tu.add_argument("--no-progress", action="store_true")
    tu.set_defaults(func=cmd_tune)
    tm = sub.add_parser("tune-mfo", help="rerun the Moth-Flame Optimization of the MFO-PID gains")
    tm.add_argument("--out", type=Path, required=True, help="gains file to write (JSON)")
    tm.add_argument("--seed", type=int, default=0)
    tm.add_argument("--iterations", type=int, default=12)
    tm.add_argument("--population", type=int, default=16)
    tm.add_argument("--duration", type=_positive("--duration"), default=600.0)
    tm.set_defaults(func=cmd_tune_mfo)
    r = sub.add_parser("report", help="write report.md and report.html for a finished study")
    r.add_argument("dir", type=Path)
    r.set_defaults(func=cmd_report)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "dtype", "float64") == "float64" or args.command in ("demo", "modes"):
        os.environ.setdefault("JAX_ENABLE_X64", "1")
        import jax

        jax.config.update("jax_enable_x64", True)
    try:
        return args.func(args)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"jaxwind: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the output went to a pipe that closed early (e.g. | head)
        sys.stderr.close()
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
