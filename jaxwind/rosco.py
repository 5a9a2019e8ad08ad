"""ROSCO inputs: the ``DISCON.IN`` parameter file and ROSCO's baseline pitch controller.

- ``read_discon(path) -> dict``: ROSCO's ``value  ! Name - comment`` lines, arrays space-separated
  (the format that ``rosco.toolbox.utilities.write_DISCON`` writes and ``read_DISCON`` reads; that
  reader needs the ``rosco`` package and its WISDEM dependency, so this is a small parser of its own
  with errors that name the file, the line and the entry);
- ``ROSCOPitch``: ROSCO's gain-scheduled PI pitch loop (``PC_ControlMode = 1``), as ROSCO v2.10's
  ``Controllers.f90:PitchControl`` and ``Filters.f90`` compute it, built from a DISCON file with
  ``ROSCOPitch.from_discon``.

Units are ROSCO's: angles in rad, speeds in rad/s (``PC_RefSpd`` is the generator, high-speed shaft
speed), gains ``PC_GS_KP`` in s and ``PC_GS_KI`` dimensionless (rad of pitch per rad/s of speed
error, per second for KI), ``F_LPFCornerFreq`` in rad/s. ROSCO's speed error is ``PC_RefSpd - wf``,
so its gains are negative; jaxwind's pitch is in deg at the controller's interface.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import _io
from ._pytree import pytree_dataclass, static_field
from ._validate import check_field
from .plant import Measurements


# --------------------------------------------------------------------------------------------
# DISCON.IN
# --------------------------------------------------------------------------------------------
def _number(token: str):
    try:
        return int(token)
    except ValueError:
        return float(token)


def read_discon(path) -> dict:
    """Read a ROSCO ``DISCON.IN``: ``{Name: value}`` with ints, floats, strings (quotes removed,
    ``DEFAULT`` kept as a string) and lists of floats for space-separated arrays. Lines starting with
    ``!`` and blank lines are skipped; every other line is ``value(s)  ! Name  - comment``."""
    path = Path(path)
    text = _io.read_text(path, "DISCON file", encoding="latin-1")
    out, where = {}, {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("!"):
            continue
        if s[0] in "\"'":  # a quoted string value, which may hold spaces and '!'
            q = s[0]
            end = s.find(q, 1)
            if end < 0:
                raise ValueError(f"DISCON file {path}, line {lineno}: unclosed quote in {s[:60]!r}")
            values, rest = [s[1:end]], s[end + 1:].strip()
            if not rest.startswith("!"):
                raise ValueError(f"DISCON file {path}, line {lineno}: expected '! Name' after the string, got {rest[:40]!r}")
            rest = rest[1:]
        else:
            if "!" not in s:
                raise ValueError(f"DISCON file {path}, line {lineno}: expected 'value  ! Name - comment', got {s[:60]!r}")
            left, rest = s.split("!", 1)
            tokens = left.split()
            if not tokens:
                raise ValueError(f"DISCON file {path}, line {lineno}: no value before '!' in {s[:60]!r}")
            if len(tokens) == 1 and tokens[0].upper() == "DEFAULT":
                values = ["DEFAULT"]
            else:
                try:
                    values = [_number(t) for t in tokens]
                except ValueError:
                    raise ValueError(f"DISCON file {path}, line {lineno}: value(s) {left.strip()[:40]!r} are not numbers "
                                     "(quote a string value)") from None
        name_tokens = rest.split()
        if not name_tokens:
            raise ValueError(f"DISCON file {path}, line {lineno}: no entry name after '!' in {s[:60]!r}")
        name = name_tokens[0]
        if name in out:
            raise ValueError(f"DISCON file {path}: entry {name} appears twice (lines {where[name]} and {lineno})")
        out[name] = values[0] if len(values) == 1 else [float(v) for v in values]
        where[name] = lineno
    if not out:
        raise ValueError(f"DISCON file {path}: no entries ('value  ! Name - comment' lines)")
    return out


# --------------------------------------------------------------------------------------------
# Filters of ROSCO (Filters.f90), bilinear (Tustin) discretisations
# --------------------------------------------------------------------------------------------
def lpf1_step(x_last, y_last, x, corner_rad_s, dt):
    """ROSCO's ``LPFilter``: ``H(s) = wc/(s + wc)`` by the bilinear transform,
    ``y = (-(wc*dt - 2)*y1 + wc*dt*(x + x1))/(2 + wc*dt)``."""
    wdt = corner_rad_s * dt
    return (-(wdt - 2.0) * y_last + wdt * (x + x_last)) / (2.0 + wdt)


def lpf2_step(x1, x2, y1, y2, x, corner_rad_s, damping, dt):
    """ROSCO's ``SecLPFilter``: ``H(s) = wc**2/(s**2 + 2*zeta*wc*s + wc**2)`` by the bilinear transform
    (``x1, x2``: the last two inputs, ``y1, y2``: the last two outputs)."""
    w2 = (dt * corner_rad_s) ** 2
    zw = 4.0 * damping * corner_rad_s * dt
    a2, a1, a0 = w2 + 4.0 + zw, 2.0 * w2 - 8.0, w2 + 4.0 - zw
    return (w2 * x + 2.0 * w2 * x1 + w2 * x2 - a1 * y1 - a0 * y2) / a2


class ROSCOPitchState(NamedTuple):
    speed_last: object  # last measured generator speed, rad/s (filter input)
    speed_last2: object  # the one before (second-order filter only), rad/s
    speed_filtered: object  # wf, rad/s
    speed_filtered2: object  # wf one sample before, rad/s
    pitch_last: object  # last two measured pitch angles, rad (scheduling filter input)
    pitch_last2: object
    pitch_filtered: object  # BlPitchCMeasF: measured pitch low-passed at F_LPFCornerFreq/4, rad
    pitch_filtered2: object
    integral_rad: object  # the PI's integral term, rad
    command_rad: object  # last pitch command (after the rate limit), rad


@pytree_dataclass
class ROSCOPitch:
    """ROSCO's baseline pitch controller (ROSCO v2.10 ``PitchControl``; NREL's ROSCO, Abbas et al.,
    Wind Energ. Sci. 7, 2022), collective, ``PC_ControlMode = 1``:

    - ``wf``: the generator speed low-passed at ``F_LPFCornerFreq`` (rad/s), first order
      (``F_LPFType = 1``) or second order with ``F_LPFDamping`` (``F_LPFType = 2``), bilinear;
    - ``e = PC_RefSpd - wf`` (rad/s);
    - the gains ``KP, KI = interp(beta_f, PC_GS_angles, PC_GS_KP/KI)``, held at the end values beyond
      the table, with ``beta_f`` the measured pitch through a second-order low-pass at
      ``F_LPFCornerFreq/4``, damping 0.7 (ROSCO's ``BlPitchCMeasF``);
    - ``I = clip(I + dt*KI*e, PC_FinePit, PC_MaxPit)``, ``u = clip(KP*e + I, PC_FinePit, PC_MaxPit)``;
    - ``u`` rate-limited to ``[PC_MinRat, PC_MaxRat]`` (rad/s) from the last command.

    Not modelled: set-point smoothing, peak shaving (``PS_Mode``), tower damping, IPC, floating feedback,
    notch filters; the generator torque is jaxwind's ``TorqueController`` (the DISCON's ``VS_*`` are not
    read). The gain tables are static fields (tuples): changing them recompiles.
    """

    ref_gen_speed: float = 162.0  # PC_RefSpd, rad/s
    fine_pitch_rad: float = 0.0  # PC_FinePit (ROSCO's minimum pitch without peak shaving), rad
    max_pitch_rad: float = math.pi / 2  # PC_MaxPit, rad
    max_rate_rad_s: float = math.radians(8.0)  # PC_MaxRat, rad/s
    min_rate_rad_s: float = -math.radians(8.0)  # PC_MinRat, rad/s
    corner_rad_s: float = 2 * math.pi * 1.0  # F_LPFCornerFreq, rad/s
    damping: float = 0.7  # F_LPFDamping (second-order filter only), -
    gs_angles_rad: tuple = static_field((0.0,))  # PC_GS_angles, rad
    gs_kp_s: tuple = static_field((-math.radians(4.0),))  # PC_GS_KP, s (rad per rad/s)
    gs_ki: tuple = static_field((-math.radians(1.0),))  # PC_GS_KI, - (rad per rad/s per s)
    filter_type: int = static_field(1)  # F_LPFType
    name: str = static_field("rosco")

    measured = ("gen_speed", "pitch_deg")
    design_ranges = {"ref_gen_speed": (1e-3, 1e4), "corner_rad_s": (1e-3, 1e3)}

    def trim(self, params, wind_speed, torque):
        """The closed-loop operating point at ``wind_speed`` (``jaxwind.trim.operating_point``)."""
        from .trim import operating_point

        return operating_point(params, wind_speed, torque)

    # ---- construction --------------------------------------------------------------------
    @classmethod
    def from_discon(cls, path, params=None) -> "ROSCOPitch":
        """The controller of a ROSCO ``DISCON.IN`` (``read_discon``). Read: ``PC_GS_angles``,
        ``PC_GS_KP``, ``PC_GS_KI`` (and ``PC_GS_n`` if present, which must match their length),
        ``PC_RefSpd``, ``PC_FinePit`` (or ``PC_MinPit``), ``PC_MaxPit``, ``PC_MaxRat``, ``PC_MinRat``
        (default ``-PC_MaxRat``), ``F_LPFCornerFreq``, ``F_LPFType`` (default 1), ``F_LPFDamping``
        (default 0.7). With ``params`` (``TurbineParams``) a missing ``PC_RefSpd``, ``PC_FinePit``,
        ``PC_MaxPit`` or ``PC_MaxRat`` is taken from the turbine (rated generator speed, the actuator's
        pitch range and rate limit)."""
        d = read_discon(path)
        src = f"DISCON file {path}"
        mode = d.get("PC_ControlMode", 1)
        if mode != 1:
            raise ValueError(f"{src}: PC_ControlMode = {mode}; ROSCOPitch is ROSCO's PI pitch loop "
                             "(PC_ControlMode = 1); for a fixed pitch use jaxwind.FixedPitch")
        defaults = {}
        if params is not None:
            defaults = {"PC_RefSpd": float(np.mean(params.generator.rated_gen_speed)),
                        "PC_FinePit": math.radians(float(np.mean(params.pitch.min_deg))),
                        "PC_MaxPit": math.radians(float(np.mean(params.pitch.max_deg))),
                        "PC_MaxRat": math.radians(float(np.mean(params.pitch.rate_max_deg)))}
        if "PC_FinePit" not in d and "PC_MinPit" in d:
            d["PC_FinePit"] = d["PC_MinPit"]

        def get(name, default=None):
            if name in d:
                v = d[name]
            elif name in defaults:
                v = defaults[name]
            elif default is not None:
                v = default
            else:
                hint = "" if params is not None else " (or pass params=TurbineParams to take it from the turbine)"
                raise ValueError(f"{src}: entry {name} is missing{hint}")
            return v

        def number(name, default=None):
            v = get(name, default)
            if isinstance(v, (list, str)):
                raise ValueError(f"{src}: entry {name} must be one number, got {v!r}")
            return float(v)

        def table(name):
            v = get(name)
            if isinstance(v, str):
                raise ValueError(f"{src}: entry {name} must be numbers, got {v!r}")
            return tuple(float(x) for x in np.atleast_1d(np.asarray(v, dtype=float)))

        angles, kp, ki = table("PC_GS_angles"), table("PC_GS_KP"), table("PC_GS_KI")
        if "PC_GS_n" in d and int(d["PC_GS_n"]) != len(angles):
            raise ValueError(f"{src}: PC_GS_n = {d['PC_GS_n']} but PC_GS_angles has {len(angles)} values")
        max_rate = number("PC_MaxRat")
        ftype = get("F_LPFType", 1)
        if ftype not in (1, 2, 1.0, 2.0):
            raise ValueError(f"{src}: F_LPFType must be 1 (first order) or 2 (second order), got {ftype!r}")
        ctrl = cls(ref_gen_speed=number("PC_RefSpd"), fine_pitch_rad=number("PC_FinePit"),
                   max_pitch_rad=number("PC_MaxPit"), max_rate_rad_s=max_rate,
                   min_rate_rad_s=number("PC_MinRat", -max_rate), corner_rad_s=number("F_LPFCornerFreq"),
                   damping=number("F_LPFDamping", 0.7), gs_angles_rad=angles, gs_kp_s=kp, gs_ki=ki,
                   filter_type=int(ftype))
        try:
            ctrl.validate()
        except ValueError as exc:
            raise ValueError(f"{src}: {exc}") from None
        return ctrl

    # ---- protocol ------------------------------------------------------------------------
    def validate(self):
        def chk(name, lo=None, hi=None, lo_open=False, unit=""):
            check_field("controller", name, getattr(self, name), lo, hi, lo_open, unit)

        chk("ref_gen_speed", 0.0, lo_open=True, unit="rad/s (PC_RefSpd)")
        chk("fine_pitch_rad", -math.pi / 2, math.pi, unit="rad (PC_FinePit)")
        chk("max_pitch_rad", -math.pi / 2, math.pi, unit="rad (PC_MaxPit)")
        chk("max_rate_rad_s", 0.0, lo_open=True, unit="rad/s (PC_MaxRat)")
        chk("corner_rad_s", 0.0, 1e3, lo_open=True, unit="rad/s (F_LPFCornerFreq)")
        if self.filter_type == 2:  # ROSCO writes 0 when the first-order filter does not use it
            chk("damping", 0.0, 10.0, lo_open=True, unit="(F_LPFDamping, with F_LPFType = 2)")
        else:
            chk("damping", 0.0, 10.0, unit="(F_LPFDamping)")
        def concrete(x):
            try:
                return np.asarray(x, dtype=float)
            except Exception:  # traced inside jit or grad: nothing to check
                return None

        lo_rate, lo, hi = concrete(self.min_rate_rad_s), concrete(self.fine_pitch_rad), concrete(self.max_pitch_rad)
        if lo_rate is not None and not (np.all(np.isfinite(lo_rate)) and np.all(lo_rate < 0)):
            raise ValueError(f"controller field min_rate_rad_s (PC_MinRat) must be finite and < 0 rad/s, "
                             f"got {self.min_rate_rad_s}")
        if lo is not None and hi is not None and np.any(lo >= hi):
            raise ValueError("controller fields fine_pitch_rad < max_pitch_rad (PC_FinePit < PC_MaxPit) required, "
                             f"got {self.fine_pitch_rad} and {self.max_pitch_rad} rad")
        if self.filter_type not in (1, 2):
            raise ValueError(f"controller field filter_type (F_LPFType) must be 1 or 2, got {self.filter_type!r}")
        n = len(self.gs_angles_rad)
        if n < 1 or len(self.gs_kp_s) != n or len(self.gs_ki) != n:
            raise ValueError("controller fields gs_angles_rad, gs_kp_s, gs_ki (PC_GS_angles, PC_GS_KP, PC_GS_KI) "
                             f"must have one common length >= 1, got {len(self.gs_angles_rad)}, {len(self.gs_kp_s)}, "
                             f"{len(self.gs_ki)}")
        for name in ("gs_angles_rad", "gs_kp_s", "gs_ki"):
            if not all(math.isfinite(x) for x in getattr(self, name)):
                raise ValueError(f"controller field {name} must hold finite numbers, got {getattr(self, name)}")
        if any(b <= a for a, b in zip(self.gs_angles_rad, self.gs_angles_rad[1:])):
            raise ValueError(f"controller field gs_angles_rad (PC_GS_angles) must be strictly increasing, "
                             f"got {self.gs_angles_rad}")

    def init(self, trim, params):
        wg = jnp.asarray(trim.state.gen_speed)
        beta = jnp.deg2rad(jnp.asarray(trim.pitch_deg))
        integral = jnp.clip(beta, self.fine_pitch_rad, self.max_pitch_rad)
        return ROSCOPitchState(wg, wg, wg, wg, beta, beta, beta, beta, integral, beta)

    def _gains(self, beta_f):
        dtype = jnp.result_type(beta_f)
        if len(self.gs_angles_rad) == 1:
            return jnp.asarray(self.gs_kp_s[0], dtype), jnp.asarray(self.gs_ki[0], dtype)
        xs = jnp.asarray(self.gs_angles_rad, dtype)
        kp = jnp.interp(beta_f, xs, jnp.asarray(self.gs_kp_s, dtype))
        ki = jnp.interp(beta_f, xs, jnp.asarray(self.gs_ki, dtype))
        return kp, ki

    def step(self, state: ROSCOPitchState, meas: Measurements, params, dt):
        s = state
        wg = meas.gen_speed
        if self.filter_type == 1:
            wf = lpf1_step(s.speed_last, s.speed_filtered, wg, self.corner_rad_s, dt)
        else:
            wf = lpf2_step(s.speed_last, s.speed_last2, s.speed_filtered, s.speed_filtered2, wg,
                           self.corner_rad_s, self.damping, dt)
        beta = jnp.deg2rad(meas.pitch_deg)
        beta_f = lpf2_step(s.pitch_last, s.pitch_last2, s.pitch_filtered, s.pitch_filtered2, beta,
                           0.25 * self.corner_rad_s, 0.7, dt)
        e = self.ref_gen_speed - wf
        kp, ki = self._gains(beta_f)
        lo, hi = self.fine_pitch_rad, self.max_pitch_rad
        integral = jnp.clip(s.integral_rad + dt * ki * e, lo, hi)
        u = jnp.clip(kp * e + integral, lo, hi)
        u = s.command_rad + jnp.clip((u - s.command_rad) / dt, self.min_rate_rad_s, self.max_rate_rad_s) * dt
        new = ROSCOPitchState(wg, s.speed_last, wf, s.speed_filtered, beta, s.pitch_last, beta_f, s.pitch_filtered,
                              integral, u)
        return new, jnp.rad2deg(u), {"gen_speed_filtered": wf}


def write_discon(path, values: dict, title: str = "jaxwind") -> Path:
    """Write ``{Name: value}`` (numbers, strings, sequences of numbers) as ``value  ! Name`` lines
    that ``read_discon`` (and ROSCO) read; a ROSCO DISCON needs many more entries than the pitch
    loop's, so this is for the entries jaxwind reads and round trips, not a full ROSCO input."""
    lines = [f"! Controller parameter input file written by {title}"]
    for name, v in values.items():
        if isinstance(v, str):
            text = f'"{v}"'
        elif np.ndim(v):
            text = " ".join(f"{float(x):.10g}" for x in np.asarray(v, float).ravel())
        elif isinstance(v, (bool, np.bool_)):
            raise ValueError(f"write_discon: entry {name} is a bool; DISCON flags are integers 0/1")
        elif isinstance(v, (int, np.integer)):
            text = str(int(v))
        else:
            text = f"{float(v):.10g}"
        lines.append(f"{text:<24} ! {name}")
    path = Path(path)
    _io.write_text(path, "\n".join(lines) + "\n")
    return path


def rosco_gains_from_ibc(ibc, params) -> dict:
    """The DISCON pitch-loop entries equivalent to a jaxwind ``IBC`` on turbine ``params``: its gain
    schedule (``IBC.bind``) as ``PC_GS_angles`` (rad) and ``PC_GS_KP/KI = -kp, -ki * scale`` in ROSCO's
    units (``kp`` deg/(rad/s) -> rad/(rad/s); the sign flips with ROSCO's error ``ref - wf``), the rated
    generator speed as ``PC_RefSpd`` and the IBC's speed-filter corner (rad/s)."""
    ibc = ibc.bind(params)
    if ibc.gain_schedule:
        pitch0, step, scales = ibc.schedule
        angles = np.deg2rad(pitch0 + step * np.arange(len(scales)))
        scale = np.asarray(scales, float)
    else:
        angles, scale = np.zeros(1), np.ones(1)
    corner = 2 * math.pi * (ibc.speed_filter_hz if ibc.speed_filter_hz is not None else 1e2)
    return {"PC_ControlMode": 1, "F_LPFType": 1, "F_LPFCornerFreq": corner, "PC_GS_n": int(angles.size),
            "PC_GS_angles": angles, "PC_GS_KP": -math.radians(float(ibc.kp)) * scale,
            "PC_GS_KI": -math.radians(float(ibc.ki)) * scale,
            "PC_MaxPit": math.radians(float(np.mean(params.pitch.max_deg))),
            "PC_MinRat": -math.radians(float(np.mean(params.pitch.rate_max_deg))),
            "PC_MaxRat": math.radians(float(np.mean(params.pitch.rate_max_deg))),
            "PC_RefSpd": float(np.mean(params.generator.rated_gen_speed)),
            "PC_FinePit": math.radians(float(np.mean(params.pitch.min_deg)))}


def rosco_from_table(cls, table: dict, where: str) -> dict:
    """A study's ``[[controllers]]`` table of a ROSCO controller -> ``ROSCOPitch`` keyword values:
    ``discon = "path/to/DISCON.IN"`` (read by ``from_discon``), and any numeric field of
    ``ROSCOPitch`` (``ref_gen_speed``, ``corner_rad_s``, ...) to override the file's value; for
    ``jaxwind.registry.register_controller("rosco", ROSCOPitch, from_table=rosco_from_table)``."""
    from .registry import component_values

    table = {k: v for k, v in table.items() if k not in ("kind", "label")}
    path = table.pop("discon", None)
    if not isinstance(path, str) or not path:
        raise ValueError(f"{where}: a ROSCO controller needs discon = \"path/to/DISCON.IN\" (a ROSCO parameter file)")
    try:
        base = cls.from_discon(path)
    except ValueError as exc:
        raise ValueError(f"{where}.discon: {exc}") from None
    values = {f.name: getattr(base, f.name) for f in dataclasses.fields(cls) if f.name != "name"}
    values.update(component_values(cls, table, where))
    try:
        cls(**values).validate()
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    return values


__all__ = ["rosco_from_table", "ROSCOPitch", "ROSCOPitchState", "read_discon", "write_discon", "rosco_gains_from_ibc", "lpf1_step",
           "lpf2_step"]
