"""Tests compare against references in float64; the fast path is tested in float32 explicitly."""

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402

from pathlib import Path  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data():
    """The real aerodynamic tables shipped beside the repository (test data only)."""
    if not DATA.is_dir():
        pytest.skip("../shared/data is not present beside this checkout")
    return DATA
