"""Tests compare against references in float64; the fast path is tested in float32 explicitly.

One persistent JAX compilation cache per test run: the first process of a run (the xdist controller,
or the only process with ``-n 0``) makes a fresh temporary folder and names it in the environment, so
the xdist workers, the ``jaxwind`` subprocesses of the CLI tests and the Dask workers all share it;
a program that one of them compiled is loaded, not compiled again, by the others. The folder is new
for every run (CI's clean clone and a local run cost the same) and removed at the end; the tests never
write into the user's own cache (``~/.cache/jaxwind``)."""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_ENABLE_X64", "1")

_CACHE_ENV = "JAXWIND_TEST_RUN_CACHE"
if not os.environ.get(_CACHE_ENV):  # the run's first process: it owns (and removes) the folder
    os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="jaxwind-test-xla-cache-")
    atexit.register(shutil.rmtree, os.environ[_CACHE_ENV], True)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxwind.study.cluster import host_tag  # noqa: E402

_RUN_CACHE = os.environ[_CACHE_ENV]
# the studies' own cache (jaxwind.study.runner.use_compilation_cache) and JAX's are the same folder
# (use_compilation_cache adds the CPU-kind sub-folder, so that is the folder JAX is given here too)
os.environ["JAXWIND_COMPILATION_CACHE"] = _RUN_CACHE
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.join(_RUN_CACHE, host_tag())
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"  # the subprocesses read these two
# jaxlib 0.10.1 logs two C++ error lines on every CPU cache load (jax-ml/jax#38445, the entry is used
# all the same); they would be read as the subprocesses' own stderr lines by the CLI tests
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import pytest  # noqa: E402

from pathlib import Path  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data():
    """The real aerodynamic tables shipped beside the repository (test data only)."""
    if not DATA.is_dir():
        pytest.skip("../shared/data is not present beside this checkout")
    return DATA


# The longest modules first (their CPU time measured on the 2-core machine, summed over their tests;
# pyproject's --no-loadscope-reorder keeps this order): with whole modules per worker (--dist loadfile),
# a long module that starts last would leave one worker idle while the other finishes it. Every module
# of more than about 10 s is named; the rest follow in file order.
_LONGEST_FIRST = ("test_tuning.py", "test_docs.py", "test_dask.py", "test_engine.py", "test_controllers.py",
                  "test_sensitivity.py", "test_gradient_modes.py", "test_montecarlo.py", "test_sharding.py",
                  "test_wind.py", "test_cli.py", "test_stopping.py", "test_fault_kinds.py", "test_modes.py",
                  "test_scheduled_ibc.py", "test_rotor_sampling.py", "test_tuning_gradient.py", "test_adaptive_variants.py",
                  "test_tune_clip.py", "test_blade_modes.py", "test_user_fault_plugin.py", "test_tune_dlc.py", "test_plant.py",
                  "test_registry.py", "test_rosco_files.py", "test_torque.py", "test_openfast.py",
                  "test_tune_smoothing.py", "test_adaptive_fast_diagnostics.py", "test_rosco_compare.py",
                  "test_adaptive_ablation.py", "test_runner.py", "test_report_trust.py", "test_report.py",
                  "test_rosco.py", "test_reference.py", "test_errors_26.py", "test_readme.py", "test_provenance.py",
                  "test_study_reuse.py", "test_failure_endpoint.py", "test_reference_numba.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a module keeps its order
