"""Coordinates: Poincaré section state X <-> pre-impact joint state q.

Joint state q = (theta1, theta2, theta1_dot, theta2_dot) in the thesis's acrobot form, in the
ramp frame with the stance foot at the origin: theta1 is the stance-leg angle from the +x
axis (counter-clockwise, pi/2 upright, forward walking has theta1_dot < 0), theta2 the
swing-leg angle relative to the stance leg (pi: legs together). Interleg angle
alpha = theta2 - pi, positive when the swing foot is ahead.

Poincaré state X = (X1, X2, X3, X4) just before heel strike, with the trailing leg as stance:
X1 = trailing-foot height - leading-foot height [m], X2 = leading-foot x - trailing-foot x [m],
X3 = theta1_dot [rad/s], X4 = theta2_dot [rad/s].
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from compassgait._validate import require_finite, require_shape
from compassgait.model.appendix import octave_initial_angles
from compassgait.model.params import ModelParams

TWO_PI = 2.0 * jnp.pi


def unit(angle):
    """Unit vector (cos a, sin a) [..., 2]."""
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)


def hip_position(params: ModelParams, q):
    """Hip position relative to the stance foot [2] (ramp frame)."""
    return params.leg_length * unit(q[0])


def swing_foot_position(params: ModelParams, q):
    """Swing-foot position relative to the stance foot [2] (ramp frame)."""
    L = params.leg_length
    return L * unit(q[0]) + L * unit(q[0] + q[1])


def is_physical(params: ModelParams, x):
    """Whether a Poincaré state has feet at most 2L apart with the leading foot ahead.

    Args: x [4]. Returns a boolean scalar (traceable).
    """
    dist = jnp.hypot(x[0], x[1])
    return (x[1] > 0) & (dist <= 2 * params.leg_length) & jnp.all(jnp.isfinite(x))


def joint_state_unchecked(params: ModelParams, x):
    """Traced core of :func:`joint_state`: returns (q [4], physical bool).

    Non-physical states are clamped to a finite configuration and flagged, never NaN.
    """
    L = params.leg_length
    physical = is_physical(params, x)
    dx = jnp.where(physical, x[1], 0.5 * L)
    dy = jnp.where(physical, -x[0], 0.0)
    dist = jnp.hypot(dx, dy)
    half = 0.5 * dist
    rise = jnp.sqrt(jnp.maximum(L**2 - half**2, 0.0))
    hip_x = 0.5 * dx - rise * dy / dist
    hip_y = 0.5 * dy + rise * dx / dist
    theta1 = jnp.arctan2(hip_y, hip_x)
    phi_swing = jnp.arctan2(dy - hip_y, dx - hip_x)
    theta2 = jnp.mod(phi_swing - theta1, TWO_PI)
    if params.mechanics.octave_kinematics:
        safe = jnp.stack([-dy, dx])  # the clamped (X1, X2)
        th1_o, th2_o = octave_initial_angles(safe, L)
        theta1 = jnp.where(physical, th1_o, theta1)
        theta2 = jnp.where(physical, th2_o, theta2)
    rates = jnp.where(physical, x[2:4], 0.0)
    q = jnp.stack([theta1, theta2, rates[0], rates[1]])
    return q, physical


def section_state(params: ModelParams, q):
    """Joint state q [4] (trailing leg stance) -> Poincaré state X [4]."""
    foot = swing_foot_position(params, q)
    return jnp.stack([-foot[1], foot[0], q[2], q[3]])


def check_states(params: ModelParams, x, name: str = "x") -> np.ndarray:
    """Reject non-physical Poincaré states with a ``ValueError`` (checked entry points)."""
    a = require_finite(name, require_shape(name, x, (4,)))
    L = float(np.asarray(params.leg_length).max())
    dist = np.hypot(a[..., 0], a[..., 1])
    bad_ahead = a[..., 1] <= 0
    bad_reach = dist > 2 * L
    if np.any(bad_ahead):
        idx = np.argwhere(np.atleast_1d(bad_ahead))[0].tolist()
        raise ValueError(f"{name}[..., 1] (X2, leading foot ahead of trailing foot) must be > 0 m; "
                         f"first bad entry at index {idx}: X2={np.atleast_2d(a)[idx[0], 1]}")
    if np.any(bad_reach):
        raise ValueError(f"{name}: feet {dist.max():.4g} m apart; hypot(X1, X2) must be "
                         f"<= 2*leg_length = {2 * L} m")
    return a


def joint_state(params: ModelParams, x):
    """Poincaré state X [..., 4] (SI) -> pre-impact joint state q [..., 4].

    Checked entry point: raises ``ValueError`` for non-physical states.
    """
    a = check_states(params, x)
    flat = jnp.asarray(a).reshape(-1, 4)
    q, _ = jax.vmap(lambda xi: joint_state_unchecked(params, xi))(flat)
    return q.reshape(a.shape)


__all__ = [
    "TWO_PI", "check_states", "hip_position", "is_physical", "joint_state",
    "joint_state_unchecked", "section_state", "swing_foot_position", "unit",
]
