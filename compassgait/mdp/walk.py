"""Sustained walks on the Markov chain: many walkers in parallel on a transition table.

Each walker follows ``policy`` from its start state; every step samples a terrain height from
``probs`` and moves to ``next_index[s, policy[s], k]``, accumulating the step's distance, until
the fall state (or ``max_steps``). One walker is a ``lax.scan``; walkers are a ``jax.vmap`` of
it. ``steps`` counts the steps taken including the one that fell (the quantity whose mean is
the MFPT); a walker still standing after ``max_steps`` is censored (``fell`` False).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait._validate import concrete
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.table import TransitionTable


class WalkResult(eqx.Module):
    """Per walker [W]: steps (int32, including the falling step), distance [m] (sum over the
    successful steps), fell (bool; False = censored at max_steps), final_state (int32)."""

    steps: jnp.ndarray
    distance: jnp.ndarray
    fell: jnp.ndarray
    final_state: jnp.ndarray


def walk_one(key, next_pi, dist_pi, logp, start, max_steps: int):
    """One walker on the policy chain (next_pi [S, K], dist_pi [S, K]); a scan of max_steps."""

    def body(c, t):
        s, steps, dist, alive = c
        k = jax.random.categorical(jax.random.fold_in(key, t), logp)
        s_next = next_pi[s, k]
        ok = s_next != FALL_STATE
        steps = steps + alive.astype(jnp.int32)
        dist = dist + jnp.where(alive & ok, dist_pi[s, k], 0.0)
        alive_next = alive & ok
        s = jnp.where(alive, jnp.where(ok, s_next, FALL_STATE), s)
        return (s, steps, dist, alive_next), None

    c0 = (jnp.asarray(start, jnp.int32), jnp.zeros((), jnp.int32),
          jnp.zeros((), dist_pi.dtype), jnp.asarray(start) != FALL_STATE)
    (s, steps, dist, alive), _ = jax.lax.scan(body, c0, jnp.arange(max_steps))
    return WalkResult(steps=steps, distance=dist, fell=~alive, final_state=s)


@functools.partial(jax.jit, static_argnames=("max_steps",))
def _walk_jit(key, next_index, distance, probs, policy, starts, max_steps):
    s = jnp.arange(next_index.shape[0])
    next_pi, dist_pi = next_index[s, policy], distance[s, policy]
    keys = jax.random.split(key, starts.shape[0])
    f = lambda k, st: walk_one(k, next_pi, dist_pi, jnp.log(probs), st, max_steps)
    return jax.vmap(f)(keys, starts)


def walk(key, table: TransitionTable, probs, policy, start, n_walkers: int,
         max_steps: int) -> WalkResult:
    """Simulate ``n_walkers`` walkers for up to ``max_steps`` steps each.

    start: a grid state index (1..N) for all walkers, or an int array [W] of them.
    Returns a :class:`WalkResult` with fields of shape [W].
    """
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    if int(n_walkers) < 1 or int(max_steps) < 1:
        raise ValueError(f"n_walkers={n_walkers}, max_steps={max_steps}: must be >= 1")
    st = concrete(start)
    if st is not None:
        st = np.broadcast_to(np.asarray(st, dtype=np.int32), (int(n_walkers),))
        if np.any(st < 1) or np.any(st >= table.n_states):
            raise ValueError(f"start: grid state indices must lie in [1, {table.n_states - 1}]")
    starts = jnp.broadcast_to(jnp.asarray(start, jnp.int32), (int(n_walkers),))
    pol = concrete(policy)
    if pol is not None and pol.shape != (table.n_states,):
        raise ValueError(f"policy: expected shape [S] = [{table.n_states}], got {pol.shape}")
    return _walk_jit(key, table.next_index, table.distance, jnp.asarray(probs),
                     jnp.asarray(policy, jnp.int32), starts, int(max_steps))


def monte_carlo_mfpt(result: WalkResult) -> tuple[float, float]:
    """(mean steps to fall, its standard error) over walkers that fell; ValueError if censored."""
    steps = np.asarray(result.steps)
    fell = np.asarray(result.fell)
    if not np.all(fell):
        raise ValueError(f"{int((~fell).sum())} of {fell.size} walkers did not fall within "
                         "max_steps; raise max_steps for an unbiased Monte Carlo MFPT")
    return float(steps.mean()), float(steps.std(ddof=1) / np.sqrt(steps.size))


__all__ = ["WalkResult", "monte_carlo_mfpt", "walk", "walk_one"]
