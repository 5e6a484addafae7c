"""Shared fixtures. Importing vger_jax first sets the CPU XLA flag before jax initialises."""

import vger_jax  # noqa: F401  (must precede any jax import in the tests)

import jax
import numpy as np
import pytest


@pytest.fixture
def x64():
    """Runs the test with float64 enabled (finite-difference and reference checks)."""
    with jax.enable_x64(True):
        yield


@pytest.fixture
def rng():
    return np.random.default_rng(0)
