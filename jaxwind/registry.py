"""The one way in for a component a user may replace: controllers, winds, faults and turbines.

Each registry maps a name to an entry that holds the component and how a study table builds it.
The built-in components are registered here; a user's own are registered the same way, from
Python (``register_controller("my-pi", MyPI)``), or named in a study file either by a plugin
module that registers them (``plugins = ["mypkg.controllers"]`` or a ``.py`` path beside the study
file) or directly as ``kind = "mypkg.module:MyController"``. The command line offers what is
registered; a study names its plugins so that each Dask worker imports them too.

A pitch controller is any ``@jaxwind.pytree_dataclass`` that follows ``controllers.Controller``
(``validate``, ``init``, ``step``, ``trim``); its numeric fields are the values a study table sets
(options are ``static_field``), and the class may declare ``design_ranges`` (the range a study may
randomise a value over) and ``tunable`` (the values a tuning run may change, with their ranges).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Any, Callable, Dict, NamedTuple, Optional, Sequence

from ._validate import default_problem, registered_by
from .parameters import TurbineParams, default_params, load_params


# --------------------------------------------------------------------------------------------
# Building a component from a study table
# --------------------------------------------------------------------------------------------
def component_values(cls, table: dict, where: str, skip=("kind", "label")) -> Dict[str, Any]:
    """A study table's fields of a component dataclass: numbers for leaves, true/false or names for
    options (static fields), the string "none" for an optional value left out (a raw sensor). The
    values are checked by building the component and calling its ``validate``."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{where}: {cls.__name__} must be a dataclass (declare it with @jaxwind.pytree_dataclass)")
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


def _adaptive_from_table(cls, table: dict, where: str) -> Dict[str, Any]:
    """The adaptive PID's table: ``variant = "antiwindup+xi-deadzone"`` expands to the options it
    names (the table's own options win)."""
    if "variant" in table:
        from .controllers import ADAPTIVE_VARIANTS

        table = dict(table)
        name = table.pop("variant")
        if name not in ADAPTIVE_VARIANTS:
            raise ValueError(f"{where}.variant must be one of {list(ADAPTIVE_VARIANTS)}, got {name!r}")
        table = {**cls.variant_options(name), **table}
    # the ablation switches are 0/1 values (one compiled program for all of them): true/false allowed
    switches = ("freeze_xi", "freeze_a_hat")
    for k in switches:
        v = table.get(k)
        if k in table and not isinstance(v, (bool, int, float)):  # a number other than 0/1: validate says so
            raise ValueError(f"{where}.{k} must be true or false (or 1/0), got {v!r}")
    table = {k: (float(v) if k in switches and isinstance(v, bool) else v) for k, v in table.items()}
    return component_values(cls, table, where)


# --------------------------------------------------------------------------------------------
# Controllers
# --------------------------------------------------------------------------------------------
class ControllerEntry(NamedTuple):
    """A registered pitch controller: its class and how a study table becomes its keyword values."""

    name: str
    cls: type
    from_table: Callable[[type, dict, str], Dict[str, Any]]

    def values(self, table: dict, where: str) -> Dict[str, Any]:
        return self.from_table(self.cls, table, where)

    def build(self, values: Dict[str, Any]):
        return self.cls(**values)


_CONTROLLERS: Dict[str, ControllerEntry] = {}


def _registrar(table: dict, what: str, name: str, obj, replace: bool, entry: Callable, same: Callable):
    """The body of every ``register_*``: ``table[name] = entry(obj)`` (``obj`` given, or the decorated
    object when ``obj`` is None), refusing a taken name unless ``replace`` or ``same(old, obj)``."""
    def add(o):
        if not isinstance(name, str) or not name or ":" in name:
            raise ValueError(f"a {what} name must be a non-empty string without ':', got {name!r}")
        if name in table and not replace and not same(table[name], o):
            raise ValueError(f"{what} {name!r} is already registered; pass replace=True to replace it")
        table[name] = entry(o)
        return o

    return add if obj is None else add(obj)


def register_controller(name: str, cls=None, *, from_table: Optional[Callable] = None, replace: bool = False):
    """Register the pitch controller class ``cls`` under ``name`` (usable as a decorator).

    ``from_table(cls, table, where)`` turns a study's ``[[controllers]]`` table into keyword values
    (default: ``component_values``, the class's dataclass fields). Registering a taken name is an
    error unless ``replace``.
    """
    where = registered_by()

    def entry(c):
        _check_design_defaults(name, c, where)
        return ControllerEntry(name, c, from_table or component_values)

    return _registrar(_CONTROLLERS, "controller kind", name, cls, replace, entry,
                      lambda old, c: _same_class(old.cls, c))


def _check_design_defaults(name: str, cls, where: str) -> None:
    """Every field of ``cls.design_ranges`` has a default inside its own range (a ``ValueError``
    naming the kind, where it is registered and the field otherwise)."""
    if not dataclasses.is_dataclass(cls):
        return
    defaults = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    for field, bounds in (getattr(cls, "design_ranges", None) or {}).items():
        if field not in defaults:
            continue
        lo, hi = (tuple(bounds) + (None, None))[:2]
        why = default_problem(defaults[field], lo, hi)
        if why:
            raise ValueError(f"controller kind {name!r} ({where}, class {cls.__qualname__}): field {field!r} default "
                             f"{defaults[field]!r} {why} (its design_ranges)")


def _same_class(a, b) -> bool:
    """The same class, or the same class of the same source file imported twice (a plugin module
    imported by name and by path)."""
    import inspect

    if a is b:
        return True
    try:
        return a.__qualname__ == b.__qualname__ and inspect.getsourcefile(a) == inspect.getsourcefile(b)
    except TypeError:
        return False


def controller_kinds() -> list:
    """The registered pitch controller kinds, sorted."""
    return sorted(_CONTROLLERS)


def controller_entry(kind: str) -> ControllerEntry:
    """The entry of a registered kind, or of a class named ``"package.module:Class"`` (imported)."""
    if kind in _CONTROLLERS:
        return _CONTROLLERS[kind]
    if isinstance(kind, str) and ":" in kind:
        cls = resolve(kind, "controller kind")
        for e in _CONTROLLERS.values():  # a registered class keeps its own table reader
            if e.cls is cls:
                return e._replace(name=kind)
        return ControllerEntry(kind, cls, component_values)
    raise ValueError(f"unknown controller kind {kind!r}; registered: {controller_kinds()} "
                     "(or name a class as \"package.module:Class\")")


def design_ranges(cls) -> Dict[str, tuple]:
    """The design values a study may randomise for ``cls``: its ``design_ranges`` declaration, else
    every numeric field, unbounded (the controller's ``validate`` then checks each value)."""
    declared = getattr(cls, "design_ranges", None)
    if declared is not None:
        return dict(declared)
    return {f.name: (None, None) for f in dataclasses.fields(cls) if not f.metadata.get("static", False)}


# --------------------------------------------------------------------------------------------
# Winds
# --------------------------------------------------------------------------------------------
class WindEntry(NamedTuple):
    """A registered wind model: ``build(rows, params, options) -> wind`` for one chunk, where ``rows``
    is the chunk's sample table (columns ``wind_speed``, ``turbulence``, ``ti``, ...), ``params`` the
    chunk's ``TurbineParams`` and ``options`` the study's wind options (``rotor_average``)."""

    name: str
    build: Callable


_WINDS: Dict[str, WindEntry] = {}


def register_wind(name: str, build: Callable = None, *, replace: bool = False):
    """Register a wind model (usable as a decorator on its ``build`` function)."""
    return _registrar(_WINDS, "wind model", name, build, replace, lambda b: WindEntry(name, b),
                      lambda old, b: old.build is b)


def wind_models() -> list:
    return sorted(_WINDS)


def wind_entry(name: str) -> WindEntry:
    if name in _WINDS:
        return _WINDS[name]
    if isinstance(name, str) and ":" in name:
        return WindEntry(name, resolve(name, "wind model"))
    raise ValueError(f"unknown wind model {name!r}; registered: {wind_models()} "
                     "(or name a function as \"package.module:function\")")


def _iec_ti(mean, classes):
    import numpy as np

    from .wind import IEC_IREF, iec_sigma

    return np.array([float(iec_sigma(v, c)) / v if c in IEC_IREF else 0.0 for v, c in zip(mean, classes)])


def _turbulent_builder(model: str):
    def build(rows, params: TurbineParams, options: dict):
        """IEC normal turbulence (``turbulent_wind``) about each row's mean, the turbulence
        intensity from ``ti`` or the IEC class; a constant wind where the class is ``off``. The
        rotor average uses the turbine's own rotor radius and hub height."""
        import numpy as np

        from .wind import ConstantWind, turbulent_wind

        mean = rows["wind_speed"].to_numpy(float)
        ti = rows["ti"].to_numpy(float)
        ti = np.where(np.isnan(ti), _iec_ti(mean, rows["turbulence"].to_numpy()), ti)
        if np.all(ti == 0):
            return ConstantWind(mean)
        if np.any(ti == 0):
            raise ValueError("inputs.turbulence: a study mixes 'off' with turbulent samples; "
                             "use one or the other (or a small ti)")
        return turbulent_wind(mean, ti=ti, model=model, rotor_average=options.get("rotor_average", True),
                              hub_height=params.tower.hub_height, rotor_radius=params.rotor_radius)

    return build


_FOLDERS: Dict[tuple, Any] = {}


def _files_builder(rows, params: TurbineParams, options: dict):
    """Winds from a folder of files (``study.wind_folder``: TurbSim ``.hh``/``.bts`` or CSV, one time
    axis): turbine ``j`` of the sample table blows with file ``wind_seed mod n_files`` in the sorted
    order of their names, so each seed is one file. ``.bts`` full fields give the rotor average over
    the turbine's own radius where the study asks for it (``rotor_average``), else the hub point."""
    import numpy as np

    from .wind import TimeSeriesWind, load_wind_folder

    folder = options.get("wind_folder")
    if folder is None:
        raise ValueError("study.wind_model = \"files\" needs study.wind_folder (a folder of .hh, .bts or .csv files)")
    all_bts = all(p.suffix.lower() == ".bts" for p in Path(folder).iterdir() if p.is_file()
                  and p.suffix.lower() in (".hh", ".bts", ".csv"))
    radius = float(np.mean(params.rotor_radius)) if options.get("rotor_average", True) and all_bts else None
    key = (str(folder), radius)
    if key not in _FOLDERS:
        _FOLDERS.clear()
        _FOLDERS[key] = load_wind_folder(folder, rotor_radius_m=radius)
    wind, paths = _FOLDERS[key]
    pick = rows["wind_seed"].to_numpy() % len(paths)
    return TimeSeriesWind(wind.time_s, np.asarray(wind.wind_speed)[pick], interp=wind.interp)


# --------------------------------------------------------------------------------------------
# Turbines
# --------------------------------------------------------------------------------------------
_TURBINES: Dict[str, Callable[[], TurbineParams]] = {}


def register_turbine(name: str, factory: Callable[[], TurbineParams] = None, *, replace: bool = False):
    """Register a named turbine: ``factory()`` returns its ``TurbineParams``. A plugin's turbine is
    built and checked (``validate_params``: every parameter in its range) when it is registered;
    jaxwind's own are built when first used."""
    where = registered_by()

    def entry(f):
        if where != "jaxwind":
            from .parameters import validate_params

            if not callable(f):
                raise TypeError(f"turbine {name!r} ({where}): the factory must be a function returning TurbineParams")
            try:
                validate_params(f())
            except (TypeError, ValueError) as exc:
                raise ValueError(f"turbine {name!r} ({where}): {exc}") from None
        return f

    return _registrar(_TURBINES, "turbine", name, factory, replace, entry, lambda old, f: old is f)


def turbine_names() -> list:
    return sorted(_TURBINES)


def turbine(name_or_path, base_dir=None) -> TurbineParams:
    """A turbine by registered name (``"benchmark"``) or from a TOML/JSON file (``load_params``)."""
    if name_or_path in _TURBINES:
        return _TURBINES[name_or_path]()
    path = Path(name_or_path)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if path.suffix.lower() in (".toml", ".json"):
        return load_params(path)
    raise ValueError(f"unknown turbine {name_or_path!r}: registered {turbine_names()}, or a .toml/.json file")


# --------------------------------------------------------------------------------------------
# User code
# --------------------------------------------------------------------------------------------
def resolve(ref: str, what: str = "object"):
    """The object named ``"package.module:attribute"`` (the module imported)."""
    mod_name, _, attr = ref.partition(":")
    if not mod_name or not attr:
        raise ValueError(f"{what} {ref!r} must read \"package.module:Name\"")
    module = import_plugin(mod_name)
    try:
        obj = module
        for part in attr.split("."):
            obj = getattr(obj, part)
    except AttributeError:
        raise ValueError(f"{what} {ref!r}: module {mod_name!r} has no {attr!r}") from None
    return obj


class PluginError(ValueError):
    """User code failed: a plugin (or a class named ``"package.module:Class"``) raised on import or
    has a syntax error. The message is one line naming the plugin's file, the line and the error;
    ``user_traceback`` holds the plugin's own frames (its traceback, without jaxwind's import
    machinery), for the command line to print after the line, marked as the plugin's."""

    def __init__(self, message: str, user_traceback: str = ""):
        super().__init__(message)
        self.user_traceback = user_traceback

    def __reduce__(self):  # travels back from a Dask worker with its traceback text
        return (type(self), (str(self), self.user_traceback))


#: The files of the user code imported so far (resolved paths): a traceback through one of them is
#: the user's (``user_frames``).
_PLUGIN_FILES: set = set()
_JAXWIND_DIR = str(Path(__file__).resolve().parent)


def _is_user_file(filename: str) -> bool:
    """A source file of user code: a plugin's, or any file outside jaxwind and the Python
    installation (not the import machinery's ``<frozen ...>``)."""
    if not filename or filename.startswith("<"):
        return False
    try:
        f = str(Path(filename).resolve())
    except OSError:  # pragma: no cover
        return False
    if f in _PLUGIN_FILES:
        return True
    prefixes = {str(Path(p).resolve()) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix) if p}
    return not f.startswith(_JAXWIND_DIR) and not any(f.startswith(p + "/") for p in prefixes)


def user_frames(tb) -> list:
    """The frames of traceback ``tb`` (``traceback.FrameSummary``) that are user code, outermost first."""
    import traceback

    return [f for f in traceback.extract_tb(tb) if _is_user_file(f.filename)]


def format_user_traceback(exc: BaseException) -> str:
    """``exc``'s traceback through user code only (what a plugin's author needs), with the error."""
    import traceback

    frames = user_frames(exc.__traceback__)
    text = "".join(traceback.format_list(frames)) if frames else ""
    return text + "".join(traceback.format_exception_only(type(exc), exc))


def _plugin_failed(ref: str, path, exc: BaseException) -> PluginError:
    """The ``PluginError`` of plugin ``ref`` (file ``path`` if known) whose import raised ``exc``."""
    if isinstance(exc, SyntaxError):
        where = f"{exc.filename or path}, line {exc.lineno}"
        what = f"{type(exc).__name__}: {exc.msg}"
    else:
        frames = user_frames(exc.__traceback__)
        in_file = [f for f in frames if path is not None and Path(f.filename).resolve() == Path(path).resolve()]
        frame = (in_file or frames or [None])[-1]
        where = f"{frame.filename if path is None else path}, line {frame.lineno}" if frame else str(path or ref)
        what = f"{type(exc).__name__}: {exc}"
    return PluginError(f"plugin {ref!r} failed on import ({where}): {what}", format_user_traceback(exc))


def import_plugin(ref: str, base_dir=None):
    """Import user code: a module name (``mypkg.controllers``, found on ``sys.path`` or beside the
    study file in ``base_dir``) or a path to a ``.py`` file (imported as a module of its file's stem,
    so ``kind = "stem:Class"`` names its classes). Its import registers what it defines. An error
    raised by the plugin's own code (a syntax error included) becomes a ``PluginError`` naming its
    file and line."""
    if ref.endswith(".py"):
        path = Path(ref)
        if not path.is_absolute() and base_dir is not None:
            path = Path(base_dir) / path
        if path.is_dir():
            raise ValueError(f"plugin {ref!r}: {path} is a folder, not a .py file")
        if not path.is_file():
            raise ValueError(f"plugin {ref!r}: file {path} does not exist")
        for module in list(sys.modules.values()):  # already imported, by name or by path
            if getattr(module, "__file__", None) and Path(module.__file__).resolve() == path.resolve():
                return module
        name = path.stem if path.stem not in sys.modules else f"jaxwind_plugin_{path.stem}"
        spec = importlib.util.spec_from_file_location(name, path.resolve())
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        _PLUGIN_FILES.add(str(path.resolve()))
        try:
            spec.loader.exec_module(module)
        except Exception as exc:
            del sys.modules[name]
            raise _plugin_failed(ref, path, exc) from None
        return module
    if base_dir is not None and str(base_dir) not in sys.path:
        sys.path.insert(0, str(base_dir))
    try:
        module = importlib.import_module(ref)
    except ImportError as exc:
        if getattr(exc, "name", None) and (ref == exc.name or ref.startswith(exc.name + ".")):
            raise ValueError(f"plugin {ref!r} cannot be imported: {exc}") from None
        raise _plugin_failed(ref, None, exc) from None  # an import inside the plugin failed
    except Exception as exc:
        raise _plugin_failed(ref, None, exc) from None
    if getattr(module, "__file__", None):
        _PLUGIN_FILES.add(str(Path(module.__file__).resolve()))
    return module


def load_plugins(plugins: Sequence[str], base_dir=None) -> None:
    """Import every plugin of a study (in this process; the study runner does the same on each
    Dask worker before it builds anything)."""
    for ref in plugins:
        import_plugin(ref, base_dir)


# --------------------------------------------------------------------------------------------
# The built-in components
# --------------------------------------------------------------------------------------------
def _register_builtins() -> None:
    from .controllers import IBC, MFOPID, AdaptivePID, FixedPitch
    from .rosco import ROSCOPitch, rosco_from_table

    register_controller("fixed-pitch", FixedPitch)
    register_controller("rosco", ROSCOPitch, from_table=rosco_from_table)
    register_controller("ibc", IBC)
    register_controller("adaptive-pid", AdaptivePID, from_table=_adaptive_from_table)
    register_controller("mfo-pid", MFOPID)
    register_wind("spectral", _turbulent_builder("spectral"))
    register_wind("filter", _turbulent_builder("filter"))
    register_wind("files", _files_builder)
    register_turbine("benchmark", default_params)
    from .nrel5mw import nrel5mw_params, nrel5mw_rigid_params

    register_turbine("nrel5mw", nrel5mw_params)
    register_turbine("nrel5mw-rigid", nrel5mw_rigid_params)


_register_builtins()
