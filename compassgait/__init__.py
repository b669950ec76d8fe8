"""compassgait: JAX-vectorised compass-gait walking on stochastically varying terrain.

The core is one pure step-to-step transfer function, :func:`step`: Poincaré state + action +
K terrain heights -> next states, falls, distance, time and energy for every height.
"""

from compassgait import terrain, thesis
from compassgait._version import __version__
from compassgait.analysis.walks import operating_points, walk_summary
from compassgait.batch import step_batch
from compassgait.closed_loop import closed_loop_walks
from compassgait.control.action import Action, control_torque, stack_actions
from compassgait.control.heuristic import heuristic_action, heuristic_actions, robustness_actions
from compassgait.mdp import Grid, TransitionTable, build_table, load_table
from compassgait.mdp.costs import robustness_cost, tradeoff_cost
from compassgait.mdp.learning import async_value_iteration, learn_on_trajectory
from compassgait.mdp.mfpt import mfpt
from compassgait.mdp.value_iteration import solve_weights, value_iteration
from compassgait.mdp.walk import chain_walks, walk
from compassgait.model.appendix import AppendixMechanics
from compassgait.model.dynamics import dynamics, mechanical_energy
from compassgait.model.impact import ImpactResult, impact
from compassgait.model.kinematics import joint_state, section_state
from compassgait.model.params import ModelParams, stack_params
from compassgait.optimize.ga import GAConfig, run_ga, run_many, sweep
from compassgait.optimize.tuner import descend, gradient_tune, tradeoff_metric
from compassgait.step import StepOutcome, SwingOutcome, step, step_unchecked, swing
from compassgait.trajectory import step_trajectory

__all__ = [
    "AppendixMechanics",
    "Action", "GAConfig", "Grid", "ImpactResult", "ModelParams", "StepOutcome", "SwingOutcome",
    "TransitionTable", "__version__", "async_value_iteration", "build_table", "chain_walks",
    "closed_loop_walks", "control_torque", "descend", "dynamics", "gradient_tune",
    "heuristic_action", "heuristic_actions", "impact", "joint_state", "learn_on_trajectory",
    "load_table", "mechanical_energy", "mfpt", "operating_points", "robustness_actions",
    "robustness_cost", "run_ga", "run_many", "section_state", "solve_weights", "stack_actions",
    "stack_params", "step", "step_batch", "step_trajectory", "step_unchecked", "sweep", "swing",
    "terrain", "thesis", "tradeoff_cost", "tradeoff_metric", "value_iteration", "walk",
    "walk_summary",
]
