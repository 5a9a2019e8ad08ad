"""Studies: a study file, its sample table, scenario building and the chunk runner.

- ``distributions``: the randomised inputs' distributions;
- ``schema``: the study file (``load_study``), every table parsed and validated in one place;
- ``sampling``: the sample table (``sample_inputs``);
- ``scenario``: rows -> what ``simulate`` takes (``build_inputs``, ``sim_config``);
- ``runner``: chunked, verified, resumable execution (``run_study``, ``collect_results``);
- ``cluster``: the same chunks on a Dask cluster.
"""

from .distributions import Distribution, parse_distribution
from .runner import collect_results, compute_chunk, run_study, simulate_rows
from .sampling import sample_inputs
from .scenario import ChunkInputs, build_inputs, sim_config, turbine_params
from .schema import (INPUTS, ControllerSpec, SobolSpec, Study, SweepSpec, load_study, parse_study, read_toml,
                     threshold_figures)

__all__ = ["ChunkInputs", "ControllerSpec", "Distribution", "INPUTS", "SobolSpec", "Study", "SweepSpec",
           "build_inputs", "collect_results", "compute_chunk", "load_study", "parse_distribution", "parse_study",
           "read_toml", "run_study", "sample_inputs", "sim_config", "simulate_rows", "threshold_figures",
           "turbine_params"]
