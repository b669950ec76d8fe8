"""Closed-loop walks on the continuous model (chapter 6, (b)).

At every step the policy is looked up at the bin of the walker's *true* state, and the true step
:func:`compassgait.step.step_unchecked` is simulated with a sampled terrain height. Walkers are a
``jax.vmap`` of a ``lax.scan`` over steps; a fallen (or finished) walker stops accumulating.
The stats type is the chain's, :class:`compassgait.mdp.walk.WalkStats`, so chain (a) and closed
loop (b) reduce through the same :func:`compassgait.analysis.walks.walk_summary`.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.control.action import Action
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.walk import KM_M, accumulate, check_walk_args, init_stats
from compassgait.model.params import ModelParams
from compassgait.step import step_unchecked


def sample_height(key, logp, heights, continuous_sigma):
    """One terrain height [m]: from the discrete distribution (``continuous_sigma`` None) or
    N(0, sigma^2) (continuous terrain, beyond the thesis)."""
    if continuous_sigma is None:
        return heights[jax.random.categorical(key, logp)]
    return continuous_sigma * jax.random.normal(key, (), heights.dtype)


OFF_GRID_MODES = ("stop", "nearest")
"""Closed loop, true state outside the grid: 'stop' the walker (the chain's rule: no policy
there), or look the policy up at the 'nearest' edge bin (clamp each coordinate) and walk on."""


def lookup_state(grid: Grid, x, off_grid: str = "stop"):
    """Grid state index [..] whose policy the closed loop uses for true state(s) x [..., 4]."""
    if off_grid == "nearest":
        lo = jnp.stack([jnp.asarray(a)[0] for a in grid.axes])
        hi = jnp.stack([jnp.nextafter(jnp.asarray(a)[-1], -jnp.inf) for a in grid.axes])
        x = jnp.clip(x, lo, hi)
    elif off_grid != "stop":
        raise ValueError(f"off_grid={off_grid!r}: must be one of {OFF_GRID_MODES}")
    return grid.bin(x)


def closed_loop_step(params: ModelParams, grid: Grid, actions: Action, policy, x, height,
                     off_grid: str = "stop", interpolation: str = "nearest"):
    """One closed-loop step of one walker: bin the true state x [4] (see
    :func:`lookup_state`), take ``policy`` there, simulate the true step at ``height``.
    With ``interpolation`` 'simplex' or 'multilinear', ``policy`` is Q [S, A] and the action
    is the greedy one of the interpolated Q at x
    (:func:`compassgait.mdp.interpolation.interpolated_policy_lookup`).
    Returns (on_grid, action index, StepOutcome [1])."""
    if interpolation == "nearest":
        s = lookup_state(grid, x, off_grid)
        on_grid = s != FALL_STATE
        a = policy[s]
    else:
        from compassgait.mdp.interpolation import interpolated_policy_lookup

        a, on_grid, _ = interpolated_policy_lookup(grid, policy, x, interpolation,
                                                   clamp=off_grid == "nearest")
    act = jax.tree_util.tree_map(lambda v: v[a], actions)
    # Off the grid (no policy) the step is skipped: a non-physical input returns at once.
    x_in = jnp.where(on_grid, x, 0.0)
    out = step_unchecked(params, x_in, act, jnp.reshape(height, (1,)), track_convergence=False)
    return on_grid, a, out


def _closed_walker(params, grid, actions, policy, logp, heights, key, x0, target_m,
                   max_steps, continuous_sigma, record, off_grid, interpolation="nearest"):
    def body(c, t):
        x, st = c
        active = ~st.fell & ~st.left_grid & ~st.done
        h = sample_height(jax.random.fold_in(key, t), logp, heights, continuous_sigma)
        # finished walkers feed a non-physical state: their swing ends immediately
        on_grid, a, out = closed_loop_step(params, grid, actions, policy,
                                           jnp.where(active, x, 0.0), h, off_grid,
                                           interpolation)
        fallen = out.fallen[0]
        ok = active & on_grid & ~fallen
        x_new = jnp.where(ok, out.next_state[0], x)
        stopped = active & ~ok
        state = jnp.where(ok, grid.bin(x_new), jnp.where(stopped, FALL_STATE, st.final_state))
        st = accumulate(st, ok, out.distance[0], out.energy[0], out.duration[0],
                        active & on_grid & fallen, active & ~on_grid, target_m, state)
        rec = (x, h, a, active) if record else None
        return (x_new, st), rec

    c0 = (x0, init_stats(x0.dtype, grid.bin(x0)))
    (_, st), rec = jax.lax.scan(body, c0, jnp.arange(max_steps))
    return st, rec


@functools.partial(jax.jit, static_argnames=("max_steps", "continuous_sigma", "record",
                                             "off_grid", "interpolation"))
def _closed_jit(params, grid, actions, policy, probs, heights, keys, x0, target_m, max_steps,
                continuous_sigma, record, off_grid, interpolation="nearest"):
    logp = jnp.log(probs)
    return jax.vmap(lambda k: _closed_walker(params, grid, actions, policy, logp, heights, k,
                                             x0, target_m, max_steps, continuous_sigma,
                                             record, off_grid, interpolation))(keys)


class WalkRecord(eqx.Module):
    """Per-step record of closed-loop walkers [W, T]: pre-step state x [W, T, 4], terrain
    height [m], action index, active (the step was taken)."""

    x: jnp.ndarray
    height: jnp.ndarray
    action: jnp.ndarray
    active: jnp.ndarray


def closed_loop_walks(key, params: ModelParams, grid: Grid, actions: Action, policy, x0,
                      probs, n_walkers: int, *, heights, target_m: float = KM_M,
                      max_steps: int = 4000, continuous_sigma: float | None = None,
                      record: bool = False, off_grid: str = "stop",
                      interpolation: str = "nearest"):
    """(b) ``n_walkers`` closed-loop walks on the continuous model from state x0 [4] (SI).

    At every step: s = grid.bin(true x); a = policy[s]; height sampled from ``probs`` over
    ``heights`` [K] (a table's ``heights``) with ``fold_in(key_w, t)`` (key_w = ``split(key,
    W)``), or from N(0, continuous_sigma^2); the true step ``step_unchecked(params, x,
    actions[a], [h])``. A walker stops at a fall, when its state bins off the grid
    (``left_grid``), at ``target_m`` or after ``max_steps``; ``off_grid='nearest'`` instead
    looks the policy up at the nearest edge bin and walks on (see :func:`lookup_state`).
    Returns :class:`WalkStats` [W] (and a :class:`WalkRecord` if ``record``).
    ``interpolation`` 'simplex'/'multilinear': ``policy`` is Q [S, A] (e.g. ``VIResult.q``)
    and each step takes the greedy action of Q interpolated at the true state.
    """
    if isinstance(grid, TransitionTable):
        raise ValueError("grid: expected a compassgait.mdp.Grid (pass table.grid and "
                         "heights=table.heights)")
    if off_grid not in OFF_GRID_MODES:
        raise ValueError(f"off_grid={off_grid!r}: must be one of {OFF_GRID_MODES}")
    check_walk_args(n_walkers, max_steps, target_m)
    heights = np.asarray(heights, np.float64)
    if heights.ndim != 1 or heights.size == 0:
        raise ValueError(f"heights: expected a non-empty vector [K] (m), got shape "
                         f"{heights.shape}")
    if np.shape(probs) != heights.shape:
        raise ValueError(f"probs: expected [K] = [{heights.size}] (one per height), got "
                         f"{np.shape(probs)}")
    x0 = jnp.asarray(x0, jnp.float64)
    if x0.shape != (4,):
        raise ValueError(f"x0: expected one Poincaré state [4], got shape {x0.shape}")
    if int(grid.bin(x0)) == FALL_STATE:
        raise ValueError(f"x0={np.asarray(x0).tolist()}: bins off the grid (no policy there)")
    from compassgait.mdp.interpolation import check_rule

    if check_rule(interpolation) == "nearest":
        policy = jnp.asarray(policy, jnp.int32)
        if policy.shape != (grid.n_states,):
            raise ValueError(f"policy: expected [S] = [{grid.n_states}], got {policy.shape}")
    else:
        policy = jnp.asarray(policy, jnp.float64)
        if policy.ndim != 2 or policy.shape[0] != grid.n_states:
            raise ValueError(f"policy: with interpolation={interpolation!r} expected Q values "
                             f"[S, A] with S = {grid.n_states}, got {policy.shape}")
    if continuous_sigma is not None and not continuous_sigma > 0:
        raise ValueError(f"continuous_sigma={continuous_sigma}: must be > 0 m or None")
    keys = jax.random.split(key, int(n_walkers))
    st, rec = _closed_jit(params, grid, actions, policy, jnp.asarray(probs, jnp.float64),
                          jnp.asarray(heights, jnp.float64), keys, x0, float(target_m),
                          int(max_steps),
                          None if continuous_sigma is None else float(continuous_sigma),
                          bool(record), off_grid, interpolation)
    if record:
        return st, WalkRecord(x=rec[0], height=rec[1], action=rec[2], active=rec[3])
    return st



__all__ = [
    "OFF_GRID_MODES", "WalkRecord", "closed_loop_step", "closed_loop_walks", "lookup_state",
    "sample_height",
]
