"""Test configuration: float64 everywhere (the library's default precision policy), and a
derandomised hypothesis profile so every run draws the same examples (no unseeded RNG in CI).

``HYPOTHESIS_PROFILE=dev`` selects the ordinary randomised search for local bug hunting.
"""

import os

import jax
from hypothesis import settings

jax.config.update("jax_enable_x64", True)

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
