"""compassgait: JAX-vectorised compass-gait walking on stochastically varying terrain.

The core is one pure step-to-step transfer function, :func:`step`: Poincaré state + action +
K terrain heights -> next states, falls, distance, time and energy for every height.
"""

from compassgait import terrain, thesis
from compassgait.batch import step_batch
from compassgait.control.action import Action, control_torque, stack_actions
from compassgait.control.heuristic import heuristic_action, heuristic_actions
from compassgait.mdp import Grid, TransitionTable, build_table, load_table
from compassgait.mdp.mfpt import mfpt
from compassgait.mdp.value_iteration import (
    async_value_iteration,
    robustness_cost,
    tradeoff_cost,
    value_iteration,
)
from compassgait.mdp.walk import walk
from compassgait.model.dynamics import dynamics, mechanical_energy
from compassgait.model.impact import ImpactResult, impact
from compassgait.model.kinematics import joint_state, section_state
from compassgait.model.params import ModelParams, stack_params
from compassgait.optimize.ga import GAConfig, run_ga, run_many, sweep
from compassgait.optimize.tuner import descend, gradient_tune, tradeoff_metric
from compassgait.step import StepOutcome, SwingOutcome, step, step_unchecked, swing
from compassgait.trajectory import step_trajectory
from compassgait.walking import (
    chain_walks,
    closed_loop_walks,
    learn_on_trajectory,
    operating_points,
    solve_weights,
    walk_summary,
    walking_action_set,
)

__version__ = "0.1.0"

__all__ = [
    "Action", "GAConfig", "Grid", "ImpactResult", "ModelParams", "StepOutcome", "SwingOutcome",
    "TransitionTable", "__version__", "async_value_iteration", "build_table", "control_torque",
    "descend", "dynamics", "gradient_tune", "heuristic_action", "heuristic_actions", "impact",
    "joint_state", "load_table", "mechanical_energy", "mfpt", "robustness_cost", "run_ga",
    "run_many", "section_state", "stack_actions", "stack_params", "step", "step_batch",
    "step_unchecked", "sweep", "swing", "terrain", "thesis", "tradeoff_cost", "tradeoff_metric",
    "value_iteration", "walk", "chain_walks", "closed_loop_walks", "learn_on_trajectory",
    "operating_points", "solve_weights", "step_trajectory", "walk_summary", "walking_action_set",
]
