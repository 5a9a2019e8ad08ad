"""jaxwind: Monte Carlo stress tests of wind-turbine pitch controllers in JAX."""

from importlib.metadata import PackageNotFoundError, version as _version

from .aerodynamics import FormulaRotor, TableRotor, load_rotor_table
from .controllers import IBC, FixedPitch, full_load_torque
from .faults import FaultSpec, make_faults, no_faults, paper_faults, stack_faults
from .parameters import TurbineParams, default_params, replace_params, validate_params
from .plant import PlantState
from .simulation import SimConfig, SimResult, simulate
from .trim import Trim, trim_fixed_pitch, trim_rated
from .wind import ConstantWind, SumWind, TimeSeriesWind, load_wind_file, ramp_wind, step_wind

try:
    __version__ = _version("jaxwind")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

__all__ = [
    "ConstantWind", "FaultSpec", "FixedPitch", "FormulaRotor", "IBC", "PlantState", "SimConfig",
    "SimResult", "SumWind", "TableRotor", "TimeSeriesWind", "Trim", "TurbineParams",
    "default_params", "full_load_torque", "load_rotor_table", "load_wind_file", "make_faults",
    "no_faults", "paper_faults", "ramp_wind", "replace_params", "simulate", "stack_faults",
    "step_wind", "trim_fixed_pitch", "trim_rated", "validate_params",
]
