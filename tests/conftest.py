"""Shared fixtures. The test process runs the arm too, so MJX's CPU XLA flag is set first,
before jax initialises (``vger_jax._env``; a policy-only process goes without it)."""

import vger_jax  # noqa: F401  (must precede any jax import in the tests)
from vger_jax._env import configure_xla_flags

configure_xla_flags(arm=True)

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
