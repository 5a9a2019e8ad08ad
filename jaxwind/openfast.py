"""The OpenFAST/TurbSim file formats: OpenFAST-named ``.out`` outputs and TurbSim wind input.

- ``OPENFAST_CHANNELS``: jaxwind channel (SI units, pitch in deg) -> OpenFAST output name, unit and
  the factor from the SI value to it (names and units from OpenFAST's OutListParameters, as listed
  in openfast-io's ``FAST_vars_out``: ElastoDyn, ServoDyn, AeroDyn, InflowWind);
- ``write_openfast_out``: one turbine's recorded channels as a text ``.out`` file in OpenFAST's layout
  (8 header lines: names on the 7th, units in parentheses on the 8th, then tab-separated rows), read by
  openfast-io's ``FASTOutputFile`` and pCrunch's ``read``; ``read_openfast_out`` reads one (text or
  binary, through openfast-io) back into jaxwind names and SI units;
- ``read_turbsim_hh`` / ``read_turbsim_bts``: TurbSim's AeroDyn hub-height text file (``WrADHH``) and
  its binary full-field file (``WrADFF``), per the TurbSim user's guide (Jonkman, NREL/TP-5000-46198,
  appendix, and TurbSim's ``WrBinTURBSIM``), with ``bts_hub_wind`` / ``bts_rotor_average`` (the hub
  point, or the mean over the rotor disk of a .bts), as NumPy arrays; the wind models built of them
  (``turbsim_wind``, ``load_wind_folder``, ``load_wind_file``) are in ``jaxwind.wind``, which imports
  this module (this one imports no jaxwind model back); ``write_turbsim_hh`` writes a jaxwind series
  for OpenFAST's InflowWind.

This module imports no JAX.
"""

from __future__ import annotations

import datetime
import math
import struct
from pathlib import Path
from typing import Dict, NamedTuple, Optional, Tuple

import numpy as np

from . import _io

_RPM = 30.0 / math.pi  # rad/s -> rpm

#: jaxwind channel -> (OpenFAST name, OpenFAST unit, factor: OpenFAST value = factor * SI value).
#: The low-speed shaft torque is ElastoDyn's ``LSShftTq`` (aliases ``RotTorq``, ``LSSGagMxa``: one
#: output, "constant along the shaft and equivalent to the rotor torque"); the tower-top fore-aft
#: displacement ``TTDspFA`` (alias ``YawBrTDxp``) and velocity ``YawBrTVxp``; the controller's pitch
#: reference is ServoDyn's command ``BlPitchC1``; the aerodynamic torque AeroDyn's ``RtAeroMxh`` (N-m).
OPENFAST_CHANNELS: Dict[str, Tuple[str, str, float]] = {
    "wind_speed": ("Wind1VelX", "m/s", 1.0),
    "rotor_speed": ("RotSpeed", "rpm", _RPM),
    "gen_speed": ("GenSpeed", "rpm", _RPM),
    "pitch_deg": ("BldPitch1", "deg", 1.0),
    "pitch_ref_deg": ("BlPitchC1", "deg", 1.0),
    "gen_torque": ("GenTq", "kN-m", 1e-3),
    "gen_power": ("GenPwr", "kW", 1e-3),
    "tower_position": ("TTDspFA", "m", 1.0),
    "tower_velocity": ("YawBrTVxp", "m/s", 1.0),
    "aero_torque": ("RtAeroMxh", "N-m", 1.0),
    "tsr": ("RtTSR", "-", 1.0),
    "shaft_torque": ("LSShftTq", "kN-m", 1e-3),
    "tower_base_moment": ("TwrBsMyt", "kN-m", 1e-3),
    "thrust": ("RotThrust", "kN", 1e-3),
}

#: Other OpenFAST names of the same outputs, accepted when reading.
OPENFAST_ALIASES = {"RotTorq": "LSShftTq", "LSSGagMxa": "LSShftTq", "LSSGagMxs": "LSShftTq",
                    "YawBrTDxp": "TTDspFA", "LSSTipVxa": "RotSpeed", "HSShftV": "GenSpeed"}

#: SI units of the jaxwind channels (those without an OpenFAST name keep theirs in a .out file).
CHANNEL_UNITS = {
    "wind_speed": "m/s", "rotor_speed": "rad/s", "gen_speed": "rad/s", "pitch_deg": "deg",
    "pitch_ref_deg": "deg", "gen_torque": "N-m", "gen_power": "W", "torsion_rate": "rad/s",
    "tower_velocity": "m/s", "tower_position": "m", "pitch_rate_deg": "deg/s", "gen_torque_ref": "N-m",
    "aero_torque": "N-m", "tsr": "-", "gen_speed_meas": "rad/s", "pitch_cmd_deg": "deg",
    "shaft_torque": "N-m", "tower_base_moment": "N-m", "full_load": "-", "pitch_meas_deg": "deg",
    "thrust": "N",
}


def _unit_key(unit: str) -> str:
    """A unit with its spelling variants folded (``kN-m``, ``kN·m``, ``kNm``, ``kN m`` -> ``knm``)."""
    return "".join(ch for ch in unit.lower().replace("sec", "s") if ch not in " -·*()")


def _frame(result_or_frame, turbine: int):
    """The channels of one turbine as a DataFrame with ``time_s`` first."""
    import pandas as pd

    if hasattr(result_or_frame, "trajectory"):
        res = result_or_frame
        if res.channels is None:
            raise ValueError("write_openfast_out: the result has no recorded channels; run with "
                             "SimConfig(record_every_s=...)")
        n = next(iter(res.channels.values())).shape[0]
        if not isinstance(turbine, (int, np.integer)) or not 0 <= turbine < n:
            raise ValueError(f"write_openfast_out: turbine must be an integer in [0, {n - 1}], got {turbine!r}")
        return res.trajectory(int(turbine))
    if isinstance(result_or_frame, pd.DataFrame):
        df = result_or_frame
        if "time_s" not in df.columns:
            raise ValueError(f"write_openfast_out: the frame needs a column time_s (s); columns: {list(df.columns)}")
        return df
    raise TypeError("write_openfast_out: expected a jaxwind SimResult or a pandas DataFrame with a time_s column, "
                    f"got {type(result_or_frame).__name__}")


def openfast_frame(result_or_frame, turbine: int = 0, channels=None):
    """``(names, units, values)`` of one turbine in OpenFAST names and units: ``Time`` (s) first, then
    the channels of ``OPENFAST_CHANNELS`` converted, then any other channel under its jaxwind name in
    its SI unit (``CHANNEL_UNITS``; ``-`` for a controller's aux signal). ``channels``: the jaxwind
    channels to keep (default: all)."""
    df = _frame(result_or_frame, turbine)
    cols = [c for c in df.columns if c != "time_s"]
    if channels is not None:
        unknown = sorted(set(channels) - set(cols))
        if unknown:
            raise ValueError(f"write_openfast_out: channel(s) {unknown} were not recorded; recorded: {cols}")
        cols = [c for c in cols if c in set(channels)]
    order = [c for c in OPENFAST_CHANNELS if c in cols] + [c for c in cols if c not in OPENFAST_CHANNELS]
    names, units, data = ["Time"], ["s"], [np.asarray(df["time_s"], dtype=float)]
    for c in order:
        try:
            v = np.asarray(df[c], dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"write_openfast_out: channel {c!r} is not numeric") from None
        if c in OPENFAST_CHANNELS:
            name, unit, factor = OPENFAST_CHANNELS[c]
            names.append(name), units.append(unit), data.append(factor * v)
        else:
            names.append(c), units.append(CHANNEL_UNITS.get(c, "-")), data.append(v)
    return names, units, np.column_stack(data)


#: the model named in the header of a ``.out`` file of each registered turbine
TURBINE_MODELS = {"benchmark": "the lumped 4.8 MW benchmark turbine model",
                  "nrel5mw": "jaxwind's reduced NREL 5-MW model (blade edge mode, rotational sampling)",
                  "nrel5mw-rigid": "jaxwind's reduced NREL 5-MW model (rigid rotor, rotor-averaged wind)"}


def turbine_model_text(turbine_source: Optional[str] = None, rotor_table=None) -> str:
    """The words for the turbine model that ran: a registered name (``None``: the benchmark) or a
    turbine file, and a rotor table that replaced the rotor."""
    src = "benchmark" if turbine_source is None else str(turbine_source)
    text = TURBINE_MODELS.get(src, f"jaxwind's reduced model of the turbine {src}")
    if src not in TURBINE_MODELS and Path(src).suffix.lower() in (".toml", ".json"):
        text = f"jaxwind's reduced model of the turbine file {Path(src).name}"
    return text + (f", rotor table {Path(rotor_table).name}" if rotor_table is not None else "")


def write_openfast_out(result_or_frame, path, turbine: int = 0, *, channels=None,
                       description: Optional[str] = None, model: Optional[str] = None) -> Path:
    """Write one turbine's recorded channels as an OpenFAST text output file (``.out``).

    ``result_or_frame``: a ``SimResult`` recorded with channels (``SimConfig(record_every_s=...)``)
    or a DataFrame like ``SimResult.trajectory`` / ``trajectory.csv`` (``time_s`` and jaxwind channels).
    The layout is OpenFAST's ``OutFileFmt = 1`` (its ``WrOutputLine``): a blank line, two lines on what
    produced it, a blank line, ``Description from the FAST input file: ...``, a blank line, the
    tab-separated channel names, the units in parentheses, then one tab-separated row per record.
    Values carry 8 significant digits. Names and units: ``openfast_frame``. ``model``: the words for
    the turbine model in the header (``turbine_model_text``; default the benchmark turbine's).
    """
    from ._version import __version__

    names, units, data = openfast_frame(result_or_frame, turbine, channels)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now()
    desc = description if description is not None else f"jaxwind simulation, turbine {turbine}"
    header = [
        "",
        f"Predictions were generated on {now:%d-%b-%Y} at {now:%H:%M:%S} using jaxwind {__version__} "
        f"({model or TURBINE_MODELS['benchmark']}), not OpenFAST",
        " channel names and units follow OpenFAST's ElastoDyn, ServoDyn, AeroDyn and InflowWind outputs",
        "",
        "Description from the FAST input file: " + desc.replace("\n", " "),
        "",
        "\t".join(names),
        "\t".join(f"({u})" for u in units),
    ]
    fmt = ["%.6f"] + ["%.8E"] * (len(names) - 1)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write("\n".join(header) + "\n")
        np.savetxt(f, data, fmt=fmt, delimiter="\t")
    return path


def read_openfast_out(path, jaxwind_names: bool = True):
    """An OpenFAST output file (``.out`` text or ``.outb`` binary, read by openfast-io's
    ``FASTOutputFile``) as a DataFrame. With ``jaxwind_names`` the channels of ``OPENFAST_CHANNELS``
    (and their aliases) come back under jaxwind names in SI units and ``Time`` as ``time_s``; any
    other channel keeps its OpenFAST name and unit. Needs ``pip install 'jaxwind[openfast]'``."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"OpenFAST output {path} does not exist")
    if path.suffix.lower() not in (".out", ".outb"):
        raise ValueError(f"OpenFAST output {path}: extension must be .out (text) or .outb (binary), got {path.suffix!r}")
    try:
        from openfast_io.FAST_output_reader import FASTOutputFile
    except ImportError:
        raise ImportError("reading OpenFAST output files needs openfast-io: pip install 'jaxwind[openfast]'") from None
    try:
        out = FASTOutputFile(str(path))
    except Exception as exc:  # the reader raises bare errors on a malformed file
        raise ValueError(f"OpenFAST output {path}: not a readable OpenFAST output file ({type(exc).__name__}: {exc})") from None
    names = list(out.info["attribute_names"])
    units = list(out.info.get("attribute_units") or ["-"] * len(names))
    data = np.asarray(out.data, dtype=float)
    if data.ndim != 2 or data.shape[1] != len(names):
        raise ValueError(f"OpenFAST output {path}: {len(names)} channel names but rows of {data.shape[-1]} values")
    if not jaxwind_names:
        return pd.DataFrame(data, columns=names)
    back = {of: (jw, unit, factor) for jw, (of, unit, factor) in OPENFAST_CHANNELS.items()}
    cols = {}
    for j, (name, unit) in enumerate(zip(names, units)):
        key = OPENFAST_ALIASES.get(name, name)
        if name == "Time":
            cols["time_s"] = data[:, j]
        elif key in back:
            jw, want, factor = back[key]
            if _unit_key(unit) != _unit_key(want):
                raise ValueError(f"OpenFAST output {path}: channel {name} is in ({unit}), expected ({want})")
            cols[jw] = data[:, j] / factor
        else:
            cols[name] = data[:, j]
    return pd.DataFrame(cols)


# ============================================================================================
# TurbSim wind input
# ============================================================================================
class HubHeightWind(NamedTuple):
    """The columns of a TurbSim/AeroDyn hub-height file (InflowWind's uniform-wind format)."""

    time_s: np.ndarray
    horizontal_speed_m_s: np.ndarray  # HorSpd
    direction_deg: np.ndarray  # WndDir, positive from the left looking downwind
    vertical_speed_m_s: np.ndarray  # VerSpd
    gust_speed_m_s: np.ndarray  # GstSpd (0 where the file has no such column)

    @property
    def u_m_s(self) -> np.ndarray:
        """The longitudinal (x, along the rotor axis) component at the hub: InflowWind's
        ``(HorSpd + GstSpd)*cos(WndDir)``."""
        return (self.horizontal_speed_m_s + self.gust_speed_m_s) * np.cos(np.deg2rad(self.direction_deg))


def read_turbsim_hh(path) -> HubHeightWind:
    """Read a TurbSim hub-height file (``RootName.hh``, TurbSim's ``WrADHH`` output; InflowWind's
    uniform-wind format): comment lines start with ``!`` (or ``#``), each data row holds ``Time HorSpd
    WndDir VerSpd HorShr VerShr LnVShr GstSpd`` (s, m/s, deg, m/s, -, -, -, m/s) and optionally
    ``UpflowAngle``; rows of only the first 2 to 7 columns are accepted (the rest taken as 0)."""
    path = Path(path)
    text = _io.read_text(path, "wind file", encoding="latin-1")
    rows, width = [], None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s[0] in "!#":
            continue
        parts = s.replace(",", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            raise ValueError(f"wind file {path}, line {lineno}: expected numbers (Time HorSpd WndDir VerSpd HorShr "
                             f"VerShr LnVShr GstSpd), got {s[:60]!r}") from None
        if not 2 <= len(vals) <= 9:
            raise ValueError(f"wind file {path}, line {lineno}: a hub-height row has 2 to 9 columns, got {len(vals)}")
        if width is not None and len(vals) != width:
            raise ValueError(f"wind file {path}, line {lineno}: {len(vals)} columns where the rows before have {width}")
        width = len(vals)
        rows.append(vals)
    if not rows:
        raise ValueError(f"wind file {path}: no data rows (a TurbSim .hh file has '!' comment lines, then rows of "
                         "Time HorSpd WndDir ...)")
    a = np.zeros((len(rows), 9))
    a[:, :width] = np.asarray(rows)
    t = a[:, 0]
    if not np.all(np.isfinite(a)):
        raise ValueError(f"wind file {path}: values must be finite")
    if np.any(np.diff(t) < 0):
        i = int(np.argmax(np.diff(t) < 0))
        raise ValueError(f"wind file {path}: Time must be non-decreasing, but {t[i + 1]:g} s follows {t[i]:g} s")
    if np.any(a[:, 1] < 0):
        raise ValueError(f"wind file {path}: HorSpd must be >= 0 m/s, got {a[:, 1].min():g}")
    if np.any(np.abs(a[:, 2]) >= 90):
        raise ValueError(f"wind file {path}: WndDir must lie in (-90, 90) deg (the wind must blow onto the rotor), "
                         f"got {a[np.argmax(np.abs(a[:, 2])), 2]:g}")
    return HubHeightWind(t, a[:, 1], a[:, 2], a[:, 3], a[:, 7])


class TurbSimField(NamedTuple):
    """A TurbSim full field: the longitudinal component on the grid."""

    time_s: np.ndarray  # (nt,), from 0 with the file's dt
    y_m: np.ndarray  # (ny,) lateral positions, centred on the hub (0)
    z_m: np.ndarray  # (nz,) heights above the ground
    u_m_s: np.ndarray  # (nt, ny, nz) x (along-wind) component
    hub_height_m: float  # header's zHub
    hub_speed_m_s: float  # header's uHub (mean hub-height speed)
    periodic: bool  # header identifier 8 (periodic) or 7 (not)


_BTS_HEADER = struct.Struct("<h4l6f6fl")  # ID, nz, ny, nTwr, nt; dz, dy, dt, uHub, zHub, zBottom; slope/offset x3; nChar


def read_turbsim_bts(path) -> TurbSimField:
    """Read a TurbSim binary full-field file (``RootName.bts``; TurbSim's ``WrBinTURBSIM``): a
    little-endian header ``int16 ID (7: not periodic, 8: periodic); int32 nz, ny, nTwr, nt; float32 dz,
    dy, dt, uHub, zHub, zBottom; float32 (slope, offset) of u, v, w; int32 nChar; nChar bytes of
    description``, then per time step ``int16`` values of (u, v, w) at each grid point (component fastest,
    then y, then z) and at the ``nTwr`` tower points; a value is ``(int16 - offset)/slope`` (m/s).
    Returns the u component on the grid (the tower points are read past)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"wind file {path} does not exist")
    raw = path.read_bytes()
    if len(raw) < _BTS_HEADER.size:
        raise ValueError(f"wind file {path}: {len(raw)} bytes, too short for a TurbSim .bts header ({_BTS_HEADER.size} bytes)")
    (ident, nz, ny, ntwr, nt, dz, dy, dt, uhub, zhub, zbot,
     su, ou, sv, ov, sw, ow, nchar) = _BTS_HEADER.unpack_from(raw)
    if ident not in (7, 8):
        raise ValueError(f"wind file {path}: not a TurbSim .bts file (identifier {ident}, expected 7 or 8)")
    for name, v, lo in (("nz", nz, 1), ("ny", ny, 1), ("ntwr", ntwr, 0), ("nt", nt, 2), ("nchar", nchar, 0)):
        if v < lo:
            raise ValueError(f"wind file {path}: header {name} must be >= {lo}, got {v}")
    for name, v in (("dt", dt), ("dz", dz if nz > 1 else 1.0), ("dy", dy if ny > 1 else 1.0),
                    ("slope of u", su), ("slope of v", sv), ("slope of w", sw)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"wind file {path}: header {name} must be finite and > 0, got {v:g}")
    if not all(math.isfinite(v) for v in (uhub, zhub, zbot, ou, ov, ow)):
        raise ValueError(f"wind file {path}: header uhub, zhub, zbottom and the offsets must be finite")
    per_step = 3 * (ny * nz + ntwr)
    expected = _BTS_HEADER.size + nchar + 2 * per_step * nt
    if len(raw) != expected:
        what = "truncated" if len(raw) < expected else "longer than its header says"
        raise ValueError(f"wind file {path}: {what}: nt={nt} steps of {ny}x{nz} grid points and {ntwr} tower points "
                         f"need {expected} bytes, the file has {len(raw)}")
    ints = np.frombuffer(raw, dtype="<i2", offset=_BTS_HEADER.size + nchar).reshape(nt, per_step)
    grid = ints[:, : 3 * ny * nz].reshape(nt, nz, ny, 3)  # component fastest, then y, then z
    u = (grid[..., 0].astype(np.float64) - ou) / su
    y = np.arange(ny) * dy
    return TurbSimField(time_s=np.round(np.arange(nt) * float(dt), 8), y_m=y - y.mean(),
                        z_m=zbot + np.arange(nz) * dz, u_m_s=np.ascontiguousarray(u.transpose(0, 2, 1)),
                        hub_height_m=float(zhub), hub_speed_m_s=float(uhub), periodic=ident == 8)


def bts_hub_wind(field: TurbSimField, source="") -> np.ndarray:
    """The u series (m/s) at the hub, ``(y, z) = (0, zHub)``: bilinear interpolation on the grid (the
    grid value itself where the hub is a grid point, as in TurbSim grids of odd size)."""
    def weights(x, at, what):
        if x.size == 1:
            return np.array([0]), np.array([1.0])
        if not x[0] - 1e-6 <= at <= x[-1] + 1e-6:
            raise ValueError(f"wind file {source}: the hub ({what} = {at:g} m) lies outside the grid "
                             f"[{x[0]:g}, {x[-1]:g}] m")
        i = int(np.clip(np.searchsorted(x, at) - 1, 0, x.size - 2))
        w = float(np.clip((at - x[i]) / (x[i + 1] - x[i]), 0.0, 1.0))
        return np.array([i, i + 1]), np.array([1.0 - w, w])

    iy, wy = weights(field.y_m, 0.0, "y")
    iz, wz = weights(field.z_m, field.hub_height_m, "z")
    sub = field.u_m_s[:, iy][:, :, iz]
    return np.einsum("tyz,y,z->t", sub, wy, wz)


def bts_rotor_average(field: TurbSimField, radius_m: float, source="") -> np.ndarray:
    """The mean u (m/s) over the grid points inside the rotor disk of ``radius_m`` centred on the hub
    (``y**2 + (z - zHub)**2 <= R**2``). TurbSim's grid is uniform, so each point stands for an equal
    area. The disk must lie on the grid (within half a grid cell)."""
    r = float(radius_m)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"rotor_radius_m must be finite and > 0 m, got {radius_m!r}")
    y, z = field.y_m, field.z_m
    dy = y[1] - y[0] if y.size > 1 else 0.0
    dz = z[1] - z[0] if z.size > 1 else 0.0
    zh = field.hub_height_m
    if r > -y[0] + dy / 2 + 1e-6 or zh - r < z[0] - dz / 2 - 1e-6 or zh + r > z[-1] + dz / 2 + 1e-6:
        raise ValueError(f"wind file {source}: the rotor disk (radius {r:g} m around the hub at {zh:g} m) reaches "
                         f"beyond the grid (y in [{y[0]:g}, {y[-1]:g}] m, z in [{z[0]:g}, {z[-1]:g}] m)")
    inside = (y[:, None] ** 2 + (z[None, :] - zh) ** 2) <= r * r * (1 + 1e-9)
    if not inside.any():
        raise ValueError(f"wind file {source}: no grid point lies inside the rotor disk of radius {r:g} m")
    return field.u_m_s[:, inside].mean(axis=1)


def write_turbsim_hh(path, time_s, horizontal_speed_m_s, direction_deg=0.0, *, power_law_exponent=0.2,
                     description="") -> Path:
    """Write a hub-height file in TurbSim's ``WrADHH`` layout (its header comments, then rows of
    ``Time HorSpd WndDir VerSpd HorShr VerShr LnVShr GstSpd``, with more digits than TurbSim's F8.2), e.g.
    to hand a jaxwind wind series to OpenFAST's InflowWind (``WindType = 2``)."""
    t = np.asarray(time_s, float)
    if t.ndim != 1 or t.size < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise ValueError("write_turbsim_hh: time_s must be a 1-D array of finite, non-decreasing times (s)")
    try:
        v = np.broadcast_to(np.asarray(horizontal_speed_m_s, float), t.shape)
        d = np.broadcast_to(np.asarray(direction_deg, float), t.shape)
    except ValueError:
        raise ValueError(f"write_turbsim_hh: horizontal_speed_m_s and direction_deg must be scalars or of the "
                         f"shape of time_s {t.shape}") from None
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError("write_turbsim_hh: horizontal_speed_m_s must be finite and >= 0 m/s")
    if not np.all(np.isfinite(d)) or np.any(np.abs(d) >= 90):
        raise ValueError("write_turbsim_hh: direction_deg must be finite and in (-90, 90) deg")
    path = Path(path)
    lines = [f"! This hub-height wind-speed file was generated by jaxwind. {description}".rstrip(), "!",
             "! The requested statistics for this data were:", f"!    Mean Total Wind Speed = {v.mean():8.3f} m/s",
             "!", "!   Time  HorSpd  WndDir  VerSpd  HorShr  VerShr  LnVShr  GstSpd",
             "!  (sec)   (m/s)   (deg)   (m/s)     (-)     (-)     (-)   (m/s)"]
    lines += [f"{a:10.4f} {b:10.5f} {c:8.3f} {0.0:8.3f} {0.0:8.3f} {power_law_exponent:8.3f} {0.0:8.3f} {0.0:8.3f}"
              for a, b, c in zip(t, v, d)]
    _io.write_text(path, "\n".join(lines) + "\n")
    return path
