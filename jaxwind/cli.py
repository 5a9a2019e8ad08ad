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

from . import _io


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


def _ti(text):
    """``--ti``: the rule of a study's ``inputs.ti`` (``jaxwind.wind.check_ti``)."""
    from .wind import check_ti

    try:
        return float(check_ti(_number("--ti")(text), "--ti"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
    from .registry import controller_kinds
    from .torque import TORQUE_LAWS

    c = p.add_argument_group("pitch controller")
    c.add_argument("--controller", default="ibc", metavar="KIND",
                   help=f"pitch controller: one of {', '.join(controller_kinds())} (default: ibc, the credible "
                        "baseline IBC), a kind registered by a --plugin, or a class as package.module:Class")
    c.add_argument("--discon", type=Path, default=None, metavar="DISCON.IN",
                   help="rosco: the ROSCO controller input file whose pitch gain schedule (PC_GS_angles, PC_GS_KP, "
                        "PC_GS_KI), reference speed, limits and filter corner the controller uses")
    c.add_argument("--rosco-ignore", action="append", default=[], metavar="MODE",
                   help="rosco: run without this mode of the DISCON (e.g. PS_Mode, TD_Mode) instead of refusing the "
                        "file; the run records a warning; repeatable")
    c.add_argument("--plugin", action="append", default=[], metavar="MODULE",
                   help="import user code first (a module name or a .py file) that registers controllers; repeatable")
    c.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", dest="set_values",
                   help="a design value or option of the pitch controller by its field name (any controller, "
                        "also a user's); repeatable")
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
    t.add_argument("--torque-law", choices=TORQUE_LAWS, default=None,
                   help="full-load law (default: constant-power), or rosco: ROSCO's torque controller of the --discon "
                        "file (VS_ControlMode = 2)")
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
    p.add_argument("--turbine", default=None, metavar="NAME_OR_FILE",
                   help="the turbine: a registered name (benchmark) or a TOML/JSON file of parameters "
                        "(jaxwind.load_params; default: the benchmark turbine)")
    p.add_argument("--rotor-table", type=Path, default=None,
                   help="rotor Cp/Ct table (ROSCO Cp_Ct_Cq text or long CSV) instead of the formula")


def _add_run_options(p, *, default_duration):
    from .faults import PAPER_SCENARIOS

    _add_controller_options(p)
    w = p.add_mutually_exclusive_group()
    w.add_argument("--wind-speed", type=_finite("--wind-speed"), default=None,
                   help="constant (mean) wind speed, m/s (default 18)")
    w.add_argument("--wind-file", type=Path, default=None,
                   help="the wind: CSV with columns time_s, wind_speed, or a TurbSim .hh (hub height) or .bts "
                        "(full field: the rotor average with --rotor-average, else the hub point; a turbine with "
                        "rotational sampling, e.g. nrel5mw, has its blades sample the whole field) file")
    p.add_argument("--wind-interp", choices=("linear", "hold"), default="linear",
                   help="how a wind file is read between samples (default: linear)")
    p.add_argument("--turbulence", choices=("off", "A", "B", "C"), default="off",
                   help="IEC 61400-1 normal turbulence class around --wind-speed (default: off)")
    p.add_argument("--ti", type=_ti, default=None,
                   help="explicit turbulence intensity sigma/V in (0, 0.5] (overrides the class)")
    p.add_argument("--wind-model", choices=("spectral", "filter", "field"), default="spectral",
                   help="turbulence synthesis: Kaimal spectrum by inverse FFT, a shaping filter in the scan, or field: "
                        "a full field with the IEC coherence that each blade samples (a turbine with rotational "
                        "sampling, e.g. nrel5mw)")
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
    p.add_argument("--seed", type=_seed, default=0, help="seed of the noise and wind keys")
    p.add_argument("--record-every", type=_positive("--record-every"), default=None,
                   help="interval of the trajectory rows, s (default: every control step)")
    p.add_argument("--eval-start", type=_finite("--eval-start"), default=0.0, help="start of the criteria window, s")
    p.add_argument("--dtype", choices=("float32", "float64"), default="float64",
                   help="floating point of the run (default float64)")
    p.add_argument("--format", choices=("csv", "openfast"), default="csv",
                   help="trajectory format: csv (SI units, jaxwind names), or openfast: also trajectory.out with "
                        "OpenFAST channel names and units (Wind1VelX m/s, RotSpeed rpm, GenPwr kW, ...) for pCrunch")
    p.add_argument("--out", type=Path, required=True, help="output folder")


def _params(args):
    import jaxwind as jw
    from .registry import turbine

    params = jw.default_params() if args.turbine is None else turbine(args.turbine, Path.cwd())
    if args.rotor_table is not None:
        try:
            rotor = jw.load_rotor_table(args.rotor_table)
        except UnicodeDecodeError:
            raise ValueError(f"--rotor-table {args.rotor_table}: not a text file (a ROSCO Cp_Ct_Cq text or a "
                             "long CSV)") from None
        except ValueError as exc:
            if str(args.rotor_table) in str(exc):
                raise
            raise ValueError(f"--rotor-table {args.rotor_table}: {exc}") from None
        params = params._replace(rotor=rotor)
    return params


def _torque(args):
    """The generator torque controller of the options."""
    import jaxwind as jw

    if args.torque_law == "rosco":
        others = [f for f, v in (("--torque-filter-hz", hasattr(args, "torque_filter_hz")), ("--no-regions", args.no_regions),
                                 ("--friction-compensation", args.friction_compensation), ("--kopt", args.kopt is not None),
                                 ("--drivetrain-damper", args.drivetrain_damper is not None),
                                 ("--as-published", args.as_published)) if v]
        if others:
            raise ValueError(f"{'/'.join(others)} do not apply to --torque-law rosco (its values are the DISCON's)")
        if args.discon is None:
            raise ValueError("--torque-law rosco needs --discon DISCON.IN (ROSCO's torque controller of that file)")
        from .rosco import ROSCOTorque

        return ROSCOTorque.from_discon(args.discon)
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
    from . import registry

    registry.load_plugins(args.plugin, Path.cwd())
    kind = args.controller
    entry = registry.controller_entry(kind)
    given = {k: getattr(args, k) for k in ("kp", "ki", "kd", "lam", "lD0", "sigma0", "sigma1")
             if getattr(args, k) is not None}
    accepts = {k: set(getattr(registry.controller_entry(k).cls, "tunable", {})) for k in registry.controller_kinds()}
    bad = sorted(set(given) - set(getattr(entry.cls, "tunable", {})))
    if bad:
        owners = sorted({k for k, names in accepts.items() if set(bad) & names})
        raise ValueError(f"--{'/--'.join(bad)} apply to --controller {'/'.join(owners)} only, not {kind}")
    table = {}
    for item in args.set_values:
        name, eq, text = item.partition("=")
        if not eq or not name.strip():
            raise ValueError(f"--set takes FIELD=VALUE, got {item!r}")
        low = text.strip().lower()
        table[name.strip()] = True if low == "true" else False if low == "false" else (
            _set_number(name.strip(), text) if _is_number(text) else text.strip())
    if table and kind != "rosco":  # rosco: applied over its DISCON file below
        given.update(entry.values(table, f"--set ({kind})"))
    adaptive_only = [f for f, v in (("--variant", args.variant is not None),
                                    ("--xi-deadzone", args.xi_deadzone is not None)) if v]
    if adaptive_only and kind != "adaptive-pid":
        raise ValueError(f"{'/'.join(adaptive_only)} apply to --controller adaptive-pid only")
    ibc_only = [f for f, v in (("--pitch-filter-hz", hasattr(args, "pitch_filter_hz")),
                               ("--gain-schedule", args.gain_schedule is not None),
                               ("--schedule-reference", args.schedule_reference is not None)) if v]
    if ibc_only and kind != "ibc":
        raise ValueError(f"{'/'.join(ibc_only)} apply to --controller ibc only")
    if args.discon is not None and kind != "rosco" and args.torque_law != "rosco":
        raise ValueError("--discon applies to --controller rosco or --torque-law rosco only")
    if getattr(args, "rosco_ignore", None) and kind != "rosco":
        raise ValueError("--rosco-ignore applies to --controller rosco only")
    if kind == "rosco":
        from .rosco import rosco_controller

        return rosco_controller(args.discon, table, params=params, ignore_modes=args.rosco_ignore)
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
    return entry.build(given)


def _write_load_tables(result, out: Path) -> Path:
    """``statistics.csv``: per-channel min, max, mean, std, median, abs-max and integral (pCrunch's
    conventions), with the 1 Hz DEL of each fatigue channel (``loads.DEFAULT_FATIGUE``) as columns."""
    from .loads import DEFAULT_FATIGUE, channel_statistics, fatigue_table

    df = result.trajectory(0)
    stats = channel_statistics(df)
    present = {k: v for k, v in DEFAULT_FATIGUE.items() if k in df and len(df) > 2}
    if present:
        fat = fatigue_table(df, present).set_index("channel")
        stats = stats.join(fat[["m", "del_1hz", "del_life"]].rename(columns={
            "m": "woehler_m", "del_1hz": "del_1hz_n_eq_elapsed", "del_life": "del_life_1e7"}))
    if bool(np.asarray(result.metrics["flagged"]).reshape(-1)[0]):
        # a flagged run has no figures (its state is frozen from the flag on): the table keeps its
        # shape, every figure blank, and says why
        figures = [c for c in stats.columns if c != "woehler_m"]
        stats[figures] = np.nan
        stats["flagged"] = True
    path = out / "statistics.csv"
    _io.write_text(path, stats.to_csv())
    return path


def _set_number(name: str, text: str) -> float:
    """The number of ``--set NAME=TEXT``: finite, or a ``ValueError`` naming the field."""
    v = float(text)
    if not math.isfinite(v):
        raise ValueError(f"--set {name}={text.strip()}: {name} must be a finite number, got {text.strip()!r}")
    return v


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _build(args):
    """Controller, torque controller, wind, params, faults and config from parsed arguments."""
    import jaxwind as jw

    params = _params(args)
    turbulent = args.turbulence != "off" or args.ti is not None
    if args.wind_file is not None:
        if turbulent:
            raise ValueError("--turbulence/--ti take their mean from --wind-speed, not from --wind-file")
        if args.wind_file.suffix.lower() == ".bts" and params.rotor_sampling is not None:
            # the blades sample the full field (jaxwind.rotor_sampling)
            wind = jw.turbsim_field_wind(args.wind_file, float(np.mean(params.rotor_radius)))
            v0 = float(np.mean(np.asarray(wind.sector_speed)[..., 0]))
        else:
            kw = {"rotor_radius_m": float(params.rotor_radius)} if (
                args.wind_file.suffix.lower() == ".bts" and args.rotor_average) else {}
            wind = jw.load_wind_file(args.wind_file, interp=args.wind_interp, **kw)
            v0 = float(np.asarray(wind.wind_speed).reshape(-1)[0])
    else:
        v0 = 18.0 if args.wind_speed is None else args.wind_speed
        if not 0 <= v0 <= 40:
            raise ValueError(f"--wind-speed must lie in [0, 40] m/s (the model's valid range), got {v0:g}")
        if turbulent and args.wind_model == "field":
            if params.rotor_sampling is None:
                raise ValueError("--wind-model field is a full field that the blades sample: it needs a turbine with "
                                 "rotational sampling (e.g. --turbine nrel5mw)")
            wind = jw.iec_field_wind(v0, turbulence=None if args.ti is not None else args.turbulence, ti=args.ti,
                                     duration_s=args.duration, key=args.seed,
                                     rotor_radius=float(np.mean(params.rotor_radius)),
                                     hub_height=float(np.mean(params.tower.hub_height)),
                                     shear_exponent=float(np.mean(params.rotor_sampling.shear_exponent)))
        elif turbulent:
            wind = jw.turbulent_wind(v0, turbulence=None if args.ti is not None else args.turbulence, ti=args.ti,
                                     model=args.wind_model, rotor_average=args.rotor_average)
        else:
            wind = jw.ConstantWind(v0)
    torque = _torque(args)
    controller = _controller(args, params, torque, v0)
    faults = jw.paper_faults(args.faults)
    config = _sim_config(args)
    return controller, torque, wind, params, faults, config


#: SimConfig's field names -> the options of ``simulate`` that set them (control_dt first: "dt" is in it).
_CONFIG_OPTIONS = (("control_dt", "--control-dt"), ("record_every_s", "--record-every"), ("duration_s", "--duration"),
                   ("eval_start_s", "--eval-start"), ("dt", "--dt"))


def _sim_config(args):
    """The ``SimConfig`` of ``simulate``'s options; a bad value is blamed on the option that set it
    (the defaults of --control-dt and --record-every follow --dt, so the check of --dt comes first)."""
    import re

    import jaxwind as jw

    if args.dt > 0.1:
        raise ValueError(f"--dt must lie in (0, 0.1] s (the RK4 step; the drivetrain torsion mode is ~28.5 rad/s), "
                         f"got {args.dt:g}")
    control_dt = args.control_dt if args.control_dt is not None else max(0.01, args.dt)
    if control_dt > args.duration:
        what = "--control-dt" if args.control_dt is not None else f"the control step (max(0.01 s, --dt))"
        raise ValueError(f"{what} {control_dt:g} s is longer than --duration {args.duration:g} s")
    record = args.record_every if args.record_every is not None else control_dt
    if record > args.duration:
        raise ValueError(f"--record-every {record:g} s is longer than --duration {args.duration:g} s: "
                         "the trajectory would hold one row")
    if not 0 <= args.eval_start < args.duration:
        raise ValueError(f"--eval-start must lie in [0, --duration) = [0, {args.duration:g}) s, got {args.eval_start:g}")
    try:
        return jw.SimConfig(duration_s=args.duration, dt=args.dt, control_dt=control_dt,
                            record_every_s=record, eval_start_s=args.eval_start,
                            noise=not args.no_noise, dtype=args.dtype)
    except ValueError as exc:
        text = str(exc)
        for field, option in _CONFIG_OPTIONS:
            text = re.sub(rf"(?<![\w-]){field}(?!\w)", option, text)
        if args.control_dt is None:
            text = text.replace("--control-dt", "the control step (--control-dt, default max(0.01 s, --dt))")
        raise ValueError(text) from None


def describe(component) -> dict:
    """A component's settings for the record (JSON-ready): its dataclass fields, a long table as
    its size."""
    import dataclasses

    out = {"class": type(component).__name__}
    if not dataclasses.is_dataclass(component):
        return out
    for f in dataclasses.fields(component):
        v = getattr(component, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):  # a component inside (ROSCOTorque.pitch)
            out[f.name] = describe(v)
        elif isinstance(v, tuple):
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
    _io.write_csv(out / f"trajectory{stem}.csv", df)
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
    _io.write_text(out / f"metrics{stem}.json", json.dumps(doc, indent=2))
    return df, m


def _summary(label, m, wall):
    if m["flagged"]:
        return (f"{label}: FLAGGED at {m['flag_time_s']:.2f} s: {m['flag_reason']}; a flagged run has no "
                f"criteria (null in metrics.json)  ({wall:.1f} s)")
    rate = m["time_at_rate_limit_s"] / max(m["eval_time_s"], 1e-12)
    return (f"{label}: C1={m['C1']:.4g}  C2={m['C2']:.4g} rad/s  C3={m['C3']:.4g} W  "
            f"pitch at its rate limit {100 * rate:.1f} % of the time  ({wall:.1f} s)")


def _progress_lines(duration_s: float, every_s: float = 10.0):
    """``on_progress`` of a long ``simulate``: a line on stderr after the first segment (compiled and
    running), then at most every ``every_s`` seconds with the time left at the rate since then."""
    state = {}

    def report(done_s):
        now = time.perf_counter()
        if not state:
            state.update(first=(now, done_s), last=now)
            print(f"jaxwind: simulated {done_s:g} of {duration_s:g} s (compiled and running; Ctrl-C stops it)",
                  file=sys.stderr, flush=True)
            return
        if now - state["last"] < every_s and done_s < duration_s:
            return
        state["last"] = now
        t1, d1 = state["first"]
        left = (duration_s - done_s) * (now - t1) / max(done_s - d1, 1e-9)
        print(f"jaxwind: simulated {done_s:g} of {duration_s:g} s ({100 * done_s / duration_s:.0f} %), about "
              f"{left:.0f} s left (Ctrl-C stops it)", file=sys.stderr, flush=True)

    return report


def cmd_simulate(args):
    import jaxwind as jw

    from .study.runner import use_compilation_cache

    controller, torque, wind, params, faults, config = _build(args)
    # every program of the run (the engine's and the set-up's small ones, about 2 s of compilation
    # together) from the persistent cache after the first run
    use_compilation_cache(min_compile_s=0.0)
    t0 = time.perf_counter()
    result = jw.simulate(controller, wind, torque=torque, params=params, faults=faults, config=config, key=args.seed,
                         on_progress=_progress_lines(config.duration_s))
    wall = time.perf_counter() - t0
    _, m = _write_outputs(result, args.out, {"controller": args.controller, "faults": args.faults,
                                             "seed": args.seed, "wall_time_s": wall,
                                             "warnings": list(getattr(result.controller, "run_warnings", ())),
                                             "provenance": _simulate_provenance(args, params)})
    print(_summary(args.controller, m, wall))
    written = [args.out / "trajectory.csv", args.out / "metrics.json", _write_load_tables(result, args.out)]
    if args.format == "openfast":
        from .openfast import turbine_model_text, write_openfast_out

        written.insert(1, write_openfast_out(result, args.out / "trajectory.out",
                                             description=f"jaxwind simulate --controller {args.controller}",
                                             model=turbine_model_text(args.turbine, args.rotor_table)))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0


def _turbine_provenance(args, params) -> dict:
    from . import provenance

    return provenance.turbine_record(args.turbine, params, Path.cwd(), args.rotor_table)


def _software_provenance() -> dict:
    from . import provenance

    return provenance.software_record()


def _simulate_provenance(args, params) -> dict:
    """``metrics.json``'s record of what ``simulate`` ran (``jaxwind.provenance``)."""
    from . import provenance

    return {"turbine": provenance.turbine_record(args.turbine, params, Path.cwd(), args.rotor_table),
            "wind": provenance.simulate_wind_record(args), **provenance.software_record()}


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
    _io.save_figure(fig, path, dpi=100)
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
        from . import provenance

        record = {"turbine": provenance.turbine_record(None, jw.default_params()),
                  "wind": {"generator": "step_wind", "times_s": _DEMO_WIND[0], "speeds": _DEMO_WIND[1]},
                  **provenance.software_record()}
        df, m = _write_outputs(result, args.out, {"controller": "ibc", "faults": "dynamic-change",
                                                  "seed": args.seed, "wall_time_s": wall, "provenance": record},
                               stem=stem)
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
            if len(parts) == 3 and parts[2] > 0 and parts[1] < parts[0]:
                raise argparse.ArgumentTypeError(
                    f"--wind-speed START:STOP:STEP needs START <= STOP (the speeds go up by STEP), got {text!r}: "
                    f"write {parts[1]:g}:{parts[0]:g}:{parts[2]:g}")
            if len(parts) != 3 or parts[2] <= 0:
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
    _io.write_text(args.out / "modes.csv", table.to_csv(index=False, float_format="%.8g"))
    label = f"{args.controller}{' as published' if args.as_published else ''}"
    campbell_figure(table, args.out / "campbell.png", title=f"closed-loop modes: {label}")
    _io.write_text(args.out / "modes.json", json.dumps({
        "pitch_controller": describe(jw.simulation.bind(controller, params)),
        "torque_controller": describe(torque.bind(params)), "control_dt": args.control_dt, "dt": args.dt,
        "wind_speeds": [float(v) for v in winds], "wall_time_s": wall,
        "provenance": {"turbine": _turbine_provenance(args, params), **_software_provenance()}}, indent=2))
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


def _on_devices(dask) -> str:
    """`` on N cpu devices`` for a run in this process (what ``--devices`` set), else nothing."""
    if dask is not None:
        return ""
    import jax

    n = len(jax.local_devices())
    return f" on {n} {jax.default_backend()} device{'s' if n > 1 else ''}"


def cmd_mc(args):
    from . import study as st
    from .study import cluster

    study = st.load_study(args.study)  # validated before anything is written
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
            cluster.import_distributed()
        except ImportError as exc:
            raise ValueError(str(exc)) from None
    t0 = time.perf_counter()
    path = st.run_study(study, args.out, progress=not args.no_progress, max_chunks=args.max_chunks,
                        dask=dask, compilation_cache=args.jax_cache)
    wall = time.perf_counter() - t0
    if path is None:
        print(f"stopped after {args.max_chunks} new chunk(s) in {wall:.0f} s; rerun the same command to resume")
        return 0
    print(f"{study.samples} samples x {len(study.controllers)} controllers in {wall:.0f} s{_on_devices(dask)}; "
          f"wrote {path}")
    print(f"next: jaxwind report {args.out}")
    return 0


def cmd_report(args):
    from .analysis import write_report

    path = write_report(args.dir, warnings=args.warning)
    print(f"wrote {path} and {path.with_suffix('.html')}")
    return 0


def cmd_sweep(args):
    from . import sensitivity as sens
    from .study import load_study

    study = load_study(args.study)
    if study.sweep is None and study.sobol is None:
        raise ValueError(f"{args.study}: needs a [sweep] and/or a [sobol] section")
    t0 = time.perf_counter()
    if study.sweep is not None:
        res = sens.run_sweep(study, args.out, progress=not args.no_progress)
        print(f"sweep: {len(res)} runs ({res.grid_point.nunique()} grid points x {study.samples} samples); "
              f"wrote {args.out / 'sweep.parquet'}, sweep_summary.csv, sweep.png")
    if study.sobol is not None:
        result = sens.run_sobol(study, args.out, base_samples=args.sobol_base_samples, progress=not args.no_progress)
        print(result.table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        for w in result.warnings:
            print(f"warning: {w}", file=sys.stderr)
        print(f"wrote {args.out / 'sobol.csv'}, sobol.png and sobol_convergence.png")
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


def cmd_dlc(args):
    from .study import load_study
    from .study.dlc import run_dlc

    study = load_study(args.study)
    t0 = time.perf_counter()
    res = run_dlc(study, args.out, progress=not args.no_progress)
    print(res.bins.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(res.lifetime.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"DLC {study.dlc.kind} in {time.perf_counter() - t0:.0f} s; wrote {args.out / 'dlc_bins.csv'}, "
          "dlc_lifetime.csv, dlc.json, dlc.png")
    return 0


def cmd_tune(args):
    from .study import load_study
    from .tuning import tune

    study = load_study(args.study)
    spec = study.tune
    if spec is None:
        raise ValueError(f"{args.study}: no [tune] table; `jaxwind tune` needs one (see docs/how-to/tuning.md)")
    t0 = time.perf_counter()
    if spec.dlc is not None:  # [tune.dlc]: against the study's load case (jaxwind.dlc_tuning)
        from .dlc_tuning import tune_dlc

        res = tune_dlc(study, spec, args.out, progress=not args.no_progress)
        if res["holdout"] is not None and res["holdout"].paired is not None:
            p = res["holdout"].paired
            print(p[p.figure.isin(["aep_mwh", "del_tower_base_moment_life_1hz", "del_shaft_torque_life_1hz"])]
                  .to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        print(f"tuned against DLC {study.dlc.kind} ({time.perf_counter() - t0:.0f} s): {res['tuned']} (from "
              f"{res['start']}); held-out checks {res.get('holdout_checks')}; wrote {args.out}")
        return 0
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
    from . import __version__

    p.add_argument("--version", action="version", version=f"jaxwind {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    s = sub.add_parser("simulate", help="simulate one turbine and write trajectory.csv and metrics.json")
    _add_run_options(s, default_duration=600.0)
    s.set_defaults(func=cmd_simulate)
    d = sub.add_parser("demo", help="the credible baseline and the paper's plant on the paper's fault scenario; "
                                    "writes figures and metrics")
    d.add_argument("--out", type=Path, default=Path("jaxwind-demo"), help="output folder (default: jaxwind-demo)")
    d.add_argument("--duration", type=_positive("--duration"), default=1400.0, help="horizon, s (default 1400)")
    d.add_argument("--seed", type=_seed, default=0, help="seed of the sensor noise (default 0)")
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
    m.add_argument("--chunk-size", type=_count("--chunk-size", 1), default=None,
                   help="turbines per compiled chunk (overrides the file)")
    m.add_argument("--max-chunks", type=_count("--max-chunks", 0), default=None,
                   help="stop after this many new chunks")
    m.add_argument("--no-progress", action="store_true", help="no progress bar")
    _devices_option(m)
    dk = m.add_mutually_exclusive_group()
    dk.add_argument("--dask-scheduler", metavar="ADDRESS", default=None,
                    help="run the chunks on the Dask cluster of this scheduler (pip install 'jaxwind[dask]')")
    dk.add_argument("--dask-local", metavar="N", type=_count("--dask-local", 1), default=None,
                    help="run the chunks on a local Dask cluster of N worker processes")
    m.add_argument("--jax-cache", metavar="DIR", type=Path, default=None,
                   help="persistent compilation cache of the Dask workers (default: OUT/.jax_cache)")
    m.set_defaults(func=cmd_mc)
    sw = sub.add_parser("sweep", help="design-value grids ([sweep]) and Sobol indices ([sobol]) of a study file")
    sw.add_argument("study", type=Path, help="study file with a [sweep] and/or a [sobol] table")
    sw.add_argument("--out", type=Path, required=True,
                    help="output folder (sweep.parquet, sweep.png, sobol.csv, sobol.png; resumable run folders)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    _devices_option(sw)
    sw.add_argument("--sobol-base-samples", type=_count("--sobol-base-samples", 2), default=None, metavar="N",
                    help="the Sobol design's base sample size (a power of 2; overrides sobol.base_samples). A "
                         "finished run in the same --out grows to it, reusing every finished chunk")
    sw.set_defaults(func=cmd_sweep)
    dl = sub.add_parser("dlc", help="an IEC 61400-1 DLC 1.2 (or 1.1) run of a study's [dlc] table: wind bins x "
                                     "seeds, per-bin results, lifetime DELs and annual energy")
    dl.add_argument("study", type=Path, help="study file with a [dlc] table")
    dl.add_argument("--out", type=Path, required=True, help="output folder (dlc_bins.csv, dlc_lifetime.csv, dlc.png)")
    dl.add_argument("--no-progress", action="store_true", help="no progress bar")
    _devices_option(dl)
    dl.set_defaults(func=cmd_dlc)
    tu = sub.add_parser("tune", help="tune a controller's design values ([tune] of a study file): gradients "
                                     "through the simulator against random search, CMA-ES and MFO of the same budget")
    tu.add_argument("study", type=Path, help="study file with a [tune] table")
    tu.add_argument("--out", type=Path, required=True,
                    help="output folder (tuned.json, tune_history.csv, tune_evaluation.csv, tune_convergence.png)")
    tu.add_argument("--no-progress", action="store_true", help="no progress output")
    tu.set_defaults(func=cmd_tune)
    tm = sub.add_parser("tune-mfo", help="rerun the Moth-Flame Optimization of the MFO-PID gains")
    tm.add_argument("--out", type=Path, required=True, help="gains file to write (JSON)")
    tm.add_argument("--seed", type=_seed, default=0, help="seed of the optimiser and of the wind (default 0)")
    tm.add_argument("--iterations", type=_count("--iterations", 1), default=12, help="MFO iterations (default 12)")
    tm.add_argument("--population", type=_count("--population", 2), default=16, help="moths per iteration (default 16)")
    tm.add_argument("--duration", type=_positive("--duration"), default=600.0)
    tm.set_defaults(func=cmd_tune_mfo)
    r = sub.add_parser("report", help="write report.md and report.html for a finished study")
    r.add_argument("dir", type=Path, help="the study's output folder (the --out of jaxwind mc)")
    r.add_argument("--warning", action="append", default=None, metavar="TEXT",
                   help="a note to show in the report's warning box; repeatable")
    r.set_defaults(func=cmd_report)
    return p


def _check_paths(args) -> None:
    """Output paths are checked before anything runs (a folder that is a file, under a file or not
    writable is an error now, not after the computation)."""
    from ._io import check_output_folder

    if args.command == "report":
        if not args.dir.is_dir():
            raise ValueError(f"{args.dir} is not a folder of a study (run `jaxwind mc STUDY --out {args.dir}` first)")
    elif args.command == "tune-mfo":
        check_output_folder(args.out.parent, "--out's folder", create=False)
        if args.out.is_dir():
            raise ValueError(f"--out {args.out} is a folder; give the gains file to write (JSON)")
    elif getattr(args, "out", None) is not None:
        check_output_folder(args.out, create=False)
        if args.command == "simulate":  # the files it writes there: none may be a folder
            names = ["trajectory.csv", "metrics.json", "statistics.csv"]
            if getattr(args, "format", "csv") == "openfast":
                names.insert(1, "trajectory.out")
            for name in names:
                if (args.out / name).is_dir():
                    raise ValueError(f"--out {args.out}: {name} there is a folder, and jaxwind simulate "
                                     f"{'--format openfast ' if name == 'trajectory.out' else ''}writes the file "
                                     f"{name}: remove or rename that folder, or use another --out")
    for option in ("rotor_table", "wind_file", "discon", "study"):  # the input files, before anything runs
        path = getattr(args, option, None)
        flag = "the study file" if option == "study" else "--" + option.replace("_", "-")
        if path is not None and path.is_dir():
            raise ValueError(f"{flag} {path} is a folder, not a file")
        if path is not None and not path.exists():
            raise ValueError(f"{flag} {path} does not exist")


def _seed(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seed must be an integer, got {text!r}") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"--seed must lie in [0, 2^63), got {text}")
    return v


def _devices_option(parser):
    parser.add_argument("--devices", metavar="N", type=_count("--devices", 1), default=None,
                        help="CPU devices that each chunk's turbines are split over (default: one per core; "
                             "the same rows on any count)")


def use_devices(count, command_line: bool) -> None:
    """Expose CPU devices for a batch command (``--devices``; ``None``: one per core, and only when
    this process is the ``jaxwind`` command, not a ``main([...])`` call inside a Python session,
    whose JAX is the user's). Before JAX starts its backends only; a device count set from outside
    (``XLA_FLAGS=--xla_force_host_platform_device_count``, ``JAX_NUM_CPU_DEVICES``) is kept."""
    if count is None:
        if not command_line or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "") \
                or os.environ.get("JAX_NUM_CPU_DEVICES"):
            return
        count = os.cpu_count() or 1
        if count < 2:
            return
        explicit = False
    else:
        explicit = True
    import jax

    try:
        jax.config.update("jax_num_cpu_devices", int(count))
    except RuntimeError:  # JAX started already in this process: its devices stay
        if explicit and jax.default_backend() == "cpu" and len(jax.local_devices()) != count:
            raise ValueError(f"--devices {count}: JAX already started in this process with "
                             f"{len(jax.local_devices())} CPU device(s); run the command in a new process") from None


def _count(name, low=0):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {low}, got {text}")
        return v

    return parse


from ._stop import Stopped  # noqa: E402  (the command's stop request, raised from its main loops)


def _install_signal_handlers() -> dict:
    """Ctrl-C, SIGTERM and SIGHUP request a stop (``jaxwind._stop``): raised at once unless the main
    thread is in a finaliser or a gc callback, else at the next check of the main loop (the engine's
    segments of about a second, a study's chunks, the end of the command), so a stop is never lost.
    Returns the handlers it replaced (``main`` called from Python puts them back)."""
    from . import _stop

    _stop.clear()
    return _stop.install()


#: Exit codes: 2 for bad input (also user code that raised), 70 for a bug in jaxwind (EX_SOFTWARE),
#: 128 + the signal's number when stopped (130 for Ctrl-C).
EXIT_USAGE, EXIT_BUG = 2, 70

#: Exceptions that mean bad input when jaxwind raises them (its checks raise ValueError/TypeError
#: with a message naming the field; argparse's type checks ArgumentTypeError).
_INPUT_ERRORS = (ValueError, TypeError, OverflowError, argparse.ArgumentTypeError)


def _error_report(exc: BaseException) -> tuple:
    """``(exit code, text for stderr)`` of an exception that ended a command: one line for bad input
    (the file, field or plugin named); user code's (a plugin's) error names the plugin's file and
    line and is followed by its own traceback, marked as the plugin's; anything else is a bug in
    jaxwind: one line saying so, then the full traceback for the report."""
    import traceback

    from .registry import PluginError, user_frames

    if isinstance(exc, PluginError):  # a plugin that failed on import
        text = f"jaxwind: error: {exc}\n"
        if exc.user_traceback:
            text += "the plugin's own traceback (not jaxwind's):\n" + exc.user_traceback
        return EXIT_USAGE, text
    frames = user_frames(exc.__traceback__)
    if frames:  # raised in (or through) user code: a plugin's controller, wind, fault kind, ...
        f = frames[-1]
        text = (f"jaxwind: error: in user code {f.filename}, line {f.lineno} (in {f.name}): "
                f"{type(exc).__name__}: {exc}\n")
        from .registry import format_user_traceback

        return EXIT_USAGE, text + "the plugin's own traceback (not jaxwind's):\n" + format_user_traceback(exc)
    if isinstance(exc, _INPUT_ERRORS):
        return EXIT_USAGE, f"jaxwind: error: {exc}\n"
    if isinstance(exc, MemoryError):
        return EXIT_USAGE, ("jaxwind: error: out of memory; use a smaller chunk_size, fewer samples or a shorter "
                            "horizon\n")
    if isinstance(exc, OSError):  # a folder that is a file, read-only, a full disk, ...
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        return EXIT_USAGE, f"jaxwind: error: {where}{exc.strerror or exc}\n"
    from .study.cluster import ClusterError

    if isinstance(exc, ClusterError):  # the cluster, not the input nor jaxwind: what happened, what to do
        return 1, f"jaxwind: error: {exc}\n"
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return EXIT_BUG, (f"jaxwind: internal error: {type(exc).__name__}: {exc}\nthis is a bug in jaxwind, not in "
                      f"your input: please report it with the traceback below\n{tb}")


#: The engine's names that reach a message, in the words of the command line (``simulate``, ``modes``,
#: ``export``, ...) and of a study file (``mc``, ``sweep``, ``dlc``, ``tune``).
_OPTION_WORDS = {"mean_speed": "--wind-speed", "record_every_s": "--record-every", "duration_s": "--duration",
                 "eval_start_s": "--eval-start", "control_dt": "--control-dt"}
_STUDY_WORDS = {"mean_speed": "inputs.wind_speed", "record_every_s": "loads.sample_s",
                "duration_s": "study.duration_s", "eval_start_s": "study.eval_start_s"}


def _in_user_words(text: str, command) -> str:
    """``text`` with the engine's field names replaced by the option or study field the user set."""
    import re

    words = _STUDY_WORDS if command in ("mc", "sweep", "dlc", "tune") else _OPTION_WORDS
    for name, word in words.items():
        text = re.sub(rf"(?<![\w.-]){name}(?![\w=])", word, text)
    return text


def _stopped_message(command: str, signum: int) -> str:
    import signal

    name = signal.Signals(signum).name
    if command in ("mc", "sweep", "dlc", "tune"):
        return f"jaxwind: stopped ({name}); finished chunks are kept: rerun the same command to resume"
    return f"jaxwind: stopped ({name}) before {command} finished; every file already written is complete"


def main(argv=None) -> int:
    """The ``jaxwind`` command. Called without ``argv`` (the console script), it ends the process
    with ``os._exit`` after a stop signal, once its output is flushed and its files are written:
    the threads that JAX/XLA, Dask or the loads thread leave running must not meet the
    interpreter's shutdown (which crashed with a segfault after Ctrl-C on ``mc``/``sweep``)."""
    import signal

    from . import _stop

    previous = _install_signal_handlers()
    command = None
    try:
        import warnings

        warnings.formatwarning = lambda message, *args, **kwargs: f"jaxwind: warning: {message}\n"
        # a cache entry that could not be written or read (another process evicting it, a full cache
        # folder) only means that program compiles again next time; the run itself is unaffected
        warnings.filterwarnings("ignore", message=r"Error (writing|reading) persistent compilation cache entry")
        parser = build_parser()
        args = parser.parse_args(argv)
        command = args.command
        if getattr(args, "dtype", "float64") == "float64" or args.command in ("demo", "modes"):
            os.environ.setdefault("JAX_ENABLE_X64", "1")
            import jax

            jax.config.update("jax_enable_x64", True)
        _check_paths(args)
        if hasattr(args, "devices"):
            # before the devices are set: with a Dask cluster they are the workers' own
            if args.devices is not None and (getattr(args, "dask_scheduler", None) is not None
                                             or getattr(args, "dask_local", None) is not None):
                raise ValueError("--devices applies to chunks run in this process, not to --dask-scheduler "
                                 "or --dask-local (a Dask worker exposes its own devices)")
            use_devices(args.devices, command_line=argv is None)
        code = args.func(args)
        _stop.check()  # a stop that arrived where it could not be raised ends the command as stopped
        return code
    except KeyboardInterrupt as exc:
        for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):  # no second traceback
            if sig is not None:
                signal.signal(sig, signal.SIG_IGN)
        signum = exc.signum if isinstance(exc, Stopped) else signal.SIGINT
        print(_stopped_message(command or "jaxwind", signum), file=sys.stderr)
        code = 128 + int(signum)
        if argv is None:
            _exit_now(code)
        return code
    except BrokenPipeError:  # the output went to a pipe that closed early (e.g. | head)
        sys.stderr.close()
        return 0
    except SystemExit:
        raise
    except Exception as exc:
        code, text = _error_report(exc)
        if code == EXIT_USAGE:
            first, nl, rest = text.partition("\n")
            text = _in_user_words(first, command) + nl + rest
        sys.stderr.write(text)
        return code
    finally:
        _stop.clear()
        if argv is not None:  # called from Python (tests, a user's script): its own handlers again
            for sig, handler in previous.items():
                if handler is not None:
                    signal.signal(sig, handler)


def _exit_now(code: int) -> None:
    """End the process with ``code`` at once (after flushing the output), without the interpreter's
    shutdown."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
