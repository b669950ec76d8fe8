"""The tradeoff-conducive control heuristic (thesis Eq. 4.1-4.3, Tables 4.2 and 6.2).

Six bounding parameters ``bounds = (bI1, bI2, bP1, bP2, bD1, bD2)`` and an energy-speed weight
``w`` in [0, 1] (0 = most economical, 1 = fastest) give one control parameter set:

    P  = bI1 + w (bI2 - bI1)                       [N·s]            (Eq. 4.1)
    KP = KP_base · (bP1 + w (bP2 - bP1))           [N·m/rad]        (Eq. 4.2)
    KD = KD_base · (bD1 + w (bD2 - bD1))           [N·m·s/rad]      (Eq. 4.3)

``KP_base``/``KD_base`` default to the mean "ramped" profile of Fig. 4.12 (in SI); the flat
profile (its means in every sector) is :data:`FLAT_KP_SI`/:data:`FLAT_KD_SI`. The impulse bounds
are in N·s; the four gain bounds are dimensionless scalings of the base profile. Neither pair
need be increasing (a decreasing scaling with speed demand is allowed, as the thesis notes).

Everything is vectorised over ``w`` by broadcasting (no Python loop), so ``jax.jit``/``jax.grad``
/``jax.jvp`` pass through it with traced bounds and weights.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait._validate import concrete
from compassgait.control.action import Action, stack_actions

NUM_BOUNDS = 6
"""(bI1, bI2, bP1, bP2, bD1, bD2)."""
RAMPED_KP_SI = thesis.gains_si(thesis.RAMPED_KP_PER_DEG)
"""Fig. 4.12 mean ramped KP profile [10] in N·m/rad."""
RAMPED_KD_SI = thesis.gains_si(thesis.RAMPED_KD_PER_DEG)
"""Fig. 4.12 mean ramped KD profile [10] in N·m·s/rad."""
FLAT_KP_SI = thesis.gains_si(thesis.FLAT_KP_PER_DEG)
"""Flat KP profile [10] (the ramped profile's mean) in N·m/rad."""
FLAT_KD_SI = thesis.gains_si(thesis.FLAT_KD_PER_DEG)
"""Flat KD profile [10] (the ramped profile's mean) in N·m·s/rad."""
PROFILES = {"ramped": (RAMPED_KP_SI, RAMPED_KD_SI), "flat": (FLAT_KP_SI, FLAT_KD_SI)}
"""Named base gain profiles (KP_base, KD_base), SI."""


def base_profile(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(KP_base [10] N·m/rad, KD_base [10] N·m·s/rad) of a named profile ('ramped' or 'flat')."""
    if name not in PROFILES:
        raise ValueError(f"profile={name!r}: must be one of {sorted(PROFILES)}")
    return PROFILES[name]


def check_bounds(bounds) -> None:
    """Concrete bounds must be 6 finite numbers; impulse bounds and gain scalings >= 0."""
    b = concrete(bounds)
    if b is None:
        return
    if b.shape != (NUM_BOUNDS,):
        raise ValueError(f"bounds: expected 6 values (bI1, bI2, bP1, bP2, bD1, bD2), "
                         f"got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"bounds={b}: must be finite")
    if np.any(b < 0):
        raise ValueError(f"bounds={b}: impulse bounds [N·s] and gain scalings must be >= 0")


def heuristic_action(bounds, w, alpha_des, kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI,
                     sector_bounds=thesis.SECTOR_BOUNDS) -> Action:
    """Eq. 4.1-4.3: the control parameter set for weight(s) ``w``.

    Args:
        bounds: [6] (bI1 [N·s], bI2 [N·s], bP1, bP2, bD1, bD2 [dimensionless scalings]).
        w: energy-speed weight, scalar or [...] in [0, 1].
        alpha_des: step size [rad], scalar or broadcastable to ``w``'s shape.
        kp_base, kd_base: base profiles [S] (SI); default the Fig. 4.12 ramped profile.
        sector_bounds: [S - 1] gain-schedule boundaries on alpha / alpha_des.

    Returns:
        An :class:`Action` with batch shape ``broadcast(w, alpha_des).shape`` on every field
        (kp, kd [..., S], sector_bounds [..., S - 1]).
    """
    check_bounds(bounds)
    wc = concrete(w)
    if wc is not None and not np.all(np.isfinite(wc) & (wc >= 0) & (wc <= 1)):
        raise ValueError(f"w={wc}: heuristic weight must lie in [0, 1]")
    b = jnp.asarray(bounds)
    w = jnp.asarray(w, dtype=b.dtype)
    alpha_des = jnp.asarray(alpha_des, dtype=b.dtype)
    shape = jnp.broadcast_shapes(w.shape, alpha_des.shape)
    w = jnp.broadcast_to(w, shape)
    kp_base = jnp.asarray(kp_base, dtype=b.dtype)
    kd_base = jnp.asarray(kd_base, dtype=b.dtype)
    sb = jnp.asarray(sector_bounds, dtype=b.dtype)
    impulse = b[0] + w * (b[1] - b[0])
    kp_scale = b[2] + w * (b[3] - b[2])
    kd_scale = b[4] + w * (b[5] - b[4])
    return Action(alpha_des=jnp.broadcast_to(alpha_des, shape), impulse=impulse,
                  kp=kp_scale[..., None] * kp_base, kd=kd_scale[..., None] * kd_base,
                  sector_bounds=jnp.broadcast_to(sb, shape + sb.shape))


def heuristic_actions(bounds=thesis.TABLE_6_2_BOUNDS, weights=thesis.HEURISTIC_WEIGHTS,
                      step_sizes_rad=None, kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI) -> Action:
    """The chapter-6 action set: every (step size, weight) pair as one stacked Action [A].

    Order: step-size major, weight minor, i.e. action ``a = i_step * len(weights) + i_weight``
    has ``alpha_des = step_sizes[i_step]`` and ``w = weights[i_weight]`` (see
    :func:`action_index`). Defaults: Table 6.2 bounds, w in (0, .2, .4, .6, .8, 1), the 9 step
    sizes linspace(15, 40, 9) deg -> A = 54.

    Args:
        bounds: [6] heuristic bounds. weights: [W] in [0, 1] (the heuristic's w).
        step_sizes_rad: [N] alpha_des [rad]. kp_base, kd_base: [sectors] base gain profile
        (SI; ``base_profile("flat")`` for the flat one).
    """
    step_sizes = (thesis.step_sizes_rad() if step_sizes_rad is None
                  else np.asarray(step_sizes_rad))
    weights = np.asarray(weights, dtype=np.float64)
    if step_sizes.ndim != 1 or step_sizes.size == 0:
        raise ValueError(f"step_sizes: expected a non-empty 1-D vector [rad], "
                         f"got shape {step_sizes.shape}")
    if weights.ndim != 1 or weights.size == 0:
        raise ValueError(f"weights: expected a non-empty 1-D vector in [0, 1], "
                         f"got shape {weights.shape}")
    alpha = np.repeat(step_sizes, weights.size)
    w = np.tile(weights, step_sizes.size)
    return heuristic_action(np.asarray(bounds, dtype=np.float64), w, alpha, kp_base, kd_base)


def robustness_actions(step_sizes_rad=None) -> Action:
    """Chapter 5: the plain PD controller at each step size (default the 9 thesis ones) [A]."""
    sizes = thesis.step_sizes_rad() if step_sizes_rad is None else np.asarray(step_sizes_rad)
    return stack_actions([Action.robustness_pd(float(a)) for a in sizes])


def action_index(i_step: int, i_weight: int, num_weights: int) -> int:
    """Index into :func:`heuristic_actions`'s stack for (step size i_step, weight i_weight)."""
    return i_step * num_weights + i_weight


__all__ = [
    "FLAT_KD_SI", "FLAT_KP_SI", "NUM_BOUNDS", "PROFILES", "RAMPED_KD_SI", "RAMPED_KP_SI",
    "action_index", "base_profile", "check_bounds", "heuristic_action", "heuristic_actions",
    "robustness_actions",
]
