"""The continuous trajectory of one step: every integration update's joint state.

:func:`step_trajectory` runs the same per-example functions as :func:`compassgait.step.step`
(``joint_state_unchecked`` -> ``impact`` -> ``swing_init`` -> ``swing_update``), as a
``lax.scan`` of a fixed number of updates that records the joint state after each update;
updates after the swing is resolved (``swing_pending`` false) leave the state unchanged and are
flagged inactive. So the last active sample is the step's crossing (or fall) sample, and
``section_state`` of it equals ``step(...).next_state`` (tested).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp

from compassgait.control.action import Action
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.model.params import ModelParams
from compassgait.step import swing_init, swing_pending, swing_update


class StepTrajectory(eqx.Module):
    """One step's swing, T = n_updates samples.

    q_pre [4]: joint state at the pre-impact Poincaré section (relative to the trailing foot);
    q_post [4]: after push-off, heel strike and the leg swap (relative to the new stance foot);
    q [T, 4]: joint state (theta1, theta2, theta1_dot, theta2_dot) after each update;
    active [T]: the update was part of the swing (False once every height is resolved);
    time [T]: seconds since the impact; crossed: the terrain was crossed (not fallen).
    """

    q_pre: jnp.ndarray
    q_post: jnp.ndarray
    q: jnp.ndarray
    active: jnp.ndarray
    time: jnp.ndarray
    crossed: jnp.ndarray


def step_trajectory_unchecked(params: ModelParams, x, action: Action, height,
                              n_updates: int) -> StepTrajectory:
    """Traced core of :func:`step_trajectory` (one example; vmap it over steps)."""
    heights = jnp.reshape(jnp.asarray(height, jnp.asarray(x).dtype), (1,))
    q_pre, physical = joint_state_unchecked(params, x)
    imp = impact(params, q_pre, action.impulse)
    c0 = swing_init(params, imp.q_post, action, heights, physical)

    def body(c, _):
        active = swing_pending(params, c, track_convergence=False)
        c = swing_update(params, action, heights, c, active)
        return c, (c.q, active)

    c, (qs, active) = jax.lax.scan(body, c0, None, length=int(n_updates))
    t = (jnp.arange(int(n_updates)) + 1) * params.dt
    return StepTrajectory(q_pre=q_pre, q_post=imp.q_post, q=qs, active=active, time=t,
                          crossed=c.crossed[0])


@functools.partial(jax.jit, static_argnames=("n_updates",))
def _traj_jit(params, x, action, height, n_updates):
    return step_trajectory_unchecked(params, x, action, height, n_updates)


def step_trajectory(params: ModelParams, x, action: Action, height,
                    n_updates: int | None = None) -> StepTrajectory:
    """Record the swing of one step from Poincaré state x [4] (SI) with ``action`` at terrain
    ``height`` [m]; ``n_updates`` samples (default: the whole ``max_step_time``)."""
    x = jnp.asarray(x, jnp.float64)
    if x.shape != (4,):
        raise ValueError(f"x: expected one Poincaré state [4], got shape {x.shape}")
    n = params.max_updates if n_updates is None else int(n_updates)
    if n < 1:
        raise ValueError(f"n_updates={n_updates}: must be >= 1")
    return _traj_jit(params, x, action, jnp.asarray(height, jnp.float64), n)


__all__ = ["StepTrajectory", "step_trajectory", "step_trajectory_unchecked"]
