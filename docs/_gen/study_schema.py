"""Every table and key of a study file, generated from the schema (docs/how-to/study-files.md).

``docs_section()`` reads ``jaxwind/study/schema.py`` as the parser uses it: the key sets of its
tables (``_TOP_KEYS``, ``_STUDY_KEYS``, ``_LOADS_KEYS``), the fields, defaults and comments of its
dataclasses (``Study``, ``SobolSpec``, ``DLCSpec``, ``TuneSpec``, ``DLCTuneSpec``), the randomised
inputs (``INPUTS``, with every registered fault kind's parameters), the distributions, the figures a
threshold may name, the turbine parameters (``PARAM_UNITS``) and the registered controller kinds with
their fields and design ranges. A key the schema gains without a description here fails the
generator, so ``python studies/readme.py --check`` fails until this page says what it is.
"""

from __future__ import annotations

import dataclasses
import inspect
import re

#: what each top-level table is for (the keys come from the schema; a new table needs a line here)
SECTIONS = {
    "study": "the run: samples, horizon, evaluation window, sampling, dtype, noise, the wind model",
    "controllers": "one `[[controllers]]` table per pitch controller under test: `kind`, `label`, design values and options",
    "inputs": "the randomised inputs of the wind and the faults: a plain value or a distribution each",
    "design": "design values of the controllers, randomised per turbine (each controller that has the value takes it)",
    "thresholds": "exceedance probabilities (with Wilson intervals) of figures of the results",
    "loads": "damage-equivalent loads by rainflow counting of the shaft torque and tower-base moment",
    "torque": "the generator torque controller of every run (`jaxwind.TorqueController`; default: the baseline)",
    "turbine": "the turbine: a registered name or a file, any parameter fixed or randomised",
    "sweep": "`jaxwind sweep`: one or two design values of one controller on a grid",
    "sobol": "`jaxwind sweep`: Sobol indices of figures over the randomised inputs",
    "tune": "`jaxwind tune`: the tuned controller, its parameters, the methods and their budget",
    "dlc": "`jaxwind dlc`: an IEC 61400-1 DLC 1.2 (or 1.1): wind bins x seeds",
    "plugins": "user modules (names or `.py` paths) imported before the controllers are built; also `study.plugins`",
}
#: [loads] key -> the Study field it sets (schema._parse_loads)
LOADS_FIELDS = {"enabled": "loads", "sample_s": "loads_sample_s", "woehler_shaft": "woehler_shaft",
                "woehler_tower": "woehler_tower"}
#: [study] keys that are not a Study field of the same name
STUDY_NOTES = {
    "name": "a plain name; default: the study file's name",
    "samples": "required: the number of sampled turbines, [1, 1e8]; every controller runs on all of them",
    "chunk_size": "turbines per compiled chunk, [1, 65536]; results do not depend on it",
    "seed": "seed of the sampling, the winds and the noise, [0, 2^63)",
    "duration_s": "the horizon, s (> 0)",
    "eval_start_s": "start of the window of the criteria, s, in [0, duration_s)",
    "dtype": "`\"float32\"` or `\"float64\"`",
    "sampling": "`\"random\"`, `\"lhs\"` (Latin hypercube) or `\"sobol\"`",
    "noise": "sensor noise on or off",
    "wind_model": "a registered wind model (`jaxwind.wind_models()`): the turbulence synthesis, or `\"files\"`",
    "rotor_average": "the rotor-effective wind (disk coherence) that a pitch controller sees; false: the hub point",
    "plugins": "user modules (names or `.py` paths) imported before building, as the top-level `plugins`",
    "wind_folder": "the folder of wind files of `wind_model = \"files\"` (relative to the study file); "
                   "turbine j takes the file `wind_seed mod n`",
}
#: [dlc] keys the parser reads into other fields (schema._parse_dlc)
DLC_EXTRA = {"bins": "`{low, high, step}` (m/s): the bin centres, instead of `wind_speeds`",
             "bin_seeds": "`{\"12\" = 18, ...}`: seeds of the bins (by centre, m/s) that differ from `seeds`; "
                          "or `seeds = [n_1, ..., n_k]`, one per bin"}


def _cell(text) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _value(v) -> str:
    if v is None or v is dataclasses.MISSING:
        return ""
    if isinstance(v, bool):
        return "`" + str(v).lower() + "`"
    if isinstance(v, str):
        return f'`"{v}"`'
    if isinstance(v, float):
        return f"`{v:g}`"
    if isinstance(v, (tuple, list)):
        if len(v) > 8:
            return f"{len(v)} values"
        return "`[" + ", ".join(_value(x).strip("`") for x in v) + "]`"
    if isinstance(v, (int,)):
        return f"`{v}`"
    return _cell(type(v).__name__)


def field_comments(cls) -> dict:
    """{field: its comment} from the class's source: the trailing ``# ...`` of its line, or the
    ``#:`` lines above it."""
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out, pending = {}, []
    for line in src.splitlines()[1:]:
        s = line.strip()
        if s.startswith("#:"):
            pending.append(s[2:].strip())
            continue
        m = re.match(r"^\s{4}(\w+)\s*:\s*[^=]+?(?:=.*?)?(?:\s{2,}#\s?(.*))?$", line)
        if m and not s.startswith(("def ", "@", "class ")):
            comment = m.group(2) or " ".join(pending)
            out.setdefault(m.group(1), comment.strip())
        pending = []
    bullets = _doc_bullets(cls)
    for name in list(out):
        if not out[name]:
            hit = next((b for b in bullets if f"``{name}``" in b), "")
            out[name] = _first_sentence(hit.replace("``", "`"))
    return out


def _doc_bullets(cls) -> list:
    """The ``- ...`` bullets of a class's docstring, each joined into one line."""
    doc = inspect.getdoc(cls) or ""
    bullets = []
    for line in doc.splitlines():
        if line.lstrip().startswith("- "):
            bullets.append(line.strip()[2:])
        elif bullets and line.startswith("  ") and line.strip():
            bullets[-1] += " " + line.strip()
        elif not line.strip() and bullets:
            bullets.append("")
    return [b for b in bullets if b]


def _first_sentence(text: str, limit: int = 200) -> str:
    text = " ".join(text.split())
    cut = text.find(". ")
    text = text if cut < 0 else text[:cut + 1]
    return text if len(text) <= limit else text[:limit].rsplit(" ", 1)[0] + " ..."


def _default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _fields_table(cls, keys=None, rename=None, skip=(), extra=None, notes=None) -> list:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    comments = field_comments(cls)
    rename = rename or {}
    rows = ["| key | default | meaning |", "|---|---|---|"]
    names = keys if keys is not None else [n for n in fields if n not in skip and not n.startswith("_")]
    for key in names:
        name = rename.get(key, key)
        if name in fields:
            f = fields[name]
            meaning = notes[key] if notes and key in notes else comments.get(name, "")
            rows.append(f"| `{key}` | {_value(_default(f))} | {_cell(meaning)} |")
        elif notes and key in notes:
            rows.append(f"| `{key}` | | {_cell(notes[key])} |")
        else:
            raise ValueError(f"study_schema: key {key!r} of {cls.__name__} has no field and no note here")
    for key, text in (extra or {}).items():
        rows.append(f"| `{key}` | | {_cell(text)} |")
    return rows


def _range(lo, hi) -> str:
    if lo is None and hi is None:
        return ""
    def fmt(v):
        return "" if v is None else (str(v) if isinstance(v, int) else f"{v:g}")

    return f"[{fmt(lo)}, {fmt(hi)}]"


def docs_section() -> str:
    from jaxwind import registry
    from jaxwind.parameters import PARAM_UNITS
    from jaxwind.study import distributions, schema
    from jaxwind.torque import TorqueController

    missing = sorted(set(schema._TOP_KEYS) - set(SECTIONS))
    if missing or set(SECTIONS) - set(schema._TOP_KEYS):
        raise ValueError(f"study_schema: the schema's tables {sorted(schema._TOP_KEYS)} and the described "
                         f"{sorted(SECTIONS)} differ (describe {missing})")
    if set(schema._LOADS_KEYS) != set(LOADS_FIELDS):
        raise ValueError(f"study_schema: [loads] keys {sorted(schema._LOADS_KEYS)} changed; update LOADS_FIELDS")
    out = ["Top-level tables (`jaxwind/study/schema.py`, `_TOP_KEYS`); any other is an error that lists these:", "",
           "| table | what it sets |", "|---|---|"]
    out += [f"| `[{k}]` | {_cell(SECTIONS[k])} |" if k not in ("controllers", "plugins") else
            (f"| `[[{k}]]` | {_cell(SECTIONS[k])} |" if k == "controllers" else f"| `{k} = [...]` | {_cell(SECTIONS[k])} |")
            for k in sorted(schema._TOP_KEYS)]

    out += ["", "### [study]", "", "`samples` is required; every other key has its default "
            "(the fields of `jaxwind.study.Study`)."]
    out += [""] + _fields_table(schema.Study, keys=sorted(schema._STUDY_KEYS), notes=STUDY_NOTES)

    out += ["", "### [[controllers]]", "",
            "Each table has `kind` (a registered kind, or `\"package.module:Class\"`), an optional `label` "
            "(default: the kind; labels are unique plain names) and any field of the controller by name "
            "(a number, `true`/`false`, a name, or `\"none\"`). A key that names a file (`discon`, `*_file`) "
            "is found relative to the study file. The kinds registered now (`jaxwind.controller_kinds()`), "
            "their fields with defaults, and the range a `[design]` or `[sweep]` value may take:"]
    for kind in registry.controller_kinds():
        cls = registry.controller_entry(kind).cls
        ranges = registry.design_ranges(cls)
        comments = field_comments(cls)
        out += ["", f"`kind = \"{kind}\"` (`{cls.__module__}.{cls.__qualname__}`):", "",
                "| field | default | design range | meaning |", "|---|---|---|---|"]
        for f in dataclasses.fields(cls):
            if f.name == "name":
                continue
            r = ranges.get(f.name)
            out.append(f"| `{f.name}` | {_value(_default(f))} | {_range(*r) if r else ''} | "
                       f"{_cell(comments.get(f.name, ''))} |")

    out += ["", "### [inputs]", "",
            "Each input is a plain value or a distribution (below). The wind's inputs and the parameters of "
            "every registered fault kind (`jaxwind.study.schema.INPUTS`); an input left out takes its default "
            f"(integer inputs: {', '.join(f'`{k}`' for k in schema.INTEGER_INPUTS)}, `choice` or `randint` only):",
            "", "| input | default | range | allowed values |", "|---|---|---|---|"]
    for name in schema.INPUTS:
        default, lo, hi, allowed = schema.INPUTS[name]
        allowed = ", ".join(f"`{a}`" for a in sorted(allowed)) if allowed else ""
        out.append(f"| `{name}` | {_value(default)} | {_range(lo, hi)} | {allowed} |")

    out += ["", "### Distributions", "",
            "An input, a design value or a turbine parameter is a plain value or a table "
            "`{dist = KIND, ...}` (`jaxwind/study/distributions.py`; optional fields in brackets):", "",
            "| dist | fields |", "|---|---|"]
    for kind, params in distributions._DIST_PARAMS.items():
        fields = ", ".join(f"[`{p}`]" if p in distributions._OPTIONAL and kind in ("weibull", "choice") else f"`{p}`" for p in params)
        out.append(f"| `{kind}` | {fields} |")

    out += ["", "### [design]", "",
            "Design values randomised per turbine, by field name; each controller of the study that has the "
            "field takes it, within the intersection of their design ranges ([[controllers]] above)."]

    out += ["", "### [torque]", "", "Fields of `jaxwind.TorqueController` (the generator torque controller of "
            "every run):", ""]
    out += _fields_table(TorqueController, skip=("name",))

    out += ["", "### [turbine]", "",
            "`base` (a registered turbine: " + ", ".join(f"`{t}`" for t in registry.turbine_names())
            + "; or a TOML/JSON file of parameters) and any parameter by its dotted name, fixed or randomised, "
            "in the unit below (`jaxwind.parameters.PARAM_UNITS`; a value may be `{value = ..., unit = \"...\"}`); "
            "a randomised parameter is a column `turbine.<name>` of the results:", "",
            "| parameter | unit |", "|---|---|"]
    out += [f"| `{name}` | {_cell(unit)} |" for name, unit in sorted(PARAM_UNITS.items())]

    out += ["", "### [loads]", ""]
    rows = _fields_table(schema.Study, keys=sorted(schema._LOADS_KEYS), rename=LOADS_FIELDS)
    out += rows

    out += ["", "### [thresholds]", "", "`figure = value`: the probability that a run's figure exceeds the value "
            "(a diverged run counts as an exceedance). The figures (`schema.threshold_figures()`): "
            + ", ".join(f"`{f}`" for f in schema.threshold_figures(True)) + "."]

    out += ["", "### [sweep]", "",
            "`controller = \"<label>\"` (default: the first) and one or two design values of it, each a list of "
            "values or `{low, high, n[, scale = \"linear\"|\"log\"]}` (`n` in [2, 1000]); at most 1e7 runs "
            "(grid points x samples)."]

    out += ["", "### [sobol]", "", f"`figures` from: {', '.join(f'`{f}`' for f in schema.SOBOL_OUTPUTS)} "
            "(the DELs only with loads on); `base_samples` a power of 2.", ""]
    out += _fields_table(schema.SobolSpec)

    out += ["", "### [dlc]", ""]
    out += _fields_table(schema.DLCSpec, skip=("seeds_per_bin",), extra=DLC_EXTRA)

    out += ["", "### [tune]", "", f"`methods` from: {', '.join(f'`{m}`' for m in schema.METHODS)} "
            "(`tpe` needs `optuna`, the extra `tune`).", ""]
    out += _fields_table(schema.TuneSpec, skip=("dlc",), extra={"dlc": "the table `[tune.dlc]` below"})

    out += ["", "### [tune.dlc]", "", f"Channels of `del_weights`: {', '.join(f'`{c}`' for c in schema.DLC_TUNE_CHANNELS)}; "
            f"`del_gradient` one of {', '.join(f'`{c}`' for c in schema.DLC_DEL_GRADIENTS)}.", ""]
    out += _fields_table(schema.DLCTuneSpec)
    return "\n".join(out)
