"""The lane pool: a queue of jobs of uneven length run on a fixed number of lanes.

One scheduler for every pooled loop of the package: the step evaluator
(:func:`compassgait.batch.pool_steps`, one job = one step over all heights) and the closed loop
(:func:`compassgait.closed_loop.closed_loop_walks`, one job = one walker's walk). A lane that
finishes its job takes the next one in the queue, so no lane waits for the slowest job of a
batch. Once the queue is drained, the pool shrinks by :data:`POOL_SHRINK` in phases (keeping
the busy lanes) down to :data:`MIN_POOL`, so the last long jobs do not keep a mostly idle pool
running.

The caller owns what a lane holds and how a job advances; the pool owns which lanes are busy
and when it stops. State is one :class:`PoolState`; :func:`drain` runs a caller's ``body``
(one block of work plus the refill) in a ``lax.while_loop`` per phase. Everything here is
traceable; it is used inside the callers' jitted (and ``shard_map``-ped) programs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

POOL_SHRINK = 8
"""Pool size ratio between successive draining phases."""
MIN_POOL = 8
"""Smallest pool of the last draining phase."""
EMPTY = -1
"""Job index of an empty lane."""


class PoolState(eqx.Module):
    """The pool between blocks (P lanes, N jobs).

    items [P] int32: the job each lane runs (:data:`EMPTY`: none); lanes: the caller's per-lane
    pytree of [P, ...] arrays; next_item: int32 scalar, the first job not yet started;
    outputs: the caller's per-job results (pytree of [N, ...] arrays); aux: anything else the
    caller carries (e.g. a buffer of precomputed job starts), not touched by the pool.
    """

    items: jnp.ndarray
    lanes: Any
    next_item: jnp.ndarray
    outputs: Any
    aux: Any = None


def tree_where(mask, new, old):
    """Per lane: ``new`` where ``mask`` [P] else ``old`` (pytrees of [P, ...] arrays)."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old)


def take_lanes(tree, idx):
    """The lanes ``idx`` [Q] of a pytree of [P, ...] arrays -> [Q, ...]."""
    return jax.tree_util.tree_map(lambda a: a[idx], tree)


def phase_sizes(pool: int) -> list[int]:
    """The pool's size in each draining phase: ``pool``, then divided by :data:`POOL_SHRINK`
    while the result is at least :data:`MIN_POOL` (static)."""
    sizes = [int(pool)]
    while sizes[-1] // POOL_SHRINK >= MIN_POOL:
        sizes.append(sizes[-1] // POOL_SHRINK)
    return sizes


def compact(state: PoolState, size: int) -> PoolState:
    """Keep ``size`` lanes, the busy ones first (stable order); call once the queue is empty,
    so at most ``size`` lanes are busy."""
    order = jnp.argsort(state.items < 0, stable=True)[:size]
    return PoolState(items=state.items[order], lanes=take_lanes(state.lanes, order),
                     next_item=state.next_item, outputs=state.outputs, aux=state.aux)


def busy_lanes(state: PoolState) -> jnp.ndarray:
    """Number of lanes running a job (int32 scalar)."""
    return jnp.sum(state.items >= 0)


def drain(state: PoolState, body: Callable[[PoolState], PoolState], n_valid) -> PoolState:
    """Run ``body`` until every job ``0 .. n_valid - 1`` (traced int) is done, shrinking the
    pool in phases once the queue is empty (:func:`phase_sizes` of the initial lane count).

    ``body(state) -> state`` advances the busy lanes by one block, writes the outputs of the
    jobs that ended, and refills free lanes from ``next_item`` (setting their ``items``, or
    :data:`EMPTY` once the queue is out); it must keep the lane count it is given.
    """
    sizes = phase_sizes(state.items.shape[0])
    for i, size in enumerate(sizes):
        if i > 0:
            state = compact(state, size)
        nxt = sizes[i + 1] if i + 1 < len(sizes) else 0

        def cond(s, nxt=nxt):
            busy = busy_lanes(s)
            return (s.next_item < n_valid) | (busy > nxt) | ((nxt == 0) & (busy > 0))

        state = jax.lax.while_loop(cond, body, state)
    return state


__all__ = [
    "EMPTY", "MIN_POOL", "POOL_SHRINK", "PoolState", "busy_lanes", "compact", "drain",
    "phase_sizes", "take_lanes", "tree_where",
]
