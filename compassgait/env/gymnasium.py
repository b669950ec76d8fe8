"""Gymnasium adapter of :mod:`compassgait.env` (optional extra ``[gym]``: ``pip install
'compassgait[gym]'``).

``CompassGaitEnv()`` needs no arguments: the chapter-6 setting (Table 5.1 grid, Gaussian
terrain sigma = 1 cm, the 54 heuristic actions as ``Discrete(54)``, robustness reward, episodes
of at most 100 m / 1000 steps). Importing this module registers it as
``compassgait/CompassGait-v0``::

    import gymnasium as gym
    import compassgait.env.gymnasium  # registers the id
    env = gym.make("compassgait/CompassGait-v0", action_mode="continuous", reward="tradeoff")

or, without the import, ``gym.make("compassgait.env.gymnasium:compassgait/CompassGait-v0")``.

Spaces: observation ``Box(-inf, inf, (4,), float64)``, the Poincaré state (X1 m, X2 m,
X3 rad/s, X4 rad/s); action ``Discrete(A)`` or ``Box([alpha_low, 0], [alpha_high, 1],
float64)`` = (alpha_des [rad], heuristic weight w). ``terminated`` = a fall (or leaving the
grid); ``truncated`` = the distance or step cap. The JAX key of an episode is drawn from
``self.np_random`` at reset, so ``reset(seed=s)`` makes the episode reproducible.

Precision: the adapter never changes JAX's global configuration. The params are built in the
default float at construction: float64 where the program (its entry point: a script, the
CLI, the tests' conftest) has called ``jax.config.update("jax_enable_x64", True)`` first (the
reference precision), float32 otherwise. Observations and actions are float64 NumPy either way.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import numpy as np

from compassgait.env import ENV_ID
from compassgait.env.core import EnvParams, reset, step_env

_reset_jit = jax.jit(reset)
_step_jit = jax.jit(step_env)


class CompassGaitEnv(gym.Env):
    """The compass-gait step-to-step MDP as a :class:`gymnasium.Env` (one step per env step).

    Args:
        params: :class:`~compassgait.env.EnvParams`; default ``EnvParams.default(**kwargs)``.
        render_mode: only ``None`` (no rendering; use ``compassgait animate``).
        **kwargs: passed to :meth:`EnvParams.default` when ``params`` is None (e.g.
            ``action_mode="continuous"``, ``reward="tradeoff"``, ``sigma=0.005``,
            ``max_distance=50.0``, ``max_steps=200``).
    """

    metadata = {"render_modes": []}

    def __init__(self, params: EnvParams | None = None, render_mode: str | None = None,
                 **kwargs):
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r}: only None is supported")
        if params is not None and kwargs:
            raise ValueError(f"give either params or keyword settings, not both: {sorted(kwargs)}")
        self.params = EnvParams.default(**kwargs) if params is None else params
        self.render_mode = None
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (4,), np.float64)
        if self.params.action_mode == "discrete":
            self.action_space = gym.spaces.Discrete(self.params.n_actions)
        else:
            lo = np.array([float(self.params.alpha_low), 0.0])
            hi = np.array([float(self.params.alpha_high), 1.0])
            self.action_space = gym.spaces.Box(lo, hi, (2,), np.float64)
        self._key = None
        self._state = None
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
        k0, self._key = jax.random.split(self._key)
        obs, self._state = _reset_jit(k0, self.params)
        self._t = 0
        return np.asarray(obs, np.float64), {"state_index": int(self._state.index)}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if self.params.action_mode == "discrete":
            a = int(action)
            if not 0 <= a < self.params.n_actions:
                raise ValueError(f"action={action}: must lie in [0, {self.params.n_actions})")
            act = np.int32(a)
        else:
            act = np.asarray(action, np.float64).reshape(2)
        key = jax.random.fold_in(self._key, self._t)
        self._t += 1
        obs, self._state, reward, done, info = _step_jit(key, self._state, act, self.params)
        truncated = bool(info["truncated"])
        terminated = bool(done) and not truncated
        out = {k: (np.asarray(v).tolist()) for k, v in info.items()}
        return np.asarray(obs, np.float64), float(reward), terminated, truncated, out

    def render(self):
        return None


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="compassgait.env.gymnasium:CompassGaitEnv")

__all__ = ["CompassGaitEnv"]
