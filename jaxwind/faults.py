"""Faults as registered kinds with a point of application (docs/MODEL.md section 2; paper eqs. (5)-(7),
(40); the sensor faults of the FDI/FTC benchmark, Odgaard, Stoustrup, Kinnaert 2013).

A fault kind is declared once with ``register_fault``: its parameters (``FaultParam``: name, default,
allowed range, unit), its point of application and its application function. The engine applies
every kind that a run's ``FaultSpec`` holds at its point, in the order of registration, and knows
no kind by name. The points are

- ``"actuator"``: the pitch actuator's dynamics ``ActuatorDynamics(wn2, wnxi)`` (eq. (5));
- ``"pitch_command"``: the command that reaches the actuator, deg (eq. (6));
- ``"sensor"``: one channel of ``plant.Measurements`` (``channel``), as the pitch and torque
  controllers see it after the sensor noise. A sensor fault never touches the true plant state.

The built-in kinds, in their order:

============================  ==============  ===================================================
kind                          point           parameters (study names)
============================  ==============  ===================================================
``dynamic_change``            actuator        ``fault_kind`` (PW, HL, HAC), ``fault_onset_s``, ``fault_duration_s``
``effectiveness``             pitch_command   ``effectiveness`` rho_eff, ``effectiveness_onset_s``, ``_duration_s``
``bias``                      pitch_command   ``bias_deg``, ``bias_onset_s``, ``bias_duration_s``
``pitch_sensor_stuck``        sensor pitch    ``pitch_sensor_stuck_deg`` (benchmark faults 1, 3), window
``pitch_sensor_gain``         sensor pitch    ``pitch_sensor_gain`` (benchmark fault 2), window
``gen_speed_sensor_gain``     sensor wg       ``gen_speed_sensor_gain`` (benchmark fault 5), window
``pitch_drive_polarity``      pitch_command   ``pitch_drive_polarity`` (-1: reversed), ``_pivot_deg``, window
============================  ==============  ===================================================

A ``FaultSpec`` stores the three actuator kinds in its own fields (up to K dynamic-change events per
turbine with ramps, one bias window, one effectiveness window) and every other kind's parameters in
``registered``, a dict ``{parameter name: array (n,)}``. A kind none of whose parameters is there is
off and is not even traced, so a run without sensor faults costs what it did before they existed.
Leaves have shape ``(n_turbines,)`` (``(n_turbines, K)`` for the events) or broadcast against it, so one
compiled program runs a batch in which every turbine has its own faults.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, Mapping, NamedTuple, Optional, Sequence, Tuple

import jax.numpy as jnp
import numpy as np

from ._validate import default_problem, registered_by
from .plant import Measurements

# --------------------------------------------------------------------------------------------
# The dynamic changes of the pitch actuator (docs/MODEL.md 2): one table for codes, names, aliases
# and the pitch parameters they blend to
# --------------------------------------------------------------------------------------------
#: (code, name, suffix of the ``PitchParams`` fields wn_*/xi_*, aliases), code 0 is "none".
DYNAMIC_CHANGES = (
    (1, "PW", "pw", ("pump-wear", "pump_wear")),
    (2, "HL", "hl", ("hydraulic-leak", "hydraulic_leak")),
    (3, "HAC", "hac", ("high-air-content", "high_air_content")),
)
#: Dynamic-change kinds and their integer codes.
FAULT_KINDS = {"none": 0, **{name: code for code, name, _, _ in DYNAMIC_CHANGES}}
FAULT_KIND_NAMES = {v: k for k, v in FAULT_KINDS.items()}
_KIND_ALIASES = {"none": 0, "normal": 0, "n": 0,
                 **{a: code for code, name, _, aliases in DYNAMIC_CHANGES for a in (name.lower(),) + aliases}}
_KIND_LIST = ", ".join(FAULT_KINDS)
_CODE_LIST = ", ".join(f"{c} ({k})" for k, c in FAULT_KINDS.items())


class FaultSpec(NamedTuple):
    """Faults of a batch. Times in s, bias in deg, effectiveness in (0, 1].

    ``dc_*`` fields have a trailing event axis of length K (the same K for the whole batch).
    Events add where windows overlap; ramps are linear, 0 means a step. ``registered`` holds the
    parameters of the other registered kinds by name (``{"gen_speed_sensor_gain": array, ...}``), or
    ``()`` when there are none (then iterating the fields as arrays, e.g. to slice one turbine out,
    works as it always did).
    """

    dc_kind: np.ndarray  # int, 0 none / 1 PW / 2 HL / 3 HAC
    dc_start_s: np.ndarray
    dc_end_s: np.ndarray
    dc_ramp_in_s: np.ndarray
    dc_ramp_out_s: np.ndarray
    bias_deg: np.ndarray
    bias_start_s: np.ndarray
    bias_end_s: np.ndarray
    effectiveness: np.ndarray
    effectiveness_start_s: np.ndarray
    effectiveness_end_s: np.ndarray
    registered: object = ()  # dict {parameter name: array (n,)} of the kinds beyond the actuator's, or ()

    @property
    def n_events(self) -> int:
        return int(np.shape(self.dc_kind)[-1])


_ACTUATOR_FIELDS = FaultSpec._fields[:-1]


def registered_values(spec: FaultSpec) -> Dict[str, object]:
    """``spec.registered`` as a dict (``{}`` for none; an empty array, what slicing ``()`` gives,
    also counts as none)."""
    reg = spec.registered
    if isinstance(reg, Mapping):
        return dict(reg)
    if reg is None or np.size(reg) == 0:
        return {}
    raise ValueError(f"faults.registered must be a dict {{parameter name: values}} or (), got {type(reg).__name__}")


def with_registered(spec: FaultSpec, values: Mapping[str, object]) -> FaultSpec:
    """``spec`` with ``registered`` set to ``values`` (``()`` when empty)."""
    return spec._replace(registered=dict(values) if values else ())


def kind_code(kind) -> int:
    """Integer code of a dynamic-change kind given as a name or a code."""
    if isinstance(kind, str):
        code = _KIND_ALIASES.get(kind.strip().lower())
        if code is None:
            raise ValueError(f"unknown fault kind {kind!r}; allowed: {_KIND_LIST}")
        return code
    code = int(kind)
    if code not in FAULT_KIND_NAMES:
        raise ValueError(f"unknown fault kind code {kind!r}; allowed: {_CODE_LIST}")
    return code


# --------------------------------------------------------------------------------------------
# The registry
# --------------------------------------------------------------------------------------------
#: The points of application.
FAULT_POINTS = ("actuator", "pitch_command", "sensor")


class FaultParam(NamedTuple):
    """One parameter of a fault kind: its name (the study input and the ``registered`` key), default,
    allowed range ``[lo, hi]`` (``None``: unbounded or not a number), unit and, for a parameter given
    as a name, the allowed names. A default of ``None`` means "no fault" (stored as NaN)."""

    name: str
    default: object
    lo: Optional[float]
    hi: Optional[float]
    unit: str
    allowed: Optional[frozenset] = None


class ActuatorDynamics(NamedTuple):
    """The pitch actuator's coefficients at one time (eq. (5)), the value at point ``"actuator"``."""

    wn2: object  # wn**2, 1/s^2
    wnxi: object  # wn*xi, 1/s


@dataclasses.dataclass(frozen=True)
class FaultKind:
    """A registered fault kind (see ``register_fault``)."""

    name: str
    point: str
    channel: Optional[str]
    params: Tuple[FaultParam, ...]
    apply: Callable
    read: Callable  # (FaultSpec) -> dict of values, or None when the spec does not hold the kind
    from_columns: Callable  # (columns, n) -> {FaultSpec field or registered name: array}
    validate: Callable  # (FaultSpec) -> None, raising ValueError naming the field
    doc: str = ""
    builtin: bool = False  # stored in FaultSpec's own fields (the actuator kinds)


_KINDS: Dict[str, FaultKind] = {}


def _nan_default(p: FaultParam):
    return np.nan if p.default is None else p.default


def _read_registered(params):
    def read(spec):
        reg = registered_values(spec)
        if not any(p.name in reg for p in params):
            return None
        return {p.name: reg.get(p.name, _nan_default(p)) for p in params}

    return read


def _columns_registered(params):
    """A column per parameter (a missing one takes its default); nothing when every turbine has the
    first parameter (the magnitude) at its default, so that an unused kind stays off."""

    def from_columns(columns, n):
        vals = {p.name: np.broadcast_to(np.asarray(columns[p.name] if p.name in columns else _nan_default(p),
                                                   dtype=float), (n,)).copy() for p in params}
        mag, d = vals[params[0].name], _nan_default(params[0])
        off = np.all(np.isnan(mag)) if isinstance(d, float) and math.isnan(d) else np.all(mag == d)
        return {} if off else vals

    return from_columns


def _check_param(p: FaultParam, value) -> None:
    v = np.asarray(value, dtype=float)
    nan_ok = p.default is None
    bad = ~np.isfinite(v) & ~(nan_ok & np.isnan(v))
    if p.lo is not None:
        bad |= v < p.lo
    if p.hi is not None:
        bad |= v > p.hi
    if np.any(bad):
        lo = "-inf" if p.lo is None else f"{p.lo:g}"
        hi = "inf" if p.hi is None else f"{p.hi:g}"
        none = " (NaN: no fault)" if nan_ok else ""
        raise ValueError(f"faults.{p.name} must be finite and in [{lo}, {hi}] {p.unit}{none}, got {v}")


def _validate_registered(params):
    def validate(spec):
        reg = registered_values(spec)
        for p in params:
            if p.name in reg:
                _check_param(p, reg[p.name])

    return validate


def register_fault(name: str, *, point: str, params: Sequence, apply: Callable, channel: Optional[str] = None,
                   doc: str = "", replace: bool = False, read: Optional[Callable] = None,
                   from_columns: Optional[Callable] = None, validate: Optional[Callable] = None) -> FaultKind:
    """Register a fault kind; the engine then applies it wherever a run's ``FaultSpec`` holds it.

    ``point``: one of ``FAULT_POINTS``; ``channel``: the ``plant.Measurements`` field for ``"sensor"``.
    ``params``: ``FaultParam``s (or ``(name, default, lo, hi, unit)`` tuples), names unique among all
    kinds; the first is the magnitude, at whose default the kind does nothing (``window_params``
    gives an onset and a duration). ``apply(value, fault, t, params) -> value`` (traced, no Python
    control flow on values): ``value`` the signal at the point (``ActuatorDynamics``, the pitch
    command in deg, or the measured channel), ``fault`` a dict ``{parameter name: array (n,)}``,
    ``t`` the time (s) at the start of the control step, ``params`` the ``TurbineParams``.
    The values live in ``FaultSpec.registered`` (``make_faults(**{name: value})``,
    ``faults_from_columns``); ``read``, ``from_columns`` and ``validate`` replace that storage (the
    built-in actuator kinds use FaultSpec's own fields). Kinds apply in the order of registration.
    Returns the ``FaultKind``; ``replace=True`` re-registers a name.
    """
    if point not in FAULT_POINTS:
        raise ValueError(f"fault kind {name!r}: point must be one of {FAULT_POINTS}, got {point!r}")
    if point == "sensor":
        if channel not in Measurements._fields:
            raise ValueError(f"fault kind {name!r}: a sensor fault needs channel, one of {Measurements._fields}, "
                             f"got {channel!r}")
    elif channel is not None:
        raise ValueError(f"fault kind {name!r}: channel is for point 'sensor' only, got {channel!r}")
    if not callable(apply):
        raise TypeError(f"fault kind {name!r}: apply must be a function (value, fault, t, params) -> value")
    ps = tuple(p if isinstance(p, FaultParam) else FaultParam(*p) for p in params)
    if not ps:
        raise ValueError(f"fault kind {name!r} needs at least one parameter (its magnitude)")
    for p in ps:
        why = default_problem(p.default, p.lo, p.hi, p.allowed)
        if why:
            unit = f" {p.unit}" if p.unit and p.unit != "-" else ""
            raise ValueError(f"fault kind {name!r} ({registered_by()}): parameter {p.name!r} default {p.default!r}"
                             f"{unit} {why}; give a default inside it (a run at the default is the no-fault run)")
    if name in _KINDS and not replace:
        raise ValueError(f"fault kind {name!r} is already registered (replace=True to redefine it)")
    taken = {p.name: k.name for k in _KINDS.values() if k.name != name for p in k.params}
    builtin = read is not None
    names = [p.name for p in ps]
    for n_ in names:
        if n_ in taken or names.count(n_) > 1 or (not builtin and n_ in _ACTUATOR_FIELDS):
            raise ValueError(f"fault kind {name!r}: parameter name {n_!r} is already used"
                             + (f" by {taken[n_]!r}" if n_ in taken else ""))
    kind = FaultKind(name, point, channel, ps, apply, read or _read_registered(ps),
                     from_columns or _columns_registered(ps), validate or _validate_registered(ps), doc, builtin)
    _KINDS[name] = kind
    return kind


def unregister_fault(name: str) -> None:
    """Remove a kind registered with ``register_fault`` (not a built-in one)."""
    if name not in _KINDS or _KINDS[name].builtin:
        raise ValueError(f"{name!r} is not a registered fault kind that can be removed")
    del _KINDS[name]


def fault_kinds() -> Tuple[FaultKind, ...]:
    """The registered kinds, in their order of application."""
    return tuple(_KINDS.values())


def window_params(prefix: str, onset_s: float = 400.0, duration_s: float = 200.0):
    """The ``<prefix>_onset_s`` and ``<prefix>_duration_s`` parameters of a fault window (s)."""
    return (FaultParam(f"{prefix}_onset_s", onset_s, 0.0, 1e7, "s"),
            FaultParam(f"{prefix}_duration_s", duration_s, 0.0, 1e7, "s"))


def in_window(t, onset_s, duration_s):
    """True inside ``[onset_s, onset_s + duration_s]`` (bool, per turbine)."""
    return (t >= onset_s) & (t <= onset_s + duration_s)


def _param_index() -> Dict[str, Tuple[FaultKind, FaultParam]]:
    return {p.name: (k, p) for k in _KINDS.values() for p in k.params}


# --------------------------------------------------------------------------------------------
# Building specs
# --------------------------------------------------------------------------------------------
def make_faults(events: Sequence[dict] = (), bias_deg=0.0, bias_window=(0.0, 0.0),
                effectiveness=1.0, effectiveness_window=(0.0, 0.0), **registered) -> FaultSpec:
    """Faults of one turbine.

    ``events`` is a list of dicts ``{"kind": "PW", "start_s": 400, "end_s": 600,
    "ramp_in_s": 0, "ramp_out_s": 0}``. The bias and effectiveness act inside their windows.
    ``registered``: parameters of the other kinds by name, e.g. ``gen_speed_sensor_gain=0.9,
    gen_speed_sensor_gain_onset_s=20, gen_speed_sensor_gain_duration_s=10`` (a kind's parameters not
    given take their defaults).
    """
    events = list(events) or [{"kind": "none", "start_s": 0.0, "end_s": 0.0}]
    allowed = {"kind", "start_s", "end_s", "ramp_in_s", "ramp_out_s"}
    for ev in events:
        unknown = set(ev) - allowed
        if unknown:
            raise ValueError(f"unknown fault event field(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    index = _param_index()
    extra = sorted(n for n, (k, _) in index.items() if not k.builtin)
    values = {}
    for name, v in registered.items():
        if name not in extra:
            raise ValueError(f"unknown fault parameter {name!r}; allowed: {extra}")
        p = index[name][1]
        values[name] = np.array(_nan_default(p) if v is None else float(v))
    spec = FaultSpec(
        dc_kind=np.array([kind_code(e.get("kind", "none")) for e in events], dtype=np.int32),
        dc_start_s=np.array([float(e.get("start_s", 0.0)) for e in events]),
        dc_end_s=np.array([float(e.get("end_s", 0.0)) for e in events]),
        dc_ramp_in_s=np.array([float(e.get("ramp_in_s", 0.0)) for e in events]),
        dc_ramp_out_s=np.array([float(e.get("ramp_out_s", 0.0)) for e in events]),
        bias_deg=np.array(float(bias_deg)),
        bias_start_s=np.array(float(bias_window[0])),
        bias_end_s=np.array(float(bias_window[1])),
        effectiveness=np.array(float(effectiveness)),
        effectiveness_start_s=np.array(float(effectiveness_window[0])),
        effectiveness_end_s=np.array(float(effectiveness_window[1])),
    )
    spec = with_registered(spec, _complete(values))
    validate_faults(spec)
    return spec


def _complete(values: Mapping[str, object]) -> Dict[str, object]:
    """``values`` with every parameter of each kind it touches (defaults for those not given)."""
    out = dict(values)
    for kind in _KINDS.values():
        if not kind.builtin and any(p.name in values for p in kind.params):
            for p in kind.params:
                out.setdefault(p.name, np.array(_nan_default(p), dtype=float))
    return out


def no_faults() -> FaultSpec:
    return make_faults()


#: The paper's scenarios (docs/MODEL.md section 2): bias 3 deg and effectiveness 0.6 are [choice].
PAPER_SCENARIOS = ("none", "dynamic-change", "bias-pw", "effectiveness-hl")


def paper_faults(scenario: str, bias_deg: float = 3.0, effectiveness: float = 0.6) -> FaultSpec:
    """Faults of a paper scenario: ``none``, ``dynamic-change`` (PW 400-600 s, HL 700-900 s,
    HAC 1000-1200 s, eq. (40)), ``bias-pw`` (bias with PW) or ``effectiveness-hl``."""
    if scenario in ("none", "normal"):
        return no_faults()
    if scenario == "dynamic-change":
        return make_faults([
            {"kind": "PW", "start_s": 400.0, "end_s": 600.0},
            {"kind": "HL", "start_s": 700.0, "end_s": 900.0},
            {"kind": "HAC", "start_s": 1000.0, "end_s": 1200.0},
        ])
    if scenario == "bias-pw":
        return make_faults([{"kind": "PW", "start_s": 400.0, "end_s": 600.0}],
                           bias_deg=bias_deg, bias_window=(400.0, 600.0))
    if scenario == "effectiveness-hl":
        return make_faults([{"kind": "HL", "start_s": 700.0, "end_s": 900.0}],
                           effectiveness=effectiveness, effectiveness_window=(700.0, 900.0))
    raise ValueError(f"unknown fault scenario {scenario!r}; allowed: {', '.join(PAPER_SCENARIOS)}")


def stack_faults(specs: Sequence[FaultSpec]) -> FaultSpec:
    """Stack single-turbine specs into a batch, padding event lists with 'none' events and the
    registered kinds a spec does not hold with their defaults (no fault)."""
    if not specs:
        raise ValueError("stack_faults needs at least one FaultSpec")
    k = max(s.n_events for s in specs)

    def pad(s):
        extra = k - s.n_events
        if extra == 0:
            return s
        z = np.zeros(extra)
        return s._replace(
            dc_kind=np.concatenate([s.dc_kind, np.zeros(extra, np.int32)]),
            dc_start_s=np.concatenate([s.dc_start_s, z]),
            dc_end_s=np.concatenate([s.dc_end_s, z]),
            dc_ramp_in_s=np.concatenate([s.dc_ramp_in_s, z]),
            dc_ramp_out_s=np.concatenate([s.dc_ramp_out_s, z]),
        )

    padded = [pad(s) for s in specs]
    regs = [_complete(registered_values(s)) for s in padded]
    names = [n for n, (kind, _) in _param_index().items() if any(n in r for r in regs)]
    index = _param_index()
    registered = {n: np.stack([np.asarray(r.get(n, _nan_default(index[n][1])), float) for r in regs])
                  for n in names}
    out = FaultSpec(*[np.stack([np.asarray(getattr(s, f)) for s in padded]) for f in _ACTUATOR_FIELDS])
    return with_registered(out, registered)


def broadcast_faults(spec: FaultSpec, n: int) -> FaultSpec:
    """``spec`` with every leaf broadcast to the batch: ``(n, K)`` events, ``(n,)`` for the rest,
    every parameter of a registered kind it holds present."""
    k = spec.n_events
    out = {}
    for name in _ACTUATOR_FIELDS:
        v = np.asarray(getattr(spec, name))
        shape = (n, k) if name.startswith("dc_") else (n,)
        try:
            out[name] = np.broadcast_to(v, shape)
        except ValueError:
            raise ValueError(f"faults.{name} has shape {v.shape}, expected {shape} or broadcastable") from None
    reg = {}
    for name, v in _complete(registered_values(spec)).items():
        v = np.asarray(v, dtype=float)
        try:
            reg[name] = np.broadcast_to(v, (n,))
        except ValueError:
            raise ValueError(f"faults.registered[{name!r}] has shape {v.shape}, expected ({n},) or broadcastable") \
                from None
    return with_registered(FaultSpec(**out), reg)


def validate_faults(spec: FaultSpec) -> None:
    """Raise ``ValueError`` naming the field if a fault value is out of its range."""
    reg = registered_values(spec)
    index = _param_index()
    unknown = sorted(n for n in reg if n not in index or index[n][0].builtin)
    if unknown:
        raise ValueError(f"faults.registered: unknown fault parameter(s) {unknown}; allowed: "
                         f"{sorted(n for n, (k, _) in index.items() if not k.builtin)}")
    for kind in _KINDS.values():
        kind.validate(spec)


# --------------------------------------------------------------------------------------------
# The study layer: every parameter a study may set, and a batch's faults from its sample table
# --------------------------------------------------------------------------------------------
def study_inputs() -> Dict[str, tuple]:
    """``{name: (default, lo, hi, allowed strings or None)}`` of every fault parameter a study may set,
    in the order of the kinds (``None`` default: no fault; ``lo``/``hi`` ``None`` for a name)."""
    return {p.name: (p.default, p.lo, p.hi, None if p.allowed is None else set(p.allowed))
            for k in _KINDS.values() for p in k.params}


def faults_from_columns(columns: Mapping[str, np.ndarray], n: int) -> FaultSpec:
    """The faults of a batch of ``n`` turbines from the columns of a sample table (a mapping or a
    DataFrame; each column ``(n,)``, named as in ``study_inputs``; a missing column takes its
    default). One dynamic-change event per turbine, ``[onset, onset + duration]``, no ramps; the
    bias and effectiveness over ``[onset, onset + duration]``; a registered kind joins the spec only
    where some turbine has a magnitude other than its default."""
    fields, registered = {}, {}
    for kind in _KINDS.values():
        for name, v in kind.from_columns(columns, n).items():
            (fields if name in _ACTUATOR_FIELDS else registered)[name] = v
    spec = with_registered(FaultSpec(**fields), registered)
    validate_faults(spec)
    return spec


def _column(columns, name, default, n, dtype=float):
    if name in columns:
        return np.asarray(columns[name], dtype=dtype)
    return np.full(n, default, dtype=dtype)


# --------------------------------------------------------------------------------------------
# Inside the scan: the points of application
# --------------------------------------------------------------------------------------------
class ActuatorCoefficients(NamedTuple):
    """Coefficients of the pitch actuator at one time (eqs. (5)-(7)): the built-in actuator kinds."""

    wn2: object  # wn**2, 1/s^2
    wnxi: object  # wn*xi, 1/s
    effectiveness: object  # rho_eff, -
    bias_deg: object  # deg


def fault_indices(pitch, kind):
    """af1, af2 of dynamic-change ``kind`` (docs/MODEL.md 2) [derived]; 0 for kind 0 (none).

    ``(wn_X**2 - wn_N**2)/(wn_HL**2 - wn_N**2)`` and
    ``(wn_X*xi_X - wn_N*xi_N)/(wn_HAC*xi_HAC - wn_N*xi_N)``. Per-turbine pitch parameters get a
    trailing axis so they broadcast over the event axis of ``kind``.
    """
    ex = lambda v: jnp.asarray(v)[..., None]  # noqa: E731
    wn_n, xi_n = ex(pitch.wn_nominal), ex(pitch.xi_nominal)
    d1 = ex(pitch.wn_hl) ** 2 - wn_n**2
    d2 = ex(pitch.wn_hac) * ex(pitch.xi_hac) - wn_n * xi_n

    def pick(f):
        out = 0.0
        for code, _, suffix, _ in reversed(DYNAMIC_CHANGES):
            out = jnp.where(kind == code, f(getattr(pitch, f"wn_{suffix}"), getattr(pitch, f"xi_{suffix}")), out)
        return out

    af1 = pick(lambda wn, xi: (ex(wn) ** 2 - wn_n**2) / d1)
    af2 = pick(lambda wn, xi: (ex(wn) * ex(xi) - wn_n * xi_n) / d2)
    return af1, af2


def _window(t, start, end, ramp_in, ramp_out):
    """1 inside [start, end], with linear ramps of the given lengths (0 = step)."""
    up = jnp.where(ramp_in > 0, jnp.clip((t - start) / jnp.maximum(ramp_in, 1e-12), 0.0, 1.0),
                   (t >= start).astype(t.dtype))
    down = jnp.where(ramp_out > 0, jnp.clip((end - t) / jnp.maximum(ramp_out, 1e-12), 0.0, 1.0),
                     (t <= end).astype(t.dtype))
    return jnp.minimum(up, down)


def nominal_dynamics(pitch) -> ActuatorDynamics:
    """The fault-free actuator ``(wn_N**2, wn_N*xi_N)``."""
    return ActuatorDynamics(pitch.wn_nominal**2, pitch.wn_nominal * pitch.xi_nominal)


def _dynamic_change(value: ActuatorDynamics, dc, t, pitch) -> ActuatorDynamics:
    """The convex blend of eq. (5) over the events ``dc`` (dict of the ``dc_*`` fields) at ``t``."""
    af1_k, af2_k = fault_indices(pitch, dc["dc_kind"])
    w = _window(t, dc["dc_start_s"], dc["dc_end_s"], dc["dc_ramp_in_s"], dc["dc_ramp_out_s"])
    af1 = jnp.sum(w * af1_k, axis=-1)
    af2 = jnp.sum(w * af2_k, axis=-1)
    wn_n, xi_n = pitch.wn_nominal, pitch.xi_nominal
    return ActuatorDynamics(value.wn2 + af1 * (pitch.wn_hl**2 - wn_n**2),
                            value.wnxi + af2 * (pitch.wn_hac * pitch.xi_hac - wn_n * xi_n))


def _effectiveness_now(f, t):
    inside = (t >= f["effectiveness_start_s"]) & (t <= f["effectiveness_end_s"])
    return jnp.where(inside, f["effectiveness"], 1.0)


def _bias_now(f, t):
    inside = (t >= f["bias_start_s"]) & (t <= f["bias_end_s"])
    return jnp.where(inside, f["bias_deg"], 0.0)


def actuator_coefficients(faults: FaultSpec, pitch, t) -> ActuatorCoefficients:
    """wn**2, wn*xi, effectiveness and bias of the built-in actuator kinds at time ``t`` (eq. (5)
    blend, eq. (6) terms); the engine applies all kinds through ``actuator_dynamics`` and
    ``apply_pitch_command``."""
    f = faults._asdict()
    dyn = _dynamic_change(nominal_dynamics(pitch), f, t, pitch)
    return ActuatorCoefficients(dyn.wn2, dyn.wnxi, _effectiveness_now(f, t), _bias_now(f, t))


def _active(spec: FaultSpec, point: str):
    """The kinds at ``point`` that ``spec`` holds, with their values (decided by the spec's structure,
    never by traced values)."""
    for kind in _KINDS.values():
        if kind.point == point:
            values = kind.read(spec)
            if values is not None:
                yield kind, values


def actuator_dynamics(spec: FaultSpec, t, params) -> ActuatorDynamics:
    """The actuator's ``(wn2, wnxi)`` at ``t``: the nominal ones through every ``"actuator"`` kind."""
    value = nominal_dynamics(params.pitch)
    for kind, values in _active(spec, "actuator"):
        value = kind.apply(value, values, t, params)
    return value


def apply_pitch_command(spec: FaultSpec, pitch_ref_deg, t, params):
    """The command that reaches the actuator (deg): the controller's ``pitch_ref_deg`` through every
    ``"pitch_command"`` kind (eq. (6): ``rho_eff*beta_ref + bias`` for the built-in ones)."""
    value = pitch_ref_deg
    for kind, values in _active(spec, "pitch_command"):
        value = kind.apply(value, values, t, params)
    return value


def apply_sensors(spec: FaultSpec, meas, t, params):
    """The ``Measurements`` the controllers see: each channel through its ``"sensor"`` kinds."""
    for kind, values in _active(spec, "sensor"):
        meas = meas._replace(**{kind.channel: kind.apply(getattr(meas, kind.channel), values, t, params)})
    return meas


# --------------------------------------------------------------------------------------------
# The built-in kinds
# --------------------------------------------------------------------------------------------
_DC_FIELDS = ("dc_kind", "dc_start_s", "dc_end_s", "dc_ramp_in_s", "dc_ramp_out_s")


def _fields_reader(names):
    return lambda spec: {k: getattr(spec, k) for k in names}


def _validate_dc(spec):
    kinds = np.asarray(spec.dc_kind)
    top = max(FAULT_KIND_NAMES)
    if not np.issubdtype(kinds.dtype, np.integer) or np.any((kinds < 0) | (kinds > top)):
        raise ValueError(f"faults.dc_kind must be integer codes 0..{top} ({_KIND_LIST}), got {kinds}")
    for f in _ACTUATOR_FIELDS:
        if f != "dc_kind" and not np.all(np.isfinite(np.asarray(getattr(spec, f), dtype=float))):
            raise ValueError(f"faults.{f} must be finite")
    if np.any(np.asarray(spec.dc_end_s) < np.asarray(spec.dc_start_s)):
        raise ValueError("faults.dc_end_s must be >= faults.dc_start_s")
    for f in ("dc_ramp_in_s", "dc_ramp_out_s", "dc_start_s", "bias_start_s", "effectiveness_start_s"):
        if np.any(np.asarray(getattr(spec, f)) < 0):
            raise ValueError(f"faults.{f} must be >= 0 s")
    width = np.asarray(spec.dc_end_s) - np.asarray(spec.dc_start_s)
    if np.any(np.asarray(spec.dc_ramp_in_s) + np.asarray(spec.dc_ramp_out_s) > width + 1e-9):
        raise ValueError("faults: dc_ramp_in_s + dc_ramp_out_s must not exceed the window length")


def _validate_bias(spec):
    if np.any(np.asarray(spec.bias_end_s) < np.asarray(spec.bias_start_s)):
        raise ValueError("faults.bias_end_s must be >= faults.bias_start_s")
    if np.any(np.abs(np.asarray(spec.bias_deg)) > 45):
        raise ValueError(f"faults.bias_deg must lie in [-45, 45] deg, got {spec.bias_deg}")


def _validate_effectiveness(spec):
    eff = np.asarray(spec.effectiveness)
    if np.any((eff <= 0) | (eff > 1)):
        raise ValueError(f"faults.effectiveness must lie in (0, 1], got {eff}")
    if np.any(np.asarray(spec.effectiveness_end_s) < np.asarray(spec.effectiveness_start_s)):
        raise ValueError("faults.effectiveness_end_s must be >= faults.effectiveness_start_s")


def _dc_columns(columns, n):
    kinds = np.array([kind_code(k) for k in _column(columns, "fault_kind", "none", n, object)], dtype=np.int32)
    on = _column(columns, "fault_onset_s", 400.0, n)
    return {"dc_kind": kinds[:, None], "dc_start_s": on[:, None],
            "dc_end_s": (on + _column(columns, "fault_duration_s", 200.0, n))[:, None],
            "dc_ramp_in_s": np.zeros((n, 1)), "dc_ramp_out_s": np.zeros((n, 1))}


def _window_columns(value_field, start_field, end_field, prefix, value_default, onset_default):
    def from_columns(columns, n):
        on = _column(columns, f"{prefix}_onset_s", onset_default, n)
        return {value_field: _column(columns, value_field, value_default, n), start_field: on,
                end_field: on + _column(columns, f"{prefix}_duration_s", 200.0, n)}

    return from_columns


register_fault(
    "dynamic_change", point="actuator",
    params=(FaultParam("fault_kind", "none", None, None, "", frozenset(FAULT_KINDS)),
            *window_params("fault", 400.0, 200.0)),
    apply=lambda value, f, t, params: _dynamic_change(value, f, t, params.pitch),
    read=_fields_reader(_DC_FIELDS), from_columns=_dc_columns, validate=_validate_dc,
    doc="dynamic change of the pitch actuator, PW / HL / HAC (eq. (5), docs/MODEL.md 2)")
register_fault(
    "effectiveness", point="pitch_command",
    params=(FaultParam("effectiveness", 1.0, 1e-3, 1.0, "-"), *window_params("effectiveness", 700.0, 200.0)),
    apply=lambda cmd, f, t, params: _effectiveness_now(f, t) * cmd,
    read=_fields_reader(("effectiveness", "effectiveness_start_s", "effectiveness_end_s")),
    from_columns=_window_columns("effectiveness", "effectiveness_start_s", "effectiveness_end_s",
                                 "effectiveness", 1.0, 700.0),
    validate=_validate_effectiveness, doc="loss of actuator effectiveness rho_eff (eq. (6))")
register_fault(
    "bias", point="pitch_command",
    params=(FaultParam("bias_deg", 0.0, -45.0, 45.0, "deg"), *window_params("bias", 400.0, 200.0)),
    apply=lambda cmd, f, t, params: cmd + _bias_now(f, t),
    read=_fields_reader(("bias_deg", "bias_start_s", "bias_end_s")),
    from_columns=_window_columns("bias_deg", "bias_start_s", "bias_end_s", "bias", 0.0, 400.0),
    validate=_validate_bias, doc="bias of the pitch command, deg (eq. (6))")

register_fault(
    "pitch_sensor_stuck", point="sensor", channel="pitch_deg",
    params=(FaultParam("pitch_sensor_stuck_deg", None, -90.0, 90.0, "deg"), *window_params("pitch_sensor_stuck")),
    apply=lambda meas, f, t, params: jnp.where(
        in_window(t, f["pitch_sensor_stuck_onset_s"], f["pitch_sensor_stuck_duration_s"])
        & ~jnp.isnan(f["pitch_sensor_stuck_deg"]), f["pitch_sensor_stuck_deg"], meas),
    doc="the measured pitch reads a fixed value inside the window (benchmark faults 1 and 3)")


def register_sensor_gain_fault(name: str, channel: str, low: float, high: float, doc: str) -> None:
    """Register a sensor gain fault: the measured ``channel`` times the gain ``name`` (default 1, in
    [``low``, ``high``]) inside the window ``name_onset_s``, ``name_duration_s``."""
    register_fault(
        name, point="sensor", channel=channel,
        params=(FaultParam(name, 1.0, low, high, "-"), *window_params(name)),
        apply=lambda meas, f, t, params: jnp.where(
            in_window(t, f[f"{name}_onset_s"], f[f"{name}_duration_s"]), meas * f[name], meas),
        doc=doc)


register_sensor_gain_fault("pitch_sensor_gain", "pitch_deg", 0.0, 5.0,
                           "the measured pitch times a gain inside the window (benchmark fault 2)")
register_sensor_gain_fault("gen_speed_sensor_gain", "gen_speed", 0.1, 5.0,
                           "the measured generator speed times a gain inside the window (benchmark fault 5)")


def _polarity(cmd, f, t, params):
    inside = in_window(t, f["pitch_drive_polarity_onset_s"], f["pitch_drive_polarity_duration_s"])
    pivot = f["pitch_drive_polarity_pivot_deg"]
    return jnp.where(inside, pivot + f["pitch_drive_polarity"] * (cmd - pivot), cmd)


register_fault(
    "pitch_drive_polarity", point="pitch_command",
    params=(FaultParam("pitch_drive_polarity", 1.0, -1.0, 1.0, "-"),
            FaultParam("pitch_drive_polarity_pivot_deg", 0.0, -90.0, 90.0, "deg"),
            *window_params("pitch_drive_polarity")),
    apply=_polarity,
    doc="the pitch drive's polarity inside the window: the command reaches the actuator as "
        "pivot + polarity*(command - pivot); -1 moves the blade the other way about the pivot, so that the "
        "control direction reverses mid-run (a miswired or misconfigured drive: the realistic form of an unknown "
        "direction in this plant, whose actuator is the benchmark's transfer function from command to pitch with "
        "no position loop on the pitch sensor, so that a sensor polarity fault cannot reverse the loop)")
