"""The study file: every table parsed and validated in one place, before anything runs.

A study (TOML) names the controllers under test, the horizon and evaluation window, a distribution
for every randomised input, and optionally the turbine (``[turbine]``: a registered name or a file,
with any parameter fixed or randomised), the torque controller (``[torque]``), loads, thresholds,
user code (``plugins``) and the tables of the other commands: ``[sweep]``, ``[sobol]``, ``[tune]``.
``load_study`` raises a ``ValueError`` that names the key and its allowed range for anything
wrong, so that a typo never costs a run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np

from .. import _io, registry
from ..faults import study_inputs as fault_inputs
from ..parameters import PARAM_UNITS
from ..wind import TI_MAX, check_ti
from .distributions import Distribution, parse_distribution

TURBULENCE_VALUES = {"off", "A", "B", "C"}

#: The wind's randomised inputs: name -> (default, lower bound, upper bound, allowed strings).
WIND_INPUTS = {
    "wind_speed": (18.0, 3.0, 40.0, None),  # mean wind, m/s
    "turbulence": ("B", None, None, TURBULENCE_VALUES),  # IEC class, or "off"
    "ti": (None, 0.0, TI_MAX, None),  # explicit turbulence intensity; overrides the class (wind.check_ti: > 0)
    "wind_seed": (None, 0, 2**31 - 1, None),  # seed of the turbine's wind and noise (default: sample)
}


class _Inputs(Mapping):
    """Randomised inputs of the wind and the faults, name -> (default, lower bound, upper bound,
    allowed strings): ``WIND_INPUTS`` and the parameters of every fault kind registered *now*
    (``faults.study_inputs``), so that a kind a study's plugin registers is an input of that study,
    a column of its sample table and of its results, like a built-in one."""

    def _table(self) -> dict:
        return {**WIND_INPUTS, **fault_inputs()}

    def __getitem__(self, key):
        return self._table()[key]

    def __iter__(self):
        return iter(self._table())

    def __len__(self):
        return len(self._table())

    def __repr__(self):
        return f"INPUTS({self._table()!r})"


INPUTS = _Inputs()
#: Inputs that are integers: a continuous distribution would round samples onto shared values.
INTEGER_INPUTS = ("wind_seed",)
#: The prefix of a randomised turbine parameter's column in the sample table.
TURBINE_PREFIX = "turbine."

_STUDY_KEYS = {"name", "samples", "chunk_size", "seed", "duration_s", "eval_start_s", "dtype",
               "sampling", "noise", "wind_model", "rotor_average", "plugins", "wind_folder"}
_LOADS_KEYS = {"enabled", "sample_s", "woehler_shaft", "woehler_tower"}
_TOP_KEYS = {"study", "controllers", "inputs", "design", "thresholds", "loads", "sweep", "sobol", "tune", "torque",
             "turbine", "plugins", "dlc"}


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """One ``[[controllers]]`` entry: its label, its kind (registered name or ``"module:Class"``)
    and its design values and options."""

    label: str
    kind: str
    values: Dict[str, Any]  # design values (numbers) and options (true/false, names; None for "none")

    @property
    def cls(self):
        return registry.controller_entry(self.kind).cls

    def build(self, **per_turbine):
        """The controller, with ``per_turbine`` values (arrays) over the spec's."""
        return registry.controller_entry(self.kind).build({**self.values, **per_turbine})


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """``[sweep]``: one or two design values of one controller on a grid (every grid point runs the
    study's samples)."""

    controller: str
    axes: Tuple[Tuple[str, Tuple[float, ...]], ...]

    @property
    def names(self):
        return [n for n, _ in self.axes]

    def axis_values(self) -> Dict[str, np.ndarray]:
        return {n: np.array(v, float) for n, v in self.axes}


SOBOL_OUTPUTS = ("C1", "C2", "C3", "max_overspeed", "min_speed_ratio", "del_shaft_torque", "del_tower_base_moment",
                 "gen_speed_rms_error", "pitch_travel_deg", "mean_power")


@dataclasses.dataclass(frozen=True)
class SobolSpec:
    """``[sobol]``: Sobol indices of ``figures`` for one controller over the randomised inputs."""

    controller: Optional[str] = None
    base_samples: int = 256
    figures: Tuple[str, ...] = ("C1", "C2", "C3")
    second_order: bool = False
    max_half_width: float = 0.05  # a wider bootstrap half-width is warned about
    bootstrap: int = 500


@dataclasses.dataclass(frozen=True)
class DLCSpec:
    """``[dlc]``: an IEC 61400-1 power-production load case on the normal turbulence model: every
    wind-speed bin from cut-in to cut-out with ``seeds`` turbulent seeds each (DLC 1.2, fatigue: per-bin
    DELs aggregated over the lifetime by the hub-height wind distribution; "1.1" reports the per-bin
    extremes instead). The wind distribution is the Rayleigh of the IEC class's ``Vave = 0.2 Vref``,
    or a Weibull of ``weibull_shape`` and ``weibull_scale`` (m/s) or of ``mean_wind_speed`` (m/s)."""

    kind: str = "1.2"
    wind_speeds: Tuple[float, ...] = tuple(float(v) for v in range(4, 25, 2))  # bin centres, m/s
    seeds: int = 6
    turbulence: str = "B"  # IEC turbulence category of the NTM [choice]
    turbine_class: Optional[str] = "I"  # IEC class of the Rayleigh wind distribution [choice]
    weibull_shape: float = 2.0
    weibull_scale: Optional[float] = None  # m/s
    mean_wind_speed: Optional[float] = None  # m/s
    lifetime_years: float = 20.0
    availability: float = 1.0
    #: seeds of each bin where they differ from ``seeds`` (empty: ``seeds`` everywhere); from
    #: ``seeds = [n_1, ..., n_k]`` (one per bin) or ``bin_seeds = {"12" = 12, ...}`` (bin centre, m/s)
    seeds_per_bin: Tuple[int, ...] = ()
    bootstrap: int = 2000  # bootstrap replicates of the intervals over seeds (not part of the rows)

    def seed_counts(self) -> Tuple[int, ...]:
        """The number of turbulent seeds of each bin."""
        return tuple(self.seeds_per_bin) if self.seeds_per_bin else (self.seeds,) * len(self.wind_speeds)


#: The failure endpoint's over-speed where a study sets no ``thresholds.max_overspeed``.
DEFAULT_ENDPOINT_OVERSPEED = 0.10


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    samples: int
    controllers: Tuple[ControllerSpec, ...]
    inputs: Dict[str, Distribution]
    design: Dict[str, Distribution]
    thresholds: Dict[str, float]
    chunk_size: int = 256
    seed: int = 0
    duration_s: float = 1400.0
    eval_start_s: float = 0.0
    dtype: str = "float32"
    sampling: str = "random"
    noise: bool = True
    wind_model: str = "spectral"
    rotor_average: bool = True  # the rotor-effective wind (disk coherence) that a pitch controller sees
    wind_folder: Optional[str] = None  # wind_model = "files": the folder of wind files (absolute)
    wind_folder_digest: Optional[str] = None  # sha256 of its files (part of the fingerprint)
    loads: bool = True
    loads_sample_s: float = 0.05
    woehler_shaft: float = 4.0
    woehler_tower: float = 4.0
    torque: Tuple[Tuple[str, Any], ...] = ()  # [torque]: fields of the TorqueController (default: the baseline)
    plugins: Tuple[str, ...] = ()  # user modules (names or absolute .py paths), imported before building
    plugin_dir: Optional[str] = None  # the study file's folder: where plugin modules are also looked up
    turbine_base: Optional[str] = None  # [turbine] base: a registered name or an absolute file path
    turbine_digest: Optional[str] = None  # sha256 of the turbine file (part of the fingerprint)
    turbine_fixed: Tuple[Tuple[str, float], ...] = ()  # [turbine] parameters set to one value
    turbine_inputs: Dict[str, Distribution] = dataclasses.field(default_factory=dict)  # randomised ones
    sweep: Optional[SweepSpec] = None
    sobol: Optional[SobolSpec] = None
    tune: Any = None  # tuning.TuneSpec
    dlc: Optional[DLCSpec] = None

    #: fields that do not change a row: left out of the fingerprint
    _NOT_ROWS = ("chunk_size", "thresholds", "sweep", "sobol", "tune", "dlc", "plugins", "plugin_dir")

    @property
    def endpoint_overspeed(self) -> float:
        """The over-speed of the failure endpoint (``metrics.FailureEndpoint``): ``thresholds.max_overspeed``,
        else the default 0.10."""
        return float(self.thresholds.get("max_overspeed", DEFAULT_ENDPOINT_OVERSPEED))

    def torque_controller(self):
        """The generator torque controller of the study (``[torque]`` over the defaults)."""
        from ..torque import TorqueController

        return TorqueController(**dict(self.torque))

    def turbine_params(self):
        """The study's turbine before randomisation, or ``None`` for the default benchmark turbine."""
        if self.turbine_base is None and not self.turbine_fixed:
            return None
        from ..parameters import replace_params

        base = registry.turbine(self.turbine_base or "benchmark")
        return replace_params(base, dict(self.turbine_fixed)) if self.turbine_fixed else base

    @property
    def randomised(self) -> list:
        """The names (sample-table columns) of the randomised inputs, in sampling order."""
        return ([k for k, d in self.inputs.items() if d.is_random] + [k for k, d in self.design.items() if d.is_random]
                + [TURBINE_PREFIX + k for k, d in self.turbine_inputs.items() if d.is_random])

    def fingerprint(self) -> str:
        """A digest of everything that determines the rows (not the chunk size, thresholds or the
        other commands' tables)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in self._NOT_ROWS}
        over = self.endpoint_overspeed
        if over != DEFAULT_ENDPOINT_OVERSPEED:  # it sets the rows' overspeed_time_s (the default keeps old digests)
            d["endpoint_overspeed"] = over
        d = json.loads(json.dumps(d, default=_plain))
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _plain(obj):
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    return str(obj)


def _expect(table, key, types, where):
    v = table[key]
    if isinstance(v, bool) and bool not in types or not isinstance(v, types):
        names = "/".join(t.__name__ for t in types)
        raise ValueError(f"{where}.{key} must be of type {names}, got {v!r}")
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"{where}.{key} must be a finite number, got {v!r}")
    return v


def _section(doc, name, source):
    sec = doc.get(name, {})
    if not isinstance(sec, dict):
        raise ValueError(f"{source}: [{name}] must be a table")
    return sec


def _parse_header(doc: dict, source: str) -> Dict[str, Any]:
    st = _section(doc, "study", source)
    bad = set(st) - _STUDY_KEYS
    if bad:
        raise ValueError(f"{source}: unknown key(s) study.{sorted(bad)}; allowed: {sorted(_STUDY_KEYS)}")
    kw: Dict[str, Any] = {}
    if "samples" not in st:
        raise ValueError(f"{source}: study.samples (number of sampled turbines) is required")
    kw["samples"] = _expect(st, "samples", (int,), "study")
    if not 1 <= kw["samples"] <= 10**8:
        raise ValueError(f"{source}: study.samples must lie in [1, 1e8], got {kw['samples']}")
    for k, t in (("chunk_size", (int,)), ("seed", (int,)), ("duration_s", (int, float)),
                 ("eval_start_s", (int, float)), ("dtype", (str,)), ("sampling", (str,)),
                 ("noise", (bool,)), ("wind_model", (str,)), ("rotor_average", (bool,)), ("name", (str,))):
        if k in st:
            kw[k] = _expect(st, k, t, "study")
    if not 1 <= kw.get("chunk_size", 256) <= 65536:
        raise ValueError(f"{source}: study.chunk_size must lie in [1, 65536], got {kw['chunk_size']}")
    if not 0 <= kw.get("seed", 0) < 2**63:
        raise ValueError(f"{source}: study.seed must lie in [0, 2^63), got {kw['seed']}")
    if kw.get("duration_s", 1400.0) <= 0:
        raise ValueError(f"{source}: study.duration_s must be > 0 s")
    if not 0 <= kw.get("eval_start_s", 0.0) < kw.get("duration_s", 1400.0):
        raise ValueError(f"{source}: study.eval_start_s must lie in [0, duration_s)")
    if kw.get("dtype", "float32") not in ("float32", "float64"):
        raise ValueError(f"{source}: study.dtype must be 'float32' or 'float64'")
    if kw.get("sampling", "random") not in ("random", "lhs", "sobol"):
        raise ValueError(f"{source}: study.sampling must be 'random', 'lhs' or 'sobol', got {kw['sampling']!r}")
    if "name" in kw and not _plain_name(kw["name"]):
        raise ValueError(f"{source}: study.name must be a plain name (letters, digits, '-', '_', '.'), got {kw['name']!r}")
    kw.setdefault("name", _safe_name(Path(source).stem))
    return kw


def _plain_name(s: str) -> bool:
    """A label or name that is safe as a file name: no path separators, no '..', not empty."""
    return (isinstance(s, str) and 0 < len(s) <= 100 and s not in (".", "..") and not s.startswith(".")
            and all(c.isalnum() or c in "-_.+" for c in s))


def _safe_name(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in s).lstrip(".") or "study"


def _parse_plugins(doc, st, source, base_dir):
    refs = []
    for where, value in (("plugins", doc.get("plugins")), ("study.plugins", st.get("plugins"))):
        if value is None:
            continue
        if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
            raise ValueError(f"{source}: {where} must be a list of module names or .py paths")
        refs += value
    out = []
    for ref in refs:
        if ref.endswith(".py"):
            path = Path(ref)
            path = (Path(base_dir) / path) if not path.is_absolute() and base_dir is not None else path
            out.append(str(path.resolve()))
        else:
            out.append(ref)
    try:
        registry.load_plugins(out, base_dir)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
    return tuple(out)


def _parse_wind_folder(st, source, base_dir, wind_model):
    folder = st.get("wind_folder")
    if folder is None:
        if wind_model == "files":
            raise ValueError(f"{source}: study.wind_model = \"files\" needs study.wind_folder (a folder of TurbSim "
                             ".hh/.bts or CSV wind files)")
        return {}
    if not isinstance(folder, str):
        raise ValueError(f"{source}: study.wind_folder must be a folder path, got {folder!r}")
    if wind_model != "files":
        raise ValueError(f"{source}: study.wind_folder applies to wind_model = \"files\", not {wind_model!r}")
    path = Path(folder)
    path = (Path(base_dir) / path) if not path.is_absolute() and base_dir is not None else path
    if not path.is_dir():
        raise ValueError(f"{source}: study.wind_folder {path} is not a folder")
    files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in (".hh", ".bts", ".csv"))
    if not files:
        raise ValueError(f"{source}: study.wind_folder {path} holds no .hh, .bts or .csv file")
    h = hashlib.sha256()
    for p in files:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return {"wind_folder": str(path.resolve()), "wind_folder_digest": h.hexdigest()[:16]}


def _is_file_key(key: str) -> bool:
    """A controller table's key that names a file (found relative to the study file)."""
    return key in ("discon",) or key.endswith("_file")


def _parse_controllers(doc, source, base_dir=None):
    ctrls = doc.get("controllers")
    if not isinstance(ctrls, list) or not ctrls:
        raise ValueError(f"{source}: at least one [[controllers]] entry is required")
    specs = []
    for i, c in enumerate(ctrls):
        where = f"controllers[{i}]"
        if not isinstance(c, dict) or "kind" not in c:
            raise ValueError(f"{source}: {where}.kind is required (one of {registry.controller_kinds()})")
        kind = c["kind"]
        try:
            entry = registry.controller_entry(kind)
        except ValueError as exc:
            raise ValueError(f"{source}: {where}.kind: {exc}") from None
        c = {k: (str((Path(base_dir) / v).resolve()) if _is_file_key(k) and isinstance(v, str) and base_dir is not None
                 and not Path(v).is_absolute() else v) for k, v in c.items()}
        values = entry.values(c, f"{source}: {where} ({kind})")
        label = c.get("label", kind.rpartition(":")[2] if ":" in kind else kind)
        if not _plain_name(label):
            raise ValueError(f"{source}: {where}.label must be a plain name (letters, digits, '-', '_', '.', '+'; "
                             f"no '/' or '..'), got {label!r}")
        specs.append(ControllerSpec(label, kind, values))
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"{source}: controller labels must be unique, got {labels} (set 'label')")
    return tuple(specs)


def _support(d: Distribution) -> list:
    """The values a numeric distribution can take at its ends (a normal's: mean -/+ 6 std)."""
    if d.kind in ("fixed", "uniform", "loguniform", "randint"):
        return list(d.args)
    if d.kind == "weibull":
        return list(d.args[2:])
    if d.kind == "normal":
        return [d.args[0] - 6 * d.args[1], d.args[0] + 6 * d.args[1]]
    return list(d.args[0])  # choice


def _parse_inputs(doc, source):
    inputs = {}
    for k, spec in _section(doc, "inputs", source).items():
        if k not in INPUTS:
            raise ValueError(f"{source}: unknown input 'inputs.{k}'; allowed: {sorted(INPUTS)}")
        _, lo, hi, allowed = INPUTS[k]
        if k == "ti":  # the one rule of --ti and turbulent_wind (0 excluded), on the ends of the support
            d = parse_distribution(f"inputs.{k}", spec)
            try:
                for v in _support(d):
                    check_ti(v, f"inputs.{k}")
            except ValueError as exc:
                raise ValueError(f"{source}: {exc}") from None
        else:
            d = parse_distribution(f"inputs.{k}", spec, lo, hi, allowed)
        if k in INTEGER_INPUTS:
            if d.kind not in ("fixed", "choice", "randint"):
                raise ValueError(f"{source}: inputs.{k} is an integer: use a fixed value, dist = \"choice\" or "
                                 f"dist = \"randint\" (low, high included), not {d.kind!r}")
            vals = d.args[0] if d.kind == "choice" else d.args
            if any(float(v) != int(v) for v in vals):
                raise ValueError(f"{source}: inputs.{k} must be integers, got {list(vals)}")
        inputs[k] = d
    return inputs


def _parse_design(doc, source, specs):
    design = {}
    for k, spec in _section(doc, "design", source).items():
        ranges = [registry.design_ranges(s.cls).get(k) for s in specs]
        ranges = [r for r in ranges if r is not None]
        if not ranges:
            allowed = sorted(set().union(*[registry.design_ranges(s.cls) for s in specs]))
            raise ValueError(f"{source}: design.{k} is a design value of none of the controllers "
                             f"{[s.label for s in specs]}; allowed: {allowed}")
        lo = max((r[0] for r in ranges if r[0] is not None), default=None)
        hi = min((r[1] for r in ranges if r[1] is not None), default=None)
        design[k] = parse_distribution(f"design.{k}", spec, lo, hi)
    return design


def _parse_turbine(doc, source, base_dir):
    """``[turbine]``: ``base`` (a registered name or a TOML/JSON file) and parameters by dotted name
    (``drivetrain.shaft_damping = 1000`` or ``= {dist = ...}``), in the units of ``PARAM_UNITS``."""
    sec = _section(doc, "turbine", source)
    out: Dict[str, Any] = {"turbine_base": None, "turbine_digest": None, "turbine_fixed": (), "turbine_inputs": {}}
    if not sec:
        return out
    sec = dict(sec)
    base = sec.pop("base", None)
    if base is not None:
        if not isinstance(base, str):
            raise ValueError(f"{source}: turbine.base must be a registered turbine {registry.turbine_names()} "
                             "or a .toml/.json file")
        if base not in registry.turbine_names():
            path = Path(base)
            path = Path(base_dir) / path if not path.is_absolute() and base_dir is not None else path
            base = str(path.resolve())
            try:
                out["turbine_digest"] = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
            except OSError as exc:
                raise ValueError(f"{source}: turbine.base {path}: cannot be read ({exc})") from None
        try:
            registry.turbine(base)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{source}: turbine.base: {exc}") from None
        out["turbine_base"] = base

    def flat(table, prefix=""):
        for k, v in table.items():
            # a {value, unit} table (as in a turbine file) or a distribution is one parameter's value
            if isinstance(v, dict) and "dist" not in v and not ("value" in v and set(v) <= {"value", "unit"}):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    fixed, random = {}, {}
    for name, spec in flat(sec):
        if name not in PARAM_UNITS:
            raise ValueError(f"{source}: unknown turbine parameter turbine.{name}; allowed: base and "
                             f"{sorted(PARAM_UNITS)}")
        unit = PARAM_UNITS[name]
        if isinstance(spec, dict) and "unit" in spec:  # {value, unit} or a distribution with its unit
            if spec["unit"] != unit:
                raise ValueError(f"{source}: turbine.{name} is read in {unit!r}, got unit {spec['unit']!r}")
            spec = {k: v for k, v in spec.items() if k != "unit"}
        if isinstance(spec, dict) and set(spec) == {"value"}:
            spec = spec["value"]
        d = parse_distribution(f"turbine.{name} ({unit})", spec)
        (random if d.is_random else fixed)[name] = d if d.is_random else float(d.args[0])
    _check_turbine_values(out["turbine_base"], fixed, random, source)
    out["turbine_fixed"] = tuple(sorted(fixed.items()))
    out["turbine_inputs"] = random
    return out


def _check_turbine_values(base, fixed: dict, random: dict, source: str) -> None:
    """The ``[turbine]`` values checked as turbine parameters (``validate_params``), each one by its
    own name: a fixed value as given, a randomised one at the ends of its range where it has ends."""
    from ..parameters import replace_params, validate_params

    params = registry.turbine(base or "benchmark")
    try:  # together first: a pair such as cut-in and cut-out may be valid only together
        validate_params(replace_params(params, fixed))
    except (TypeError, ValueError) as together:
        for name, value in sorted(fixed.items()):
            try:
                validate_params(replace_params(params, {name: value}))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{source}: turbine.{name} = {value:g}: {exc}") from None
        raise ValueError(f"{source}: [turbine]: {together}") from None
    params = replace_params(params, fixed)
    for name, d in sorted(random.items()):
        ends = d.args[-2:] if d.kind in ("uniform", "loguniform", "randint", "weibull") else ()
        for value in ends:
            try:
                validate_params(replace_params(params, {name: float(value)}))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{source}: turbine.{name}: the range reaches {float(value):g}: {exc}") from None


def _parse_loads(doc, source, kw):
    lds = _section(doc, "loads", source)
    bad = set(lds) - _LOADS_KEYS
    if bad:
        raise ValueError(f"{source}: unknown key(s) loads.{sorted(bad)}; allowed: {sorted(_LOADS_KEYS)}")
    if "enabled" in lds:
        kw["loads"] = _expect(lds, "enabled", (bool,), "loads")
    for k, name in (("sample_s", "loads_sample_s"), ("woehler_shaft", "woehler_shaft"), ("woehler_tower", "woehler_tower")):
        if k in lds:
            v = _expect(lds, k, (int, float), "loads")
            if v <= 0:
                raise ValueError(f"{source}: loads.{k} must be > 0, got {v}")
            kw[name] = float(v)


def threshold_figures(study_loads: bool = True) -> list:
    """The figures a ``[thresholds]`` entry may name (a run's per-turbine results)."""
    from ..metrics import CRITERIA_KEYS

    extra = ["del_shaft_torque", "del_tower_base_moment"] if study_loads else []
    return list(CRITERIA_KEYS) + extra + ["xi_drift_margin_s"]


def _parse_thresholds(doc, source, loads):
    thresholds = {}
    allowed = threshold_figures(loads)
    for k, v in _section(doc, "thresholds", source).items():
        if k not in allowed:
            raise ValueError(f"{source}: thresholds.{k} is not a figure of the results; allowed: {allowed}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{source}: thresholds.{k} must be a finite number, got {v!r}")
        if k == "max_overspeed" and not v > 0:
            raise ValueError(f"{source}: thresholds.max_overspeed must be > 0 (a fraction of the rated generator "
                             f"speed; it is also the failure endpoint's over-speed), got {v!r}")
        thresholds[k] = float(v)
    return thresholds


def _grid_axis(name, spec, lo_ok, hi_ok, source):
    if isinstance(spec, list):
        spec = {"values": spec}
    if not isinstance(spec, dict):
        raise ValueError(f"{source}: sweep.{name} must be a list of values or a table {{low, high, n[, scale]}}")
    if "values" in spec:
        vals = spec["values"]
        if set(spec) - {"values"} or not isinstance(vals, list) or not vals:
            raise ValueError(f"{source}: sweep.{name}: 'values' must be a non-empty list (and alone)")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in vals):
            raise ValueError(f"{source}: sweep.{name}: values must be numbers, got {vals}")
        vals = np.array(vals, dtype=float)
    else:
        if set(spec) - {"low", "high", "n", "scale"} or not {"low", "high", "n"} <= set(spec):
            raise ValueError(f"{source}: sweep.{name} needs low, high, n (and optionally scale = 'linear'|'log')")
        lo, hi, n, scale = spec["low"], spec["high"], spec["n"], spec.get("scale", "linear")
        if any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in (lo, hi)):
            raise ValueError(f"{source}: sweep.{name}: low and high must be finite numbers")
        if isinstance(n, bool) or not isinstance(n, int) or not 2 <= n <= 1000:
            raise ValueError(f"{source}: sweep.{name}.n must be an integer in [2, 1000], got {n!r}")
        if not lo < hi:
            raise ValueError(f"{source}: sweep.{name}: needs low < high")
        if scale == "log":
            if lo <= 0:
                raise ValueError(f"{source}: sweep.{name}: a log scale needs low > 0")
            vals = np.geomspace(lo, hi, n)
        elif scale == "linear":
            vals = np.linspace(lo, hi, n)
        else:
            raise ValueError(f"{source}: sweep.{name}.scale must be 'linear' or 'log', got {scale!r}")
    if not np.all(np.isfinite(vals)) or (lo_ok is not None and np.any(vals < lo_ok)) or (
            hi_ok is not None and np.any(vals > hi_ok)):
        raise ValueError(f"{source}: sweep.{name}: values must lie in [{lo_ok}, {hi_ok}], got {vals}")
    return vals


def _pick_controller(label, specs, where, source):
    if label is None:
        return specs[0]
    spec = next((s for s in specs if s.label == label), None)
    if spec is None:
        raise ValueError(f"{source}: {where}.controller {label!r} is not among {[s.label for s in specs]}")
    return spec


def _parse_sweep(doc, source, specs, samples):
    if "sweep" not in doc:
        return None
    section = dict(_section(doc, "sweep", source))
    spec = _pick_controller(section.pop("controller", None), specs, "sweep", source)
    ranges = registry.design_ranges(spec.cls)
    axes = []
    for name, ax in section.items():
        if name not in ranges:
            raise ValueError(f"{source}: sweep.{name} is not a design value of {spec.kind}; allowed: {sorted(ranges)}")
        axes.append((name, tuple(float(v) for v in _grid_axis(name, ax, *ranges[name], source))))
    if not 1 <= len(axes) <= 2:
        raise ValueError(f"{source}: a sweep takes one or two design values, got {[n for n, _ in axes]}")
    points = math.prod(len(v) for _, v in axes) * samples
    if points > 10**7:
        raise ValueError(f"{source}: the sweep has {points:.3g} runs (grid points x samples); at most 1e7")
    return SweepSpec(spec.label, tuple(axes))


def _parse_sobol(doc, source, specs, loads):
    if "sobol" not in doc:
        return None
    sec = dict(_section(doc, "sobol", source))
    fields = {f.name for f in dataclasses.fields(SobolSpec)}
    bad = set(sec) - fields
    if bad:
        raise ValueError(f"{source}: unknown key(s) sobol.{sorted(bad)}; allowed: {sorted(fields)}")
    if "controller" in sec:
        _pick_controller(sec["controller"], specs, "sobol", source)
    n = sec.get("base_samples", 256)
    if isinstance(n, bool) or not isinstance(n, int) or n < 2 or n & (n - 1) or n > 2**20:
        raise ValueError(f"{source}: sobol.base_samples must be a power of 2 in [2, 2^20], got {n!r}")
    figures = sec.get("figures", ["C1", "C2", "C3"])
    allowed = [f for f in SOBOL_OUTPUTS if loads or not f.startswith("del_")]
    if not isinstance(figures, list) or not figures or any(f not in allowed for f in figures):
        raise ValueError(f"{source}: sobol.figures must be a non-empty list from {allowed}, got {figures!r}")
    sec["figures"] = tuple(figures)
    for k, types in (("second_order", (bool,)), ("max_half_width", (int, float)), ("bootstrap", (int,))):
        if k in sec:
            _expect(sec, k, types, "sobol")
    if not 0 < sec.get("max_half_width", 0.05) <= 1:
        raise ValueError(f"{source}: sobol.max_half_width must lie in (0, 1]")
    if not 10 <= sec.get("bootstrap", 500) <= 100000:
        raise ValueError(f"{source}: sobol.bootstrap must lie in [10, 100000]")
    return SobolSpec(**sec)


def _parse_dlc(doc, source):
    if "dlc" not in doc:
        return None
    sec = dict(_section(doc, "dlc", source))
    fields = ({f.name for f in dataclasses.fields(DLCSpec)} - {"seeds_per_bin"}) | {"bins", "bin_seeds"}
    bad = set(sec) - fields
    if bad:
        raise ValueError(f"{source}: unknown key(s) dlc.{sorted(bad)}; allowed: {sorted(fields)}")
    if "bins" in sec and "wind_speeds" in sec:
        raise ValueError(f"{source}: give dlc.bins = {{low, high, step}} or dlc.wind_speeds = [...], not both")
    if "bins" in sec:
        b = sec.pop("bins")
        if not isinstance(b, dict) or set(b) != {"low", "high", "step"}:
            raise ValueError(f"{source}: dlc.bins must be a table {{low, high, step}} (m/s)")
        lo, hi, step = (_expect(b, k, (int, float), "dlc.bins") for k in ("low", "high", "step"))
        if not (0 < lo < hi and step > 0) or (hi - lo) / step > 200:
            raise ValueError(f"{source}: dlc.bins needs 0 < low < high and 0 < step, at most 200 bins")
        sec["wind_speeds"] = tuple(float(v) for v in np.arange(lo, hi + 1e-9 * step, step))
    if "wind_speeds" in sec:
        v = sec["wind_speeds"]
        if (not isinstance(v, (list, tuple)) or len(v) < 2 or any(isinstance(x, bool) or not isinstance(x, (int, float))
                                                                  for x in v) or list(v) != sorted(set(v))):
            raise ValueError(f"{source}: dlc.wind_speeds must be at least 2 increasing numbers (m/s), got {v!r}")
        lo, hi = INPUTS["wind_speed"][1:3]
        if v[0] < lo or v[-1] > hi:
            raise ValueError(f"{source}: dlc.wind_speeds must lie in [{lo}, {hi}] m/s, got {list(v)}")
        sec["wind_speeds"] = tuple(float(x) for x in v)
    if sec.get("kind", "1.2") not in ("1.1", "1.2"):
        raise ValueError(f"{source}: dlc.kind must be \"1.1\" or \"1.2\", got {sec['kind']!r}")
    _parse_dlc_seeds(sec, source)
    if sec.get("turbulence", "B") not in ("A", "B", "C"):
        raise ValueError(f"{source}: dlc.turbulence must be 'A', 'B' or 'C', got {sec.get('turbulence')!r}")
    given = [k for k in ("weibull_scale", "mean_wind_speed") if k in sec]
    if len(given) > 1:
        raise ValueError(f"{source}: give dlc.weibull_scale or dlc.mean_wind_speed, not both")
    if given:
        sec.setdefault("turbine_class", None)
        if sec["turbine_class"] is not None:
            raise ValueError(f"{source}: dlc.turbine_class and dlc.{given[0]} both set the wind distribution")
    if sec.get("turbine_class", "I") not in (None, "I", "II", "III"):
        raise ValueError(f"{source}: dlc.turbine_class must be 'I', 'II' or 'III', got {sec['turbine_class']!r}")
    for k, lo, hi in (("weibull_shape", 0.5, 10.0), ("weibull_scale", 0.5, 30.0), ("mean_wind_speed", 0.5, 30.0),
                      ("lifetime_years", 1e-3, 200.0), ("availability", 1e-3, 1.0)):
        if k in sec:
            v = _expect(sec, k, (int, float), "dlc")
            if not lo <= v <= hi:
                raise ValueError(f"{source}: dlc.{k} must lie in [{lo}, {hi}], got {v}")
            sec[k] = float(v)
    if any(d.is_random for k, d in _parse_inputs(doc, source).items() if k in ("wind_speed", "turbulence", "wind_seed")):
        raise ValueError(f"{source}: [dlc] sets wind_speed, turbulence and wind_seed itself; fix them in [inputs] "
                         "or leave them out")
    return DLCSpec(**sec)


def _parse_dlc_seeds(sec, source):
    """``dlc.seeds`` (an integer, or one per bin), ``dlc.bin_seeds`` (bin centre -> seeds) and
    ``dlc.bootstrap``, checked and turned into ``seeds`` and ``seeds_per_bin`` in place."""
    def count(v):
        return not isinstance(v, bool) and isinstance(v, int) and 1 <= v <= 1000

    centres = sec.get("wind_speeds", DLCSpec.wind_speeds)
    seeds = sec.get("seeds", DLCSpec.seeds)
    per_bin = None
    if isinstance(seeds, (list, tuple)):
        if len(seeds) != len(centres) or not all(count(v) for v in seeds):
            raise ValueError(f"{source}: dlc.seeds as a list must hold one integer in [1, 1000] per bin "
                             f"({len(centres)} bins), got {seeds!r}")
        per_bin = [int(v) for v in seeds]
        sec["seeds"] = min(per_bin)
    elif not count(seeds):
        raise ValueError(f"{source}: dlc.seeds must be an integer in [1, 1000] (or a list of one per bin), "
                         f"got {seeds!r}")
    if "bin_seeds" in sec:
        table = sec.pop("bin_seeds")
        if per_bin is not None:
            raise ValueError(f"{source}: give dlc.seeds as a list or dlc.bin_seeds, not both")
        if not isinstance(table, dict) or not table:
            raise ValueError(f'{source}: dlc.bin_seeds must be a table of bin centre (m/s) -> seeds, e.g. '
                             f'{{"12" = 12, "14" = 12}}, got {table!r}')
        per_bin = [int(seeds)] * len(centres)
        for key, v in table.items():
            try:
                centre = float(key)
            except ValueError:
                centre = None
            hit = [i for i, c in enumerate(centres) if centre is not None and abs(c - centre) < 1e-9]
            if not hit:
                raise ValueError(f"{source}: dlc.bin_seeds.{key} is not a bin centre; the bins are "
                                 f"{[float(c) for c in centres]} m/s (quote a decimal key: \"10.5\" = 12)")
            if not count(v):
                raise ValueError(f"{source}: dlc.bin_seeds.{key} must be an integer in [1, 1000], got {v!r}")
            per_bin[hit[0]] = int(v)
    if per_bin is not None and len(set(per_bin)) > 1:
        sec["seeds_per_bin"] = tuple(per_bin)
    elif per_bin is not None:
        sec["seeds"] = per_bin[0]
    if "bootstrap" in sec and (isinstance(sec["bootstrap"], bool) or not isinstance(sec["bootstrap"], int)
                               or not 100 <= sec["bootstrap"] <= 100000):
        raise ValueError(f"{source}: dlc.bootstrap must be an integer in [100, 100000], got {sec['bootstrap']!r}")


#: the tuning methods of ``jaxwind tune`` (``jaxwind.tuning``)
METHODS = ("gradient", "random", "cma", "mfo", "tpe")
DEFAULT_METHODS = ("gradient", "random", "cma", "mfo")  # tpe needs optuna (the extra "tune")


#: the load channels a DLC objective may weigh (``[tune.dlc] del_weights``; their DELs, 1 Hz, as the DLC's)
DLC_TUNE_CHANNELS = ("tower_base_moment", "shaft_torque")
#: the DEL of the DLC objective's gradient: the rainflow DEL itself (its exact gradient where the cycles'
#: pairing holds) or the narrow-band spectral estimate (``jaxwind.dlc_tuning``)
DLC_DEL_GRADIENTS = ("rainflow", "narrowband")


def _number(v, name, lo, hi, lo_open=True, hi_open=False):
    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise ValueError(f"tune.dlc.{name} must be a number in {rng}, got {v!r}")
    return float(v)


@dataclasses.dataclass(frozen=True)
class DLCTuneSpec:
    """``[tune.dlc]``: tune against the study's DLC 1.2 (``[dlc]``: bins, turbulence, wind distribution)
    by gradients through the whole batch of bins x seeds (``jaxwind.dlc_tuning``): minimise the
    weighted lifetime DELs (each over the untuned design's) subject to an annual-energy loss of at most
    ``aep_loss_max`` (fraction of the untuned design's AEP on the same batch) and an over-speed of at
    most ``overspeed_max`` (fraction of rated; default ``tune.overspeed_margin``), both as log barriers."""

    del_weights: Tuple[Tuple[str, float], ...] = (("tower_base_moment", 1.0),)  # channel -> weight
    aep_loss_max: float = 0.01  # fraction of the untuned AEP, (0, 0.5]
    overspeed_max: Optional[float] = None  # fraction of rated, (0, 1]; None: tune.overspeed_margin
    train_seeds: int = 2  # seeds per bin of the training batch, [1, 100]
    holdout_seeds: int = 4  # seeds per bin of the held-out DLC, [2, 100] (other seeds than the training's)
    horizon_s: Optional[float] = None  # the training runs' length (s); None: study.duration_s
    settle_s: Optional[float] = None  # left out of every DEL and mean (s); None: study.eval_start_s
    holdout_duration_s: Optional[float] = None  # the held-out runs' length (s); None: horizon_s
    barrier_weight: float = 0.01  # weight of each log barrier, (0, 10]
    overspeed_softness: float = 0.002  # temperature of the smooth maximum of the over-speed, (0, 0.1]
    record_s: Optional[float] = None  # sampling of the load histories (s); None: [loads] sample_s
    del_gradient: str = "rainflow"  # one of DLC_DEL_GRADIENTS

    def __post_init__(self):
        w = self.del_weights
        if isinstance(w, dict):
            w = tuple(w.items())
            object.__setattr__(self, "del_weights", w)
        if not isinstance(w, tuple) or not w:
            raise ValueError(f"tune.dlc.del_weights must be a table {{channel = weight}} with channels in "
                             f"{list(DLC_TUNE_CHANNELS)}, got {self.del_weights!r}")
        for ch, v in w:
            if ch not in DLC_TUNE_CHANNELS:
                raise ValueError(f"tune.dlc.del_weights: unknown channel {ch!r}; allowed: {list(DLC_TUNE_CHANNELS)}")
            _number(v, f"del_weights.{ch}", 0.0, 1e3, lo_open=False)
        if sum(float(v) for _, v in w) <= 0:
            raise ValueError("tune.dlc.del_weights: at least one weight must be > 0")
        _number(self.aep_loss_max, "aep_loss_max", 0.0, 0.5)
        if self.overspeed_max is not None:
            _number(self.overspeed_max, "overspeed_max", 0.0, 1.0)
        for name, lo, hi in (("train_seeds", 1, 100), ("holdout_seeds", 2, 100)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"tune.dlc.{name} must be an integer in [{lo}, {hi}], got {v!r}")
        for name in ("horizon_s", "holdout_duration_s", "record_s"):
            if getattr(self, name) is not None:
                _number(getattr(self, name), name, 0.0, 1e6)
        if self.settle_s is not None:
            _number(self.settle_s, "settle_s", 0.0, 1e6, lo_open=False)
        _number(self.barrier_weight, "barrier_weight", 0.0, 10.0)
        _number(self.overspeed_softness, "overspeed_softness", 0.0, 0.1)
        if self.del_gradient not in DLC_DEL_GRADIENTS:
            raise ValueError(f"tune.dlc.del_gradient must be one of {list(DLC_DEL_GRADIENTS)}, got {self.del_gradient!r}")


def parse_tune_dlc(section, source) -> DLCTuneSpec:
    """``[tune.dlc]`` as a ``DLCTuneSpec`` (one-line errors naming the field)."""
    if not isinstance(section, dict):
        raise ValueError(f"{source}: tune.dlc must be a table, got {section!r}")
    fields = {f.name for f in dataclasses.fields(DLCTuneSpec)}
    bad = set(section) - fields
    if bad:
        raise ValueError(f"{source}: unknown key(s) tune.dlc.{sorted(bad)}; allowed: {sorted(fields)}")
    kw = dict(section)
    if "del_weights" in kw and not isinstance(kw["del_weights"], dict):
        raise ValueError(f"{source}: tune.dlc.del_weights must be a table {{channel = weight}}, got {kw['del_weights']!r}")
    try:
        return DLCTuneSpec(**kw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {exc}") from None


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """The ``[tune]`` table of a study file (the objective: ``jaxwind.tuning``'s module docstring). Defined
    here, with the other tables, so that the schema does not import the tuning engine."""

    controller: Optional[str] = None  # label of the [[controllers]] entry; default: the first
    parameters: tuple = ()  # default: every tunable value of that controller
    methods: tuple = DEFAULT_METHODS
    iterations: int = 24  # gradient steps
    learning_rate: float = 0.1  # Adam, in natural-log units of the values
    clip_norm: float = 1.0  # global-norm clip of the gradient (log units)
    horizons_s: tuple = ()  # curriculum: the gradient's horizons, growing; default: (duration_s,)
    train_samples: int = 32
    holdout_samples: int = 128
    holdout_duration_s: Optional[float] = None  # default: the study's duration
    population: int = 8  # candidates per batch of the population methods
    w_c1: float = 1.0
    w_c2: float = 1.0
    w_c3: float = 1.0
    w_barrier: float = 1.0
    cap: float = 5.0  # saturation of each term (in units of the starting design's criteria)
    overspeed_margin: float = 0.10  # over-speed (fraction of rated) where the barrier starts
    underspeed_ratio: float = 0.25  # rotor speed (fraction of rated) below which the barrier starts
    barrier_scale: float = 0.05  # fraction of rated speed per unit of the barrier's argument
    drift_horizon_s: float = 86400.0  # the run length the drift margin must cover (AdaptivePID)
    flagged: str = "penalty"  # a flagged turbine's r_j: "penalty" (r_max) or "criteria" (its partial window)
    bootstrap: int = 2000
    seed: int = 0
    step_rule: str = "trust-region"  # the gradient's step: "trust-region" or "adam" (jaxwind.tuning)
    trust_radius: float = 0.5  # the trust region's first radius (log units)
    segment_s: Optional[float] = None  # gradient over segments of this length (s); None: the whole horizon
    gradient_dtype: Optional[str] = None  # the gradient's runs: "float32" or "float64"; None: the study's dtype
    trust_direction: str = "adam"  # the trust region's step: along the Adam-scaled ("adam") or the raw gradient
    smoothing: float = 0.0  # the gradient of the objective smoothed over this width (log units; 0: none)
    turbine_clip: float = 0.0  # each turbine's gradient clipped to this many times the batch's median norm (0: none)
    cma_sigma: float = 0.3  # CMA-ES's initial step (log units)
    screen: bool = True  # screen the tuned designs (modes, over-speed, drift margin; jaxwind.tuning.screen)
    screen_turbines: int = 8  # held-out turbines of the 3,600 s drift-margin runs (adaptive PID)
    dlc: Optional[DLCTuneSpec] = None  # [tune.dlc]: tune against the study's DLC 1.2 (jaxwind.dlc_tuning)
    starts: int = 8  # the gradient's multi-start: the best of the start and starts - 1 Sobol designs (1: the start)
    gradient_check: bool = True  # check the gradient against central differences first, pick dtype and segments
    gradcheck_turbines: int = 4  # training turbines of the gradient check
    gradcheck_cosine: float = 0.8  # the cosine with the central differences a gradient must reach
    snr_min: float = 2.0  # the batch doubles while |mean gradient|/|its standard error| is below this (0: never)
    batch_min: int = 8  # the gradient's first training batch (turbines); it grows up to train_samples
    cost_calls: int = 5  # timed calls (each) behind c_b, the backward pass's cost in forward runs
    gradient_mode: str = "auto"  # "forward" (tangents beside the run), "reverse" (a backward pass) or "auto"

    def __post_init__(self):
        self._check_gradient_fields()
        if self.step_rule not in ("trust-region", "adam"):
            raise ValueError(f"tune.step_rule must be 'trust-region' or 'adam', got {self.step_rule!r}")
        if self.gradient_dtype not in (None, "float32", "float64"):
            raise ValueError(f"tune.gradient_dtype must be 'float32' or 'float64', got {self.gradient_dtype!r}")
        if (isinstance(self.smoothing, bool) or not isinstance(self.smoothing, (int, float))
                or not math.isfinite(self.smoothing) or not 0.0 <= self.smoothing <= 1.0):
            raise ValueError(f"tune.smoothing must be a width in log units in [0, 1], got {self.smoothing!r}")
        if (isinstance(self.turbine_clip, bool) or not isinstance(self.turbine_clip, (int, float))
                or not math.isfinite(self.turbine_clip) or not (self.turbine_clip == 0 or self.turbine_clip >= 1)):
            raise ValueError(f"tune.turbine_clip must be 0 (no clip) or a factor >= 1 of the median per-turbine "
                             f"gradient norm, got {self.turbine_clip!r}")
        if self.trust_direction not in ("adam", "gradient"):
            raise ValueError(f"tune.trust_direction must be 'adam' or 'gradient', got {self.trust_direction!r}")
        if self.segment_s is not None and (isinstance(self.segment_s, bool) or not isinstance(self.segment_s, (int, float))
                                           or not math.isfinite(self.segment_s) or self.segment_s <= 0):
            raise ValueError(f"tune.segment_s must be a positive number of seconds, got {self.segment_s!r}")
        if not isinstance(self.screen, bool):
            raise ValueError(f"tune.screen must be true or false, got {self.screen!r}")
        if isinstance(self.screen_turbines, bool) or not isinstance(self.screen_turbines, int) or self.screen_turbines < 1:
            raise ValueError(f"tune.screen_turbines must be an integer >= 1, got {self.screen_turbines!r}")
        if self.controller is not None and not isinstance(self.controller, str):
            raise ValueError(f"tune.controller must be a controller label, got {self.controller!r}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad or not self.methods:
            raise ValueError(f"tune.methods must be a non-empty subset of {list(METHODS)}, got {list(self.methods)}")
        for name in ("iterations", "train_samples", "holdout_samples", "population", "bootstrap"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"tune.{name} must be an integer >= 1, got {v!r}")
        if self.population < 2:
            raise ValueError(f"tune.population must be an integer >= 2, got {self.population!r}")
        for name in ("learning_rate", "clip_norm", "cap", "barrier_scale", "drift_horizon_s", "trust_radius",
                     "cma_sigma"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"tune.{name} must be a finite number > 0, got {v!r}")
        for name in ("w_c1", "w_c2", "w_c3", "w_barrier", "overspeed_margin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"tune.{name} must be a finite number >= 0, got {v!r}")
        if self.flagged not in ("penalty", "criteria"):
            raise ValueError(f"tune.flagged must be 'penalty' or 'criteria', got {self.flagged!r}")
        if not (0 <= self.underspeed_ratio < 1):
            raise ValueError(f"tune.underspeed_ratio must be in [0, 1), got {self.underspeed_ratio!r}")
        h = list(self.horizons_s)
        if any(not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0 for v in h) or h != sorted(h):
            raise ValueError(f"tune.horizons_s must be increasing positive numbers (s), got {h}")
        if self.holdout_duration_s is not None and not (math.isfinite(self.holdout_duration_s)
                                                        and self.holdout_duration_s > 0):
            raise ValueError(f"tune.holdout_duration_s must be a positive number (s), got {self.holdout_duration_s!r}")

    def _check_gradient_fields(self):
        for name, lo, hi in (("starts", 1, 256), ("gradcheck_turbines", 1, 256), ("batch_min", 1, 100_000),
                             ("cost_calls", 5, 100)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"tune.{name} must be an integer in [{lo}, {hi}], got {v!r}")
        if not isinstance(self.gradient_check, bool):
            raise ValueError(f"tune.gradient_check must be true or false, got {self.gradient_check!r}")
        v = self.gradcheck_cosine
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (-1.0 <= v <= 1.0):
            raise ValueError(f"tune.gradcheck_cosine must be a number in [-1, 1], got {v!r}")
        if self.gradient_mode not in ("auto", "forward", "reverse"):
            raise ValueError(f"tune.gradient_mode must be 'auto', 'forward' or 'reverse', got {self.gradient_mode!r}")
        v = self.snr_min
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v <= 1e6:
            raise ValueError(f"tune.snr_min must be a number in [0, 1e6], got {v!r}")

    @property
    def r_max(self) -> float:
        return self.cap * (self.w_c1 + self.w_c2 + self.w_c3 + self.w_barrier)


def parse_tune_table(doc, source):
    """``[tune]``: a ``tuning.TuneSpec``, or ``None`` without the table."""
    if "tune" not in doc:
        return None
    section = _section(doc, "tune", source)
    fields = {f.name for f in dataclasses.fields(TuneSpec)}
    bad = set(section) - fields
    if bad:
        raise ValueError(f"{source}: unknown key(s) tune.{sorted(bad)}; allowed: {sorted(fields)}")
    kw = dict(section)
    for k in ("parameters", "methods", "horizons_s"):
        if k in kw:
            if not isinstance(kw[k], (list, tuple)):
                raise ValueError(f"{source}: tune.{k} must be a list, got {kw[k]!r}")
            kw[k] = tuple(kw[k])
    if "parameters" in kw and not kw["parameters"]:
        raise ValueError(f"{source}: tune.parameters is empty; name at least one tunable value, or leave the key "
                         "out to tune every tunable value of the controller")
    if "dlc" in kw:
        kw["dlc"] = parse_tune_dlc(kw["dlc"], source)
    try:
        return TuneSpec(**kw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: {exc}") from None


def parse_study(doc: dict, source: str = "study", base_dir=None) -> Study:
    """Validate a parsed TOML document; raise ``ValueError`` naming the offending key. ``base_dir``
    is where relative paths of the document (plugins, turbine files) are found."""
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise ValueError(f"{source}: unknown section(s) {sorted(unknown)}; allowed: {sorted(_TOP_KEYS)}")
    kw = _parse_header(doc, source)
    st = _section(doc, "study", source)
    kw["plugins"] = _parse_plugins(doc, st, source, base_dir)
    kw["plugin_dir"] = str(Path(base_dir).resolve()) if base_dir is not None and kw["plugins"] else None
    wind_model = kw.get("wind_model", "spectral")
    try:
        registry.wind_entry(wind_model)
    except ValueError as exc:
        raise ValueError(f"{source}: study.wind_model: {exc}") from None
    kw.update(_parse_wind_folder(st, source, base_dir, wind_model))
    specs = _parse_controllers(doc, source, base_dir)
    inputs = _parse_inputs(doc, source)
    design = _parse_design(doc, source, specs)
    kw.update(_parse_turbine(doc, source, base_dir))
    _parse_loads(doc, source, kw)
    thresholds = _parse_thresholds(doc, source, kw.get("loads", True))
    from ..torque import TorqueController

    trq = _section(doc, "torque", source)
    kw["torque"] = tuple(sorted(registry.component_values(TorqueController, trq, f"{source}: torque", skip=()).items()))
    kw["sweep"] = _parse_sweep(doc, source, specs, kw["samples"])
    kw["sobol"] = _parse_sobol(doc, source, specs, kw.get("loads", True))
    kw["tune"] = parse_tune_table(doc, source)
    kw["dlc"] = _parse_dlc(doc, source)
    study = Study(controllers=specs, inputs=inputs, design=design, thresholds=thresholds, **kw)
    try:  # the horizon and sampling intervals must fit the control step
        sim_config(study)
    except ValueError as exc:
        raise ValueError(f"{source}: study/loads: {exc}") from None
    if study.dlc is not None:
        _check_dlc_bins(study, source)
    return study


def _check_dlc_bins(study: Study, source: str) -> None:
    """DLC 1.1/1.2 are power production: every bin centre between the turbine's cut-in (its
    ``limits.cut_in_wind_speed``, or the lowest wind with an operating point where the rotor needs
    more: ``jaxwind.cut_in_wind_speed``) and ``limits.cut_out_wind_speed`` (above it the turbine would
    shut down, which is not modelled); randomised limits count by the range every turbine shares."""
    from ..parameters import default_params
    from ..trim import cut_in_wind_speed

    params = study.turbine_params() or default_params()
    try:
        lo = float(cut_in_wind_speed(params, study.torque_controller()))
    except ValueError as exc:
        raise ValueError(f"{source}: [dlc]: {exc}") from None
    hi = float(params.limits.cut_out_wind_speed)
    for name, d in study.turbine_inputs.items():
        if name == "limits.cut_in_wind_speed":
            lo = max(lo, max(_support(d)))
        elif name == "limits.cut_out_wind_speed":
            hi = min(hi, min(_support(d)))
    outside = [v for v in study.dlc.wind_speeds if not lo - 1e-9 <= v <= hi + 1e-9]
    if outside:
        raise ValueError(f"{source}: dlc.wind_speeds must lie within the turbine's power-production range "
                         f"[{lo:.4g}, {hi:.4g}] m/s (cut-in to limits.cut_out_wind_speed; DLC {study.dlc.kind} "
                         f"models no start-up or shut-down), got bins {[float(v) for v in outside]} outside it")


def sim_config(study: Study, duration_s: Optional[float] = None, loads: Optional[bool] = None,
               **overrides) -> SimConfig:
    """The ``SimConfig`` of a study (``duration_s`` and ``loads`` may be overridden, e.g. for the
    short horizons of a tuning curriculum; other ``SimConfig`` fields by keyword)."""
    from ..simulation import SimConfig

    loads = study.loads if loads is None else loads
    from ..metrics import FailureEndpoint

    kw = dict(duration_s=study.duration_s if duration_s is None else duration_s, eval_start_s=study.eval_start_s,
              endpoint=FailureEndpoint(overspeed=study.endpoint_overspeed),
              dtype=study.dtype, noise=study.noise, record_every_s=study.loads_sample_s if loads else None,
              channels=("shaft_torque", "tower_base_moment") if loads else None)
    kw.update(overrides)
    return SimConfig(**kw)


def read_toml(path) -> dict:
    """A study file as a dict, or a ``ValueError`` that names the file and what is wrong with it."""
    return _io.read_toml(path, "study file")


def load_study(path) -> Study:
    """Read and validate a study file (TOML)."""
    path = Path(path)
    return parse_study(read_toml(path), str(path), path.parent)
