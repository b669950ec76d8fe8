"""Outcome metrics (speed, SCT): :mod:`compassgait.metrics`, a leaf module that the model-side
layers (mdp/, optimize/) import; this name stays for the analysis layer's readers."""

from compassgait.metrics import NORMALIZATIONS, THESIS_SCT_MASS_KG, sct, sct_mass_kg, speed

__all__ = ["NORMALIZATIONS", "THESIS_SCT_MASS_KG", "sct", "sct_mass_kg", "speed"]
