"""Outcome metrics: speed and specific cost of transport (SCT)."""

from __future__ import annotations

import jax.numpy as jnp

from compassgait.model.params import ModelParams

THESIS_SCT_MASS_KG = 3.0
"""The appendix divides energy by 3·g·D (its figures use this normalisation)."""
NORMALIZATIONS = ("total_mass", "thesis_3g")


def speed(distance, duration):
    """Mean speed D / t [m/s]; 0 where duration is 0 (fallen steps carry no speed)."""
    distance, duration = jnp.asarray(distance), jnp.asarray(duration)
    safe = jnp.where(duration > 0, duration, 1.0)
    return jnp.where(duration > 0, distance / safe, 0.0)


def sct_mass_kg(params: ModelParams | None = None, normalization: str = "total_mass"):
    """The mass M [kg] of the SCT E / (M g D): the total mass 2 m + m_h (``"total_mass"``, the
    project's choice) or the appendix's 3 kg (``"thesis_3g"``). The one SCT normalisation used by
    the tuner, the walks and the learning loop."""
    if normalization not in NORMALIZATIONS:
        raise ValueError(f"normalization={normalization!r}: must be one of {NORMALIZATIONS}")
    params = ModelParams() if params is None else params
    return params.total_mass if normalization == "total_mass" else THESIS_SCT_MASS_KG


def sct(energy, distance, params: ModelParams | None = None, normalization: str = "total_mass"):
    """Specific cost of transport E / (M g D).

    ``normalization="total_mass"`` uses M = 2 m + m_h (6 kg by default; the project's choice);
    ``"thesis_3g"`` uses M = 3 kg as the appendix does (its reported SCTs are 2x ours).
    Returns +inf where D <= 0 (no distance, infinite cost per metre).
    """
    mass = sct_mass_kg(params, normalization)
    params = ModelParams() if params is None else params
    energy, distance = jnp.asarray(energy), jnp.asarray(distance)
    denom = mass * params.gravity * distance
    safe = jnp.where(distance > 0, denom, 1.0)
    return jnp.where(distance > 0, energy / safe, jnp.inf)

__all__ = ["NORMALIZATIONS", "THESIS_SCT_MASS_KG", "sct", "sct_mass_kg", "speed"]
