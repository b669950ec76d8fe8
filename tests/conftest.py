"""Test configuration: float64 everywhere (the library's default precision policy)."""

import jax

jax.config.update("jax_enable_x64", True)
