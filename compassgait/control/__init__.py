"""Controllers (thesis chapters 2-4 and beyond): :mod:`.base` the controller protocol
(:class:`Controller`: ``alpha_des``, ``impulse`` and ``torque(alpha, alpha_dot, t)``),
:mod:`.action` the thesis's gain-scheduled PD action with its push-off impulse (an immutable
pytree, SI units; the default), :mod:`.feedback` a linear state feedback and a time-indexed
torque profile, :mod:`.heuristic` the tradeoff-conducive heuristic (Eq. 4.1-4.3) and the
action sets of chapters 5-6."""

from compassgait.control.action import Action, control_torque, stack_actions
from compassgait.control.base import (
    Controller,
    check_controller,
    controller_identity,
    controller_type_name,
    num_controllers,
    select,
    stack_controllers,
)
from compassgait.control.feedback import LinearFeedback, TorqueProfile

__all__ = [
    "Action", "Controller", "LinearFeedback", "TorqueProfile", "check_controller",
    "control_torque", "controller_identity", "controller_type_name", "num_controllers",
    "select", "stack_actions", "stack_controllers",
]
