"""Monte Carlo robustness studies: a study file, sampled inputs, chunked resumable execution.

A study (TOML, see ``studies/*.toml`` and ``load_study``) names the controllers under test, the horizon
and evaluation window, and a distribution for every randomised input. The sample table is drawn once
(plain random, Latin hypercube or Sobol) and every controller runs on the same rows with the same
turbine ids, hence the same winds, faults and sensor noise (common random numbers). Rows run in
fixed-size chunks of one compiled program; each finished chunk is written at once to
``DIR/chunks/``, so an interrupted study resumes where it stopped, and ``DIR/results.parquet`` holds
one row per (controller, sample) with every input and every per-turbine figure. ``compute_chunk`` is
one chunk as a pure function, so that ``run_study(..., dask=...)`` can run the chunks on a Dask
cluster and write each one here as it arrives.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, Dict, NamedTuple, Optional, Tuple

import numpy as np
import pandas as pd

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

# --------------------------------------------------------------------------------------------
# Distributions
# --------------------------------------------------------------------------------------------
_DIST_PARAMS = {
    "fixed": ("value",),
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "choice": ("values", "weights"),
}


@dataclasses.dataclass(frozen=True)
class Distribution:
    """One randomised input: ``fixed`` (value), ``uniform``/``loguniform`` (low, high),
    ``normal`` (mean, std) or ``choice`` (values[, weights])."""

    kind: str
    args: Tuple

    @property
    def is_random(self) -> bool:
        return self.kind != "fixed"

    def sample(self, u: np.ndarray) -> np.ndarray:
        """Map uniforms in [0, 1) to samples (inverse CDF)."""
        if self.kind == "fixed":
            return np.full(u.shape, self.args[0], dtype=object if isinstance(self.args[0], str) else float)
        if self.kind == "uniform":
            lo, hi = self.args
            return lo + u * (hi - lo)
        if self.kind == "loguniform":
            lo, hi = self.args
            return np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo)))
        if self.kind == "normal":
            from statistics import NormalDist

            mu, sd = self.args
            nd = NormalDist(mu, sd)
            return np.array([nd.inv_cdf(min(max(x, 1e-12), 1 - 1e-12)) for x in u])
        values, weights = self.args
        cdf = np.cumsum(weights) / np.sum(weights)
        idx = np.minimum(np.searchsorted(cdf, u, side="right"), len(values) - 1)
        out = np.empty(u.shape, dtype=object)
        out[:] = [values[i] for i in idx]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            return out.astype(float)
        return out


def parse_distribution(key: str, spec: Any, lo=None, hi=None, allowed_values=None) -> Distribution:
    """A TOML value (a plain number/string, or a table with ``dist``) -> ``Distribution``.

    ``lo``/``hi`` bound the support (inclusive); ``allowed_values`` restricts strings.
    """
    if not isinstance(spec, dict):
        spec = {"dist": "fixed", "value": spec}
    spec = dict(spec)
    kind = spec.pop("dist", None)
    if kind not in _DIST_PARAMS:
        raise ValueError(f"{key}: 'dist' must be one of {sorted(_DIST_PARAMS)}, got {kind!r}")
    names = _DIST_PARAMS[kind]
    unknown = set(spec) - set(names)
    if unknown:
        raise ValueError(f"{key}: unknown field(s) {sorted(unknown)} for dist={kind!r}; allowed: {list(names)}")
    required = [n for n in names if n != "weights"]
    missing = [n for n in required if n not in spec]
    if missing:
        raise ValueError(f"{key}: dist={kind!r} needs {missing}")

    def num(name, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{key}.{name} must be a finite number, got {v!r}")
        return float(v)

    def check_range(vals):
        for v in vals:
            if isinstance(v, str):
                if allowed_values is None:
                    raise ValueError(f"{key}: expected a number, got {v!r}")
                if v not in allowed_values:
                    raise ValueError(f"{key}: {v!r} is not one of {sorted(allowed_values)}")
                continue
            if allowed_values is not None and lo is None:
                raise ValueError(f"{key}: expected one of {sorted(allowed_values)}, got {v!r}")
            if lo is not None and v < lo or hi is not None and v > hi:
                raise ValueError(f"{key}: value {v} outside the allowed range [{lo}, {hi}]")

    if kind == "fixed":
        v = spec["value"]
        if not isinstance(v, str):
            v = num("value", v)
        check_range([v])
        return Distribution("fixed", (v,))
    if kind in ("uniform", "loguniform"):
        a, b = num("low", spec["low"]), num("high", spec["high"])
        if not a < b:
            raise ValueError(f"{key}: needs low < high, got low={a}, high={b}")
        if kind == "loguniform" and a <= 0:
            raise ValueError(f"{key}: loguniform needs low > 0, got {a}")
        check_range([a, b])
        return Distribution(kind, (a, b))
    if kind == "normal":
        mu, sd = num("mean", spec["mean"]), num("std", spec["std"])
        if sd <= 0:
            raise ValueError(f"{key}: normal needs std > 0, got {sd}")
        if lo is not None or hi is not None:
            # a normal input must stay well inside a bounded support
            if (lo is not None and mu - 6 * sd < lo) or (hi is not None and mu + 6 * sd > hi):
                raise ValueError(f"{key}: normal(mean={mu}, std={sd}) reaches outside the allowed "
                                 f"range [{lo}, {hi}] within 6 std; use uniform or a smaller std")
        return Distribution("normal", (mu, sd))
    values = spec["values"]
    if not isinstance(values, list) or not values:
        raise ValueError(f"{key}.values must be a non-empty list")
    values = [v if isinstance(v, str) else num("values", v) for v in values]
    check_range(values)
    weights = spec.get("weights", [1.0] * len(values))
    if not isinstance(weights, list) or len(weights) != len(values):
        raise ValueError(f"{key}.weights must be a list as long as values ({len(values)})")
    weights = [num("weights", w) for w in weights]
    if any(w < 0 for w in weights) or sum(weights) <= 0:
        raise ValueError(f"{key}.weights must be >= 0 with a positive sum")
    return Distribution("choice", (tuple(values), tuple(weights)))


# --------------------------------------------------------------------------------------------
# The study file
# --------------------------------------------------------------------------------------------
FAULT_KIND_VALUES = {"none", "PW", "HL", "HAC"}
TURBULENCE_VALUES = {"off", "A", "B", "C"}

#: Randomised inputs: name -> (default, lower bound, upper bound, allowed strings).
INPUTS = {
    "wind_speed": (18.0, 3.0, 40.0, None),  # mean wind, m/s
    "turbulence": ("B", None, None, TURBULENCE_VALUES),  # IEC class, or "off"
    "ti": (None, 1e-6, 1.0, None),  # explicit turbulence intensity; overrides the class
    "wind_seed": (None, 0, 2**31 - 1, None),  # seed of the turbine's wind and noise (default: sample)
    "fault_kind": ("none", None, None, FAULT_KIND_VALUES),
    "fault_onset_s": (400.0, 0.0, 1e7, None),
    "fault_duration_s": (200.0, 0.0, 1e7, None),
    "bias_deg": (0.0, -45.0, 45.0, None),
    "bias_onset_s": (400.0, 0.0, 1e7, None),
    "bias_duration_s": (200.0, 0.0, 1e7, None),
    "effectiveness": (1.0, 1e-3, 1.0, None),
    "effectiveness_onset_s": (700.0, 0.0, 1e7, None),
    "effectiveness_duration_s": (200.0, 0.0, 1e7, None),
}
#: Controller design values that a study may randomise, with their allowed ranges.
DESIGN = {
    "lam": (1e-4, 1e3), "lD0": (1e-6, 1e6), "sigma0": (1e-9, 1e3), "sigma1": (1e-9, 1e6),
    "kp": (0.0, 1e3), "ki": (0.0, 1e3), "kd": (0.0, 1e3),
}
_STUDY_KEYS = {"name", "samples", "chunk_size", "seed", "duration_s", "eval_start_s", "dtype",
               "sampling", "noise", "wind_model", "rotor_average"}
_LOADS_KEYS = {"enabled", "sample_s", "woehler_shaft", "woehler_tower"}
_TOP_KEYS = {"study", "controllers", "inputs", "design", "thresholds", "loads", "sweep", "sobol", "tune", "torque"}


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    label: str
    kind: str
    values: Dict[str, Any]  # design values (numbers) and options (true/false, names; None for "none")

    def build(self, **per_turbine):
        """The controller, with ``per_turbine`` values (arrays) over the spec's."""
        from .controllers import CONTROLLERS

        return CONTROLLERS[self.kind](**{**self.values, **per_turbine})


def _expand_variant(table: dict, kind: str, where: str) -> dict:
    """``variant = "antiwindup"`` (adaptive-pid) in a controller table -> the options it names."""
    if "variant" not in table:
        return table
    from .controllers import ADAPTIVE_VARIANTS, AdaptivePID

    table = dict(table)
    name = table.pop("variant")
    if kind != "adaptive-pid":
        raise ValueError(f"{where}.variant applies to kind = \"adaptive-pid\" only")
    if name not in ADAPTIVE_VARIANTS:
        raise ValueError(f"{where}.variant must be one of {list(ADAPTIVE_VARIANTS)}, got {name!r}")
    return {**AdaptivePID.variant_options(name), **table}  # the table's own options win


def _component_values(cls, table: dict, where: str, skip=("kind", "label")):
    """A study table's fields of a component dataclass: numbers for leaves, true/false or names for
    options (static fields), the string "none" for an optional value left out (a raw sensor)."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "name"}
    values = {}
    for k, v in table.items():
        if k in skip:
            continue
        if k not in fields:
            raise ValueError(f"{where}: unknown field {k!r}; allowed: {sorted(fields)}")
        static = fields[k].metadata.get("static", False)
        if isinstance(v, str) and v.strip().lower() == "none":
            values[k] = None
        elif static:
            if not isinstance(v, (bool, str)):
                raise ValueError(f"{where}.{k} must be true/false or a name, got {v!r}")
            values[k] = v
        else:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{where}.{k} must be a number (or \"none\"), got {v!r}")
            values[k] = float(v)
    try:
        cls(**values).validate()
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    return values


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
    loads: bool = True
    loads_sample_s: float = 0.05
    woehler_shaft: float = 4.0
    woehler_tower: float = 4.0
    torque: Tuple[Tuple[str, Any], ...] = ()  # [torque]: fields of the TorqueController (default: the baseline)

    def torque_controller(self):
        """The generator torque controller of the study (``[torque]`` over the defaults)."""
        from .torque import TorqueController

        return TorqueController(**dict(self.torque))

    def fingerprint(self) -> str:
        """A digest of everything that determines the rows except the chunk size."""
        import hashlib

        d = dataclasses.asdict(self)
        d.pop("chunk_size")
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _expect(table, key, types, where):
    v = table[key]
    if isinstance(v, bool) and bool not in types or not isinstance(v, types):
        names = "/".join(t.__name__ for t in types)
        raise ValueError(f"{where}.{key} must be of type {names}, got {v!r}")
    return v


def parse_study(doc: dict, source: str = "study") -> Study:
    """Validate a parsed TOML document; raise ``ValueError`` naming the offending key."""
    from .controllers import CONTROLLERS

    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise ValueError(f"{source}: unknown section(s) {sorted(unknown)}; allowed: {sorted(_TOP_KEYS)}")
    st = doc.get("study", {})
    if not isinstance(st, dict):
        raise ValueError(f"{source}: [study] must be a table")
    bad = set(st) - _STUDY_KEYS
    if bad:
        raise ValueError(f"{source}: unknown key(s) study.{sorted(bad)}; allowed: {sorted(_STUDY_KEYS)}")
    kw: Dict[str, Any] = {}
    if "samples" not in st:
        raise ValueError(f"{source}: study.samples (number of sampled turbines) is required")
    kw["samples"] = _expect(st, "samples", (int,), "study")
    if kw["samples"] < 1:
        raise ValueError(f"{source}: study.samples must be >= 1, got {kw['samples']}")
    for k, t in (("chunk_size", (int,)), ("seed", (int,)), ("duration_s", (int, float)),
                 ("eval_start_s", (int, float)), ("dtype", (str,)), ("sampling", (str,)),
                 ("noise", (bool,)), ("wind_model", (str,)), ("rotor_average", (bool,)), ("name", (str,))):
        if k in st:
            kw[k] = _expect(st, k, t, "study")
    if kw.get("chunk_size", 256) < 1:
        raise ValueError(f"{source}: study.chunk_size must be >= 1")
    if kw.get("duration_s", 1400.0) <= 0:
        raise ValueError(f"{source}: study.duration_s must be > 0 s")
    if not 0 <= kw.get("eval_start_s", 0.0) < kw.get("duration_s", 1400.0):
        raise ValueError(f"{source}: study.eval_start_s must lie in [0, duration_s)")
    if kw.get("dtype", "float32") not in ("float32", "float64"):
        raise ValueError(f"{source}: study.dtype must be 'float32' or 'float64'")
    if kw.get("sampling", "random") not in ("random", "lhs", "sobol"):
        raise ValueError(f"{source}: study.sampling must be 'random', 'lhs' or 'sobol', got {kw['sampling']!r}")
    if kw.get("wind_model", "spectral") not in ("spectral", "filter"):
        raise ValueError(f"{source}: study.wind_model must be 'spectral' or 'filter'")
    kw.setdefault("name", Path(source).stem)

    ctrls = doc.get("controllers")
    if not isinstance(ctrls, list) or not ctrls:
        raise ValueError(f"{source}: at least one [[controllers]] entry is required")
    specs = []
    for i, c in enumerate(ctrls):
        where = f"controllers[{i}]"
        if not isinstance(c, dict) or "kind" not in c:
            raise ValueError(f"{source}: {where}.kind is required (one of {sorted(CONTROLLERS)})")
        kind = c["kind"]
        if kind not in CONTROLLERS:
            raise ValueError(f"{source}: {where}.kind {kind!r} is not one of {sorted(CONTROLLERS)}")
        c = _expand_variant(c, kind, f"{source}: {where}")
        values = _component_values(CONTROLLERS[kind], c, f"{source}: {where} ({kind})")
        specs.append(ControllerSpec(str(c.get("label", kind)), kind, values))
    labels = [s.label for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"{source}: controller labels must be unique, got {labels} (set 'label')")

    inputs = {}
    for k, spec in doc.get("inputs", {}).items():
        if k not in INPUTS:
            raise ValueError(f"{source}: unknown input 'inputs.{k}'; allowed: {sorted(INPUTS)}")
        _, lo, hi, allowed = INPUTS[k]
        inputs[k] = parse_distribution(f"inputs.{k}", spec, lo, hi, allowed)
    design = {}
    for k, spec in doc.get("design", {}).items():
        if k not in DESIGN:
            raise ValueError(f"{source}: unknown design value 'design.{k}'; allowed: {sorted(DESIGN)}")
        lo, hi = DESIGN[k]
        design[k] = parse_distribution(f"design.{k}", spec, lo, hi)
        if not any(k in {f.name for f in dataclasses.fields(CONTROLLERS[s.kind])} for s in specs):
            raise ValueError(f"{source}: design.{k} applies to none of the controllers {labels}")
    thresholds = {}
    for k, v in doc.get("thresholds", {}).items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{source}: thresholds.{k} must be a number, got {v!r}")
        thresholds[k] = float(v)
    lds = doc.get("loads", {})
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
    trq = doc.get("torque", {})
    if not isinstance(trq, dict):
        raise ValueError(f"{source}: [torque] must be a table")
    from .torque import TorqueController

    kw["torque"] = tuple(sorted(_component_values(TorqueController, trq, f"{source}: torque", skip=()).items()))
    study = Study(controllers=tuple(specs), inputs=inputs, design=design, thresholds=thresholds, **kw)
    from .simulation import SimConfig

    try:  # the horizon and sampling intervals must fit the control step
        SimConfig(duration_s=study.duration_s, eval_start_s=study.eval_start_s,
                  record_every_s=study.loads_sample_s if study.loads else None)
    except ValueError as exc:
        raise ValueError(f"{source}: study/loads: {exc}") from None
    return study


def load_study(path) -> Study:
    """Read and validate a study file (TOML)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"study file {path} does not exist")
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return parse_study(doc, str(path))


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------
def _uniforms(study: Study, n_dims: int) -> np.ndarray:
    n = study.samples
    rng = np.random.default_rng(study.seed)
    if n_dims == 0:
        return np.zeros((n, 0))
    if study.sampling == "random":
        return rng.random((n, n_dims))
    if study.sampling == "lhs":
        # one stratum per sample and dimension, strata shuffled independently per dimension
        u = (np.argsort(rng.random((n_dims, n)), axis=1).T + rng.random((n, n_dims))) / n
        return u
    try:
        from scipy.stats import qmc
    except ImportError:  # pragma: no cover
        raise ValueError("study.sampling = 'sobol' needs scipy (pip install scipy)") from None
    return qmc.Sobol(d=n_dims, scramble=True, seed=study.seed).random(n)


def sample_inputs(study: Study) -> pd.DataFrame:
    """The sample table: one row per sampled turbine, one column per input and design value."""
    dists = {k: study.inputs.get(k) for k in INPUTS}
    random_keys = [k for k, d in list(study.inputs.items()) + list(study.design.items()) if d.is_random]
    u = _uniforms(study, len(random_keys))
    col = {k: u[:, i] for i, k in enumerate(random_keys)}
    table = {"sample": np.arange(study.samples)}
    for k, (default, *_rest) in INPUTS.items():
        d = dists[k]
        if d is None:
            table[k] = np.full(study.samples, default if default is not None else np.nan,
                               dtype=object if isinstance(default, str) else float)
        else:
            table[k] = d.sample(col.get(k, np.zeros(study.samples)))
    for k, d in study.design.items():
        table[k] = d.sample(col.get(k, np.zeros(study.samples)))
    df = pd.DataFrame(table)
    if df["wind_seed"].isna().all():
        df["wind_seed"] = df["sample"]
    df["wind_seed"] = df["wind_seed"].astype(np.int64)
    return df


# --------------------------------------------------------------------------------------------
# Execution
# --------------------------------------------------------------------------------------------
def _iec_ti(mean, cls):
    iref = {"A": 0.16, "B": 0.14, "C": 0.12}
    return np.array([iref[c] * (0.75 * v + 5.6) / v if c in iref else 0.0 for v, c in zip(mean, cls)])


class ChunkInputs(NamedTuple):
    controller: Any
    torque: Any
    wind: Any
    faults: Any


def chunk_inputs(study: Study, rows: pd.DataFrame, spec: ControllerSpec) -> "ChunkInputs":
    """Pitch controller, torque controller, wind and faults of one chunk (every per-turbine leaf of
    shape (chunk,))."""
    import jaxwind as jw
    from .controllers import CONTROLLERS
    from .faults import FaultSpec, kind_code

    n = len(rows)
    mean = rows["wind_speed"].to_numpy(float)
    ti = rows["ti"].to_numpy(float)
    ti = np.where(np.isnan(ti), _iec_ti(mean, rows["turbulence"].to_numpy()), ti)
    if np.all(ti == 0):
        wind = jw.ConstantWind(mean)
    elif np.any(ti == 0):
        raise ValueError("inputs.turbulence: a study mixes 'off' with turbulent samples; "
                         "use one or the other (or a small ti)")
    else:
        wind = jw.turbulent_wind(mean, ti=ti, model=study.wind_model, rotor_average=study.rotor_average)
    kinds = np.array([kind_code(k) for k in rows["fault_kind"]], dtype=np.int32)
    on = rows["fault_onset_s"].to_numpy(float)
    faults = FaultSpec(
        dc_kind=kinds[:, None], dc_start_s=on[:, None],
        dc_end_s=(on + rows["fault_duration_s"].to_numpy(float))[:, None],
        dc_ramp_in_s=np.zeros((n, 1)), dc_ramp_out_s=np.zeros((n, 1)),
        bias_deg=rows["bias_deg"].to_numpy(float),
        bias_start_s=rows["bias_onset_s"].to_numpy(float),
        bias_end_s=(rows["bias_onset_s"] + rows["bias_duration_s"]).to_numpy(float),
        effectiveness=rows["effectiveness"].to_numpy(float),
        effectiveness_start_s=rows["effectiveness_onset_s"].to_numpy(float),
        effectiveness_end_s=(rows["effectiveness_onset_s"] + rows["effectiveness_duration_s"]).to_numpy(float),
    )
    cls = CONTROLLERS[spec.kind]
    fields = {f.name for f in dataclasses.fields(cls) if not f.metadata.get("static", False)}
    design = {k: rows[k].to_numpy(float) for k in study.design if k in fields}
    return ChunkInputs(spec.build(**design), study.torque_controller(), wind, faults)


def _chunk_path(out: Path, label: str, index: int) -> Path:
    return out / "chunks" / f"{label}__{index:06d}.parquet"


def sim_config(study: Study):
    from .simulation import SimConfig

    loads = study.loads
    return SimConfig(duration_s=study.duration_s, eval_start_s=study.eval_start_s, dtype=study.dtype,
                     noise=study.noise, record_every_s=study.loads_sample_s if loads else None,
                     channels=("shaft_torque", "tower_base_moment") if loads else None)


def simulate_chunk(study: Study, table: pd.DataFrame, spec: ControllerSpec, i: int, config):
    """Simulate chunk ``i`` of one controller: (its rows with the criteria, the arguments of
    ``loads.chunk_dels`` or ``None`` when the study counts no loads)."""
    import jaxwind as jw

    cs = study.chunk_size
    rows = table.iloc[i * cs:(i + 1) * cs]
    n_valid = len(rows)
    if n_valid < cs:  # pad the last chunk so that every chunk runs the same compiled program
        rows = pd.concat([rows, rows.iloc[[-1] * (cs - n_valid)]], ignore_index=True)
    controller, torque, wind, faults = chunk_inputs(study, rows, spec)
    res = jw.simulate(controller, wind, torque=torque, faults=faults, config=config, key=study.seed,
                      turbine_ids=rows["wind_seed"].to_numpy())
    frame = table.iloc[i * cs:(i + 1) * cs].copy()
    frame.insert(0, "controller", spec.label)
    for k, v in res.metrics.items():
        frame[k] = np.asarray(v)[:n_valid]
    if not study.loads:
        return frame, None
    n_eq = study.duration_s - study.eval_start_s  # one cycle per second: 1 Hz DEL
    k0 = int(round(study.eval_start_s / study.loads_sample_s))
    shaft = res.channels["shaft_torque"][:n_valid, k0:]
    tower = res.channels["tower_base_moment"][:n_valid, k0:]
    return frame, (shaft, tower, study.woehler_shaft, study.woehler_tower, n_eq)


def _add_dels(frame: pd.DataFrame, dels) -> None:
    """The DELs of the chunk's rows; NaN for a flagged run, like its other criteria."""
    d_shaft, d_tower = dels
    flagged = frame["flagged"].to_numpy(bool)
    frame["del_shaft_torque"] = np.where(flagged, np.nan, d_shaft[: len(frame)])
    frame["del_tower_base_moment"] = np.where(flagged, np.nan, d_tower[: len(frame)])


def _write_chunk(out: Path, label: str, index: int, frame: pd.DataFrame) -> Path:
    path = _chunk_path(out, label, index)
    tmp = path.with_suffix(".tmp")
    frame.to_parquet(tmp, index=False)
    os.replace(tmp, path)  # a chunk file is complete or absent
    return path


_TABLES: Dict[str, pd.DataFrame] = {}


def _sample_table(study: Study) -> pd.DataFrame:
    """``sample_inputs(study)``, drawn once per process (a Dask worker runs many chunks of a study)."""
    key = study.fingerprint()
    if key not in _TABLES:
        _TABLES.clear()  # one study at a time
        _TABLES[key] = sample_inputs(study)
    return _TABLES[key]


def compute_chunk(study: Study, label: str, index: int) -> pd.DataFrame:
    """Rows of chunk ``index`` of controller ``label``: the sampled inputs, the criteria and the DELs.

    A pure function of its arguments (the study is a frozen dataclass): it draws the sample table
    itself, so a Dask worker runs it with nothing but the study; its frame is the one the local
    ``run_study`` writes to ``DIR/chunks/`` for that chunk.
    """
    specs = {s.label: s for s in study.controllers}
    if label not in specs:
        raise ValueError(f"controller {label!r} is not one of {list(specs)}")
    n_chunks = math.ceil(study.samples / study.chunk_size)
    if not 0 <= index < n_chunks:
        raise ValueError(f"chunk index must lie in [0, {n_chunks}), got {index}")
    frame, dels_args = simulate_chunk(study, _sample_table(study), specs[label], index, sim_config(study))
    if dels_args is not None:
        from .loads import chunk_dels

        _add_dels(frame, chunk_dels(*dels_args))
    return frame


def run_study(study: Study, out, *, progress: bool = True, max_chunks: Optional[int] = None,
              workers_for_loads: int = 1, dask=None, retries: int = 3, compilation_cache=None,
              on_chunk: Optional[Callable[[str, int], None]] = None) -> Optional[Path]:
    """Run (or resume) a study into folder ``out``; returns ``out/results.parquet`` when complete.

    ``max_chunks`` stops after that many new chunks (for tests of interruption). The study's
    fingerprint is kept in ``out/study.json``: resuming a different study into the same folder is an
    error, never a silent mix.

    ``dask`` runs the chunks on a Dask cluster instead of this process (needs ``jaxwind[dask]``): an
    int N starts a local cluster of N single-threaded worker processes, a string is the address of a
    running scheduler, and a ``distributed.Client`` is used as it is (and left open). Each chunk is
    written here as its result arrives, so a lost worker costs only its chunk, which the scheduler
    runs again (``retries`` more times if the chunk itself raised); the rows are those of a local
    run. Workers keep a persistent compilation cache under ``compilation_cache`` (default
    ``out/.jax_cache``, one sub-folder per CPU kind; a path the workers can write, ``False`` for
    none) and use this process's ``jax_enable_x64``. ``on_chunk(label, index)`` is called after each
    chunk is written (both paths).
    """
    if dask is not None:
        _check_dask(dask)  # fail before anything is written
    out = Path(out)
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    meta_path = out / "study.json"
    meta = {"fingerprint": study.fingerprint(), "name": study.name, "samples": study.samples,
            "controllers": [s.label for s in study.controllers], "thresholds": study.thresholds,
            "randomised": [k for k, d in list(study.inputs.items()) + list(study.design.items()) if d.is_random],
            "woehler_shaft": study.woehler_shaft, "woehler_tower": study.woehler_tower,
            "chunk_size": study.chunk_size}
    if meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old.get("fingerprint") != meta["fingerprint"]:
            raise ValueError(f"{out} holds results of a different study ({old.get('name')}); use another --out")
        if old.get("chunk_size") != study.chunk_size:
            # chunks are keyed by their first sample, so a new chunk size cannot reuse them
            raise ValueError(f"{out} was run with chunk_size {old.get('chunk_size')}; resume with the same chunk size")
    meta_path.write_text(json.dumps(meta, indent=2))
    table = sample_inputs(study)
    table.to_parquet(out / "inputs.parquet", index=False)

    cs = study.chunk_size
    n_chunks = math.ceil(study.samples / cs)
    loads = study.loads
    config = sim_config(study)
    todo = [(spec, i) for spec in study.controllers for i in range(n_chunks)
            if not _chunk_path(out, spec.label, i).exists()]
    total = len(study.controllers) * n_chunks
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total * cs, initial=(total - len(todo)) * cs, unit="turbine",
                   desc=f"{study.name}", smoothing=0.1)
    if dask is not None:
        if max_chunks is not None:
            todo = todo[:max(max_chunks, 0)]
        cache = out / ".jax_cache" if compilation_cache is None else compilation_cache
        try:
            _run_on_dask(study, out, todo, dask, retries=retries, compilation_cache=cache,
                         bar=bar, on_chunk=on_chunk)
        finally:
            if bar is not None:
                bar.close()
        return collect_results(study, out)
    pool = None
    if loads and workers_for_loads > 0:
        import concurrent.futures as cf
        import multiprocessing as mp

        pool = cf.ProcessPoolExecutor(max_workers=workers_for_loads, mp_context=mp.get_context("spawn"))
    pending = []
    done_new = 0

    def finish(item):
        spec, i, frame, fut = item
        if fut is not None:
            _add_dels(frame, fut.result() if pool is not None else fut)
        _write_chunk(out, spec.label, i, frame)
        if on_chunk is not None:
            on_chunk(spec.label, i)

    try:
        for spec, i in todo:
            if max_chunks is not None and done_new >= max_chunks:
                break
            frame, dels_args = simulate_chunk(study, table, spec, i, config)
            fut = None
            if dels_args is not None:
                from .loads import chunk_dels

                fut = pool.submit(chunk_dels, *dels_args) if pool is not None else chunk_dels(*dels_args)
            pending.append((spec, i, frame, fut))
            # only the newest chunk stays in flight: its loads are counted in the worker process
            # while the next chunk simulates
            while len(pending) > (1 if pool is not None else 0):
                finish(pending.pop(0))
            done_new += 1
            if bar is not None:
                bar.update(cs)
        while pending:
            finish(pending.pop(0))
    finally:
        if pool is not None:
            pool.shutdown(wait=True)
        if bar is not None:
            bar.close()
    return collect_results(study, out)


# --------------------------------------------------------------------------------------------
# Execution on a Dask cluster (optional: pip install 'jaxwind[dask]')
# --------------------------------------------------------------------------------------------
def import_distributed():
    """``dask.distributed``, or an ``ImportError`` that says how to install it."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError("running a study on a Dask cluster needs dask.distributed: "
                          "pip install 'jaxwind[dask]'") from exc
    return distributed


def _host_tag() -> str:
    """A name for this machine's CPU (architecture, model and instruction-set flags): compiled CPU
    code is kept apart per CPU kind, so a cache shared by unlike cluster nodes never feeds one
    node's code to another (JAX's cache key does not hold the host CPU)."""
    import hashlib
    import platform

    text = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:  # the first processor's block
                if not line.strip():
                    break
                if line.startswith(("model name", "flags", "Features", "CPU part")):
                    text += line
    except OSError:
        text += platform.processor()
    return f"{platform.machine()}-{hashlib.sha256(text.encode()).hexdigest()[:12]}"


def configure_worker_jax(cache_dir=None, x64: Optional[bool] = None) -> Optional[str]:
    """Set up JAX in a worker process before it compiles anything: ``jax_enable_x64`` as given and
    a persistent compilation cache under ``cache_dir`` (one sub-folder per CPU kind; every
    compilation is kept, so a worker compiles a chunk shape once and a restarted worker loads it).
    Returns the cache folder in use, or ``None``."""
    import warnings

    import jax

    if x64 is not None:
        jax.config.update("jax_enable_x64", bool(x64))
    if not cache_dir:
        return None
    path = os.path.join(str(cache_dir), _host_tag())
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        warnings.warn(f"jaxwind: no persistent compilation cache on this worker ({path}: {exc})")
        return None
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if jax.config.jax_compilation_cache_dir != path:
        from jax.experimental.compilation_cache import compilation_cache

        jax.config.update("jax_compilation_cache_dir", path)
        compilation_cache.reset_cache()  # JAX opens its cache once: reopen it in the new folder
    return path


def _worker_plugin(cache_dir, x64):
    """A ``WorkerPlugin`` that runs ``configure_worker_jax`` on every worker, also those that join
    or restart later (the scheduler keeps registered plugins)."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class JaxWorkerSetup(WorkerPlugin):
        idempotent = False  # a new study may bring another cache folder

        def __init__(self, cache_dir, x64):
            self.cache_dir, self.x64 = cache_dir, x64

        def setup(self, worker):
            from jaxwind.montecarlo import configure_worker_jax

            configure_worker_jax(self.cache_dir, self.x64)

    return JaxWorkerSetup(cache_dir, x64)


def _check_dask(dask) -> None:
    distributed = import_distributed()
    if isinstance(dask, distributed.Client):
        return
    if isinstance(dask, bool) or not isinstance(dask, (int, str)):
        raise TypeError(f"dask must be a number of local workers, a scheduler address or a "
                        f"distributed.Client, got {dask!r}")
    if isinstance(dask, int) and dask < 1:
        raise ValueError(f"a local Dask cluster needs >= 1 workers, got {dask}")
    if isinstance(dask, str) and not dask.strip():
        raise ValueError("the Dask scheduler address is empty")


def _connect(dask):
    """(client, things to close afterwards) for ``run_study(dask=...)``."""
    distributed = import_distributed()
    _check_dask(dask)
    if isinstance(dask, distributed.Client):
        return dask, []
    if isinstance(dask, int):
        # one thread per worker: JAX runs its own threads; no dashboard, nothing on a fixed port
        cluster = distributed.LocalCluster(n_workers=dask, threads_per_worker=1, processes=True,
                                           dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
        client = distributed.Client(cluster)
        return client, [client, cluster]
    try:
        client = distributed.Client(dask)
    except OSError as exc:
        raise ValueError(f"cannot reach the Dask scheduler at {dask!r}: {exc}") from None
    return client, [client]


def _run_on_dask(study: Study, out: Path, todo, dask, *, retries, compilation_cache, bar, on_chunk):
    import uuid

    import jax

    distributed = import_distributed()
    client, to_close = _connect(dask)
    futures = {}
    try:
        cache = str(Path(compilation_cache).absolute()) if compilation_cache else None
        client.register_plugin(_worker_plugin(cache, bool(jax.config.jax_enable_x64)),
                               name="jaxwind-jax-setup")
        run = uuid.uuid4().hex[:8]
        for spec, i in todo:
            f = client.submit(compute_chunk, study, spec.label, i, pure=False, retries=retries,
                              key=f"jaxwind-chunk-{run}-{spec.label}-{i:06d}")
            futures[f] = (spec.label, i)
        for f in distributed.as_completed(list(futures)):
            label, i = futures.pop(f)
            try:
                frame = f.result()
            except Exception as exc:
                msg = (f"chunk {i} of controller {label!r} failed on the Dask cluster "
                       f"({type(exc).__name__}: {exc}); the chunks written so far are kept: run again to resume")
                # a study the engine refuses stays a ValueError, as in a local run
                raise (ValueError(msg) if isinstance(exc, (ValueError, TypeError)) else RuntimeError(msg)) from exc
            _write_chunk(out, label, i, frame)
            f.release()
            if bar is not None:
                bar.update(study.chunk_size)
            if on_chunk is not None:
                on_chunk(label, i)
    finally:
        if futures:
            client.cancel(list(futures))
        for c in to_close:
            c.close()


def collect_results(study: Study, out) -> Optional[Path]:
    """Concatenate the chunk files into ``results.parquet`` once all are present."""
    out = Path(out)
    n_chunks = math.ceil(study.samples / study.chunk_size)
    paths = [_chunk_path(out, s.label, i) for s in study.controllers for i in range(n_chunks)]
    if not all(p.exists() for p in paths):
        return None
    df = pd.concat([pd.read_parquet(p) for p in paths], ignore_index=True)
    order = {s.label: j for j, s in enumerate(study.controllers)}
    df = df.sort_values(["controller", "sample"], key=lambda c: c.map(order) if c.name == "controller" else c,
                        kind="stable").reset_index(drop=True)
    path = out / "results.parquet"
    df.to_parquet(path, index=False)
    return path
