"""Closed-loop walks on the continuous model (chapter 6, (b)).

At every step the policy is looked up at the bin of the walker's *true* state, and the true step
is simulated with a sampled terrain height. :func:`closed_loop_walks` runs the walkers in a pool
of lanes (as :func:`compassgait.batch.step_batch` runs steps): each walker takes its next step
as soon as its previous one ends. ``_closed_walker`` is the same walk for one walker as a
``lax.scan`` of :func:`closed_loop_step` (the per-example reference; identical results, tested).
The stats type is the chain's, :class:`compassgait.mdp.walk.WalkStats`, so chain (a) and closed
loop (b) reduce through the same :func:`compassgait.analysis.walks.walk_summary`.
"""

from __future__ import annotations

import functools
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from compassgait.batch import DEFAULT_POOL, DEFAULT_REFILL_EVERY, balanced_layout
from compassgait.control.base import Controller, check_controller
from compassgait.mdp.grid import FALL_STATE, OFF_GRID_MODES, Grid, check_off_grid
from compassgait.mdp.interpolation import check_rule
from compassgait.mdp.lookup import lookup_state, policy_action
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.walk import KM_M, WalkStats, accumulate, check_walk_args, init_stats
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.model.params import ModelParams
from compassgait.policy import Policy
from compassgait.pool import EMPTY, PoolState, drain, take_lanes, tree_where
from compassgait.step import (
    SwingCarry,
    step_energy,
    step_unchecked,
    swing_finalize,
    swing_init,
    swing_pending,
    swing_update,
)


def sample_height(key, logp, heights, continuous_sigma):
    """One terrain height [m]: from the discrete distribution (``continuous_sigma`` None) or
    N(0, sigma^2) (continuous terrain, beyond the thesis)."""
    if continuous_sigma is None:
        return heights[jax.random.categorical(key, logp)]
    return continuous_sigma * jax.random.normal(key, (), heights.dtype)


def step_height(src, t, logp, heights, continuous_sigma, from_profile: bool = False):
    """The height [m] of a walker's step ``t``: ``src`` is the walker's PRNG key (a height
    drawn by :func:`sample_height` with ``fold_in(key, t)``), or with ``from_profile`` its
    height profile [T] (height ``t``; the last one is repeated past the end, where the walk has
    stopped)."""
    if from_profile:
        return src[jnp.minimum(t, src.shape[-1] - 1)]
    return sample_height(jax.random.fold_in(src, t), logp, heights, continuous_sigma)


def closed_loop_step(params: ModelParams, grid: Grid, actions: Controller, policy, x, height,
                     off_grid: str = "stop", interpolation: str = "nearest"):
    """One closed-loop step of one walker: bin the true state x [4] (see
    :func:`lookup_state`), take ``policy`` there, simulate the true step at ``height``.
    With ``interpolation`` 'simplex' or 'multilinear', ``policy`` is Q [S, A] and the action
    is the greedy one of the interpolated Q at x
    (:func:`compassgait.mdp.interpolation.interpolated_policy_lookup`).
    Returns (on_grid, action index, StepOutcome [1])."""
    on_grid, a = policy_action(grid, policy, x, off_grid, interpolation)
    act = jax.tree_util.tree_map(lambda v: v[a], actions)
    # Off the grid (no policy) the step is skipped: a non-physical input returns at once.
    x_in = jnp.where(on_grid, x, 0.0)
    out = step_unchecked(params, x_in, act, jnp.reshape(height, (1,)), track_convergence=False)
    return on_grid, a, out


def _closed_walker(params, grid, actions, policy, logp, heights, key, x0, target_m,
                   max_steps, continuous_sigma, record, off_grid, interpolation="nearest",
                   from_profile=False):
    def body(c, t):
        x, st = c
        active = ~st.fell & ~st.left_grid & ~st.done
        h = step_height(key, t, logp, heights, continuous_sigma, from_profile)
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
    (x_end, st), rec = jax.lax.scan(body, c0, jnp.arange(max_steps))
    return st, rec, x_end


@functools.partial(jax.jit, static_argnames=("max_steps", "continuous_sigma", "record",
                                             "off_grid", "interpolation", "final_x",
                                             "from_profile"))
def _closed_jit(params, grid, actions, policy, probs, heights, keys, x0, target_m, max_steps,
                continuous_sigma, record, off_grid, interpolation="nearest", final_x=False,
                from_profile=False):
    logp = jnp.log(probs)
    st, rec, x_end = jax.vmap(lambda k: _closed_walker(
        params, grid, actions, policy, logp, heights, k, x0, target_m, max_steps,
        continuous_sigma, record, off_grid, interpolation, from_profile))(keys)
    return (st, rec, x_end) if final_x else (st, rec)


# ---------------------------------------------------------------------------------------------
# Pooled walks: every walker takes its next step as soon as its previous one ends


class _WalkLane(eqx.Module):
    """One lane of the walker pool (scalars unless shaped; the lane's walker index on this
    device is the pool's ``items``).

    x [4]: pre-step true state (SI);
    t: steps attempted (the scan index of the step in flight); stats: its WalkStats so far;
    swing: the swing in flight (one height); impulse_energy [J]: its push-off energy;
    on_grid / action / height [m]: the step's lookup and terrain.
    """

    x: jnp.ndarray
    t: jnp.ndarray
    stats: WalkStats
    swing: SwingCarry
    impulse_energy: jnp.ndarray
    on_grid: jnp.ndarray
    action: jnp.ndarray
    height: jnp.ndarray


def _begin_step(params, grid, actions, policy, logp, heights, continuous_sigma, off_grid,
                interpolation, key, x, t, from_profile=False):
    """Start step ``t`` of one walker at true state x [4]: height, lookup, push-off, impact
    and the swing's initial carry (the same operations as :func:`closed_loop_step`)."""
    h = step_height(key, t, logp, heights, continuous_sigma, from_profile)
    on_grid, a = policy_action(grid, policy, x, off_grid, interpolation)
    act = jax.tree_util.tree_map(lambda v: v[a], actions)
    x_in = jnp.where(on_grid, x, 0.0)
    q_pre, physical = joint_state_unchecked(params, x_in)
    imp = impact(params, q_pre, act.impulse)
    sw = swing_init(params, imp.q_post, act, jnp.reshape(h, (1,)), physical)
    return sw, imp.impulse_energy, on_grid, a, h, act


def _walk_pool(params, grid, actions, policy, logp, heights, keys, x0, target_m, n_valid, *,
               max_steps: int, continuous_sigma, record: bool, off_grid: str,
               interpolation: str, pool: int, refill_every: int, from_profile: bool = False):
    """Single-device walker pool over walkers 0 .. n_valid - 1 of ``keys`` [W] (with
    ``from_profile``, their height profiles [W, T]): (WalkStats [W], final x [W, 4], record
    arrays [W, T] or None)."""
    n_w = keys.shape[0]
    dtype = x0.dtype
    stats0 = init_stats(dtype, grid.bin(x0))
    begin = jax.vmap(lambda k, x, t: _begin_step(params, grid, actions, policy, logp, heights,
                                                 continuous_sigma, off_grid, interpolation,
                                                 k, x, t, from_profile))
    update = jax.vmap(lambda act, c, h, on: swing_update(params, act, jnp.reshape(h, (1,)), c,
                                                         on))
    pending = jax.vmap(lambda c: swing_pending(params, c, False))
    finalize = jax.vmap(lambda c: swing_finalize(params, c, False))

    def start(walker, x, t, stats):
        sw, e_imp, on_grid, a, h, act = begin(keys[jnp.clip(walker, 0, n_w - 1)], x, t)
        return _WalkLane(x, t, stats, sw, e_imp, on_grid, a, h), act

    lanes0 = jnp.arange(pool, dtype=jnp.int32)
    walker0 = jnp.where(lanes0 < n_valid, lanes0, EMPTY)

    def bcast(tree, n):
        return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), tree)

    lane0, act0 = start(walker0, bcast(x0, pool), jnp.zeros((pool,), jnp.int32),
                        bcast(stats0, pool))
    out_stats = jax.tree_util.tree_map(lambda a: jnp.zeros((n_w,) + a.shape[1:], a.dtype),
                                       lane0.stats)
    out_x = jnp.zeros((n_w, 4), dtype)
    if record:
        rec0 = (jnp.zeros((n_w, max_steps, 4), dtype), jnp.zeros((n_w, max_steps), dtype),
                jnp.zeros((n_w, max_steps), jnp.int32), jnp.zeros((n_w, max_steps), bool))
    else:
        rec0 = ()

    def body(state: PoolState) -> PoolState:
        walker_in, (lane, act), next_w = state.items, state.lanes, state.next_item
        (out_stats, out_x), rec = state.outputs, state.aux

        def inner(_, c):
            on = (walker_in >= 0) & (c.swing.n < params.max_updates)
            return eqx.tree_at(lambda l: l.swing, c, update(act, c.swing, c.height, on))

        lane = jax.lax.fori_loop(0, refill_every, inner, lane)
        finished = (walker_in >= 0) & ~pending(lane.swing)
        # the step's outcome, as _closed_walker's body computes it for an active walker
        out = finalize(lane.swing)
        energy = step_energy(lane.impulse_energy[:, None], out.hip_work, out.status,
                             params)[:, 0]
        fallen = out.fallen[:, 0]
        ok = lane.on_grid & ~fallen
        x_new = jnp.where(ok[:, None], out.next_state[:, 0], lane.x)
        state_new = jnp.where(ok, grid.bin(x_new), FALL_STATE)
        st_new = jax.vmap(accumulate, in_axes=(0, 0, 0, 0, 0, 0, 0, None, 0))(
            lane.stats, ok, out.distance[:, 0], energy, out.duration[:, 0],
            lane.on_grid & fallen, ~lane.on_grid, target_m, state_new)
        if record:
            w_rec = jnp.where(finished, walker_in, n_w)
            rec = (rec[0].at[w_rec, lane.t].set(lane.x, mode="drop"),
                   rec[1].at[w_rec, lane.t].set(lane.height, mode="drop"),
                   rec[2].at[w_rec, lane.t].set(lane.action, mode="drop"),
                   rec[3].at[w_rec, lane.t].set(True, mode="drop"))
        stats = tree_where(finished, st_new, lane.stats)
        x = jnp.where(finished[:, None], x_new, lane.x)
        t = jnp.where(finished, lane.t + 1, lane.t)
        cont = finished & ~stats.fell & ~stats.left_grid & ~stats.done & (t < max_steps)
        ended = finished & ~cont
        dest = jnp.where(ended, walker_in, n_w)
        out_stats = jax.tree_util.tree_map(lambda o, r: o.at[dest].set(r, mode="drop"),
                                           out_stats, stats)
        out_x = out_x.at[dest].set(x, mode="drop")
        # free lanes take the next waiting walker (from x0, t = 0)
        free = ended | (walker_in < 0)
        rank = jnp.cumsum(free, dtype=jnp.int32) - 1
        cand = next_w + rank
        walker = jnp.where(free, jnp.where(cand < n_valid, cand, EMPTY), walker_in)
        next_w = jnp.minimum(next_w + jnp.sum(free, dtype=jnp.int32), n_valid)
        fresh = free & (walker >= 0)
        x = jnp.where(fresh[:, None], x0, x)
        t = jnp.where(fresh, 0, t)
        stats = tree_where(fresh, bcast(stats0, fresh.shape[0]), stats)
        new_lane, new_act = start(walker, x, t, stats)
        restart = cont | fresh
        lane = tree_where(restart, new_lane, lane)
        act = tree_where(restart, new_act, act)
        return PoolState(items=walker, lanes=(lane, act), next_item=next_w,
                         outputs=(out_stats, out_x), aux=rec)

    state = PoolState(items=walker0, lanes=(lane0, act0),
                      next_item=jnp.minimum(jnp.int32(pool), n_valid),
                      outputs=(out_stats, out_x), aux=rec0)
    state = drain(state, body, n_valid)
    out_stats, out_x = state.outputs
    return out_stats, out_x, (state.aux if record else None)


@functools.partial(jax.jit, static_argnames=("max_steps", "continuous_sigma", "record",
                                             "off_grid", "interpolation", "n_devices", "pool",
                                             "refill_every", "final_x", "from_profile"))
def _pooled_jit(params, grid, actions, policy, probs, heights, keys, x0, target_m, max_steps,
                continuous_sigma, record, off_grid, interpolation, n_devices, pool,
                refill_every, final_x=False, from_profile=False):
    logp = jnp.log(probs)
    n_w = keys.shape[0]
    layout, counts, position = balanced_layout(jnp.ones((n_w,), bool), n_devices)
    run = functools.partial(
        _walk_pool, params, grid, actions, policy, logp, heights, max_steps=max_steps,
        continuous_sigma=continuous_sigma, record=record, off_grid=off_grid,
        interpolation=interpolation, pool=min(pool, -(-n_w // n_devices)),
        refill_every=refill_every, from_profile=from_profile)
    mesh = Mesh(np.array(jax.devices()[:n_devices]), ("walkers",))
    spec = PartitionSpec("walkers")
    st, x_end, rec = jax.shard_map(
        lambda k, c: run(k, x0, target_m, c[0]), mesh=mesh, in_specs=(spec, spec),
        out_specs=spec, check_vma=False)(keys[layout], counts)
    st, x_end, rec = take_lanes((st, x_end, rec), position)
    if not record:
        return (st, None, x_end) if final_x else (st, None)
    # Steps not taken (after the walker stopped) are recorded as _closed_walker records them:
    # the frozen state, the sampled height, the action looked up at x = 0, active False.
    t_all = jnp.arange(max_steps)
    h = jax.vmap(lambda k: jax.vmap(lambda t: step_height(
        k, t, logp, heights, continuous_sigma, from_profile))(t_all))(keys)
    a_idle = policy_action(grid, policy, jnp.zeros_like(x0), off_grid, interpolation)[1]
    rx, rh, ra, active = rec
    rx = jnp.where(active[..., None], rx, x_end[:, None, :])
    rh = jnp.where(active, rh, h)
    ra = jnp.where(active, ra, a_idle)
    return (st, (rx, rh, ra, active), x_end) if final_x else (st, (rx, rh, ra, active))


def check_profile(profile, n_walkers: int) -> np.ndarray:
    """A terrain profile for :func:`closed_loop_walks`: heights [T] (m, every walker) or
    [W, T] (one per walker), finite, T >= 1. Returns it as float64 [W, T]."""
    p = np.asarray(profile, np.float64)
    if p.ndim == 1:
        p = np.broadcast_to(p, (n_walkers, p.shape[0]))
    if p.ndim != 2 or p.shape[0] != n_walkers or p.shape[1] == 0:
        raise ValueError(f"profile: expected heights [T] or [W, T] = [{n_walkers}, T] with "
                         f"T >= 1 (m), got shape {np.shape(profile)}")
    if not np.all(np.isfinite(p)):
        bad = np.argwhere(~np.isfinite(p))[0].tolist()
        raise ValueError(f"profile: contains NaN or inf (first at index {bad})")
    return np.ascontiguousarray(p)


STOP_REASONS = ("fell", "left_grid", "target", "end_of_profile", "max_steps")
"""Why a closed-loop walker stopped (:func:`stop_reasons` codes are indices into this)."""


def stop_reasons(stats: WalkStats, max_steps: int, profile_steps: int | None = None):
    """Why each walker stopped, int [W] indexing :data:`STOP_REASONS`: it fell, its state
    left the grid, it reached the target distance, it walked its whole profile (all
    ``profile_steps`` steps of it; ``None``: no profile) or it hit ``max_steps``."""
    steps = np.asarray(stats.steps)
    r = np.full(steps.shape, STOP_REASONS.index("max_steps"), np.int32)
    if profile_steps is not None:
        r = np.where(steps >= profile_steps, STOP_REASONS.index("end_of_profile"), r)
    r = np.where(np.asarray(stats.done), STOP_REASONS.index("target"), r)
    r = np.where(np.asarray(stats.left_grid), STOP_REASONS.index("left_grid"), r)
    return np.where(np.asarray(stats.fell), STOP_REASONS.index("fell"), r).astype(np.int32)


class WalkRecord(eqx.Module):
    """Per-step record of closed-loop walkers [W, T]: pre-step state x [W, T, 4], terrain
    height [m], action index, active (the step was taken)."""

    x: jnp.ndarray
    height: jnp.ndarray
    action: jnp.ndarray
    active: jnp.ndarray


class ClosedLoopResult(eqx.Module):
    """What :func:`run_closed_loop` returns (W walkers, T = ``max_steps``).

    stats: :class:`WalkStats` [W]; records: a :class:`WalkRecord` [W, T] if ``record`` was
    asked, else None; final_x [W, 4] (SI): each walker's last true state if ``final_x`` was
    asked, else None (for a walker that ``left_grid``, the off-grid state it stopped at, e.g.
    for :func:`compassgait.analysis.walks.exit_side_counts`).
    """

    stats: WalkStats
    records: WalkRecord | None = None
    final_x: jnp.ndarray | None = None


def closed_loop_walks(key, params: ModelParams, grid: Grid, actions: Controller, policy, x0,
                      probs, n_walkers: int, *, record: bool = False, final_x: bool = False,
                      **kwargs):
    """:func:`run_closed_loop`'s :class:`WalkStats` [W] (same arguments).

    With ``record`` or ``final_x`` it returns the older tuple ``(stats, records)``,
    ``(stats, final_x)`` or ``(stats, records, final_x)`` with a DeprecationWarning: call
    :func:`run_closed_loop` for those, whose :class:`ClosedLoopResult` has fixed fields.
    """
    res = run_closed_loop(key, params, grid, actions, policy, x0, probs, n_walkers,
                          record=record, final_x=final_x, **kwargs)
    if not (record or final_x):
        return res.stats
    warnings.warn("closed_loop_walks(..., record=/final_x=) returns a tuple whose length "
                  "depends on the flags; use run_closed_loop(...), a ClosedLoopResult "
                  "(.stats, .records, .final_x)", DeprecationWarning, stacklevel=2)
    return (res.stats,) + ((res.records,) if record else ()) + ((res.final_x,) if final_x
                                                                 else ())


def run_closed_loop(key, params: ModelParams, grid: Grid, actions: Controller, policy, x0,
                    probs, n_walkers: int, *, heights=None, target_m: float = KM_M,
                    max_steps: int = 4000, continuous_sigma: float | None = None,
                    record: bool = False, off_grid: str = "stop",
                    interpolation: str | None = None, devices: int | None = None,
                    pooled: bool = True, final_x: bool = False,
                    profile=None) -> ClosedLoopResult:
    """(b) ``n_walkers`` closed-loop walks on the continuous model from state x0 [4] (SI).

    At every step: s = grid.bin(true x); a = policy[s]; height sampled from ``probs`` over
    ``heights`` [K] (a table's ``heights``) with ``fold_in(key_w, t)`` (key_w = ``split(key,
    W)``), or from N(0, continuous_sigma^2); the true step ``step_unchecked(params, x,
    actions[a], [h])``. A walker stops at a fall, when its state bins off the grid
    (``left_grid``), at ``target_m`` or after ``max_steps``; ``off_grid='nearest'`` instead
    looks the policy up at the nearest edge bin and walks on (see :func:`lookup_state`).
    Returns a :class:`ClosedLoopResult`: ``stats`` [W], and ``records`` [W, T] if ``record``,
    ``final_x`` [W, 4] if ``final_x`` (else None).
    ``interpolation`` 'simplex'/'multilinear': ``policy`` is Q [S, A] (e.g. ``VIResult.q``)
    and each step takes the greedy action of Q interpolated at the true state (default
    'nearest').

    ``actions``: the action set, a stacked :class:`~compassgait.control.base.Controller` [A]
    of any one type (e.g. a stacked :class:`~compassgait.control.action.Action`).
    ``policy`` may be a loaded :class:`compassgait.policy.Policy`: it is refused (one line
    naming what differs) unless its grid and action set equal ``grid`` and ``actions``; its
    own lookup (policy or Q) and interpolation rule are used.

    ``profile``: walk a given terrain instead of drawing heights: heights [T] (m) that every
    walker steps onto in order (step t onto ``profile[t]``), or [W, T] one profile per walker.
    ``probs``, ``heights``, ``continuous_sigma`` and ``key`` are then unused (``probs`` and
    ``heights`` may be None), and a walker also stops at the end of its profile (so at most
    ``min(max_steps, T)`` steps); :func:`stop_reasons` names why each walker stopped.

    Walkers run in a pool of lanes split over ``devices`` local devices (default all): each
    walker takes its next step as soon as its previous one ends, and a stopped walker's lane
    takes the next waiting walker, so no walker waits for the slowest swing of a step. The
    pool and the per-walker ``lax.scan`` core (``pooled=False``; the framework's walks before
    the pool) take the same steps for the same keys, but XLA rounds the two programs' swings
    differently in the last bit, and a long walk amplifies that: on the quick ch6 printed
    policy (8 walkers, ~147 steps) both give identical step, fall and grid-exit counts while
    the walked distances differ by up to 3.2 cm (speed 1.1010 vs 1.1003 m/s). Pass
    ``pooled=False`` to reproduce results of the scan exactly.
    """
    if isinstance(grid, TransitionTable):
        raise ValueError("grid: expected a compassgait.mdp.Grid (pass table.grid and "
                         "heights=table.heights)")
    off_grid = check_off_grid(off_grid)
    check_walk_args(n_walkers, max_steps, target_m)
    n_act = check_controller(actions, "actions", stacked=True)
    if profile is not None:
        prof = check_profile(profile, int(n_walkers))
        max_steps = min(int(max_steps), prof.shape[1])
        heights = np.zeros(1) if heights is None else heights
        probs = np.ones(np.shape(heights)) / np.size(heights) if probs is None else probs
    if heights is None:
        raise ValueError("heights: required (the terrain heights [K] of probs, e.g. a "
                         "table's heights) unless a profile is given")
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
    if isinstance(policy, Policy):
        policy.check_matches(grid=grid, actions=actions, interpolation=interpolation)
        interpolation = policy.interpolation
        policy = policy.lookup
    interpolation = "nearest" if interpolation is None else interpolation
    if check_rule(interpolation) == "nearest":
        policy = jnp.asarray(policy, jnp.int32)
        if policy.shape != (grid.n_states,):
            raise ValueError(f"policy: expected [S] = [{grid.n_states}], got {policy.shape}")
        pmin, pmax = int(jnp.min(policy)), int(jnp.max(policy))
        if pmin < 0 or pmax >= n_act:
            raise ValueError(f"policy: action indices must lie in [0, {n_act}) (the action "
                             f"set's size), got {pmin}..{pmax}")
    else:
        policy = jnp.asarray(policy, jnp.float64)
        if policy.ndim != 2 or policy.shape != (grid.n_states, n_act):
            raise ValueError(f"policy: with interpolation={interpolation!r} expected Q values "
                             f"[S, A] = [{grid.n_states}, {n_act}], got {policy.shape}")
    if continuous_sigma is not None and not continuous_sigma > 0:
        raise ValueError(f"continuous_sigma={continuous_sigma}: must be > 0 m or None")
    n_all = len(jax.devices())
    n_dev = n_all if devices is None else int(devices)
    if not 1 <= n_dev <= n_all:
        raise ValueError(f"devices={devices}: must lie in [1, {n_all}]")
    keys = jax.random.split(key, int(n_walkers))
    sig = None if continuous_sigma is None else float(continuous_sigma)
    from_profile = profile is not None
    if from_profile:  # the walkers' terrain sources are their profiles, not PRNG keys
        keys, sig = jnp.asarray(prof, jnp.float64), None
    if not pooled:  # the per-walker lax.scan reference (one step for all walkers at a time)
        out = _closed_jit(params, grid, actions, policy, jnp.asarray(probs, jnp.float64),
                          jnp.asarray(heights, jnp.float64), keys, x0, float(target_m),
                          int(max_steps), sig, bool(record), off_grid, interpolation,
                          bool(final_x), from_profile)
    else:
        out = _pooled_jit(params, grid, actions, policy, jnp.asarray(probs, jnp.float64),
                          jnp.asarray(heights, jnp.float64), keys, x0, float(target_m),
                          int(max_steps), sig, bool(record), off_grid, interpolation,
                          min(n_dev, int(n_walkers)), DEFAULT_POOL, DEFAULT_REFILL_EVERY,
                          bool(final_x), from_profile)
    st, rec = out[0], out[1]
    return ClosedLoopResult(
        stats=st,
        records=WalkRecord(x=rec[0], height=rec[1], action=rec[2], active=rec[3])
        if record else None,
        final_x=out[2] if final_x else None)



__all__ = [
    "ClosedLoopResult", "OFF_GRID_MODES", "STOP_REASONS", "WalkRecord", "check_profile",
    "closed_loop_step", "closed_loop_walks", "lookup_state", "policy_action",
    "run_closed_loop", "sample_height", "step_height", "stop_reasons",
]
