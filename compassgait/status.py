"""Named status codes of one step at one terrain height (in the spirit of diffrax's RESULTS).

:func:`compassgait.step.step` returns ``status [K]`` (int32), one code per terrain height;
``fallen`` is derived from it (``status != CROSSED``). Codes are plain integers so they live in
arrays, tables and JSON; :func:`name` turns one into its label.

Priority when several apply to one height (the first that applies wins):
``NONPHYSICAL_INPUT`` > ``OVERSPEED`` on a swing that ended without a crossing (a hip-down or
time-out whose end state is too fast or not finite is a numerical blow-up, not a fall) >
``HIP_DOWN`` / ``TIMED_OUT`` > the non-physical-outcome checks of a crossing in the order
``STANCE_LIFTOFF``, ``FOOT_BELOW_TERRAIN``, ``OVERSPEED``, ``NONPOSITIVE_STEP`` > ``CROSSED``.

A non-physical outcome (codes 4-7) means the swing reached a crossing, but its next state is not
a physical forward step. Such heights are reported like falls: ``next_state`` and ``distance``
are 0 and the energy is clamped to a finite value (see :class:`compassgait.step.StepOutcome`).
"""

from __future__ import annotations

import numpy as np

CROSSED = 0
"""Success: the swing foot crossed the terrain height ahead of the stance foot in time."""
HIP_DOWN = 1
"""The hip reached (or started at/below) the terrain height before the crossing: a fall."""
TIMED_OUT = 2
"""No crossing within ``ModelParams.max_step_time``: a fall."""
NONPHYSICAL_INPUT = 3
"""The input Poincaré state is not physical (feet more than 2 L apart, leading foot not ahead,
or non-finite); every height gets this code."""
NONPOSITIVE_STEP = 4
"""Non-physical outcome: the next step length X2 is <= 0 (or not finite)."""
OVERSPEED = 5
"""Non-physical outcome: a joint rate at the step's end (crossing, hip down or time limit) exceeds
:data:`compassgait.step.MAX_JOINT_RATE_RADPS` (or the state or energy is not finite)."""
FOOT_BELOW_TERRAIN = 6
"""Non-physical outcome: before the crossing, the swing foot was ahead of the scuff zone and more
than :data:`compassgait.step.FOOT_PENETRATION_TOL_M` below the lower of the stance ground (0) and
the landing height."""
STANCE_LIFTOFF = 7
"""Non-physical outcome: before the crossing, the ground's normal force on the stance foot was
negative (the stance foot would lift off). Only checked with ``ModelParams(check_liftoff=True)``:
the thesis's model pins the stance foot, and its walking steps would all fail the check."""

RECROSSED = 8
"""Appendix mechanics only (``recross_falls``): the swing foot crossed this height more than once
within the window, which the appendix counts as a fall."""

NOT_CONVERGED = 9
"""Appendix ``"goa"`` variant only: the swing crossed, but the controller never converged
(|alpha - alpha_des| < 1 deg and |alpha_dot| < 5 deg/s) before it, which ``StepToStepGOA.m``
counts as a fall."""

NAMES = ("crossed", "hip_down", "timed_out", "nonphysical_input", "nonpositive_step",
         "overspeed", "foot_below_terrain", "stance_liftoff", "recrossed", "not_converged")
"""Label of each code (index = code)."""
FALL_CODES = (HIP_DOWN, TIMED_OUT, RECROSSED)
"""The swing ended without a crossing."""
NONPHYSICAL_OUTCOME_CODES = (NONPOSITIVE_STEP, OVERSPEED, FOOT_BELOW_TERRAIN, STANCE_LIFTOFF)
"""The swing crossed, but the result is not a physical forward step."""


def name(code) -> str:
    """Label of one status code (``ValueError`` for an unknown code)."""
    c = int(code)
    if not 0 <= c < len(NAMES):
        raise ValueError(f"status code {code}: must lie in [0, {len(NAMES) - 1}]")
    return NAMES[c]


def counts(status) -> dict[str, int]:
    """How often each named code occurs in an array of codes (zero counts omitted)."""
    s = np.asarray(status).ravel()
    return {NAMES[c]: int(np.sum(s == c)) for c in range(len(NAMES)) if np.any(s == c)}


def is_nonphysical_outcome(status):
    """Elementwise: the code is one of :data:`NONPHYSICAL_OUTCOME_CODES` (works on jnp/np)."""
    return (status >= NONPOSITIVE_STEP) & (status <= STANCE_LIFTOFF)


__all__ = ["CROSSED", "FALL_CODES", "FOOT_BELOW_TERRAIN", "HIP_DOWN", "NAMES",
           "NONPHYSICAL_INPUT", "NONPHYSICAL_OUTCOME_CODES", "NONPOSITIVE_STEP", "NOT_CONVERGED",
           "OVERSPEED",
           "RECROSSED", "STANCE_LIFTOFF", "TIMED_OUT", "counts", "is_nonphysical_outcome", "name"]
