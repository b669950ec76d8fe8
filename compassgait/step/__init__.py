"""The step-to-step transfer function: Poincaré state + action + K terrain heights -> outcome.

:func:`step` (checked, jitted) and :func:`step_unchecked` (the traced core) live in
:mod:`compassgait.step.core`, with the swing's init / update / finalize pieces the pooled
evaluators reuse. The outcome and carry types are :mod:`compassgait.step.carry`, the per-height
bit masks :mod:`compassgait.step.bits`, and the appendix code's swing variants and output
switches :mod:`compassgait.step.appendix`. This module re-exports the public names, so
``from compassgait.step import step_unchecked`` keeps working.
"""

from compassgait.step.bits import WORD_BITS, all_bits, n_words, pack_tests, unpack_bits
from compassgait.step.carry import (
    CONVERGENCE_ANGLE_TOL_RAD,
    CONVERGENCE_RATE_TOL_RADPS,
    FOOT_PENETRATION_TOL_M,
    MAX_JOINT_RATE_RADPS,
    StepOutcome,
    SwingCarry,
    SwingOutcome,
    VariantCarry,
    params_recross,
    step_energy,
    swing_status,
    updates_needed,
)
from compassgait.step.core import (
    stance_normal_force,
    step,
    step_unchecked,
    swing,
    swing_finalize,
    swing_init,
    swing_pending,
    swing_unchecked,
    swing_update,
)

__all__ = [
    "CONVERGENCE_ANGLE_TOL_RAD", "CONVERGENCE_RATE_TOL_RADPS", "FOOT_PENETRATION_TOL_M",
    "MAX_JOINT_RATE_RADPS", "StepOutcome", "SwingCarry", "SwingOutcome", "VariantCarry",
    "WORD_BITS", "all_bits", "n_words", "pack_tests", "params_recross", "stance_normal_force",
    "step", "step_energy", "step_unchecked", "swing", "swing_finalize", "swing_init",
    "swing_pending", "swing_status", "swing_unchecked", "swing_update", "unpack_bits",
    "updates_needed",
]
