"""Turbine parameters as pytrees, with units (docs/MODEL.md section 1.7).

Every field is a leaf: a Python float, a scalar array, or an array with one value per turbine
(shape ``(n_turbines,)``), so a batch may vary any parameter and ``jax.grad`` may differentiate it.
Defaults are the 4.8 MW FDI/FTC benchmark; items marked [choice] in docs/MODEL.md are named as such.

Override a value with ``replace_params(params, {"pitch.rate_max_deg": 10.0})`` or with the
NamedTuple ``_replace`` of the group.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, NamedTuple

import numpy as np

from .aerodynamics import FormulaRotor, TableRotor

Rotor = Any  # FormulaRotor | TableRotor


class DrivetrainParams(NamedTuple):
    """Two-mass drivetrain (docs/MODEL.md 1.3) [benchmark]."""

    rotor_inertia: float = 55e6  # Jr, kg m^2
    gen_inertia: float = 390.0  # Jg, kg m^2
    shaft_stiffness: float = 2.7e9  # Kdt, N m/rad
    shaft_damping: float = 775.49  # Bdt, N m s/rad
    rotor_friction: float = 7.11  # Br, N m s/rad
    gen_friction: float = 45.6  # Bg, N m s/rad
    gear_ratio: float = 95.0  # Ng, -
    efficiency: float = 0.97  # eta_dt, -


class GeneratorParams(NamedTuple):
    """Generator and converter (docs/MODEL.md 1.4)."""

    rated_power: float = 4.8e6  # P_rated, W [benchmark]
    rated_gen_speed: float = 162.0  # wg_rated, rad/s [benchmark]
    efficiency: float = 0.98  # eta_g, - [benchmark]
    bandwidth: float = 50.0  # ag = 1/tau_g, 1/s [benchmark]
    torque_min: float = 0.0  # N m [choice]
    torque_max_factor: float = 1.2  # Tg_max = factor * Tg_rated [choice]
    torque_rate_max: float = 15e3  # |dTg| limit, N m/s [choice]


class TowerParams(NamedTuple):
    """Tower fore-aft (docs/MODEL.md 1.2) [choice]: 0.32 Hz first mode, 1 % damping."""

    mass: float = 4.0e5  # Mt, kg
    damping: float = 2 * 0.01 * 4.0e5 * 2 * math.pi * 0.32  # Bt, N s/m (1.608e4)
    stiffness: float = 4.0e5 * (2 * math.pi * 0.32) ** 2  # Kt, N/m (1.617e6)
    hub_height: float = 87.0  # m [benchmark]; lever arm of the tower-base bending moment
    top_mass: Any = None  # m_top, kg: the rotor-nacelle mass whose weight bends the deflected tower (P-delta);
    # None: not in the tower-base moment (the benchmark's, whose moment is the spring and damper's alone)
    top_cm_downwind: float = 0.0  # m: the rotor-nacelle's centre of mass downwind of the tower axis


class PitchParams(NamedTuple):
    """Second-order hydraulic pitch actuator (docs/MODEL.md 1.5); wn in rad/s, xi dimensionless.

    Nominal (N) and the three dynamic changes: pump wear (PW), hydraulic leak (HL), high air
    content (HAC) [benchmark]. Limits are enforced on the actuator state.
    """

    wn_nominal: float = 11.11
    xi_nominal: float = 0.6
    wn_pw: float = 7.27
    xi_pw: float = 0.75
    wn_hl: float = 3.42
    xi_hl: float = 0.9
    wn_hac: float = 5.73
    xi_hac: float = 0.45
    min_deg: float = -2.0  # beta_min, deg [paper/benchmark]
    max_deg: float = 90.0  # beta_max, deg
    rate_max_deg: float = 8.0  # |dbeta| limit, deg/s


class SensorParams(NamedTuple):
    """Gaussian sensor-noise standard deviations (docs/MODEL.md 1.6).

    The benchmark passes variances; these are their square roots.
    """

    rotor_speed: float = math.sqrt(0.0251)  # rad/s
    gen_speed: float = math.sqrt(0.05)  # rad/s
    gen_torque: float = math.sqrt(90.0)  # N m
    pitch_deg: float = math.sqrt(0.2)  # deg
    gen_power: float = math.sqrt(1e3)  # W
    rotor_accel: float = 0.01  # rad/s^2 [choice]
    pitch_accel_deg: float = 0.0  # deg/s^2 [choice]: the benchmark gives none


class BladeEdgeParams(NamedTuple):
    """The blades' first edgewise mode, collective, coupled with the drivetrain (docs/MODEL.md 1.3).

    The rotor becomes two inertias on one shaft: the blades' modal inertia ``J_b`` about the rotor axis
    on the edgewise spring ``K_e`` and damper ``B_e``, and the rest, ``J_h = Jr - J_b`` (hub and the
    blades' rigid part), on the low-speed shaft. One edgewise mode per blade of tip deflection ``q`` and
    shape ``phi(r)`` in chain form (exact for one mode): ``J_b = M_tq**2/M_qq`` with ``M_qq = int m*phi**2
    dr`` and ``M_tq = int m*r*phi dr`` (r from the rotor axis), summed over the blades; ``K_e = J_b*w_e**2``
    with ``w_e`` the blade's clamped-root edgewise frequency; ``B_e = 2*zeta_e*w_e*J_b``. The edge angle
    ``e = theta_b - theta_hub`` is ``q*M_qq/M_tq``. The aerodynamic torque acts on ``J_b``.
    """

    modal_inertia: float = 0.0  # J_b, kg m^2 (all blades, about the rotor axis)
    stiffness: float = 0.0  # K_e, N m/rad
    damping: float = 0.0  # B_e, N m s/rad


class RotorSamplingParams(NamedTuple):
    """Rotational sampling (docs/MODEL.md 1.1): each of the three blades sees the wind at its own
    azimuth, and the rotor's loads are the sum of the blades' thirds of the rotor table's loads at
    each blade's wind. A blade's wind is the wind field along it (a full-field wind's sector winds,
    ``wind.FieldWind``) or, for a wind of one speed per turbine (the hub's), that speed with the
    power-law shear at the blade's effective point; times the tower's potential-flow influence
    (AeroDyn's ``TwrPotent = 1``) where that point passes in front of the tower. Adds the plant state
    ``azimuth`` (blade 1, 0 = up)."""

    effective_radius_fraction: float = 0.7  # r_e/R, the blade's effective point [choice]
    shear_exponent: float = 0.2  # alpha of (z/H)**alpha for one-speed winds (IEC 61400-1 NWP), -
    tower_base_diameter: float = 6.0  # m
    tower_top_diameter: float = 3.87  # m
    tower_top_height: float = 87.6  # m, where the tower's diameter is the top's
    apex_upwind: float = 5.0  # m, the rotor apex's distance upwind of the tower axis
    clearance_slope: float = 0.131  # the upwind distance gained per m of blade span below the hub (tilt + cone), -


class RangeParams(NamedTuple):
    """Valid range of the model; a run that leaves it is flagged (docs/MODEL.md 1.1) [choice]."""

    rotor_speed_max_factor: float = 2.0  # flag above factor * rated rotor speed
    rotor_speed_min: float = 1e-3  # rad/s, flag at or below
    rel_wind_min: float = 0.5  # m/s, flag when Vw - dxt falls below
    tsr_max: float = 30.0  # flag when the tip-speed ratio exceeds this
    cut_in_wind_speed: float = 3.0  # m/s [choice]; the rotor may need more (``jaxwind.cut_in_wind_speed``)
    cut_out_wind_speed: float = 25.0  # m/s [choice]; no shut-down is modelled above it


class TurbineParams(NamedTuple):
    """All plant parameters. Air and rotor: ``rotor_radius`` R (m), ``air_density`` rho (kg/m^3)."""

    rotor_radius: float = 57.5
    air_density: float = 1.225
    drivetrain: DrivetrainParams = DrivetrainParams()
    generator: GeneratorParams = GeneratorParams()
    tower: TowerParams = TowerParams()
    pitch: PitchParams = PitchParams()
    sensors: SensorParams = SensorParams()
    limits: RangeParams = RangeParams()
    rotor: Rotor = FormulaRotor()
    #: Cp scale s, - [choice] (default 1: the rotor as given): the plant's rotor extracts ``s*Cp(lam, beta)``
    #: of the formula or table at every operating point, so the aerodynamic torque is exactly ``s`` times
    #: the unscaled one (docs/MODEL.md 1.1, ``Ta = 0.5*rho*pi*R**3*Vr**2*s*Cp/lam``) and the thrust is that
    #: of the scaled Cp (the actuator disk's; a table's ``ct`` is not scaled). A model error for robustness
    #: studies: the plant and its trims see it, the controllers' set-up derived from the rotor (``Kopt``
    #: through ``rotor_optimum``) does not.
    cp_scale: float = 1.0
    #: The blades' collective edgewise mode (``BladeEdgeParams``), or ``None`` for a rigid rotor (the
    #: benchmark's two-mass drivetrain, docs/MODEL.md 1.3). Whether it is there is static: it adds the
    #: plant states ``edge_angle`` and ``edge_rate``.
    blade_edge: Any = None
    #: Rotational sampling (``RotorSamplingParams``), or ``None`` for one rotor-effective wind (the
    #: benchmark's, docs/MODEL.md 1.1). Static: it adds the plant state ``azimuth``.
    rotor_sampling: Any = None

    # ---- derived quantities [derived] ------------------------------------------------------
    @property
    def rated_rotor_speed(self):
        """wr_rated = wg_rated / Ng, rad/s."""
        return self.generator.rated_gen_speed / self.drivetrain.gear_ratio

    @property
    def rated_gen_torque(self):
        """Tg_rated = P_rated / (eta_g * wg_rated), N m."""
        g = self.generator
        return g.rated_power / (g.efficiency * g.rated_gen_speed)

    @property
    def gen_torque_max(self):
        return self.generator.torque_max_factor * self.rated_gen_torque


def default_params(**overrides: Any) -> TurbineParams:
    """The benchmark turbine; keyword overrides use dotted names via ``replace_params``."""
    p = TurbineParams()
    return replace_params(p, overrides) if overrides else p


def replace_params(params: TurbineParams, overrides: Mapping[str, Any]) -> TurbineParams:
    """Return ``params`` with dotted-name fields replaced, e.g. ``{"pitch.rate_max_deg": 10}``."""
    for name, value in overrides.items():
        parts = name.replace("__", ".").split(".")
        params = _replace_path(params, parts, value, name)
    return params


def _replace_path(obj, parts, value, full):
    head = parts[0]
    if obj is None:
        raise ValueError(f"unknown parameter {full!r}: this turbine has no {full.rsplit('.', 1)[0]} (it is None; "
                         "a turbine with one is e.g. nrel5mw, or a turbine file that gives all of its values)")
    if not hasattr(obj, "_fields") or head not in obj._fields:
        allowed = ", ".join(getattr(obj, "_fields", ()))
        raise ValueError(f"unknown parameter {full!r}; allowed at this level: {allowed}")
    if len(parts) == 1:
        return obj._replace(**{head: value})
    return obj._replace(**{head: _replace_path(getattr(obj, head), parts[1:], value, full)})


#: The unit of every scalar parameter, by dotted name (what a turbine file's values are read in).
PARAM_UNITS = {
    "rotor_radius": "m", "air_density": "kg/m^3", "cp_scale": "-",
    "drivetrain.rotor_inertia": "kg m^2", "drivetrain.gen_inertia": "kg m^2",
    "drivetrain.shaft_stiffness": "N m/rad", "drivetrain.shaft_damping": "N m s/rad",
    "drivetrain.rotor_friction": "N m s/rad", "drivetrain.gen_friction": "N m s/rad",
    "drivetrain.gear_ratio": "-", "drivetrain.efficiency": "-",
    "generator.rated_power": "W", "generator.rated_gen_speed": "rad/s", "generator.efficiency": "-",
    "generator.bandwidth": "1/s", "generator.torque_min": "N m", "generator.torque_max_factor": "-",
    "generator.torque_rate_max": "N m/s",
    "tower.mass": "kg", "tower.damping": "N s/m", "tower.stiffness": "N/m", "tower.hub_height": "m",
    "tower.top_mass": "kg", "tower.top_cm_downwind": "m",
    **{f"pitch.{k}": "rad/s" for k in ("wn_nominal", "wn_pw", "wn_hl", "wn_hac")},
    **{f"pitch.{k}": "-" for k in ("xi_nominal", "xi_pw", "xi_hl", "xi_hac")},
    "pitch.min_deg": "deg", "pitch.max_deg": "deg", "pitch.rate_max_deg": "deg/s",
    "sensors.rotor_speed": "rad/s", "sensors.gen_speed": "rad/s", "sensors.gen_torque": "N m",
    "sensors.pitch_deg": "deg", "sensors.gen_power": "W", "sensors.rotor_accel": "rad/s^2",
    "sensors.pitch_accel_deg": "deg/s^2",
    "blade_edge.modal_inertia": "kg m^2", "blade_edge.stiffness": "N m/rad", "blade_edge.damping": "N m s/rad",
    **{f"rotor_sampling.{k}": u for k, u in (("effective_radius_fraction", "-"), ("shear_exponent", "-"),
                                              ("tower_base_diameter", "m"), ("tower_top_diameter", "m"),
                                              ("tower_top_height", "m"), ("apex_upwind", "m"),
                                              ("clearance_slope", "-"))},
    "limits.rotor_speed_max_factor": "-", "limits.rotor_speed_min": "rad/s", "limits.rel_wind_min": "m/s",
    "limits.tsr_max": "-", "limits.cut_in_wind_speed": "m/s", "limits.cut_out_wind_speed": "m/s",
}


def _flatten(doc: Mapping[str, Any], prefix: str = ""):
    """Nested tables and dotted keys -> ``{dotted name: value}``; ``{value, unit}`` tables stay whole."""
    for k, v in doc.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping) and not ("value" in v and set(v) <= {"value", "unit"}) and name != "rotor":
            yield from _flatten(v, name + ".")
        else:
            yield name, v


def params_from_dict(doc: Mapping[str, Any], source: str = "turbine", base: "TurbineParams" = None,
                     base_dir=None) -> "TurbineParams":
    """A ``TurbineParams`` from a parsed turbine file (see ``load_params``), over ``base``."""
    from pathlib import Path

    params = TurbineParams() if base is None else base
    overrides = {}
    for name, value in _flatten(doc):
        if name == "rotor":
            if not isinstance(value, Mapping) or set(value) != {"table"} or not isinstance(value["table"], str):
                raise ValueError(f"{source}: rotor must be a table {{table = \"path\"}} naming a rotor table "
                                 "(ROSCO Cp_Ct_Cq text or long CSV)")
            from .aerodynamics import load_rotor_table

            path = Path(value["table"])
            if not path.is_absolute() and base_dir is not None:
                path = Path(base_dir) / path
            try:
                overrides["rotor"] = load_rotor_table(path)
            except (OSError, UnicodeDecodeError) as exc:
                raise ValueError(f"{source}: rotor.table {path}: cannot be read ({exc})") from None
            continue
        if name not in PARAM_UNITS:
            raise ValueError(f"{source}: unknown parameter {name!r}; allowed: {sorted(PARAM_UNITS)} and rotor.table")
        unit = PARAM_UNITS[name]
        if isinstance(value, Mapping):
            given = value.get("unit", unit)
            if given != unit:
                raise ValueError(f"{source}: {name} is read in {unit!r}, got unit {given!r}")
            value = value["value"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{source}: {name} must be a finite number ({unit}), got {value!r}")
        overrides[name] = float(value)
    if params.blade_edge is None and any(k.startswith("blade_edge.") for k in overrides):
        missing = sorted(f"blade_edge.{f}" for f in BladeEdgeParams._fields if f"blade_edge.{f}" not in overrides)
        if missing:
            raise ValueError(f"{source}: a blade edge mode needs all of blade_edge.modal_inertia, .stiffness and "
                             f".damping; missing {missing}")
        params = params._replace(blade_edge=BladeEdgeParams())
    if params.rotor_sampling is None and any(k.startswith("rotor_sampling.") for k in overrides):
        params = params._replace(rotor_sampling=RotorSamplingParams())
    params = replace_params(params, overrides)
    try:
        validate_params(params)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {exc}") from None
    return params


def load_params(path, base: "TurbineParams" = None) -> "TurbineParams":
    """Read a turbine from a TOML or JSON file: any parameter of ``TurbineParams`` by its dotted name
    or in nested tables, in the units of ``PARAM_UNITS`` (a value may be ``{value = ..., unit = "..."}``,
    the unit then checked), and ``[rotor] table = "path"`` for a rotor table (relative to the file).
    Parameters not in the file keep the benchmark's values (or ``base``'s)."""
    import json
    from pathlib import Path

    from ._io import read_text, read_toml

    path = Path(path)
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(read_text(path, "turbine file"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"turbine file {path}: not valid JSON: {exc}") from None
    else:
        doc = read_toml(path, "turbine file")
    if not isinstance(doc, dict):
        raise ValueError(f"turbine file {path}: expected a table of parameters")
    return params_from_dict(doc, str(path), base, path.parent)


# --------------------------------------------------------------------------------------------
# Validation at set-up (never inside the step).
# --------------------------------------------------------------------------------------------
_POSITIVE = {
    "rotor_radius": "m",
    "air_density": "kg/m^3",
    "cp_scale": "-",
    "drivetrain.rotor_inertia": "kg m^2",
    "drivetrain.gen_inertia": "kg m^2",
    "drivetrain.shaft_stiffness": "N m/rad",
    "drivetrain.gear_ratio": "-",
    "generator.rated_power": "W",
    "generator.rated_gen_speed": "rad/s",
    "generator.bandwidth": "1/s",
    "generator.torque_max_factor": "-",
    "generator.torque_rate_max": "N m/s",
    "tower.mass": "kg",
    "tower.stiffness": "N/m",
    "tower.hub_height": "m",
    "pitch.wn_nominal": "rad/s",
    "pitch.wn_pw": "rad/s",
    "pitch.wn_hl": "rad/s",
    "pitch.wn_hac": "rad/s",
    "pitch.xi_nominal": "-",
    "pitch.xi_pw": "-",
    "pitch.xi_hl": "-",
    "pitch.xi_hac": "-",
    "pitch.rate_max_deg": "deg/s",
    "limits.cut_in_wind_speed": "m/s",
    "limits.cut_out_wind_speed": "m/s",
}
_NONNEGATIVE = {
    "drivetrain.shaft_damping": "N m s/rad",
    "drivetrain.rotor_friction": "N m s/rad",
    "drivetrain.gen_friction": "N m s/rad",
    "tower.damping": "N s/m",
    "generator.torque_min": "N m",
}
_UNIT_INTERVAL = ("drivetrain.efficiency", "generator.efficiency")


def param_value(params, dotted):
    """The value of the parameter of dotted name ``dotted`` (``"drivetrain.gear_ratio"``)."""
    obj = params
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


_get = param_value


def _concrete(value):
    """The value as a NumPy array, or None while it is being traced."""
    try:
        return np.asarray(value, dtype=float)
    except Exception:  # a tracer inside jit or grad: nothing to check at trace time
        return None


def validate_params(params: TurbineParams) -> None:
    """Raise ``ValueError`` naming the field and its allowed range if a parameter is invalid."""
    if not isinstance(params, TurbineParams):
        raise TypeError(f"params must be a TurbineParams, got {type(params).__name__}")
    for name, unit in _POSITIVE.items():
        v = _concrete(_get(params, name))
        if v is not None and not (np.all(np.isfinite(v)) and np.all(v > 0)):
            raise ValueError(f"parameter {name} must be finite and > 0 ({unit}), got {v}")
    for name, unit in _NONNEGATIVE.items():
        v = _concrete(_get(params, name))
        if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
            raise ValueError(f"parameter {name} must be finite and >= 0 ({unit}), got {v}")
    for name in _UNIT_INTERVAL:
        v = _concrete(_get(params, name))
        if v is not None and not (np.all(v > 0) and np.all(v <= 1)):
            raise ValueError(f"parameter {name} must lie in (0, 1], got {v}")
    lo, hi = _concrete(params.pitch.min_deg), _concrete(params.pitch.max_deg)
    if lo is not None and hi is not None:
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ValueError(
                f"pitch limits must satisfy pitch.min_deg < pitch.max_deg (deg), got {lo} and {hi}"
            )
        if np.any(lo < -90) or np.any(hi > 180):
            raise ValueError(f"pitch limits must lie within [-90, 180] deg, got [{lo}, {hi}]")
    cut_in, cut_out = _concrete(params.limits.cut_in_wind_speed), _concrete(params.limits.cut_out_wind_speed)
    if cut_in is not None and cut_out is not None:
        cut_in, cut_out = np.broadcast_arrays(cut_in, cut_out)
        bad = np.flatnonzero(~(cut_in < cut_out))  # the first turbine where the range is empty
        if bad.size:
            raise ValueError(f"parameter limits.cut_in_wind_speed must lie below limits.cut_out_wind_speed (m/s), "
                             f"got {cut_in.flat[bad[0]]:g} and {cut_out.flat[bad[0]]:g}")
    tmin = _concrete(params.generator.torque_min)
    tmax = _concrete(params.gen_torque_max)
    if tmin is not None and tmax is not None and not np.all(tmin < tmax):
        raise ValueError(
            "generator torque limits must satisfy generator.torque_min < torque_max_factor * "
            f"rated torque (N m), got {tmin} and {tmax}"
        )
    for name in SensorParams._fields:
        v = _concrete(getattr(params.sensors, name))
        if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
            raise ValueError(f"parameter sensors.{name} (noise std) must be finite and >= 0, got {v}")
    _check_blade_edge(params)
    if params.tower.top_mass is not None:
        v = _concrete(params.tower.top_mass)
        if v is not None and not (np.all(np.isfinite(v)) and np.all(v >= 0)):
            raise ValueError(f"parameter tower.top_mass must be finite and >= 0 (kg), got {v}")
    _check_rotor_sampling(params)
    if not isinstance(params.rotor, (FormulaRotor, TableRotor)):
        raise TypeError(f"params.rotor must be a FormulaRotor or TableRotor, got {type(params.rotor)}")
    _check_table_covers_operation(params)


def _check_blade_edge(params: TurbineParams) -> None:
    """The edge mode's values: ``0 < J_b < Jr`` (the blades' modal inertia is part of the rotor's),
    ``K_e > 0``, ``B_e >= 0``."""
    e = params.blade_edge
    if e is None:
        return
    if not isinstance(e, BladeEdgeParams):
        raise TypeError(f"params.blade_edge must be a BladeEdgeParams or None, got {type(e).__name__}")
    jb, jr = _concrete(e.modal_inertia), _concrete(params.drivetrain.rotor_inertia)
    if jb is not None and jr is not None and not (np.all(np.isfinite(jb)) and np.all(jb > 0) and np.all(jb < jr)):
        raise ValueError(f"parameter blade_edge.modal_inertia must lie in (0, drivetrain.rotor_inertia = {jr}) "
                         f"(kg m^2), got {jb}")
    for name, unit, lo_ok in (("stiffness", "N m/rad", lambda v: v > 0), ("damping", "N m s/rad", lambda v: v >= 0)):
        v = _concrete(getattr(e, name))
        if v is not None and not (np.all(np.isfinite(v)) and np.all(lo_ok(v))):
            raise ValueError(f"parameter blade_edge.{name} must be finite and {'> 0' if name == 'stiffness' else '>= 0'} "
                             f"({unit}), got {v}")


def _check_rotor_sampling(params: TurbineParams) -> None:
    """Rotational sampling's geometry: ``0 < r_e/R <= 1``, ``0 <= alpha < 1``, tower diameters > 0,
    the apex upwind of the tower (> 0) and a clearance slope >= 0."""
    s = params.rotor_sampling
    if s is None:
        return
    if not isinstance(s, RotorSamplingParams):
        raise TypeError(f"params.rotor_sampling must be a RotorSamplingParams or None, got {type(s).__name__}")
    checks = (("effective_radius_fraction", "in (0, 1]", lambda v: (v > 0) & (v <= 1)),
              ("shear_exponent", "in [0, 1)", lambda v: (v >= 0) & (v < 1)),
              ("tower_base_diameter", "> 0 (m)", lambda v: v > 0), ("tower_top_diameter", "> 0 (m)", lambda v: v > 0),
              ("tower_top_height", "> 0 (m)", lambda v: v > 0), ("apex_upwind", "> 0 (m)", lambda v: v > 0),
              ("clearance_slope", ">= 0", lambda v: v >= 0))
    for name, allowed, ok in checks:
        v = _concrete(getattr(s, name))
        if v is not None and not (np.all(np.isfinite(v)) and np.all(ok(v))):
            raise ValueError(f"parameter rotor_sampling.{name} must be finite and {allowed}, got {v}")


def _check_table_covers_operation(params: TurbineParams) -> None:
    """A rotor table must reach the tip-speed ratios the turbine runs at: at rated rotor speed from
    the cut-out to the cut-in wind, ``w_rated*R/v`` (outside its grid a table is held at its edge, so
    a table that misses them all gives a rotor that is not the one it describes)."""
    if not isinstance(params.rotor, TableRotor):
        return
    w = _concrete(params.rated_rotor_speed)
    r = _concrete(params.rotor_radius)
    cut_in, cut_out = _concrete(params.limits.cut_in_wind_speed), _concrete(params.limits.cut_out_wind_speed)
    tsr = _concrete(params.rotor.tsr)
    if any(x is None for x in (w, r, cut_in, cut_out, tsr)):
        return
    lo = float(np.min(w * r / cut_out))
    hi = float(np.max(w * r / cut_in))
    t_lo, t_hi = float(np.min(tsr)), float(np.max(tsr))
    if t_hi < lo or t_lo > hi:
        raise ValueError(f"the rotor table covers tip-speed ratios {t_lo:g} to {t_hi:g} only, but this turbine runs at "
                         f"{lo:.3g} to {hi:.3g} (rated rotor speed {float(np.mean(w)):.3g} rad/s, radius "
                         f"{float(np.mean(r)):.3g} m, winds from the cut-in {float(np.mean(cut_in)):g} to the cut-out "
                         f"{float(np.mean(cut_out)):g} m/s): give a table over that range (outside its grid a table "
                         "is held at its edge values)")
