"""``compassgait.env``: the step-to-step walking MDP as a pure-JAX environment (gymnax style).

See :mod:`compassgait.env.core` for the API and ``docs/env.md`` for the action/observation
spaces, rewards and episode ends. The Gymnasium adapter is
:class:`compassgait.env.gymnasium.CompassGaitEnv` (optional extra ``[gym]``; imported lazily
so that this package works without gymnasium installed); the gymnax ``Environment`` is
:class:`compassgait.env.gymnax.CompassGait` (optional extra ``[rl]``; this package does not
import it).
"""

from compassgait.env.core import (
    ACTION_MODES,
    ALPHA_HIGH_RAD,
    ALPHA_LOW_RAD,
    REWARDS,
    EnvParams,
    EnvState,
    episode_summary,
    reset,
    rollout,
    stack_env_params,
    step,
    step_env,
    step_reward,
    to_action,
)

ENV_ID = "compassgait/CompassGait-v0"
"""Gymnasium id registered by :mod:`compassgait.env.gymnasium`."""

__all__ = [
    "ACTION_MODES", "ALPHA_HIGH_RAD", "ALPHA_LOW_RAD", "ENV_ID", "EnvParams", "EnvState",
    "REWARDS", "episode_summary", "reset", "rollout", "stack_env_params", "step", "step_env",
    "step_reward", "to_action",
]
