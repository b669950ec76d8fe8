"""compassgait: JAX-vectorised compass-gait walking on stochastically varying terrain.

The core is one pure step-to-step transfer function, :func:`step`: Poincaré state + action +
K terrain heights -> next states, falls, distance, time and energy for every height.
"""

from compassgait.control.action import Action, control_torque, stack_actions
from compassgait.model.dynamics import dynamics, mechanical_energy
from compassgait.model.impact import ImpactResult, impact
from compassgait.model.kinematics import joint_state, section_state
from compassgait.model.params import ModelParams, stack_params
from compassgait.step import StepOutcome, SwingOutcome, step, step_unchecked, swing

__version__ = "0.1.0"

__all__ = [
    "Action", "ImpactResult", "ModelParams", "StepOutcome", "SwingOutcome", "__version__",
    "control_torque", "dynamics", "impact", "joint_state", "mechanical_energy",
    "section_state", "stack_actions", "stack_params", "step", "step_unchecked", "swing",
]
