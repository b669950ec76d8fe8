"""compassgait: JAX-vectorised compass-gait walking on stochastically varying terrain.

The core is one pure step-to-step transfer function, :func:`step`: Poincaré state + action +
K terrain heights -> next states, falls, distance, time and energy for every height.

The public names below are imported on first use (PEP 562), so ``import compassgait`` (and the
``compassgait`` command's ``--help``, ``--version`` and argument errors) does not import JAX;
``compassgait.step`` is the function, as ``from compassgait import step`` gives it. A new
public name is one entry of ``_EXPORTS`` (name -> defining module) and of ``__all__``.
"""

import importlib
import importlib.util
import types
from typing import TYPE_CHECKING

from compassgait._version import __version__

if TYPE_CHECKING:  # the same names for static tools (type checkers, the API docs)
    from compassgait import terrain, thesis
    from compassgait.analysis.walks import operating_points, walk_summary
    from compassgait.batch import step_batch
    from compassgait.closed_loop import ClosedLoopResult, closed_loop_walks, run_closed_loop
    from compassgait.control.action import Action, control_torque, stack_actions
    from compassgait.control.base import Controller, stack_controllers
    from compassgait.control.feedback import LinearFeedback, TorqueProfile
    from compassgait.control.heuristic import (
        heuristic_action,
        heuristic_actions,
        robustness_actions,
    )
    from compassgait.evaluate import EvaluationResult, PolicyEvaluation, evaluate_policy
    from compassgait.mdp import Grid, TransitionTable, build_table, load_table
    from compassgait.mdp.chain import PolicyChain
    from compassgait.mdp.costs import robustness_cost, tradeoff_cost
    from compassgait.mdp.learning import async_value_iteration, learn_on_trajectory
    from compassgait.mdp.mfpt import MFPTResult, mfpt
    from compassgait.mdp.value_iteration import VIResult, solve_weights, value_iteration
    from compassgait.mdp.walk import WalkStats, chain_walks, walk
    from compassgait.model.appendix import AppendixMechanics
    from compassgait.model.dynamics import dynamics, mechanical_energy
    from compassgait.model.impact import ImpactResult, impact
    from compassgait.model.kinematics import joint_state, section_state
    from compassgait.model.params import ModelParams, stack_params
    from compassgait.optimize.ga import GAConfig, run_ga, run_many, sweep
    from compassgait.optimize.tuner import descend, gradient_tune, tradeoff_metric
    from compassgait.policy import Policy, load_policy, save_policy
    from compassgait.step import StepOutcome, SwingOutcome, step, step_unchecked, swing
    from compassgait.trajectory import step_trajectory

_EXPORTS = {
    "terrain": "compassgait.terrain",  # submodules exported as modules
    "thesis": "compassgait.thesis",
    "operating_points": "compassgait.analysis.walks",
    "walk_summary": "compassgait.analysis.walks",
    "step_batch": "compassgait.batch",
    "closed_loop_walks": "compassgait.closed_loop",
    "ClosedLoopResult": "compassgait.closed_loop",
    "run_closed_loop": "compassgait.closed_loop",
    "Action": "compassgait.control.action",
    "control_torque": "compassgait.control.action",
    "stack_actions": "compassgait.control.action",
    "Controller": "compassgait.control.base",
    "stack_controllers": "compassgait.control.base",
    "LinearFeedback": "compassgait.control.feedback",
    "TorqueProfile": "compassgait.control.feedback",
    "Policy": "compassgait.policy",
    "EvaluationResult": "compassgait.evaluate",
    "PolicyEvaluation": "compassgait.evaluate",
    "evaluate_policy": "compassgait.evaluate",
    "MFPTResult": "compassgait.mdp.mfpt",
    "PolicyChain": "compassgait.mdp.chain",
    "VIResult": "compassgait.mdp.value_iteration",
    "WalkStats": "compassgait.mdp.walk",
    "load_policy": "compassgait.policy",
    "save_policy": "compassgait.policy",
    "heuristic_action": "compassgait.control.heuristic",
    "heuristic_actions": "compassgait.control.heuristic",
    "robustness_actions": "compassgait.control.heuristic",
    "Grid": "compassgait.mdp",
    "TransitionTable": "compassgait.mdp",
    "build_table": "compassgait.mdp",
    "load_table": "compassgait.mdp",
    "robustness_cost": "compassgait.mdp.costs",
    "tradeoff_cost": "compassgait.mdp.costs",
    "async_value_iteration": "compassgait.mdp.learning",
    "learn_on_trajectory": "compassgait.mdp.learning",
    "mfpt": "compassgait.mdp.mfpt",
    "solve_weights": "compassgait.mdp.value_iteration",
    "value_iteration": "compassgait.mdp.value_iteration",
    "chain_walks": "compassgait.mdp.walk",
    "walk": "compassgait.mdp.walk",
    "AppendixMechanics": "compassgait.model.appendix",
    "dynamics": "compassgait.model.dynamics",
    "mechanical_energy": "compassgait.model.dynamics",
    "ImpactResult": "compassgait.model.impact",
    "impact": "compassgait.model.impact",
    "joint_state": "compassgait.model.kinematics",
    "section_state": "compassgait.model.kinematics",
    "ModelParams": "compassgait.model.params",
    "stack_params": "compassgait.model.params",
    "GAConfig": "compassgait.optimize.ga",
    "run_ga": "compassgait.optimize.ga",
    "run_many": "compassgait.optimize.ga",
    "sweep": "compassgait.optimize.ga",
    "descend": "compassgait.optimize.tuner",
    "gradient_tune": "compassgait.optimize.tuner",
    "tradeoff_metric": "compassgait.optimize.tuner",
    "StepOutcome": "compassgait.step",
    "SwingOutcome": "compassgait.step",
    "step": "compassgait.step",
    "step_unchecked": "compassgait.step",
    "swing": "compassgait.step",
    "step_trajectory": "compassgait.trajectory",
}
"""Public name -> the module that defines it (a module name itself for exported modules)."""


_MODULES = ("terrain", "thesis")
"""Exported names that are submodules themselves."""


def _export(name: str):
    module = importlib.import_module(_EXPORTS[name])
    return module if name in _MODULES else getattr(module, name)


class _Package(types.ModuleType):
    """The package module: ``step`` is the function even after the ``compassgait.step``
    submodule is imported (the import system sets the submodule as the package attribute of
    the same name; this property keeps the function, as the eager ``from compassgait.step
    import step`` did)."""

    @property
    def step(self):
        return _export("step")

    @step.setter
    def step(self, value):  # the import system's submodule binding: the function stays
        pass


def __getattr__(name: str):
    if name in _EXPORTS:
        value = _export(name)
        globals()[name] = value
        return value
    if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        return importlib.import_module(f"{__name__}.{name}")  # e.g. compassgait.mdp
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


import sys as _sys  # noqa: E402

_sys.modules[__name__].__class__ = _Package
del _sys

__all__ = [
    "Action", "AppendixMechanics", "ClosedLoopResult", "Controller", "EvaluationResult",
    "GAConfig", "Grid", "ImpactResult", "LinearFeedback", "MFPTResult", "ModelParams",
    "Policy", "PolicyChain", "PolicyEvaluation", "StepOutcome", "SwingOutcome",
    "TorqueProfile", "TransitionTable", "VIResult", "WalkStats", "__version__",
    "async_value_iteration", "build_table", "chain_walks", "closed_loop_walks",
    "control_torque", "descend", "dynamics", "evaluate_policy", "gradient_tune",
    "heuristic_action", "heuristic_actions", "impact", "joint_state", "learn_on_trajectory",
    "load_policy", "load_table", "mechanical_energy", "mfpt", "operating_points",
    "robustness_actions", "robustness_cost", "run_closed_loop", "run_ga", "run_many",
    "save_policy", "section_state", "solve_weights", "stack_actions", "stack_controllers",
    "stack_params", "step", "step_batch", "step_trajectory", "step_unchecked", "sweep",
    "swing", "terrain", "thesis", "tradeoff_cost", "tradeoff_metric", "value_iteration",
    "walk", "walk_summary",
]
