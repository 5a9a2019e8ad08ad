"""ROSCO inputs: the ``DISCON.IN`` parameter file and ROSCO's pitch controller.

- ``read_discon(path) -> dict``: ROSCO's ``value  ! Name - comment`` lines, arrays space-separated
  (the format that ``rosco.toolbox.utilities.write_DISCON`` writes and ``read_DISCON`` reads; that
  reader needs the ``rosco`` package and its WISDEM dependency, so this is a small parser of its own
  with errors that name the file, the line and the entry);
- ``ROSCOPitch``: ROSCO v2.10's collective pitch controller (``PC_ControlMode = 1``) as its Fortran
  source computes it (``DISCON.F90`` call order; ``Controllers.f90:PitchControl``,
  ``ControllerBlocks.f90:SetpointSmoother/PitchSaturation/WindSpeedEstimator``,
  ``Filters.f90:PreFilterMeasuredSignals``), built from a DISCON file with ``ROSCOPitch.from_discon``,
  with the pitch-side modes ROSCO's shipped files turn on: setpoint smoothing (``SS_Mode``), peak
  shaving (``PS_Mode``) with its wind-speed estimator (``WE_Mode`` 1 or 2), generator-speed notch
  filters (``F_GenSpdNotch_*``), the pitch-actuator filter (``PA_Mode``) and the ``PC_MinPit`` clip.
  Every other mode that changes the pitch or the torque is refused by name (``UNSUPPORTED_MODES``)
  unless the caller names it in ``ignore_modes``; then it runs without it and says so
  (``run_warnings``, the ``rosco_*`` metrics).

Units are ROSCO's: angles in rad, speeds in rad/s (``PC_RefSpd`` is the generator, high-speed shaft
speed), gains ``PC_GS_KP`` in s and ``PC_GS_KI`` dimensionless (rad of pitch per rad/s of speed
error, per second for KI), filter corners in rad/s. ROSCO's speed error is ``PC_RefSpd - wf``
(``ComputeVariablesSetpoints``), so its gains are negative (a positive gain is refused);
jaxwind's pitch is in deg at the controller's interface.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import _io
from ._pytree import pytree_dataclass, static_field
from ._validate import check_field
from .parameters import TurbineParams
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


# --------------------------------------------------------------------------------------------
# ROSCO's modes
# --------------------------------------------------------------------------------------------
#: Modes of a ROSCO 2.10 DISCON that change the pitch or the generator torque and that jaxwind does
#: not model: ``name -> (what it is, the values that are off)``. A file with one of them on is
#: refused unless the mode is named in ``ignore_modes`` (then it runs without it, with a warning).
UNSUPPORTED_MODES = {
    "IPC_ControlMode": ("individual pitch control (IPC)", (0,)),
    "Y_ControlMode": ("yaw-by-IPC (Y_ControlMode = 2; 0 and 1 do not touch the pitch)", (0, 1)),
    "TD_Mode": ("tower fore-aft damping", (0,)),
    "Fl_Mode": ("floating feedback", (0,)),
    "PRC_Mode": ("power reference control", (0,)),
    "SU_Mode": ("start-up", (0,)),
    "SD_Mode": ("shut-down", (0,)),
    "OL_Mode": ("open-loop control", (0,)),
    "AWC_Mode": ("active wake control", (0,)),
    "PF_Mode": ("pitch actuator faults", (0,)),
    "Ext_Mode": ("external controller library", (0,)),
    "ZMQ_Mode": ("ZeroMQ interface (set points from outside)", (0,)),
}
#: Modes jaxwind runs as ROSCO does (``ROSCOPitch``): ``name -> allowed values``.
PORTED_MODES = {"SS_Mode": (0, 1), "PS_Mode": (0, 1), "WE_Mode": (0, 1, 2), "PA_Mode": (0, 1, 2),
                "F_LPFType": (1, 2)}
#: Modes that act on outputs jaxwind has no actuator for (yaw, flaps, cables, structural control,
#: tower-resonance avoidance and fixed-pitch torque acting on the torque controller only): read and
#: recorded, the pitch is unaffected.
NO_PITCH_EFFECT_MODES = ("Flp_Mode", "CC_Mode", "StC_Mode", "TRA_Mode", "VS_FBP", "VS_ControlMode",
                         "VS_ConstPower")


def _entry(d: dict, name: str, default=None):
    """``d[name]`` matched case-insensitively (ROSCO's parser ignores case: ``Fl_Mode``/``FL_Mode``)."""
    if name in d:
        return d[name]
    low = name.lower()
    for k, v in d.items():
        if k.lower() == low:
            return v
    return default


def discon_modes(d: dict, src: str, ignore_modes=()) -> tuple:
    """``(ignored, notes)``: check the modes of a read DISCON (``read_discon``). A mode of
    ``UNSUPPORTED_MODES`` that is on raises ``ValueError`` naming every such mode, what it is and
    how to turn it off, unless it is in ``ignore_modes`` (then it is returned in ``ignored`` as
    ``"NAME=value (what)"``). ``ignore_modes`` naming a mode that is not a known ROSCO mode, or one
    that is off in the file, is an error too (a misspelt name must not pass unnoticed)."""
    ignore = [str(m) for m in ignore_modes]
    known = {k.lower(): k for k in list(UNSUPPORTED_MODES) + list(PORTED_MODES)}
    for m in ignore:
        if m.lower() not in known:
            raise ValueError(f"{src}: ignore_modes names {m!r}, not a ROSCO mode jaxwind checks; allowed: "
                             f"{sorted(known.values())}")
    ignore_low = {m.lower() for m in ignore}
    refused, ignored = [], []
    for name, (what, off) in UNSUPPORTED_MODES.items():
        v = _entry(d, name, 0)
        if isinstance(v, (list, str)):
            raise ValueError(f"{src}: entry {name} must be one integer, got {v!r}")
        if int(v) in off:
            if name.lower() in ignore_low:
                raise ValueError(f"{src}: ignore_modes names {name}, which is off ({name} = {int(v)}) in the file")
            continue
        text = f"{name} = {int(v)} ({what})"
        (ignored if name.lower() in ignore_low else refused).append(text)
    for name in ("SS_Mode", "PS_Mode", "PA_Mode"):
        if name.lower() in ignore_low:
            if int(_entry(d, name, 0)) == 0:
                raise ValueError(f"{src}: ignore_modes names {name}, which is off ({name} = 0) in the file")
            ignored.append(f"{name} = {int(_entry(d, name))} (run without it)")
    if refused:
        offs = ", ".join(f"{t.split(' = ')[0]} = {UNSUPPORTED_MODES[t.split(' = ')[0]][1][0]}" for t in refused)
        raise ValueError(f"{src}: ROSCO mode(s) that jaxwind does not model are on: {'; '.join(refused)}. "
                         f"Turn them off in the file ({offs}) or run without them: ignore_modes = "
                         f"{[t.split(' = ')[0] for t in refused]} in a study table, --rosco-ignore NAME on the "
                         "command line (the run then records a warning)")
    return tuple(ignored)


# --------------------------------------------------------------------------------------------
# More filters of ROSCO (Filters.f90) and its table look-ups (Functions.f90)
# --------------------------------------------------------------------------------------------
def notch_step(x1, x2, y1, y2, x, omega, beta_num, beta_den, dt):
    """ROSCO's ``NotchFilter``: ``H(s) = (s**2 + 2*omega*beta_num*s + omega**2)/(s**2 +
    2*omega*beta_den*s + omega**2)`` by the bilinear transform (``K = 2/dt``), unit DC gain."""
    k = 2.0 / dt
    den = k * k + 2.0 * omega * beta_den * k + omega * omega
    b2 = (k * k + 2.0 * omega * beta_num * k + omega * omega) / den
    b1 = (2.0 * omega * omega - 2.0 * k * k) / den
    b0 = (k * k - 2.0 * omega * beta_num * k + omega * omega) / den
    a1 = b1
    a0 = (k * k - 2.0 * omega * beta_den * k + omega * omega) / den
    return b2 * x + b1 * x1 + b0 * x2 - a1 * y1 - a0 * y2


def rate_limit(last, x, lo_rate, hi_rate, dt):
    """ROSCO's ``ratelimit``: ``last + clip((x - last)/dt, lo, hi)*dt``."""
    return last + jnp.clip((x - last) / dt, lo_rate, hi_rate) * dt


def interp2d_clamped(xs, ys, z, xq, yq):
    """ROSCO's ``interp2d``: bilinear in ``z[i_y, j_x]`` on the grid ``xs`` (columns) x ``ys``
    (rows), the query held at the grid's edges."""
    xs = jnp.asarray(xs)
    ys = jnp.asarray(ys)
    z = jnp.asarray(z)
    xq = jnp.clip(xq, xs[0], xs[-1])
    yq = jnp.clip(yq, ys[0], ys[-1])
    j = jnp.clip(jnp.searchsorted(xs, xq, side="right") - 1, 0, xs.shape[0] - 2)
    i = jnp.clip(jnp.searchsorted(ys, yq, side="right") - 1, 0, ys.shape[0] - 2)
    tx = (xq - xs[j]) / (xs[j + 1] - xs[j])
    ty = (yq - ys[i]) / (ys[i + 1] - ys[i])
    f1 = (1.0 - tx) * z[i, j] + tx * z[i, j + 1]
    f2 = (1.0 - tx) * z[i + 1, j] + tx * z[i + 1, j + 1]
    return (1.0 - ty) * f1 + ty * f2


#: Fortran's ``EPSILON`` of a double, as a Python float: a weakly typed constant that keeps a
#: float32 run in float32 (``np.finfo(float).eps`` is a float64 scalar, which promotes it).
_EPS = float(np.finfo(np.float64).eps)


class ROSCOPitchState(NamedTuple):
    """State of ``ROSCOPitch``; a filter's state is ``(x1, x2, y1, y2)``: its last two inputs and
    outputs (a first-order filter uses ``x1, y1``). Parts of modes that are off are ``()``."""

    speed: tuple  # generator-speed low-pass (F_LPFType), rad/s
    notches: tuple  # one filter state per generator-speed notch, rad/s
    pitch_filter: tuple  # BlPitchCMeasF: the pitch low-passed at F_LPFCornerFreq/4, damping 0.7, rad
    integral_rad: object  # the PI's integral term, rad
    min_pitch_last: object  # LocalVar%PC_MinPit of the last sample (the PI's lower limit), rad
    rate_pi: object  # memory of the rate limit on the collective PI command (PC_PitComT), rad
    rate_blade: object  # memory of the rate limit on the blade command (PitCom), rad
    command_rad: object  # PitComAct: the last command sent, which ROSCO reads back as the pitch, rad
    smoother: tuple  # (x1, x2, y1, y2) of the set-point smoother's low-pass (SS_DelOmegaF), rad/s
    power_last: object  # VS_LastGenPwr: the generator power of the last sample, W
    rotor: tuple  # rotor-speed low-pass (RotSpeedF), rad/s (WSE only)
    torque: tuple  # VS_LastGenTrqF: the generator torque low-passed at F_LPFCornerFreq, N m (WSE only)
    wind_estimate: object  # WE_Vw: the estimated wind speed, m/s (WSE only)
    wind_filter: tuple  # WE_Vw_F: WE_Vw low-passed at F_WECornerFreq, m/s (WSE only)
    ekf: tuple  # (xh (..., 3): rotor speed rad/s, turbulent and mean wind m/s; P (..., 3, 3); K (..., 3))
    actuator: tuple  # PA_Mode filter state, rad
    estimator_on: object  # WE_Op of the last sample: 1.0 while the estimator's inputs are in range, else 0.0
    hub_wind: tuple  # (wind m/s, (x1, x2, y1, y2) of HorWindV_F): the hub-height wind ROSCO falls back on


def _filter(state, x, corner, damping, order, dt):
    """One sample of a ROSCO low-pass of order 1 or 2: ``(new state, output)``."""
    x1, x2, y1, y2 = state
    if order == 1:
        y = lpf1_step(x1, y1, x, corner, dt)
    else:
        y = lpf2_step(x1, x2, y1, y2, x, corner, damping, dt)
    return (x, x1, y, y1), y


def _pick(cond, a, b):
    """``where(cond, a, b)`` with ``cond`` of the batch shape and ``a, b`` of it plus trailing axes."""
    cond = jnp.asarray(cond)
    return jnp.where(cond.reshape(cond.shape + (1,) * (jnp.ndim(a) - cond.ndim)), a, b)


def _settled(x):
    """A filter state settled at ``x`` (ROSCO's reset: every input and output equal to ``x``)."""
    return (x, x, x, x)


@pytree_dataclass
class ROSCOPitch:
    """ROSCO's collective pitch controller (ROSCO v2.10, NREL; Abbas et al., Wind Energ. Sci. 7,
    2022), ``PC_ControlMode = 1``, one sample as ``DISCON.F90`` calls it:

    - ``wf``: the generator speed low-passed at ``F_LPFCornerFreq`` (rad/s), first order
      (``F_LPFType = 1``) or second order with ``F_LPFDamping`` (``F_LPFType = 2``), bilinear, then
      through the generator-speed notches (``F_GenSpdNotch_Ind``: ``F_NotchFreqs``,
      ``F_NotchBetaNum/Den``) in their order (``PreFilterMeasuredSignals``);
    - the pitch ROSCO reads is its own last command ``PitComAct`` (``ReadAvrSWAP``: ``BlPitch =
      PitComAct`` after the first call), so jaxwind's measured pitch is not read; ``beta_f`` is it
      through a second-order low-pass at ``F_LPFCornerFreq/4``, damping 0.7 (``BlPitchCMeasF``);
    - set-point smoothing (``SS_Mode = 1``): ``dW = ((beta - PC_MinPit_last)/0.524*SS_VSGain -
      (VS_RtPwr - P_last)/VS_RtPwr*SS_PCGain)*PC_RefSpd`` low-passed at ``F_SSCornerFreq``; the
      pitch reference is ``PC_RefSpd - dWf`` while ``dWf < 0`` (``SetpointSmoother``,
      ``ComputeVariablesSetpoints``; the filter of the last sample is used, as there);
    - ``e = PC_RefSpd - wf``, gains ``KP, KI = interp(beta_f, PC_GS_angles, PC_GS_KP/KI)`` held at
      the ends; ``I = clip(I + dt*KI*e, m_last, PC_MaxPit)``, ``u = clip(KP*e + I, m_last,
      PC_MaxPit)`` with ``m_last`` the minimum pitch of the last sample (``PIController``);
    - the minimum pitch ``m = max(interp(WE_Vw_F, PS_WindSpeeds, PS_BldPitchMin), PC_FinePit)``
      with peak shaving (``PS_Mode = 1``; ``PitchSaturation``), else ``PC_FinePit``; ``WE_Vw_F`` is
      the wind-speed estimate of the last sample low-passed at ``F_WECornerFreq``; the estimate is
      ROSCO's extended Kalman filter (``WE_Mode = 2``, ``WindSpeedEstimator``) on the filtered rotor
      speed, the command pitch and the filtered generator torque with the rotor's Cp table
      (``PerfFileName``) and ``WE_FOPoles``;
    - ``u = ratelimit(clip(u, m, PC_MaxPit))``, the blade command ``ratelimit(clip(u, m,
      PC_MaxPit))``, through the actuator filter (``PA_Mode`` 1: first order, 2: second order at
      ``PA_CornerFreq``, ``PA_Damping``), ``clip(., PC_MinPit, PC_MaxPit)`` and a last
      ``ratelimit`` (each rate limit ``[PC_MinRat, PC_MaxRat]`` from its own last output).

    Where an input of the estimator leaves its range (``WE_Op = 0``: the pitch below ``PC_MinPit`` or
    above the Cp table, the torque below ``1e-4*VS_RtTq``, the rotor speed below a quarter of
    ``VS_MinOMSpd``) ROSCO uses the hub-height wind low-passed at ``F_WECornerFreq/10`` instead and
    restarts the filter when the inputs come back, as here. Differences from the compiled controller:
    jaxwind's controllers do not measure the wind, so that hub-height wind is the wind of the start
    (the trim's; the compiled controller driven with a constant anemometer reading does the same);
    ROSCO's estimator reads its own last torque demand, jaxwind's the measured generator torque (the
    converter's, which follows the demand); ROSCO's reset of a NaN estimate is not modelled. The
    generator torque is jaxwind's torque controller (the DISCON's ``VS_*`` are not read here). Tables
    are static fields (tuples): changing them recompiles.
    """

    ref_gen_speed: float = 162.0  # PC_RefSpd, rad/s
    fine_pitch_rad: float = 0.0  # PC_FinePit (ROSCO's minimum pitch without peak shaving), rad
    max_pitch_rad: float = math.pi / 2  # PC_MaxPit, rad
    max_rate_rad_s: float = math.radians(8.0)  # PC_MaxRat, rad/s
    min_rate_rad_s: float = -math.radians(8.0)  # PC_MinRat, rad/s
    corner_rad_s: float = 2 * math.pi * 1.0  # F_LPFCornerFreq, rad/s
    damping: float = 0.7  # F_LPFDamping (second-order filter only), -
    min_pitch_rad: object = None  # PC_MinPit (the clip of the command sent), rad; None: fine_pitch_rad
    ss_vs_gain: float = 1.0  # SS_VSGain, -
    ss_pc_gain: float = 0.001  # SS_PCGain, -
    ss_corner_rad_s: float = 0.6283  # F_SSCornerFreq, rad/s
    rated_power_w: float = 4.8e6  # VS_RtPwr (the set-point smoother's power), W
    we_corner_rad_s: float = 0.20944  # F_WECornerFreq, rad/s
    we_blade_radius_m: float = 63.0  # WE_BladeRadius, m
    we_gearbox_ratio: float = 97.0  # WE_GearboxRatio, -
    we_inertia_kg_m2: float = 4.3702538e7  # WE_Jtot (low-speed shaft), kg m^2
    we_air_density: float = 1.225  # WE_RhoAir, kg/m^3
    we_min_gen_speed: float = 0.0  # VS_MinOMSpd (the estimator's speed floor is a quarter of it), rad/s
    we_rated_torque: float = 0.0  # VS_RtTq (the estimator's torque floor is 1e-4 of it), N m
    pa_corner_rad_s: float = 3.14  # PA_CornerFreq, rad/s
    pa_damping: float = 0.707  # PA_Damping, -
    gs_angles_rad: tuple = static_field((0.0,))  # PC_GS_angles, rad
    gs_kp_s: tuple = static_field((-math.radians(4.0),))  # PC_GS_KP, s (rad per rad/s)
    gs_ki: tuple = static_field((-math.radians(1.0),))  # PC_GS_KI, - (rad per rad/s per s)
    filter_type: int = static_field(1)  # F_LPFType
    ss_mode: int = static_field(0)  # SS_Mode
    ps_mode: int = static_field(0)  # PS_Mode
    we_mode: int = static_field(0)  # WE_Mode (2 with peak shaving)
    pa_mode: int = static_field(0)  # PA_Mode
    notch_freqs_rad_s: tuple = static_field(())  # F_NotchFreqs of the generator-speed notches, rad/s
    notch_beta_num: tuple = static_field(())  # F_NotchBetaNum, -
    notch_beta_den: tuple = static_field(())  # F_NotchBetaDen, -
    ps_wind_speeds: tuple = static_field(())  # PS_WindSpeeds, m/s
    ps_min_pitch_rad: tuple = static_field(())  # PS_BldPitchMin, rad
    we_poles_wind: tuple = static_field(())  # WE_FOPoles_v, m/s
    we_poles: tuple = static_field(())  # WE_FOPoles, 1/s
    cp_pitch_deg: tuple = static_field(())  # the Cp table's pitch angles (Beta_vec), deg
    cp_tsr: tuple = static_field(())  # its tip-speed ratios (TSR_vec), -
    cp_table: tuple = static_field(())  # Cp_mat, rows tsr, columns pitch, -
    ignored_modes: str = static_field("")  # modes of the file run without ("; "-separated), for the record
    turbine_rated_gen_speed: object = static_field(None)  # the turbine's rated generator speed (bind), rad/s
    gain_schedule_note: str = static_field("")  # a positive part of the gain schedule, run as ROSCO runs it (bind)
    name: str = static_field("rosco")

    design_ranges = {"ref_gen_speed": (1e-3, 1e4), "corner_rad_s": (1e-3, 1e3)}

    @property
    def measured(self):
        """The channels this controller reads (the pitch is its own last command, not measured)."""
        m = ["gen_speed"]
        if self.ss_mode:
            m.append("gen_power")
        if self.we_mode == 2:
            m += ["rotor_speed", "gen_torque"]
        return tuple(m)

    def trim(self, params, wind_speed, torque):
        """The closed-loop operating point at ``wind_speed`` (``jaxwind.trim.operating_point``)."""
        from .trim import operating_point

        return operating_point(params, wind_speed, torque)

    # ---- construction --------------------------------------------------------------------
    @classmethod
    def from_discon(cls, path, params=None, ignore_modes=(), overrides=None) -> "ROSCOPitch":
        """The controller of a ROSCO ``DISCON.IN`` (``read_discon``; see ``discon_values``), with
        ``overrides`` (``{field: value}``, fields of this class) applied after the file is read."""
        values = discon_values(path, params=params, ignore_modes=ignore_modes)
        src = f"DISCON file {path}"
        if overrides:
            values.update(override_values(cls, overrides, src))
        ctrl = cls(**values)
        try:
            ctrl.validate()
        except ValueError as exc:
            raise ValueError(f"{src}: {exc}") from None
        if ctrl.ignored_modes:
            warnings.warn(f"{src}: run without {ctrl.ignored_modes} (ignore_modes): jaxwind's pitch loop differs "
                          "from ROSCO's there", RuntimeWarning, stacklevel=2)
        return ctrl

    # ---- the turbine ---------------------------------------------------------------------
    def bind(self, params) -> "ROSCOPitch":
        """This controller with the turbine's rated generator speed recorded, and a warning when
        ``PC_RefSpd`` differs from it by more than 1 % (a DISCON made for another turbine)."""
        rated = float(np.mean(np.asarray(params.generator.rated_gen_speed, float)))
        try:
            ref = float(np.mean(np.asarray(self.ref_gen_speed, float)))
        except Exception:  # traced (tuning): nothing to check
            return self
        if self.turbine_rated_gen_speed is not None and abs(self.turbine_rated_gen_speed - rated) < 1e-9:
            return self
        if abs(ref / rated - 1.0) > REF_SPEED_TOLERANCE:
            warnings.warn(self._ref_speed_message(ref, rated), RuntimeWarning, stacklevel=2)
        note = self._check_schedule(params)
        return dataclasses.replace(self, turbine_rated_gen_speed=rated, gain_schedule_note=note)

    def _check_schedule(self, params) -> str:
        """Refuse a gain schedule of the wrong sign where the turbine operates, and describe a positive
        part elsewhere (``gain_schedule_note``; ``""`` when every gain is negative).

        Where it operates: the full-load trims (rated rotor speed) from rated wind to the cut-out
        ``limits.cut_out_wind_speed``, whose pitch range is the one the IBC's schedule spans
        (``jaxwind.trim``); the batch mean of per-turbine parameters. There the rigid-rotor speed loop
        that ROSCO's schedules are tuned on (``J dw = A dw + B dbeta``, ``trim.full_load_speed_loop``)
        with ROSCO's ``beta = KP*e + KI*int(e)``, ``e = PC_RefSpd - N*w``, must be damped,
        ``A - B*N*KP < 0``, and its integral act the right way, ``B*N*KI > 0``: a ``PC_GS_KP`` may be
        positive where the aerodynamic damping outweighs it (ROSCO's IEA-15-240-RWT, BAR_10 and
        MHK_RM1 files, tuned so near cut-out), and any gain beyond the range runs as ROSCO runs it."""
        positive = [(a, kp, ki) for a, kp, ki in zip(self.gs_angles_rad, self.gs_kp_s, self.gs_ki) if kp > 0 or ki > 0]
        if not positive:
            return ""
        from .trim import full_load_speed_loop, operating_pitch_range

        mean = jax.tree_util.tree_map(lambda x: float(np.mean(np.asarray(x, float))), params._replace(rotor=None))
        nominal = mean._replace(rotor=params.rotor)
        lo, hi, v_hi = operating_pitch_range(nominal)
        n_gear = float(nominal.drivetrain.gear_ratio)
        angles = np.degrees(np.asarray(self.gs_angles_rad, float))
        grid = np.union1d(np.linspace(lo, hi, 61), angles[(angles > lo) & (angles < hi)])
        wind, a, b = full_load_speed_loop(nominal, grid)
        kp = np.interp(np.radians(grid), self.gs_angles_rad, self.gs_kp_s)
        ki = np.interp(np.radians(grid), self.gs_angles_rad, self.gs_ki)
        ok = np.isfinite(wind) & (b < 0)
        damping = -(a - b * n_gear * kp)
        integral = b * n_gear * ki
        src = "rosco: the gain schedule"
        where = (f"inside the pitch range where the turbine operates ({lo:.3g} to {hi:.3g} deg: its full-load "
                 f"trims from rated wind to the cut-out {v_hi:g} m/s)")
        for i in np.flatnonzero(ok):
            if not integral[i] > 0:
                raise ValueError(
                    f"{src}: PC_GS_KI = {ki[i]:.4g} at {grid[i]:.3g} deg (the full-load trim at {wind[i]:.3g} m/s), "
                    f"{where}, is >= 0: ROSCO's speed error is PC_RefSpd - speed, so a positive integral gain pitches "
                    "the wrong way; flip the sign of the schedule")
            if not damping[i] > 0:
                raise ValueError(
                    f"{src}: PC_GS_KP = {kp[i]:.4g} at {grid[i]:.3g} deg (the full-load trim at {wind[i]:.3g} m/s), "
                    f"{where}, leaves the speed loop undamped: there KP must be below A/(B*N) = "
                    f"{a[i] / (b[i] * n_gear):.4g} s (ROSCO's speed error is PC_RefSpd - speed, so its gains are "
                    "negative; a positive KP only where the aerodynamic damping outweighs it); flip its sign")
        first = math.degrees(positive[0][0])
        return (f"PC_GS_KP/PC_GS_KI positive from {first:.3g} deg (PC_GS_angles {positive[0][0]:.4g} rad), run as "
                f"ROSCO runs it: the speed loop stays damped over the turbine's operating pitch range {lo:.3g} to "
                f"{hi:.3g} deg (full-load trims up to the cut-out {v_hi:g} m/s)")

    @staticmethod
    def _ref_speed_message(ref, rated):
        return (f"rosco: PC_RefSpd = {ref:.6g} rad/s differs from the turbine's rated generator speed "
                f"{rated:.6g} rad/s by {100 * (ref / rated - 1):+.1f} % (more than 1 %): the DISCON was made "
                "for another turbine (use its turbine, e.g. --turbine nrel5mw for ROSCO's NREL-5MW file, or "
                "--set ref_gen_speed=...)")

    @property
    def run_warnings(self) -> tuple:
        """What this run leaves out or gets wrong, for the record (metrics.json ``warnings``)."""
        out = []
        if self.ignored_modes:
            out.append(f"rosco: run without {self.ignored_modes} (ignore_modes)")
        if self.gain_schedule_note:
            out.append(f"rosco: {self.gain_schedule_note}")
        if self.turbine_rated_gen_speed is not None:
            try:
                ref = float(np.mean(np.asarray(self.ref_gen_speed, float)))
            except Exception:
                ref = None
            if ref is not None and abs(ref / self.turbine_rated_gen_speed - 1.0) > REF_SPEED_TOLERANCE:
                out.append(self._ref_speed_message(ref, self.turbine_rated_gen_speed))
        return tuple(out)

    def derived_metrics(self, metrics, config) -> dict:
        """``rosco_ref_speed_ratio`` (``PC_RefSpd`` over the turbine's rated generator speed),
        ``rosco_ref_speed_warning`` (1 where it is more than 1 % off) and ``rosco_ignored_modes``
        (how many modes of the file run without)."""
        n = np.shape(metrics["flag_code"])
        if self.turbine_rated_gen_speed is None:
            ratio = np.full(n, np.nan)
        else:
            ratio = np.broadcast_to(np.asarray(self.ref_gen_speed, float) / self.turbine_rated_gen_speed, n)
        count = 0 if not self.ignored_modes else len(self.ignored_modes.split("; "))
        return {"rosco_ref_speed_ratio": np.array(ratio, float),
                "rosco_ref_speed_warning": (np.abs(ratio - 1.0) > REF_SPEED_TOLERANCE).astype(float),
                "rosco_ignored_modes": np.full(n, float(count))}

    # ---- protocol ------------------------------------------------------------------------
    def validate(self):
        def chk(name, lo=None, hi=None, lo_open=False, unit=""):
            check_field("controller", name, getattr(self, name), lo, hi, lo_open, unit)

        chk("ref_gen_speed", 0.0, lo_open=True, unit="rad/s (PC_RefSpd)")
        chk("fine_pitch_rad", -math.pi / 2, math.pi, unit="rad (PC_FinePit)")
        chk("max_pitch_rad", -math.pi / 2, math.pi, unit="rad (PC_MaxPit)")
        if self.min_pitch_rad is not None:
            chk("min_pitch_rad", -math.pi / 2, math.pi, unit="rad (PC_MinPit)")
        chk("max_rate_rad_s", 0.0, lo_open=True, unit="rad/s (PC_MaxRat)")
        chk("corner_rad_s", 0.0, 1e3, lo_open=True, unit="rad/s (F_LPFCornerFreq)")
        if self.filter_type == 2:  # ROSCO writes 0 when the first-order filter does not use it
            chk("damping", 0.0, 10.0, lo_open=True, unit="(F_LPFDamping, with F_LPFType = 2)")
        else:
            chk("damping", 0.0, 10.0, unit="(F_LPFDamping)")
        if self.ss_mode:
            chk("ss_corner_rad_s", 0.0, 1e3, lo_open=True, unit="rad/s (F_SSCornerFreq)")
            chk("rated_power_w", 0.0, lo_open=True, unit="W (VS_RtPwr)")
            chk("ss_vs_gain", 0.0, unit="(SS_VSGain)")
            chk("ss_pc_gain", 0.0, unit="(SS_PCGain)")
        if self.we_mode == 2:
            chk("we_corner_rad_s", 0.0, 1e3, lo_open=True, unit="rad/s (F_WECornerFreq)")
            chk("we_blade_radius_m", 0.0, lo_open=True, unit="m (WE_BladeRadius)")
            chk("we_gearbox_ratio", 0.0, lo_open=True, unit="(WE_GearboxRatio)")
            chk("we_inertia_kg_m2", 0.0, lo_open=True, unit="kg m^2 (WE_Jtot)")
            chk("we_air_density", 0.0, lo_open=True, unit="kg/m^3 (WE_RhoAir)")
            chk("we_min_gen_speed", 0.0, unit="rad/s (VS_MinOMSpd)")
            chk("we_rated_torque", 0.0, unit="N m (VS_RtTq)")
        if self.pa_mode:
            chk("pa_corner_rad_s", 0.0, 1e3, lo_open=True, unit="rad/s (PA_CornerFreq)")
            if self.pa_mode == 2:
                chk("pa_damping", 0.0, 10.0, lo_open=True, unit="(PA_Damping)")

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
        if self.min_pitch_rad is not None:
            m = concrete(self.min_pitch_rad)
            if m is not None and hi is not None and np.any(m >= hi):
                raise ValueError("controller fields min_pitch_rad < max_pitch_rad (PC_MinPit < PC_MaxPit) required, "
                                 f"got {self.min_pitch_rad} and {self.max_pitch_rad} rad")
        for name, allowed in (("filter_type", (1, 2)), ("ss_mode", (0, 1)), ("ps_mode", (0, 1)),
                              ("we_mode", (0, 1, 2)), ("pa_mode", (0, 1, 2))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"controller field {name} must be one of {list(allowed)}, got {getattr(self, name)!r}")
        if self.ps_mode and self.we_mode != 2:
            raise ValueError(f"controller field ps_mode = 1 (PS_Mode, peak shaving) needs we_mode = 2 (WE_Mode = 2, "
                             f"ROSCO's extended Kalman filter); got we_mode = {self.we_mode}: WE_Mode = 0 reads the "
                             "hub-height wind, which jaxwind's controllers do not measure, and WE_Mode = 1 is not ported")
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
        # the sign where every turbine's pitch loop acts (the schedule's first angle, the lowest pitch);
        # a positive part further on is checked against the turbine's operating range (bind)
        if self.gs_kp_s[0] > 0 or self.gs_ki[0] > 0 or not (self.gs_kp_s[0] < 0 or self.gs_ki[0] < 0):
            raise ValueError("controller fields gs_kp_s, gs_ki (PC_GS_KP, PC_GS_KI) must be < 0 at the first "
                             "PC_GS_angles entry (not both 0): ROSCO's speed error is PC_RefSpd - speed (Controllers.f90), "
                             f"so a pitch that rises with the speed needs negative gains; got PC_GS_KP "
                             f"{list(self.gs_kp_s)}, PC_GS_KI {list(self.gs_ki)} (flip their sign)")
        k = len(self.notch_freqs_rad_s)
        if len(self.notch_beta_num) != k or len(self.notch_beta_den) != k:
            raise ValueError("controller fields notch_freqs_rad_s, notch_beta_num, notch_beta_den must have one length")
        for w, bn, bd in zip(self.notch_freqs_rad_s, self.notch_beta_num, self.notch_beta_den):
            if not (math.isfinite(w) and w > 0 and math.isfinite(bn) and bn >= 0 and math.isfinite(bd) and bd > 0):
                raise ValueError("controller notch filter (F_NotchFreqs > 0 rad/s, F_NotchBetaNum >= 0, F_NotchBetaDen > 0) "
                                 f"required, got {w}, {bn}, {bd}")
        if self.ps_mode and (len(self.ps_wind_speeds) < 1 or len(self.ps_wind_speeds) != len(self.ps_min_pitch_rad)):
            raise ValueError("controller fields ps_wind_speeds, ps_min_pitch_rad (PS_WindSpeeds, PS_BldPitchMin) "
                             "must have one common length >= 1 with peak shaving")
        if self.we_mode == 2:
            if len(self.we_poles_wind) < 1 or len(self.we_poles_wind) != len(self.we_poles):
                raise ValueError("controller fields we_poles_wind, we_poles (WE_FOPoles_v, WE_FOPoles) must have one "
                                 "common length >= 1 with the wind-speed estimator")
            nb, nt = len(self.cp_pitch_deg), len(self.cp_tsr)
            if nb < 2 or nt < 2 or len(self.cp_table) != nt or any(len(r) != nb for r in self.cp_table):
                raise ValueError("controller fields cp_pitch_deg, cp_tsr, cp_table (the Cp table of PerfFileName) must "
                                 "be a grid of at least 2 x 2 with cp_table rows = tsr, columns = pitch")
            for name in ("ps_wind_speeds", "we_poles_wind", "cp_pitch_deg", "cp_tsr"):
                v = getattr(self, name)
                if any(b <= a for a, b in zip(v, v[1:])):
                    raise ValueError(f"controller field {name} must be strictly increasing")

    # ---- state ---------------------------------------------------------------------------
    def _min_pitch(self, wind_filtered):
        """``LocalVar%PC_MinPit``: ``max(PS_BldPitchMin(WE_Vw_F), PC_FinePit)`` with peak shaving."""
        if not self.ps_mode:
            return jnp.asarray(self.fine_pitch_rad) + jnp.zeros_like(wind_filtered)
        dtype = jnp.result_type(wind_filtered)
        ps = jnp.interp(wind_filtered, jnp.asarray(self.ps_wind_speeds, dtype), jnp.asarray(self.ps_min_pitch_rad, dtype))
        return jnp.maximum(ps, self.fine_pitch_rad)

    def _smoother_input(self, beta, min_pitch_last, power_last):
        """``SetpointSmoother``'s ``DelOmega`` (rad/s)."""
        return ((beta - min_pitch_last) / 0.524 * self.ss_vs_gain
                - (self.rated_power_w - power_last) / self.rated_power_w * self.ss_pc_gain) * self.ref_gen_speed

    def state_at(self, gen_speed, rotor_speed, pitch_rad, gen_torque, gen_power, wind_speed, *, first_call=False):
        """The state of a controller at rest at these values (rad/s, rad, N m, W, m/s): every
        filter settled at its input, the PI integral and the rate limits at ``pitch_rad``, the
        estimator at ``rotor_speed`` and ``wind_speed`` with ROSCO's initial covariance. With
        ``first_call`` it is the state after ROSCO's first call (``iStatus = 0``) with these inputs,
        which the compiled controller starts from (the set-point smoother's filter then starts from
        ``DelOmega`` with ``PC_MinPit`` and ``VS_LastGenPwr`` still 0, as in ROSCO), else the set-point
        smoother starts settled."""
        wg = jnp.asarray(gen_speed)
        z = jnp.zeros_like(wg)
        beta = z + pitch_rad
        wind = z + wind_speed
        vwf = wind if self.ps_mode else z
        m = self._min_pitch(vwf)
        smoother = ()
        if self.ss_mode:
            if first_call:
                d = self._smoother_input(beta, z, z)
            else:
                d = self._smoother_input(beta, m, z + gen_power)
            smoother = _settled(d)
        rotor = torque = wind_filter = ekf = hub = ()
        estimate = on = ()
        if self.we_mode == 2:
            on = z + 1.0
            hub = (wind, _settled(wind))
            wr = z + rotor_speed
            rotor = _settled(wr)
            torque = _settled(z + gen_torque)
            floor = 0.25 * self.we_min_gen_speed / self.we_gearbox_ratio
            om0 = jnp.where(wr < floor, floor + _EPS, wr)
            vm0 = jnp.maximum(wind, 3.0)
            xh = jnp.stack([om0, z, vm0], axis=-1)
            p = jnp.broadcast_to(jnp.diag(jnp.asarray([0.01, 0.01, 1.0], xh.dtype)), xh.shape + (3,))
            ekf = (xh, p, jnp.zeros_like(xh))
            estimate = vm0
            wind_filter = _settled(wind)
        notches = tuple(_settled(wg) for _ in self.notch_freqs_rad_s)
        actuator = _settled(beta) if self.pa_mode else ()
        return ROSCOPitchState(_settled(wg), notches, _settled(beta), beta, m, beta, beta, beta, smoother,
                               z + gen_power, rotor, torque, estimate, wind_filter, ekf, actuator, on, hub)

    def init(self, trim, params):
        """At rest at the trim (``state_at``): its speeds, pitch, torque and wind, its power
        ``eta_g*Tg*wg``."""
        st = trim.state
        power = np.asarray(params.generator.efficiency, float) * np.asarray(st.gen_torque) * np.asarray(st.gen_speed)
        return self.state_at(jnp.asarray(st.gen_speed), jnp.asarray(st.rotor_speed),
                             jnp.deg2rad(jnp.asarray(trim.pitch_deg)), jnp.asarray(st.gen_torque),
                             jnp.asarray(power), jnp.asarray(trim.wind_speed))

    def _gains(self, beta_f):
        dtype = jnp.result_type(beta_f)
        if len(self.gs_angles_rad) == 1:
            return jnp.asarray(self.gs_kp_s[0], dtype), jnp.asarray(self.gs_ki[0], dtype)
        xs = jnp.asarray(self.gs_angles_rad, dtype)
        kp = jnp.interp(beta_f, xs, jnp.asarray(self.gs_kp_s, dtype))
        ki = jnp.interp(beta_f, xs, jnp.asarray(self.gs_ki, dtype))
        return kp, ki

    def _cp(self, pitch_deg, tsr):
        dtype = jnp.result_type(pitch_deg)
        return interp2d_clamped(jnp.asarray(self.cp_pitch_deg, dtype), jnp.asarray(self.cp_tsr, dtype),
                                jnp.asarray(self.cp_table, dtype), pitch_deg, tsr)

    def _estimator(self, s: ROSCOPitchState, speed, pitch, torque, dt):
        """ROSCO's extended Kalman filter (``WindSpeedEstimator``, ``WE_Mode = 2``): ``(ekf, WE_Vw)``."""
        xh, p, k = s.ekf
        eps = _EPS
        radius, jtot, rho = self.we_blade_radius_m, self.we_inertia_kg_m2, self.we_air_density
        om_r = jnp.maximum(xh[..., 0], eps)
        v_t, v_m = xh[..., 1], xh[..., 2]
        v_h = v_t + v_m
        length, ti, r_m = 6.0 * radius, 0.18, 0.02
        dtype = jnp.result_type(speed)
        a_op = jnp.interp(v_h, jnp.asarray(self.we_poles_wind, dtype), jnp.asarray(self.we_poles, dtype))
        lam = jnp.maximum(speed, eps) * radius / v_h
        cp_op = jnp.maximum(self._cp(jnp.rad2deg(pitch), lam), 0.0)
        c = 1.0 / (2.0 * jtot) * rho * math.pi * radius**2 / om_r * 3.0 * cp_op * v_h**2
        zero = jnp.zeros_like(c)
        f = jnp.stack([jnp.stack([a_op, c, c], -1),
                       jnp.stack([zero, -math.pi * v_m / (2.0 * length), -math.pi * v_t / (2.0 * length)], -1),
                       jnp.stack([zero, zero, zero], -1)], -2)
        q = jnp.stack([jnp.stack([zero + 1e-5, zero, zero], -1),
                       jnp.stack([zero, math.pi * v_m**3 * ti**2 / length, zero], -1),
                       jnp.stack([zero, zero, zero + 4.0 / 600.0], -1)], -2)
        vw_last = s.wind_estimate
        vw_safe = jnp.maximum(vw_last, eps)
        cp_tau = self._cp(jnp.rad2deg(pitch), speed * radius / vw_safe)
        tau_r = jnp.maximum(0.5 * rho * math.pi * radius**2 * (vw_last**3 / speed) * cp_tau, 0.0)
        a = math.pi * v_m / (2.0 * length)
        dxh = jnp.stack([(tau_r - self.we_gearbox_ratio * torque) / jtot, -a * v_t, zero], -1)
        xh = xh + dt * dxh
        ft = jnp.swapaxes(f, -1, -2)
        kk = k[..., :, None] * k[..., None, :]
        p = p + dt * (f @ p + p @ ft + q - kk * r_m)
        s_inn = p[..., 0, 0] + r_m
        k = p[..., :, 0] / s_inn[..., None]
        xh = xh + k * (speed - om_r)[..., None]
        p = p - k[..., :, None] * p[..., None, 0, :]
        return (xh, p, k), xh[..., 1] + xh[..., 2]

    def step(self, state: ROSCOPitchState, meas: Measurements, params, dt):
        s = state
        order = self.filter_type
        beta = s.command_rad  # ROSCO's BlPitch: its own last command
        speed_state, wf = _filter(s.speed, meas.gen_speed, self.corner_rad_s, self.damping, order, dt)
        notches = []
        for st, w, bn, bd in zip(s.notches, self.notch_freqs_rad_s, self.notch_beta_num, self.notch_beta_den):
            x1, x2, y1, y2 = st
            y = notch_step(x1, x2, y1, y2, wf, w, bn, bd, dt)
            notches.append((wf, x1, y, y1))
            wf = y
        pitch_state, beta_f = _filter(s.pitch_filter, beta, 0.25 * self.corner_rad_s, 0.7, 2, dt)
        rotor = torque = wind_filter = ekf = hub = ()
        estimate = on = ()
        m = self._min_pitch(jnp.zeros_like(wf))
        if self.we_mode == 2:
            rotor, wr_f = _filter(s.rotor, meas.rotor_speed, self.corner_rad_s, self.damping, order, dt)
            torque, tq_f = _filter(s.torque, meas.gen_torque, self.corner_rad_s, 0.7, 2, dt)
            wind_filter, vw_f = _filter(s.wind_filter, s.wind_estimate, self.we_corner_rad_s, 0.0, 1, dt)
            floor = 0.25 * self.we_min_gen_speed / self.we_gearbox_ratio
            speed_in = jnp.where(wr_f < floor, floor + _EPS, wr_f)
            max_pitch = math.radians(self.cp_pitch_deg[-1])
            pitch_in = jnp.clip(beta, self._pc_min_pitch(), max_pitch)
            tq_floor = 1e-4 * self.we_rated_torque
            torque_in = jnp.where(tq_f < tq_floor, tq_floor, tq_f)
            # WE_Op: every input in its range; a change of it restarts the filter (RestartWSE = 0). ROSCO
            # compares exactly, so a command that lands a rounding error (1e-20 rad) below PC_MinPit
            # switches it off for a sample; here the pitch has a tolerance of 1e-9 rad against that.
            pitch_ok = (beta >= self._pc_min_pitch() - 1e-9) & (beta <= max_pitch + 1e-9)
            on = (pitch_ok & (torque_in == tq_f) & (speed_in == wr_f)).astype(wf.dtype)
            restart = on != s.estimator_on
            wind0, (hx1, hx2, hy1, hy2) = s.hub_wind
            vw_last = s.wind_estimate
            hx1, hy1 = jnp.where(restart, vw_last, hx1), jnp.where(restart, vw_last, hy1)
            hub_state, hub_f = _filter((hx1, hx2, hy1, hy2), wind0, 0.1 * self.we_corner_rad_s, 0.0, 1, dt)
            hub = (wind0, hub_state)
            ekf_run, vw_run = self._estimator(s, speed_in, pitch_in, torque_in, dt)
            vm0 = jnp.maximum(hub_f, 3.0)
            xh0 = jnp.stack([speed_in, jnp.zeros_like(vm0), vm0], axis=-1)
            ekf_new = (xh0, jnp.broadcast_to(jnp.diag(jnp.asarray([0.01, 0.01, 1.0], xh0.dtype)), xh0.shape + (3,)),
                       jnp.zeros_like(xh0))
            use_new = (on > 0) & restart
            keep = on <= 0
            ekf = tuple(_pick(keep, old, _pick(use_new, a, b)) for a, b, old in zip(ekf_new, ekf_run, s.ekf))
            estimate = jnp.where(keep, hub_f, jnp.where(use_new, vm0, vw_run))
            m = self._min_pitch(vw_f)
        ref = self.ref_gen_speed
        smoother = ()
        if self.ss_mode:
            ref = ref - jnp.minimum(s.smoother[2], 0.0)
            smoother, _ = _filter(s.smoother, self._smoother_input(beta, s.min_pitch_last, s.power_last),
                                  self.ss_corner_rad_s, 0.0, 1, dt)
        e = ref - wf
        kp, ki = self._gains(beta_f)
        hi = self.max_pitch_rad
        integral = jnp.clip(s.integral_rad + dt * ki * e, s.min_pitch_last, hi)
        u = jnp.clip(kp * e + integral, s.min_pitch_last, hi)
        u = rate_limit(s.rate_pi, jnp.clip(u, m, hi), self.min_rate_rad_s, self.max_rate_rad_s, dt)
        blade = rate_limit(s.rate_blade, jnp.clip(u, m, hi), self.min_rate_rad_s, self.max_rate_rad_s, dt)
        actuator = ()
        cmd = blade
        if self.pa_mode:
            actuator, cmd = _filter(s.actuator, blade, self.pa_corner_rad_s, self.pa_damping, self.pa_mode, dt)
        cmd = jnp.clip(cmd, self._pc_min_pitch(), hi)
        cmd = rate_limit(s.command_rad, cmd, self.min_rate_rad_s, self.max_rate_rad_s, dt)
        power = meas.gen_power if self.ss_mode else s.power_last
        new = ROSCOPitchState(speed_state, tuple(notches), pitch_state, integral, m, u, blade, cmd, smoother,
                              power, rotor, torque, estimate, wind_filter, ekf, actuator, on, hub)
        aux = {"gen_speed_filtered": wf}
        if self.we_mode == 2:
            aux["rosco_wind_estimate"] = estimate
            aux["rosco_min_pitch_deg"] = jnp.rad2deg(m)
            aux["rosco_estimator_on"] = on
        return new, jnp.rad2deg(cmd), aux

    def _pc_min_pitch(self):
        """``CntrPar%PC_MinPit``: the clip of the command sent (``PC_FinePit`` when not given)."""
        return self.fine_pitch_rad if self.min_pitch_rad is None else self.min_pitch_rad


#: ``PC_RefSpd`` more than this fraction away from the turbine's rated generator speed is warned about.
REF_SPEED_TOLERANCE = 0.01


def replay(controller: ROSCOPitch, gen_speed, rotor_speed, gen_torque, gen_power, *, wind_speed0, pitch0_rad,
           torque0, power0, dt, torque_controller=None):
    """Drive ``controller`` open loop as a compiled ROSCO is driven sample by sample (its
    verification against ``libdiscon.so``, ``studies/rosco_compare.py``): sample 0 is ROSCO's first
    call (``state_at(..., first_call=True)`` with ``pitch0_rad``, the hub-height wind ``wind_speed0``
    (m/s), the initial torque demand ``torque0`` (N m) and the power ``power0`` (W) that ROSCO's
    ``SetParameters`` computes), then every sample ``k >= 1`` reads ``gen_speed[k]``,
    ``rotor_speed[k]`` (rad/s), ``gen_torque[k]`` (N m: the compiled controller's demand of sample
    ``k - 1``, which ROSCO's estimator reads) and ``gen_power[k]`` (W). Returns the pitch command (rad)
    of every sample (sample 0: ``pitch0_rad``) and the aux signals, NumPy arrays; with
    ``torque_controller`` (``jaxwind.rosco.ROSCOTorque``) the aux signals hold its demand
    ``"torque"`` (N m; sample 0: ``torque0`` saturated as at ROSCO's first call,
    ``ROSCOTorque.first_call_torque``). Series of shape ``(samples, n)`` (and ``(n,)`` initial
    values) replay ``n`` runs at once."""
    import jax

    g = jnp.asarray(gen_speed, float)
    cols = [jnp.asarray(x, float) for x in (gen_speed, rotor_speed, gen_torque, gen_power)]
    s0 = controller.state_at(g[0], cols[1][0], jnp.asarray(pitch0_rad, float), jnp.asarray(torque0, float),
                             jnp.asarray(power0, float), jnp.asarray(wind_speed0, float), first_call=True)
    zero = jnp.zeros_like(g[0])
    if torque_controller is not None:
        t0 = torque_controller.pitch.state_at(g[0], cols[1][0], jnp.asarray(pitch0_rad, float),
                                              jnp.asarray(torque0, float), jnp.asarray(power0, float),
                                              jnp.asarray(wind_speed0, float), first_call=True)
        s0 = (s0, torque_controller.state_at(t0, jnp.asarray(torque0, float), first_call=True, gen_speed=g[0]))

    def body(state, x):
        wg, wr, tq, pw = x
        meas = Measurements(rotor_speed=wr, gen_speed=wg, rotor_accel=zero, gen_torque=tq,
                            pitch_deg=zero, pitch_accel_deg=zero, gen_power=pw)
        if torque_controller is None:
            state, pitch_deg, aux = controller.step(state, meas, None, dt)
        else:
            ps, ts = state
            ps, pitch_deg, aux = controller.step(ps, meas, None, dt)
            ts, torque, _ = torque_controller.step(ts, meas, None, dt)
            state, aux = (ps, ts), {**aux, "torque": torque}
        return state, (jnp.deg2rad(pitch_deg), aux)

    _, (pitch, aux) = jax.lax.scan(body, s0, tuple(c[1:] for c in cols))
    pitch = np.asarray(pitch)

    def first(x0):
        return np.broadcast_to(np.asarray(x0, float), pitch.shape[1:])[None]

    pitch = np.concatenate([first(pitch0_rad), pitch])
    aux = {k: np.asarray(v) for k, v in aux.items()}
    if "torque" in aux:  # ROSCO's first demand: torque0 saturated at the first speed
        aux["torque"] = np.concatenate([first(np.asarray(s0[1].torque_last)), aux["torque"]])
    return pitch, aux


# --------------------------------------------------------------------------------------------
# From a DISCON file
# --------------------------------------------------------------------------------------------
def _numbers(d, name, src, default=None):
    v = _entry(d, name, default)
    if v is None:
        raise ValueError(f"{src}: entry {name} is missing")
    if isinstance(v, str):
        raise ValueError(f"{src}: entry {name} must be numbers, got {v!r}")
    return tuple(float(x) for x in np.atleast_1d(np.asarray(v, dtype=float)))


def _notches(d: dict, src: str) -> tuple:
    """The generator-speed notches ``(freqs, beta_num, beta_den)``: ROSCO 2.10's ``F_NumNotchFilts``,
    ``F_NotchFreqs``, ``F_NotchBetaNum/Den``, ``F_GenSpdNotch_N``, ``F_GenSpdNotch_Ind`` (1-based), or the
    older ``F_NotchType`` (1 or 3: on the generator speed) with ``F_NotchCornerFreq`` and
    ``F_NotchBetaNumDen``."""
    if _entry(d, "F_NotchType") is not None and _entry(d, "F_GenSpdNotch_N") is None:
        kind = int(_entry(d, "F_NotchType"))
        if kind not in (0, 1, 2, 3):
            raise ValueError(f"{src}: F_NotchType must be 0, 1, 2 or 3, got {kind}")
        if kind in (1, 3):
            w = _numbers(d, "F_NotchCornerFreq", src)[0]
            num, den = _numbers(d, "F_NotchBetaNumDen", src)[:2]
            return (w,), (num,), (den,)
        return (), (), ()
    n = int(_entry(d, "F_GenSpdNotch_N", 0) or 0)
    if n == 0:
        return (), (), ()
    total = int(_entry(d, "F_NumNotchFilts", 0) or 0)
    freqs, num, den = (_numbers(d, k, src) for k in ("F_NotchFreqs", "F_NotchBetaNum", "F_NotchBetaDen"))
    idx = [int(round(i)) for i in _numbers(d, "F_GenSpdNotch_Ind", src)]
    if len(idx) != n:
        raise ValueError(f"{src}: F_GenSpdNotch_N = {n} but F_GenSpdNotch_Ind has {len(idx)} values")
    if total != len(freqs) or len(num) != total or len(den) != total:
        raise ValueError(f"{src}: F_NumNotchFilts = {total} but F_NotchFreqs, F_NotchBetaNum, F_NotchBetaDen have "
                         f"{len(freqs)}, {len(num)}, {len(den)} values")
    for i in idx:
        if not 1 <= i <= total:
            raise ValueError(f"{src}: F_GenSpdNotch_Ind {i} is outside 1..F_NumNotchFilts = {total}")
    return (tuple(freqs[i - 1] for i in idx), tuple(num[i - 1] for i in idx), tuple(den[i - 1] for i in idx))


def discon_values(path, params=None, ignore_modes=(), estimator=False) -> dict:
    """``ROSCOPitch`` keyword values of a ROSCO ``DISCON.IN``. Read: the PI loop (``PC_GS_angles``,
    ``PC_GS_KP``, ``PC_GS_KI``, ``PC_GS_n`` if present, ``PC_RefSpd``, ``PC_FinePit``, ``PC_MinPit``,
    ``PC_MaxPit``, ``PC_MaxRat``, ``PC_MinRat`` (default ``-PC_MaxRat``), ``F_LPFCornerFreq``, ``F_LPFType``
    (default 1), ``F_LPFDamping``), the generator-speed notches, and each mode that is on:
    ``SS_Mode`` (``SS_VSGain``, ``SS_PCGain``, ``F_SSCornerFreq``, ``VS_RtPwr``), ``PS_Mode`` with
    ``WE_Mode = 2`` (``PS_WindSpeeds``, ``PS_BldPitchMin``, ``F_WECornerFreq``, ``WE_BladeRadius``,
    ``WE_GearboxRatio``, ``WE_Jtot``, ``WE_RhoAir``, ``WE_FOPoles_v``, ``WE_FOPoles``, ``VS_MinOMSpd``,
    ``VS_RtTq`` and the Cp table ``PerfFileName``, relative to the file), ``PA_Mode`` (``PA_CornerFreq``,
    ``PA_Damping``). A mode of ``UNSUPPORTED_MODES`` that is on is refused unless named in
    ``ignore_modes`` (``discon_modes``); a named ported mode (``SS_Mode``, ``PS_Mode``, ``PA_Mode``) is run
    off. With ``params`` (``TurbineParams``) a missing ``PC_RefSpd``, ``PC_FinePit``, ``PC_MaxPit`` or
    ``PC_MaxRat`` is taken from the turbine (rated generator speed, the actuator's pitch range and rate
    limit). ``estimator``: read the wind-speed estimator (``WE_Mode = 2``) also without peak shaving
    (ROSCO's torque controller, ``jaxwind.rosco.ROSCOTorque``, reads its estimate)."""
    d = read_discon(path)
    path = Path(path)
    src = f"DISCON file {path}"
    mode = _entry(d, "PC_ControlMode", 1)
    if mode != 1:
        raise ValueError(f"{src}: PC_ControlMode = {mode}; ROSCOPitch is ROSCO's PI pitch loop "
                         "(PC_ControlMode = 1); for a fixed pitch use jaxwind.FixedPitch")
    ignored = discon_modes(d, src, ignore_modes)
    skip = {m.split(" = ")[0] for m in ignored}
    defaults = {}
    if params is not None:
        defaults = {"PC_RefSpd": float(np.mean(params.generator.rated_gen_speed)),
                    "PC_FinePit": math.radians(float(np.mean(params.pitch.min_deg))),
                    "PC_MaxPit": math.radians(float(np.mean(params.pitch.max_deg))),
                    "PC_MaxRat": math.radians(float(np.mean(params.pitch.rate_max_deg)))}
    if _entry(d, "PC_FinePit") is None and _entry(d, "PC_MinPit") is not None:
        defaults["PC_FinePit"] = _entry(d, "PC_MinPit")

    def number(name, default=None):
        v = _entry(d, name)
        if v is None:
            v = defaults.get(name, default)
        if v is None:
            hint = "" if params is not None else " (or pass params=TurbineParams to take it from the turbine)"
            raise ValueError(f"{src}: entry {name} is missing{hint}")
        if isinstance(v, (list, str)):
            raise ValueError(f"{src}: entry {name} must be one number, got {v!r}")
        return float(v)

    def flag(name, allowed):
        if name in skip:
            return 0
        v = _entry(d, name, 0)
        if isinstance(v, (list, str)) or v not in allowed:
            raise ValueError(f"{src}: {name} must be one of {list(allowed)}, got {v!r}")
        return int(v)

    angles, kp, ki = (_numbers(d, k, src) for k in ("PC_GS_angles", "PC_GS_KP", "PC_GS_KI"))
    n_gs = _entry(d, "PC_GS_n")
    if n_gs is not None and int(n_gs) != len(angles):
        raise ValueError(f"{src}: PC_GS_n = {n_gs} but PC_GS_angles has {len(angles)} values")
    if kp and ki and (kp[0] > 0 or ki[0] > 0):
        raise ValueError(f"{src}: PC_GS_KP/PC_GS_KI hold positive gains at the first PC_GS_angles entry "
                         f"({kp[0]:.4g}, {ki[0]:.4g}), where every turbine's pitch loop acts; ROSCO's speed error is "
                         "PC_RefSpd - speed, so its pitch gains are negative there (a positive gain pitches the wrong "
                         "way); flip their sign")
    max_rate = number("PC_MaxRat")
    ftype = _entry(d, "F_LPFType", 1)
    if ftype not in (1, 2, 1.0, 2.0):
        raise ValueError(f"{src}: F_LPFType must be 1 (first order) or 2 (second order), got {ftype!r}")
    values = dict(ref_gen_speed=number("PC_RefSpd"), fine_pitch_rad=number("PC_FinePit"),
                  max_pitch_rad=number("PC_MaxPit"), max_rate_rad_s=max_rate,
                  min_rate_rad_s=number("PC_MinRat", -max_rate), corner_rad_s=number("F_LPFCornerFreq"),
                  damping=number("F_LPFDamping", 0.7), gs_angles_rad=angles, gs_kp_s=kp, gs_ki=ki,
                  filter_type=int(ftype), ignored_modes="; ".join(ignored))
    if _entry(d, "PC_MinPit") is not None:
        values["min_pitch_rad"] = number("PC_MinPit")
    freqs, num, den = _notches(d, src)
    values.update(notch_freqs_rad_s=freqs, notch_beta_num=num, notch_beta_den=den)
    ss = flag("SS_Mode", (0, 1))
    if ss:
        values.update(ss_mode=1, ss_vs_gain=number("SS_VSGain"), ss_pc_gain=number("SS_PCGain"),
                      ss_corner_rad_s=number("F_SSCornerFreq"), rated_power_w=number("VS_RtPwr"))
    ps = flag("PS_Mode", (0, 1))
    if ps or estimator:
        we = _entry(d, "WE_Mode", 0)
        if we != 2:
            raise ValueError(f"{src}: PS_Mode = 1 (peak shaving) with WE_Mode = {we}: jaxwind ports peak shaving with "
                             "ROSCO's extended Kalman filter (WE_Mode = 2) only (WE_Mode = 0 reads the hub-height wind, "
                             "which jaxwind's controllers do not measure); set WE_Mode = 2 or run without it "
                             "(ignore_modes = ['PS_Mode'], --rosco-ignore PS_Mode)")
        ws, pmin = _numbers(d, "PS_WindSpeeds", src), _numbers(d, "PS_BldPitchMin", src)
        if len(ws) != len(pmin):
            raise ValueError(f"{src}: PS_WindSpeeds and PS_BldPitchMin have {len(ws)} and {len(pmin)} values")
        pv, poles = _numbers(d, "WE_FOPoles_v", src), _numbers(d, "WE_FOPoles", src)
        if len(pv) != len(poles):
            raise ValueError(f"{src}: WE_FOPoles_v and WE_FOPoles have {len(pv)} and {len(poles)} values")
        perf = _entry(d, "PerfFileName")
        if not isinstance(perf, str) or not perf:
            raise ValueError(f"{src}: PS_Mode = 1 needs PerfFileName (the rotor's Cp_Ct_Cq file)")
        perf_path = Path(perf) if Path(perf).is_absolute() else path.parent / perf
        if not perf_path.is_file():
            raise ValueError(f"{src}: PerfFileName {perf!r}: file {perf_path} does not exist (the wind-speed estimator "
                             "of PS_Mode = 1 needs the rotor's Cp table)")
        from .aerodynamics import load_rosco_table

        try:
            table = load_rosco_table(perf_path)
        except ValueError as exc:
            raise ValueError(f"{src}: PerfFileName: {exc}") from None
        values.update(ps_mode=int(ps), we_mode=2, ps_wind_speeds=ws, ps_min_pitch_rad=pmin, we_poles_wind=pv,
                      we_poles=poles, we_corner_rad_s=number("F_WECornerFreq"),
                      we_blade_radius_m=number("WE_BladeRadius"), we_gearbox_ratio=number("WE_GearboxRatio"),
                      we_inertia_kg_m2=number("WE_Jtot"), we_air_density=number("WE_RhoAir"),
                      we_min_gen_speed=number("VS_MinOMSpd"), we_rated_torque=number("VS_RtTq"),
                      cp_pitch_deg=tuple(float(x) for x in table.pitch_deg), cp_tsr=tuple(float(x) for x in table.tsr),
                      cp_table=tuple(tuple(float(x) for x in row) for row in np.asarray(table.cp)))
    pa = flag("PA_Mode", (0, 1, 2))
    if pa:
        values.update(pa_mode=pa, pa_corner_rad_s=number("PA_CornerFreq"), pa_damping=number("PA_Damping", 0.707))
    return values


def override_values(cls, table: dict, where: str) -> dict:
    """A table of ``{field: value}`` of ``cls`` (``ROSCOPitch``) to apply after the DISCON is read:
    numbers for its numeric fields, integers for the modes, lists of numbers for the tables; an
    unknown field is an error that lists the allowed ones."""
    fields = {f.name: f for f in dataclasses.fields(cls)
              if f.name not in ("name", "ignored_modes", "turbine_rated_gen_speed")}
    out = {}
    for k, v in table.items():
        if k not in fields:
            raise ValueError(f"{where}: unknown field {k!r} of the rosco controller; allowed: "
                             f"{sorted(['discon', 'ignore_modes'] + list(fields))}")
        static = fields[k].metadata.get("static", False)
        default = fields[k].default
        if static and isinstance(default, tuple):
            try:
                out[k] = tuple(float(x) for x in np.atleast_1d(np.asarray(v, dtype=float)))
            except (TypeError, ValueError):
                raise ValueError(f"{where}.{k} must be a list of numbers, got {v!r}") from None
        elif static:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or float(v) != int(v):
                raise ValueError(f"{where}.{k} must be an integer (a ROSCO mode), got {v!r}")
            out[k] = int(v)
        else:
            if isinstance(v, str) and v.strip().lower() == "none" and k == "min_pitch_rad":
                out[k] = None
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{where}.{k} must be a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ValueError(f"{where}.{k} must be finite, got {v!r}")
            out[k] = float(v)
    return out


def _ignore_list(value, where) -> tuple:
    if value is None:
        return ()
    if isinstance(value, str):
        value = [m for m in value.replace(",", " ").split() if m]
    if not isinstance(value, (list, tuple)) or not all(isinstance(m, str) for m in value):
        raise ValueError(f"{where}.ignore_modes must be a list of ROSCO mode names, e.g. [\"PS_Mode\"], got {value!r}")
    return tuple(value)


def rosco_controller(discon=None, table=None, params=None, ignore_modes=(), where="--set (rosco)") -> ROSCOPitch:
    """The ``rosco`` controller of the command line: the DISCON file ``discon`` (or ``table["discon"]``),
    its modes checked (``ignore_modes`` and ``table["ignore_modes"]``), then ``table``'s other fields
    (``--set FIELD=VALUE``) applied over the file's values."""
    table = dict(table or {})
    path = table.pop("discon", None)
    if discon is not None:
        if path is not None and Path(path) != Path(discon):
            raise ValueError(f"{where}: --discon {discon} and --set discon={path} name two files; give one")
        path = discon
    if path is None or str(path) == "":
        raise ValueError("--controller rosco needs --discon DISCON.IN (or --set discon=DISCON.IN): the ROSCO "
                         "parameter file whose gain schedule and limits it runs")
    ignore = tuple(ignore_modes or ()) + _ignore_list(table.pop("ignore_modes", None), where)
    return ROSCOPitch.from_discon(path, params=params, ignore_modes=ignore, overrides=table)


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
    ``discon = "path/to/DISCON.IN"`` (read by ``discon_values``), ``ignore_modes = ["PS_Mode", ...]``
    (modes of the file to run without, with a warning) and any field of ``ROSCOPitch``
    (``ref_gen_speed``, ``corner_rad_s``, ...) to override the file's value; for
    ``jaxwind.registry.register_controller("rosco", ROSCOPitch, from_table=rosco_from_table)``."""
    table = {k: v for k, v in table.items() if k not in ("kind", "label")}
    path = table.pop("discon", None)
    if not isinstance(path, str) or not path:
        raise ValueError(f"{where}: a ROSCO controller needs discon = \"path/to/DISCON.IN\" (a ROSCO parameter file)")
    ignore = _ignore_list(table.pop("ignore_modes", None), where)
    try:
        values = discon_values(path, ignore_modes=ignore)
    except ValueError as exc:
        raise ValueError(f"{where}.discon: {exc}") from None
    values.update(override_values(cls, table, where))
    try:
        cls(**values).validate()
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if values.get("ignored_modes"):
        warnings.warn(f"{where}: DISCON file {path}: run without {values['ignored_modes']} (ignore_modes)",
                      RuntimeWarning, stacklevel=2)
    return values


__all__ = ["rosco_from_table", "rosco_controller", "replay", "ROSCOPitch", "ROSCOPitchState", "read_discon", "write_discon",
           "discon_values", "discon_modes", "UNSUPPORTED_MODES", "PORTED_MODES", "rosco_gains_from_ibc",
           "lpf1_step", "lpf2_step", "notch_step", "REF_SPEED_TOLERANCE"]


# --------------------------------------------------------------------------------------------
# ROSCO's generator torque controller (``--torque-law rosco``; here, beside the pitch loop it reads)
# --------------------------------------------------------------------------------------------
class ROSCOTorqueState(NamedTuple):
    """State of ``ROSCOTorque``."""

    pitch: object  # ROSCOPitchState of its copy of the pitch controller (filters, estimator, smoother)
    ref_filter: tuple  # (x1, x2, y1, y2) of the low-pass on the speed reference (F_VSRefSpdCornerFreq), rad/s
    integral: object  # the PI's integral term, N m
    torque_last: object  # the last demand (the rate limit's memory, VS_LastGenTrq), N m


@pytree_dataclass
class ROSCOTorque:
    """ROSCO v2.10's generator torque controller, ``VS_ControlMode = 2`` (tip-speed-ratio tracking
    on the wind-speed estimate) with ``VS_FBP = 0`` (``ControllerBlocks.f90:ComputeVariablesSetpoints``,
    ``Controllers.f90:VariableSpeedControl``), read from the same ``DISCON.IN`` as the pitch loop:

    - the speed reference ``VS_TSRopt*WE_Vw/WE_BladeRadius*WE_GearboxRatio`` (rad/s, HSS) low-passed at
      ``F_VSRefSpdCornerFreq``, clipped to ``[VS_MinOMSpd, VS_RefSpd]``, less the set-point smoother's
      ``dWf`` while ``dWf > 0`` (``SS_Mode``), at least ``VS_MinOMSpd``;
    - ``Tg = PI(ref - wf; VS_KP, VS_KI)`` within ``[VS_MinTq, Tmax]`` with ``Tmax = min(VS_RtPwr/
      (VS_GenEff/100)/wf, VS_MaxTq)`` (``VS_ConstPower = 1``) or ``VS_RtTq`` (0), then clipped and
      rate-limited to ``VS_MaxRat`` (N m/s);
    - ``WE_Vw``, ``wf`` (the filtered, notched generator speed) and ``dWf`` come from ``pitch``, its own
      copy of the file's ``ROSCOPitch`` stepped on the same measurements (so it equals the pitch
      loop's when that is the same file's ``rosco`` controller).

    ``steady_torque`` (for the trim) is ROSCO's optimal-mode law ``VS_Rgn2K*wg**2`` below
    ``VS_RefSpd`` (what TSR tracking settles to) and the full-load law from it on. The torque then
    goes through the converter's limits (docs/MODEL.md 1.4).
    """

    pitch: object  # jaxwind.rosco.ROSCOPitch with the estimator (WE_Mode = 2)
    tsr_opt: float = 7.5  # VS_TSRopt, -
    ref_speed: float = 122.9  # VS_RefSpd, rad/s
    min_speed: float = 0.0  # VS_MinOMSpd, rad/s
    ref_corner_rad_s: float = 0.2094  # F_VSRefSpdCornerFreq, rad/s
    kp: float = -700.0  # VS_KP, N m s/rad
    ki: float = -100.0  # VS_KI, N m/rad
    min_torque: float = 0.0  # VS_MinTq, N m
    max_torque: float = 4.7e4  # VS_MaxTq, N m
    rated_torque: float = 4.3e4  # VS_RtTq, N m
    rated_power: float = 5e6  # VS_RtPwr, W
    efficiency: float = 0.944  # VS_GenEff/100, -
    max_rate: float = 4e4  # VS_MaxRat, N m/s
    rgn2_gain: float = 2.3  # VS_Rgn2K, N m s^2 (the trim's region-2 law)
    pc_switch_rad: float = 0.01745  # PC_Switch: full load (region 3) from PC_MinPit + PC_Switch on, rad
    const_power: bool = static_field(True)  # VS_ConstPower
    regions: bool = static_field(True)
    name: str = static_field("rosco-torque")

    @property
    def measured(self):
        return tuple(sorted(set(self.pitch.measured) | {"gen_speed"}))

    @classmethod
    def from_discon(cls, path) -> "ROSCOTorque":
        """ROSCO's torque controller of a ``DISCON.IN``: ``VS_ControlMode = 2`` with ``VS_FBP = 0``
        (other values refused by name), ``TRA_Mode = 0`` and the modes ``jaxwind.rosco`` refuses."""
        d = read_discon(path)
        src = f"DISCON file {path}"
        low = {k.lower(): v for k, v in d.items()}
        for name, allowed, what in (("VS_ControlMode", (2,), "2: TSR tracking on the wind-speed estimate (0, 1, 3 "
                                     "and 4 are not ported)"), ("VS_FBP", (0,), "0: variable pitch"),
                                    ("TRA_Mode", (0,), "0: no tower-resonance avoidance"),
                                    ("WE_Mode", (2,), "2: ROSCO's extended Kalman filter")):
            v = low.get(name.lower(), 0)
            if v not in allowed:
                raise ValueError(f"{src}: the rosco torque law runs {name} = {what}; the file has {name} = {v}")
        try:
            values = discon_values(path, estimator=True)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        pitch = ROSCOPitch(**values)

        def num(name):
            v = low.get(name.lower())
            if v is None or isinstance(v, (list, str)):
                raise ValueError(f"{src}: entry {name} must be one number, got {v!r}")
            return float(v)

        ctrl = cls(pitch=pitch, tsr_opt=num("VS_TSRopt"), ref_speed=num("VS_RefSpd"), min_speed=num("VS_MinOMSpd"),
                   ref_corner_rad_s=num("F_VSRefSpdCornerFreq"), kp=num("VS_KP"), ki=num("VS_KI"),
                   min_torque=num("VS_MinTq"), max_torque=num("VS_MaxTq"), rated_torque=num("VS_RtTq"),
                   rated_power=num("VS_RtPwr"), efficiency=num("VS_GenEff") / 100.0, max_rate=num("VS_MaxRat"),
                   rgn2_gain=num("VS_Rgn2K"), pc_switch_rad=num("PC_Switch"), const_power=bool(int(num("VS_ConstPower"))))
        try:
            ctrl.validate()
        except ValueError as exc:
            raise ValueError(f"{src}: {exc}") from None
        return ctrl

    def bind(self, params) -> "ROSCOTorque":
        return self

    def validate(self) -> None:
        self.pitch.validate()
        if self.pitch.we_mode != 2:
            raise ValueError("torque controller field pitch must run ROSCO's wind-speed estimator (we_mode = 2)")
        for name, lo, unit in (("tsr_opt", 0.0, "-"), ("ref_speed", 0.0, "rad/s"), ("ref_corner_rad_s", 0.0, "rad/s"),
                               ("max_torque", 0.0, "N m"), ("rated_torque", 0.0, "N m"), ("rated_power", 0.0, "W"),
                               ("efficiency", 0.0, "-"), ("max_rate", 0.0, "N m/s"), ("rgn2_gain", 0.0, "N m s^2")):
            check_field("torque controller", name, getattr(self, name), lo, lo_open=True, unit=unit)
        check_field("torque controller", "min_speed", self.min_speed, 0.0, unit="rad/s")
        check_field("torque controller", "min_torque", self.min_torque, 0.0, unit="N m")
        if self.kp > 0 or self.ki > 0:
            raise ValueError("torque controller fields kp, ki (VS_KP, VS_KI) must be <= 0: ROSCO's speed error is the "
                             f"reference minus the speed; got {self.kp}, {self.ki}")

    # ---- steady state (trim) ---------------------------------------------------------------
    def steady_torque(self, gen_speed, params: TurbineParams, xp=np):
        """``VS_Rgn2K*wg**2`` below ``VS_RefSpd``, the full-load demand from it on, in the converter's limits."""
        w = xp.maximum(gen_speed, 1e-3)
        full = (self.rated_power / self.efficiency / w) if self.const_power else self.rated_torque + 0 * w
        full = xp.minimum(full, self.max_torque)
        tg = xp.where(w >= self.ref_speed, full, xp.minimum(self.rgn2_gain * w**2, full))
        return xp.clip(tg, params.generator.torque_min, params.gen_torque_max)

    def steady_full_load(self, gen_speed, params: TurbineParams):
        return np.asarray(gen_speed) >= self.ref_speed * (1.0 - 1e-9)

    def switch_up_speed(self, params: TurbineParams, xp=np):
        return xp.asarray(self.ref_speed)

    # ---- in the loop -------------------------------------------------------------------------
    def _reference(self, wind_estimate, smoother_last):
        tsr_ref = self.tsr_opt * wind_estimate / self.pitch.we_blade_radius_m * self.pitch.we_gearbox_ratio
        return tsr_ref

    def _max_torque(self, gen_speed_filtered):
        """``LocalVar%VS_MaxTq``: the constant-power torque at the filtered speed within ``VS_MaxTq``
        (``VS_ConstPower = 1``), else ``VS_RtTq``."""
        if self.const_power:
            return jnp.minimum(self.rated_power / self.efficiency / gen_speed_filtered, self.max_torque)
        return jnp.asarray(self.rated_torque) + jnp.zeros_like(gen_speed_filtered)

    def first_call_torque(self, torque, gen_speed):
        """ROSCO's demand at its first call (``iStatus = 0``): the PI reset to the initial torque of
        ``SetParameters`` (``torque``, N m) returns it, which is then saturated to ``[VS_MinTq,
        min(VS_MaxTq, VS_MaxTq of the speed)]`` at that call's generator speed (rad/s; the filters
        start at it): below the initial torque when the speed is above ``VS_RtPwr/VS_GenEff/VS_RtTq``."""
        tq = jnp.asarray(torque)
        tmax = self._max_torque(jnp.asarray(gen_speed) + jnp.zeros_like(tq))
        return jnp.clip(tq, self.min_torque, jnp.minimum(self.max_torque, tmax))

    def state_at(self, pitch_state, torque, *, first_call=False, gen_speed=None) -> ROSCOTorqueState:
        """At rest: the reference filter settled at the speed reference of the estimate, the PI's
        integral and the rate limit at ``torque`` (N m). With ``first_call`` (and the call's
        ``gen_speed``) the state after ROSCO's first call: the integral at ``torque``, the rate
        limit's memory at that call's saturated demand (``first_call_torque``)."""
        tq = jnp.asarray(torque) + jnp.zeros_like(pitch_state.command_rad)
        ref = self._reference(pitch_state.wind_estimate, None)
        last = tq
        if first_call and gen_speed is not None:
            last = self.first_call_torque(tq, gen_speed)
        return ROSCOTorqueState(pitch_state, (ref, ref, ref, ref), tq, last)

    def init(self, trim, params) -> ROSCOTorqueState:
        return self.state_at(self.pitch.init(trim, params), jnp.asarray(trim.state.gen_torque))

    def step(self, state: ROSCOTorqueState, meas, params, dt):
        """One sample: ``(state, Tg_ref N m, full_load)``, ROSCO's call order."""
        p = self.pitch
        smoother_last = state.pitch.smoother[2] if p.ss_mode else 0.0
        pitch_state, _, aux = p.step(state.pitch, meas, params, dt)
        wf = aux["gen_speed_filtered"]
        ref_filter, ref = _filter(state.ref_filter, self._reference(pitch_state.wind_estimate, None),
                                  self.ref_corner_rad_s, 0.0, 1, dt)
        ref = jnp.clip(ref, self.min_speed, self.ref_speed)
        if p.ss_mode:
            ref = ref - jnp.maximum(smoother_last, 0.0)
        ref = jnp.maximum(ref, self.min_speed)
        e = ref - wf
        tmax = self._max_torque(wf)
        integral = jnp.clip(state.integral + dt * self.ki * e, self.min_torque, tmax)
        tg = jnp.clip(self.kp * e + integral, self.min_torque, tmax)
        tg = jnp.clip(tg, self.min_torque, jnp.minimum(self.max_torque, tmax))
        tg = rate_limit(state.torque_last, tg, -self.max_rate, self.max_rate, dt)
        full = state.pitch.command_rad >= state.pitch.min_pitch_last + self.pc_switch_rad
        out = jnp.clip(tg, params.generator.torque_min, params.gen_torque_max) if params is not None else tg
        return ROSCOTorqueState(pitch_state, ref_filter, integral, tg), out, full
