"""The thesis's printed numbers, in the units it prints them, and their one-time conversion.

This is the only module where degree-based tables and per-degree gains appear. Everything it
exports through a function is in SI units and radians; the raw tables (``*_DEG`` names) are
kept so that reports can quote the thesis verbatim.

Equation and table numbers refer to the thesis (see ``docs/model.md``).
"""

from __future__ import annotations

import numpy as np

DEG = np.pi / 180.0
"""Radians per degree."""
PER_DEG_TO_SI = 180.0 / np.pi
"""Factor from a per-degree gain (N·m/deg, N·m·s/deg) to SI (N·m/rad, N·m·s/rad)."""

# --- Controller (digest §3, Fig. 4.12) -------------------------------------------------------
SECTOR_BOUNDS = (-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0)
"""Gain-schedule sector boundaries on r = alpha / alpha_des (10 sectors)."""

RAMPED_KP_PER_DEG = (
    3.217524076, 2.854678338, 3.476241818, 3.823100867, 3.871491193,
    4.046413024, 4.290005978, 4.634429007, 4.844104976, 5.049151904,
)
"""Mean 'ramped' proportional gain profile of Fig. 4.12 [N·m/deg]."""
RAMPED_KD_PER_DEG = (
    1.486095457, 1.045793855, 1.085561499, 0.993975082, 0.903970409,
    0.804858655, 0.695194153, 0.460624279, 0.228208339, 0.752267483,
)
"""Mean 'ramped' derivative gain profile of Fig. 4.12 [N·m·s/deg]."""
FLAT_KP_PER_DEG = tuple([float(np.mean(RAMPED_KP_PER_DEG))] * 10)
"""Flat profile: the ramped profile's mean KP in every sector [N·m/deg]."""
FLAT_KD_PER_DEG = tuple([float(np.mean(RAMPED_KD_PER_DEG))] * 10)
"""Flat profile: the ramped profile's mean KD in every sector [N·m·s/deg]."""

ROBUSTNESS_PD = {"kp_per_deg": 10.0, "kd_per_deg": 1.0, "impulse": 2.0,
                 "sector_bounds": (-1.0, 1.0)}
"""Chapter 5's plain PD controller (3 sectors, equal gains)."""

# --- Genetic algorithm (Table 3.1, 3.2) --------------------------------------------------------
GA_MUTATION_STD = {"impulse": 0.125, "kp": 0.125, "kd": 0.05}
"""Table 3.1 mutation standard deviations (impulse N·s, gains per degree)."""
GA_INITIAL = {"impulse": 4.0, "kp": 5.0, "kd": 0.5}
GA_BOUNDS = {"impulse": (0.0, 7.0), "kp": (0.0, 20.0), "kd": (0.0, 5.0)}
GA_OFFSPRING = 50
GA_STATE_BOX_THESIS_UNITS = {
    "x1_m": (0.0, 0.0), "x2_m": (0.449, 0.451),
    "x3_degps": (-61.0, -59.0), "x4_degps": (-1.0, 1.0),
    "alpha_des_deg": 25.0, "terrain_m": 0.0,
}
"""Table 3.2 test-state box, thesis units."""

# --- Single test states (Tables 4.1, 4.3, 6.1): (X1 m, X2 m, X3 deg/s, X4 deg/s) ------------
TABLE_4_1 = {"state": (0.0, 0.45, -60.0, 0.0), "alpha_des_deg": 25.0, "terrain_m": 0.0}
TABLE_4_3 = {"state": (0.05, 0.55, -30.0, 0.0), "alpha_des_deg": 20.0, "terrain_m": 0.0}
TABLE_6_1 = {"state": (0.0, 0.46, -70.0, 0.0), "alpha_des_deg": 27.5, "terrain_m": 0.01}
WALK_START_STATE = (0.0, 0.46, -70.0, 0.0)
"""Start state of the chapter-6 walks (thesis units)."""

# --- Heuristic (Eq. 4.1-4.3, Tables 4.2, 6.2) ------------------------------------------------
TABLE_4_2_START_BOUNDS = (3.0, 3.4, 1.0, 1.4, 0.8, 1.2)
"""Tuner start (bI1, bI2, bP1, bP2, bD1, bD2): impulse N·s, gain scalings dimensionless."""
TABLE_4_2_DELTAS = (0.125, 0.125, 0.125, 0.125, 0.05, 0.05)
TABLE_6_2_BOUNDS = (1.75, 6.27, 0.75, 2.29, 0.90, 1.35)
"""Printed heuristic bounds of the walking experiment."""

# --- Discretisation (Table 5.1) ----------------------------------------------------------------
TERRAIN_HEIGHTS_M = (0.05, 0.04, 0.03, 0.025, 0.02, 0.015, 0.01, 0.005, 0.0,
                     -0.005, -0.01, -0.015, -0.02, -0.025, -0.03, -0.04, -0.05)
GRID_X1_M = (-0.1, -0.05, -0.04, -0.03, -0.025, -0.02, -0.015, -0.01, -0.005, 0.0,
             0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.1)
GRID_X2_M = tuple(np.round(np.arange(0.16, 0.7 + 1e-9, 0.06), 10).tolist())
GRID_X3_DEGPS = tuple(np.arange(-140.0, 0.0 + 1e-9, 10.0).tolist())
GRID_X4_DEGPS = tuple(np.arange(-20.0, 20.0 + 1e-9, 5.0).tolist())
STEP_SIZES_DEG = tuple(np.linspace(15.0, 40.0, 9).tolist())
"""The 9 step sizes (the text's '15:2.78:40' is a typo for linspace(15, 40, 9))."""
APPENDIX_STEP_SIZES_DEG = tuple(np.linspace(27.5, 40.0, 3).tolist())
"""The 3 step sizes of the appendix's walking-table script (linspace(27.5, 40, 3)), where the
text's Table 6.3 lists 9: the appendix's own choice, for measuring what it changes."""
HEURISTIC_WEIGHTS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)

# --- Value iteration (ch. 5-6) -----------------------------------------------------------------
GAMMA = 0.9
TRADEOFF_WEIGHTS = (1.0, 1.25, 0.0325)
"""(W_R, W_E, W_S) of the walking experiment (Eq. 6.1)."""
WALK_SIGMA_M = 0.01
ROUGHNESS_SWEEP_M = (0.00375, 0.0125)
MFPT_CHECK_EVERY_STEPS = 10_000
"""Learning steps between the MFPT checks of the thesis's convergence rule for Fig. 5.6 (§5.4:
"the MFPT calculated every 10,000 steps")."""
MFPT_STOP_CHECKS = 3
"""Successive MFPT checks that must agree for the rule to call learning converged."""
MFPT_STOP_REL_TOL = 0.05
"""Largest spread of those checks, relative to their smallest ("varied by less than 5%")."""


def state_si(state_thesis_units) -> np.ndarray:
    """(X1 m, X2 m, X3 deg/s, X4 deg/s) -> SI Poincaré state [4] (m, m, rad/s, rad/s)."""
    s = np.asarray(state_thesis_units, dtype=np.float64)
    if s.shape[-1] != 4:
        raise ValueError(f"state: expected last dimension 4, got shape {s.shape}")
    return s * np.array([1.0, 1.0, DEG, DEG])


def state_thesis_units(state_si_) -> np.ndarray:
    """SI Poincaré state -> (X1 m, X2 m, X3 deg/s, X4 deg/s)."""
    s = np.asarray(state_si_, dtype=np.float64)
    return s * np.array([1.0, 1.0, 1.0 / DEG, 1.0 / DEG])


def gains_si(per_deg) -> np.ndarray:
    """Per-degree gains (N·m/deg or N·m·s/deg) -> SI (per radian)."""
    return np.asarray(per_deg, dtype=np.float64) * PER_DEG_TO_SI


def grid_axes_si() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Table 5.1 state axes in SI (m, m, rad/s, rad/s)."""
    return (np.array(GRID_X1_M), np.array(GRID_X2_M),
            np.array(GRID_X3_DEGPS) * DEG, np.array(GRID_X4_DEGPS) * DEG)


def step_sizes_rad() -> np.ndarray:
    """The 9 step sizes alpha_des [rad]."""
    return np.array(STEP_SIZES_DEG) * DEG


__all__ = [
    "APPENDIX_STEP_SIZES_DEG", "DEG", "FLAT_KD_PER_DEG", "FLAT_KP_PER_DEG", "GAMMA",
    "GA_BOUNDS", "GA_INITIAL", "GA_MUTATION_STD", "GA_OFFSPRING", "GA_STATE_BOX_THESIS_UNITS",
    "GRID_X1_M", "GRID_X2_M", "GRID_X3_DEGPS", "GRID_X4_DEGPS", "HEURISTIC_WEIGHTS",
    "MFPT_CHECK_EVERY_STEPS", "MFPT_STOP_CHECKS", "MFPT_STOP_REL_TOL", "PER_DEG_TO_SI",
    "RAMPED_KD_PER_DEG", "RAMPED_KP_PER_DEG", "ROBUSTNESS_PD", "ROUGHNESS_SWEEP_M",
    "SECTOR_BOUNDS", "STEP_SIZES_DEG", "TABLE_4_1", "TABLE_4_2_DELTAS",
    "TABLE_4_2_START_BOUNDS", "TABLE_4_3", "TABLE_6_1", "TABLE_6_2_BOUNDS",
    "TERRAIN_HEIGHTS_M", "TRADEOFF_WEIGHTS", "WALK_SIGMA_M", "WALK_START_STATE", "gains_si",
    "grid_axes_si", "state_si", "state_thesis_units", "step_sizes_rad",
]
