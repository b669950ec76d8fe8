"""The closed loop's policy lookup at a true (continuous) state: its grid bin, or interpolated Q.

One rule for every user of a policy on the continuous model (the closed loop, a loaded
:class:`~compassgait.policy.Policy`, the policy mesh): ``off_grid='stop'`` gives no policy
outside the grid; ``'nearest'`` looks the policy up at the nearest edge bin.
"""

from __future__ import annotations

import jax.numpy as jnp

from compassgait.mdp.grid import FALL_STATE, OFF_GRID_MODES, Grid
from compassgait.mdp.interpolation import interpolated_policy_lookup


def lookup_state(grid: Grid, x, off_grid: str = "stop"):
    """Grid state index [..] whose policy the closed loop uses for true state(s) x [..., 4]."""
    if off_grid == "nearest":
        lo = jnp.stack([jnp.asarray(a)[0] for a in grid.axes])
        hi = jnp.stack([jnp.nextafter(jnp.asarray(a)[-1], -jnp.inf) for a in grid.axes])
        x = jnp.clip(x, lo, hi)
    elif off_grid != "stop":
        raise ValueError(f"off_grid={off_grid!r}: must be one of {OFF_GRID_MODES}")
    return grid.bin(x)


def policy_action(grid: Grid, policy, x, off_grid: str = "stop",
                  interpolation: str = "nearest"):
    """(on_grid, action index) the closed loop takes at true state x [4]: ``policy`` [S] at
    the bin of x (:func:`lookup_state`), or with ``interpolation`` 'simplex'/'multilinear'
    the greedy action of Q = ``policy`` [S, A] interpolated at x
    (:func:`compassgait.mdp.interpolation.interpolated_policy_lookup`)."""
    if interpolation == "nearest":
        s = lookup_state(grid, x, off_grid)
        return s != FALL_STATE, policy[s]
    a, on_grid, _ = interpolated_policy_lookup(grid, policy, x, interpolation,
                                               clamp=off_grid == "nearest")
    return on_grid, a


__all__ = ["OFF_GRID_MODES", "lookup_state", "policy_action"]
