"""Throughput-oriented batch evaluation of :func:`compassgait.step.step_unchecked`.

``jax.vmap`` of the per-example swing (a ``lax.while_loop``) runs every lane of a batch until
the slowest lane finishes, and keeps the whole batch's carry in memory on every update. Swings
differ a lot in length (a few hundred updates to the 5 s limit), so :func:`step_batch` instead
keeps a small, cache-resident *pool* of lanes busy: every ``refill_every`` updates, finished
lanes write their outcome and take the next pending (state, action) item. A refill services
only those lanes (at most ``pool / refill_divisor`` of them, gathered and scattered back), and
the items' impacts are computed ``pool`` at a time into a buffer ahead of the queue, so its
cost no longer scales with the whole pool. Each lane runs the
same per-example functions (:func:`~compassgait.step.swing_init`, ``swing_update``,
``swing_finalize``) as :func:`~compassgait.step.step_unchecked`, so results are identical to a
``vmap`` of it (tested). With several devices, items are split across them with
``jax.shard_map`` (no communication), so the same call uses all local devices.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from compassgait.control.base import Controller, check_controller
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.model.params import ModelParams
from compassgait.pool import (  # MIN_POOL, POOL_SHRINK, take_lanes, tree_where: kept public here
    EMPTY,
    MIN_POOL,
    POOL_SHRINK,
    PoolState,
    drain,
    take_lanes,
    tree_where,
)
from compassgait.step import (
    StepOutcome,
    SwingCarry,
    step_energy,
    swing_finalize,
    swing_init,
    swing_pending,
    swing_update,
)
from compassgait.terrain import check_heights

DEFAULT_POOL = 512
"""Lanes per device: small enough that the pool's carry stays in cache (measured)."""
DEFAULT_REFILL_EVERY = 128
"""Integration updates between pool refills (idle lanes waste at most this many)."""
DEFAULT_REFILL_DIVISOR = 4
"""A refill services at most pool / this many lanes (measured: about pool / 6 finish per
block of 128 updates on the walking workload; fewer slots make finished lanes wait)."""


class _Lane(eqx.Module):
    """One pool lane: the swing carry plus the item's impact results (scalars [J], bool)."""

    swing: SwingCarry
    impulse_energy: jnp.ndarray
    collision_loss: jnp.ndarray
    physical: jnp.ndarray


def pool_steps(params: ModelParams, xs, actions: Controller, heights, *, pool: int = DEFAULT_POOL,
               refill_every: int = DEFAULT_REFILL_EVERY,
               track_convergence: bool = False, n_valid=None,
               refill_divisor: int = DEFAULT_REFILL_DIVISOR) -> StepOutcome:
    """Traceable single-device pool scheduler over items xs [N, 4] with per-item actions [N].

    Every ``refill_every`` updates, at most ``ceil(lanes / refill_divisor)`` (but at least
    ``MIN_POOL``) finished or empty lanes are serviced: their outcome is written and they
    take the next queue items. The rest wait for the next refill, idling.

    ``n_valid`` (traced int, default N): only items ``0 .. n_valid - 1`` are run; the outputs
    of the rest stay zero. Use inside your own jit / shard_map; :func:`step_batch` is the
    checked, jitted entry and :func:`pooled_steps` the traceable multi-device one.
    """
    n_items = xs.shape[0]
    n_valid = jnp.asarray(n_items if n_valid is None else n_valid, jnp.int32)
    # The pool size does not depend on N, and the impact runs on the lanes too: every
    # floating-point operation then sees the same array shapes however the items are split
    # (so a sharded build is bit-identical to an unsharded one). Empty lanes idle.
    pool = max(1, pool)

    def pre(x, a):
        q_pre, physical = joint_state_unchecked(params, x)
        imp = impact(params, q_pre, a.impulse)
        return imp.q_post, physical, imp.impulse_energy, imp.collision_loss

    def impacts(start):
        # The impact of the ``pool`` queue items from ``start`` on: always [pool] lanes.
        idx = jnp.clip(start + jnp.arange(pool, dtype=jnp.int32), 0, n_items - 1)
        return jax.vmap(pre)(xs[idx], take_lanes(actions, idx))

    def init_from(items, imp):
        safe = jnp.clip(items, 0, n_items - 1)
        acts = take_lanes(actions, safe)
        q_post, physical, e_imp, e_col = imp
        carry = jax.vmap(lambda q, a, v: swing_init(params, q, a, heights, v))(
            q_post, acts, physical)
        return _Lane(carry, e_imp, e_col, physical), acts

    items0 = jnp.arange(pool, dtype=jnp.int32)
    carry0, acts0 = init_from(items0, impacts(jnp.int32(0)))
    buf_start0 = jnp.minimum(jnp.int32(pool), n_valid)
    buf0 = impacts(buf_start0)

    def finalize_lanes(c):
        out = jax.vmap(lambda cc: swing_finalize(params, cc, track_convergence))(c.swing)
        return out, (c.impulse_energy, c.collision_loss, c.physical)

    template = jax.eval_shape(finalize_lanes, carry0)
    outputs0 = jax.tree_util.tree_map(
        lambda s: jnp.zeros((n_items,) + s.shape[1:], s.dtype), template)

    pending_fn = jax.vmap(lambda c: swing_pending(params, c, track_convergence))
    update_fn = jax.vmap(lambda a, c, act: swing_update(params, a, heights, c, act))

    def body(state: PoolState) -> PoolState:
        items, (carry, acts), next_item = state.items, state.lanes, state.next_item
        outputs, (buf_start, buf) = state.outputs, state.aux

        def inner(_, c):
            # Lanes that finished mid-block idle on: once every height is resolved (and the
            # convergence search is over) further updates change no recorded outcome, and
            # the time limit is enforced exactly. See swing_update / updates_needed.
            active = (items >= 0) & (c.swing.n < params.max_updates)
            return _Lane(update_fn(acts, c.swing, active), c.impulse_energy, c.collision_loss,
                         c.physical)

        carry = jax.lax.fori_loop(0, refill_every, inner, carry)
        size = items.shape[0]
        finished = (items >= 0) & ~pending_fn(carry.swing)
        # Only the lanes that need it are serviced: those that finished (their outcome is
        # written) and, while the queue lasts, empty ones. At most ``m`` per refill (the
        # rest wait one block, idling as above), so the finalize, impact and init run on
        # [m] lanes instead of the whole pool.
        m = min(size, max(MIN_POOL, -(-size // refill_divisor)))
        service = finished | ((items < 0) & (next_item < n_valid))
        sel = jnp.nonzero(service, size=m, fill_value=size)[0]
        ok = sel < size
        sel_c = jnp.minimum(sel, size - 1)
        sub = take_lanes(carry, sel_c)
        sub_items = items[sel_c]
        res = finalize_lanes(sub)
        dest = jnp.where(ok & (sub_items >= 0), sub_items, n_items)
        outputs = jax.tree_util.tree_map(
            lambda o, r: o.at[dest].set(r, mode="drop"), outputs, res)
        rank = jnp.cumsum(ok, dtype=jnp.int32) - 1
        candidate = next_item + rank
        new_sub = jnp.where(ok, jnp.where(candidate < n_valid, candidate, -1), sub_items)
        # The new items' impacts come from a buffer of the next ``pool`` queue items,
        # recomputed when it runs out (the impact always runs on [pool] lanes).
        refresh = (next_item + m > buf_start + pool) & (next_item < n_valid)
        buf_start, buf = jax.lax.cond(refresh, lambda: (next_item, impacts(next_item)),
                                      lambda: (buf_start, buf))
        pos = jnp.clip(new_sub - buf_start, 0, pool - 1)
        fresh_carry, fresh_acts = init_from(new_sub, take_lanes(buf, pos))
        refill = ok & (new_sub >= 0)
        new_carry = tree_where(refill, fresh_carry, sub)
        new_acts = tree_where(refill, fresh_acts, take_lanes(acts, sel_c))
        carry = jax.tree_util.tree_map(lambda a, b: a.at[sel].set(b, mode="drop"), carry,
                                       new_carry)
        acts = jax.tree_util.tree_map(lambda a, b: a.at[sel].set(b, mode="drop"), acts,
                                      new_acts)
        new_items = items.at[sel].set(new_sub, mode="drop")
        next_item = jnp.minimum(next_item + jnp.sum(ok, dtype=jnp.int32), n_valid)
        return PoolState(items=new_items, lanes=(carry, acts), next_item=next_item,
                         outputs=outputs, aux=(buf_start, buf))

    # the lane pool (compassgait.pool): shrinking phases once the queue is drained, so the
    # last long swings do not keep a mostly idle pool running (up to max_step_time)
    state = PoolState(items=jnp.where(items0 < n_valid, items0, EMPTY), lanes=(carry0, acts0),
                      next_item=jnp.minimum(jnp.int32(pool), n_valid), outputs=outputs0,
                      aux=(buf_start0, buf0))
    state = drain(state, body, n_valid)
    out, (e_imp, e_col, physical) = state.outputs
    return StepOutcome(
        next_state=out.next_state, fallen=out.fallen, distance=out.distance,
        duration=out.duration, energy=step_energy(e_imp[:, None], out.hip_work, out.status,
                                                  params),
        crossing_updates=out.crossing_updates, max_backward_rate=out.max_backward_rate,
        convergence_height=out.convergence_height, impulse_energy=e_imp,
        collision_loss=e_col, physical=physical, updates=out.updates, status=out.status)


@functools.partial(jax.jit, static_argnames=("pool", "refill_every", "track_convergence",
                                             "n_devices", "refill_divisor"))
def _step_batch_jit(params, xs, actions, heights, pool, refill_every, track_convergence,
                    n_devices, refill_divisor=DEFAULT_REFILL_DIVISOR):
    run = functools.partial(pool_steps, params, pool=pool, refill_every=refill_every,
                            track_convergence=track_convergence,
                            refill_divisor=refill_divisor)
    if n_devices == 1:
        return run(xs, actions, heights)
    mesh = Mesh(np.array(jax.devices()[:n_devices]), ("items",))
    spec = PartitionSpec("items")
    return jax.shard_map(lambda x, a, h: run(x, a, h), mesh=mesh,
                         in_specs=(spec, spec, PartitionSpec()), out_specs=spec,
                         check_vma=False)(xs, actions, heights)


def broadcast_actions(actions: Controller, n: int) -> Controller:
    """A single controller -> stacked [n]; a stacked set [n] is returned unchanged."""
    if actions.alpha_des.ndim == 0:
        return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), actions)
    if actions.alpha_des.shape[0] != n:
        raise ValueError(f"actions: stacked batch of {actions.alpha_des.shape[0]} does not match "
                         f"{n} states")
    return actions


def step_batch(params: ModelParams, xs, actions: Controller, heights, *,
               track_convergence: bool = False, pool: int = DEFAULT_POOL,
               refill_every: int = DEFAULT_REFILL_EVERY, devices: int | None = None,
               refill_divisor: int = DEFAULT_REFILL_DIVISOR) -> StepOutcome:
    """:func:`~compassgait.step.step_unchecked` for many items, fast.

    Args:
        xs: Poincaré states [N, 4] (SI). Non-physical states come back fallen.
        actions: one controller (shared; an :class:`~compassgait.control.action.Action` or
            any :class:`~compassgait.control.base.Controller`) or a stacked set [N] of one
            controller type (one per state).
        heights: terrain heights [K] [m].
        track_convergence: also search the convergence height (GA); off by default.
        pool: lanes per device; refill_every: updates between refills.
        devices: number of local devices to split items over (default: all).
        refill_divisor: a refill services at most pool / refill_divisor lanes.
    Returns:
        StepOutcome with a leading [N] axis on every field.
    """
    xs = jnp.asarray(xs)
    if xs.ndim != 2 or xs.shape[-1] != 4 or xs.shape[0] == 0:
        raise ValueError(f"xs: expected a non-empty batch of Poincaré states [N, 4], got "
                         f"shape {xs.shape}")
    check_controller(actions, "actions")
    check_heights(heights)
    heights = jnp.asarray(heights, dtype=xs.dtype)
    n = xs.shape[0]
    for name, v in (("pool", pool), ("refill_every", refill_every),
                    ("refill_divisor", refill_divisor)):
        if int(v) < 1:
            raise ValueError(f"{name}={v}: must be a positive integer")
    actions = broadcast_actions(actions, n)
    n_dev = len(jax.devices()) if devices is None else int(devices)
    if not 1 <= n_dev <= len(jax.devices()):
        raise ValueError(f"devices={devices}: must lie in [1, {len(jax.devices())}]")
    n_dev = min(n_dev, n)
    pad = (-n) % n_dev
    if pad:
        xs = jnp.concatenate([xs, jnp.repeat(xs[-1:], pad, axis=0)])
        actions = jax.tree_util.tree_map(
            lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]), actions)
    out = _step_batch_jit(params, xs, actions, heights, pool, refill_every,
                          track_convergence, n_dev, refill_divisor)
    if pad:
        out = jax.tree_util.tree_map(lambda a: a[:n], out)
    return out


def balanced_layout(valid, n_devices: int):
    """Spread the valid items of ``valid`` [M] evenly over ``n_devices`` blocks of P slots.

    Returns (layout [D·P]: item index per slot, counts [D]: valid items at the front of each
    block, position [M]: the slot holding each item). Valid items keep their order and go
    round-robin over the blocks, so every device gets the same share whichever items are valid.
    """
    m = valid.shape[0]
    d = n_devices
    p = -(-m // d)
    order = jnp.argsort(~valid, stable=True).astype(jnp.int32)
    n_valid = jnp.sum(valid, dtype=jnp.int32)
    j = jnp.arange(d * p, dtype=jnp.int32)
    slot = (j % d) * p + j // d
    src = jnp.where(j < m, order[jnp.minimum(j, m - 1)], 0)
    layout = jnp.zeros(d * p, jnp.int32).at[slot].set(src)
    counts = jnp.clip((n_valid - jnp.arange(d, dtype=jnp.int32) + d - 1) // d, 0, p)
    position = jnp.zeros(m, jnp.int32).at[order].set(slot[:m])
    return layout, counts, position


def pooled_steps(params: ModelParams, xs, actions: Controller, heights, valid=None, *,
                 n_devices: int = 1, pool: int = DEFAULT_POOL,
                 refill_every: int = DEFAULT_REFILL_EVERY,
                 track_convergence: bool = False,
                 refill_divisor: int = DEFAULT_REFILL_DIVISOR) -> StepOutcome:
    """Traceable pooled evaluation of many items over ``n_devices`` local devices.

    The building block for callers that evaluate inside their own jitted loops (the GA's
    generations, the closed loop's steps). Same per-item results as
    :func:`~compassgait.step.step_unchecked` (and :func:`step_batch`).

    Args:
        xs: Poincaré states [M, 4] (SI); actions: stacked Action [M]; heights [K] [m].
        valid: bool [M] (default all): items with ``valid`` False are not run, their
            outputs are unspecified (mask them); the valid ones are spread evenly over the
            devices, so a batch with few valid items costs only those.
        n_devices: static; split over ``jax.devices()[:n_devices]`` with ``jax.shard_map``.
        pool: lanes per device (capped at the items per device).
    Returns:
        StepOutcome with a leading [M] axis on every field.
    """
    m = xs.shape[0]
    if valid is None:
        valid = jnp.ones((m,), bool)
    layout, counts, position = balanced_layout(valid, n_devices)
    xs_l = xs[layout]
    acts_l = take_lanes(actions, layout)
    # At most the items per device: idle lanes cost as much as busy ones. (Results agree across
    # device counts up to the last bits of floats either way: XLA compiles each program apart.)
    run = functools.partial(pool_steps, params, pool=min(pool, layout.shape[0] // n_devices),
                            refill_every=refill_every, track_convergence=track_convergence,
                            refill_divisor=refill_divisor)
    # shard_map even on one device: the per-device program is then the same for every
    # device count (XLA fuses across a plain call differently, changing last bits).
    mesh = Mesh(np.array(jax.devices()[:n_devices]), ("items",))
    spec = PartitionSpec("items")
    out = jax.shard_map(lambda x, a, h, c: run(x, a, h, n_valid=c[0]), mesh=mesh,
                        in_specs=(spec, spec, PartitionSpec(), spec), out_specs=spec,
                        check_vma=False)(xs_l, acts_l, heights, counts)
    return take_lanes(out, position)


__all__ = ["DEFAULT_POOL", "DEFAULT_REFILL_DIVISOR", "DEFAULT_REFILL_EVERY", "MIN_POOL",
           "POOL_SHRINK", "balanced_layout", "broadcast_actions", "pool_steps", "pooled_steps",
           "step_batch", "take_lanes", "tree_where"]
