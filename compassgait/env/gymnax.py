"""gymnax :class:`~gymnax.environments.environment.Environment` of :mod:`compassgait.env`
(optional extra ``[rl]``: ``pip install 'compassgait[rl]'``).

The same MDP as :func:`compassgait.env.step_env` (dynamics, rewards, episode ends, key use):
``step_env`` and ``reset_env`` *are* the core functions, so a gymnax-based trainer (rejax,
PureJaxRL-style PPO, ...) takes it unmodified::

    from compassgait.env.gymnax import CompassGait
    env = CompassGait(sigma=0.02, max_steps=200)     # kwargs -> EnvParams.default
    params = env.default_params                       # an EnvParams pytree
    obs, state = env.reset(key, params)
    obs, state, reward, done, info = env.step(key, state, action, params)   # gymnax 0.0.x

``Environment.step`` (gymnax's own) splits ``key`` into ``(key_step, key_reset)``, calls
``step_env(key_step, ...)`` and resets where done; so ``env.step(key)`` walks the step that
:func:`compassgait.env.step_env` walks with ``split(key)[0]``.

gymnax versions: 0.0.9 (the API rejax 0.1.3 is written for; ``step`` returns ``done`` =
terminated or truncated) and 1.x (``step`` returns ``terminated, truncated`` separately;
``step_env`` then returns ``terminated`` and :meth:`CompassGait.is_truncated` the distance or
step cap). Which one is installed is read from the base class, once, at import.

Spaces: observation ``Box(-inf, inf, (4,))``, the Poincaré state (SI); action
``Discrete(A)`` (default 54) or ``Box([alpha_low, 0], [alpha_high, 1], (2,))``. Precision:
the params' dtype, i.e. the default float when they were built (float64 once the entry point
called ``jax.config.update("jax_enable_x64", True)``; the library never sets it).
"""

from __future__ import annotations

import jax.numpy as jnp
from gymnax.environments import environment, spaces

from compassgait.env import core
from compassgait.env.core import EnvParams, EnvState

_SPLIT_TRUNCATION = hasattr(environment.Environment, "is_truncated")
"""True on gymnax >= 1.0, whose ``step`` asks ``is_truncated`` for the time limit."""


class CompassGait(environment.Environment):
    """The compass-gait step-to-step MDP as a gymnax environment (one step per env step).

    Args:
        params: the default :class:`~compassgait.env.EnvParams`; if None,
            ``EnvParams.default(**kwargs)`` (e.g. ``action_mode="continuous"``,
            ``reward="tradeoff"``, ``sigma=0.02``, ``grid=...``, ``max_steps=200``).
    """

    def __init__(self, params: EnvParams | None = None, **kwargs):
        super().__init__()
        if params is not None and kwargs:
            raise ValueError(f"give either params or keyword settings, not both: {sorted(kwargs)}")
        if params is not None and not isinstance(params, EnvParams):
            raise ValueError(f"params: expected compassgait.env.EnvParams, got "
                             f"{type(params).__name__}")
        self._params = EnvParams.default(**kwargs) if params is None else params

    @property
    def default_params(self) -> EnvParams:
        """The :class:`~compassgait.env.EnvParams` given at construction."""
        return self._params

    def step_env(self, key, state: EnvState, action, params: EnvParams):
        """:func:`compassgait.env.step_env`: (obs [4], EnvState, reward [], done [], info).

        ``done`` is terminated-or-truncated on gymnax 0.0.x, terminated (a fall or leaving
        the grid) on gymnax >= 1.0, whose ``step`` adds :meth:`is_truncated`."""
        obs, new, reward, done, info = core.step_env(key, state, action, params)
        if _SPLIT_TRUNCATION:
            done = done & ~info["truncated"]
        return obs, new, reward, done, info

    def reset_env(self, key, params: EnvParams):
        """:func:`compassgait.env.reset`: (obs [4], EnvState)."""
        return core.reset(key, params)

    def is_truncated(self, state: EnvState, params: EnvParams):
        """The distance cap or the step cap reached (gymnax >= 1.0 calls it after a step)."""
        return (state.distance >= params.max_distance) | (state.steps >= params.max_steps)

    def get_obs(self, state: EnvState, params: EnvParams | None = None, key=None):
        """The observation of ``state``: its Poincaré state x [4] (SI)."""
        return state.x

    def observe(self, key, state: EnvState, action, params: EnvParams):
        """gymnax >= 1.0's keyed observation hook: :meth:`get_obs`."""
        return state.x

    @property
    def name(self) -> str:
        return "CompassGait-v0"

    @property
    def num_actions(self) -> int:
        """A for the discrete action set; 2 (alpha_des, w) in continuous mode."""
        p = self._params
        return p.n_actions if p.action_mode == "discrete" else 2

    def action_space(self, params: EnvParams | None = None):
        """``Discrete(A)`` or ``Box([alpha_low, 0], [alpha_high, 1], (2,))`` [rad, 1]."""
        p = self._params if params is None else params
        if p.action_mode == "discrete":
            return spaces.Discrete(p.n_actions)
        dt = p.alpha_low.dtype
        low = jnp.stack([p.alpha_low, jnp.zeros((), dt)])
        high = jnp.stack([p.alpha_high, jnp.ones((), dt)])
        return spaces.Box(low, high, (2,), dt)

    def observation_space(self, params: EnvParams | None = None):
        """``Box(-inf, inf, (4,))``: the Poincaré state (X1 m, X2 m, X3 rad/s, X4 rad/s)."""
        p = self._params if params is None else params
        return spaces.Box(-jnp.inf, jnp.inf, (4,), p.x0.dtype)

    def state_space(self, params: EnvParams | None = None):
        """The state's Poincaré part, as :meth:`observation_space`."""
        return self.observation_space(params)


__all__ = ["CompassGait"]
