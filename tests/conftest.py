"""Test configuration: float64 everywhere (the library's default precision policy), and a
derandomised hypothesis profile so every run draws the same examples (no unseeded RNG in CI).

``HYPOTHESIS_PROFILE=dev`` selects the ordinary randomised search for local bug hunting.
"""

import os

import jax
import pytest
from hypothesis import settings

jax.config.update("jax_enable_x64", True)

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module: the suite compiles hundreds of
    step programs in one process, and keeping them all resident only grows its memory (one
    suite run, sharing the machine with a 9 GiB job, died in an XLA compile late in the run)."""
    yield
    jax.clear_caches()
