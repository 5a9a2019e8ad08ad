"""jaxwind: Monte Carlo stress tests of wind-turbine pitch controllers in JAX."""

from . import _startup

_startup.install()  # the command line: Ctrl-C while JAX imports ends it with one line

from ._pytree import pytree_dataclass, static_field
from .aerodynamics import FormulaRotor, TableRotor, load_rotor_table
from .controllers import IBC, MFOPID, AdaptivePID, Controller, FixedPitch, nussbaum
from .faults import FaultSpec, make_faults, no_faults, paper_faults, register_fault, stack_faults
from .parameters import TurbineParams, default_params, load_params, replace_params, validate_params
from .registry import (controller_kinds, register_controller, register_turbine, register_wind, turbine,
                       wind_models)
from .plant import PlantState
from .simulation import SimConfig, SimResult, simulate, use_cpu_devices
from .torque import TorqueController, full_load_torque, optimal_mode_gain
from .trim import (Trim, cut_in_wind_speed, operating_point, rated_wind_speed, trim_fixed_pitch,
                   trim_partial_load, trim_rated)
from .wind import (ConstantWind, FieldWind, FilterTurbulence, GustWind, KaimalTurbulence, SumWind, TimeSeriesWind,
                   disk_coherence, iec_eog, iec_eog_amplitude, iec_length_scale, iec_sigma, kaimal_psd,
                   iec_field_wind, load_wind_file, ramp_wind, step_wind, turbsim_field_wind, turbulent_wind)

from ._version import __version__

__all__ = [
    "AdaptivePID", "MFOPID", "nussbaum",
    "ConstantWind", "FaultSpec", "FieldWind", "turbsim_field_wind", "iec_field_wind", "FilterTurbulence", "FixedPitch", "FormulaRotor", "GustWind", "IBC",
    "KaimalTurbulence", "PlantState", "SimConfig", "SimResult", "SumWind", "TableRotor", "TimeSeriesWind",
    "Trim", "TurbineParams", "default_params", "disk_coherence", "full_load_torque", "iec_eog",
    "iec_eog_amplitude", "iec_length_scale", "iec_sigma", "kaimal_psd", "load_rotor_table", "load_wind_file",
    "make_faults", "no_faults", "paper_faults", "ramp_wind", "replace_params", "simulate", "stack_faults",
    "step_wind", "trim_fixed_pitch", "trim_rated", "turbulent_wind", "use_cpu_devices", "validate_params",
    "rated_wind_speed", "TorqueController", "optimal_mode_gain", "cut_in_wind_speed", "operating_point",
    "trim_partial_load", "pytree_dataclass", "static_field",
    "Controller", "controller_kinds", "load_params", "load_study", "register_controller", "register_fault",
    "register_turbine", "register_wind", "run_study", "turbine", "wind_models",
]


def load_study(path):
    """Read and validate a study file (``jaxwind.study.load_study``)."""
    from .study import load_study as _load

    return _load(path)


def run_study(study, out, **kwargs):
    """Run or resume a study into a folder (``jaxwind.study.run_study``)."""
    from .study import run_study as _run

    return _run(study, out, **kwargs)
