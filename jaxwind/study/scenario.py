"""From a study and rows of its sample table to what ``jaxwind.simulate`` takes: the pitch
controller (with per-turbine design values), the torque controller, the turbine (with per-turbine
parameters), the wind (by the study's registered wind model) and the faults (by the registered
fault kinds); ``sim_config`` (the ``SimConfig`` of the study) is defined with the study schema,
which checks it when a study is read."""

from __future__ import annotations

from typing import Any, NamedTuple

import pandas as pd

from .. import registry
from ..faults import faults_from_columns
from ..parameters import default_params, replace_params
from .schema import TURBINE_PREFIX, ControllerSpec, Study, sim_config  # noqa: F401 (sim_config: public here too)


class ChunkInputs(NamedTuple):
    """The arguments of ``simulate`` for a batch of rows (per-turbine leaves of shape ``(n,)``)."""

    controller: Any
    torque: Any
    wind: Any
    faults: Any
    params: Any  # TurbineParams, or None for the default turbine


def turbine_params(study: Study, rows: pd.DataFrame):
    """The turbine of ``rows``: the study's ``[turbine]`` with the randomised parameters per turbine
    (``None`` when the study keeps the default turbine)."""
    params = study.turbine_params()
    cols = {k[len(TURBINE_PREFIX):]: rows[k].to_numpy(float) for k in rows.columns if k.startswith(TURBINE_PREFIX)}
    if cols:
        params = replace_params(default_params() if params is None else params, cols)
    return params


def build_inputs(study: Study, rows: pd.DataFrame, spec: ControllerSpec) -> ChunkInputs:
    """Pitch controller, torque controller, wind, faults and turbine of ``rows`` for controller
    ``spec`` (every per-turbine leaf of shape ``(len(rows),)``)."""
    registry.load_plugins(study.plugins, study.plugin_dir)
    params = turbine_params(study, rows)
    wind = registry.wind_entry(study.wind_model).build(
        rows, default_params() if params is None else params,
        {"rotor_average": study.rotor_average, "wind_folder": study.wind_folder})
    faults = faults_from_columns({k: rows[k].to_numpy() for k in rows.columns}, len(rows))
    fields = set(registry.design_ranges(spec.cls))
    design = {k: rows[k].to_numpy(float) for k in study.design if k in fields and k in rows}
    return ChunkInputs(spec.build(**design), study.torque_controller(), wind, faults, params)
