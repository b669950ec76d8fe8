"""Walks on the Markov chain: many walkers in parallel on a transition table (one walker).

Each walker follows ``policy`` from its start state; every step samples a terrain height from
``probs`` with ``fold_in(key_w, t)`` (``key_w = split(key, W)[w]``) and moves to
``next_index[s, policy[s], k]``, accumulating the step's distance, energy and duration, until
the fall state, ``target_m`` metres or ``max_steps``. One walker is a ``lax.scan``; walkers are
a ``jax.vmap`` of it. Every walk on the chain — the chapter-5 MFPT walks (:func:`walk`, no
target) and the chapter-6 sustained walks (:func:`chain_walks`, 1 km) — is this walker and
returns one stats type, :class:`WalkStats` (the closed loop on the continuous model fills the
same type, :mod:`compassgait.closed_loop`).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait._validate import concrete
from compassgait.mdp.chain import END_FALL, PolicyChain
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.table import TransitionTable

KM_M = 1000.0
"""Length of one sustained walk [m] (the thesis's 1 km)."""


class WalkStats(eqx.Module):
    """Per walker [W] (or [B, W]).

    distance [m], energy [J], duration [s] and steps: sums over the successful steps;
    fell: a step fell (on the chain: the successor is the fall state, which includes leaving
    the grid); left_grid: the closed-loop walker's true state binned outside the grid (no policy
    there; a termination, not a physical fall; always False on the chain); done: reached the
    target distance; final_state: the grid state index the walker ended in (chain) or the bin of
    its last true state (closed loop; 0 when off the grid).
    """

    distance: jnp.ndarray
    energy: jnp.ndarray
    duration: jnp.ndarray
    steps: jnp.ndarray
    fell: jnp.ndarray
    left_grid: jnp.ndarray
    done: jnp.ndarray
    final_state: jnp.ndarray

    @property
    def steps_taken(self):
        """Steps taken including the one that fell [W] (the quantity whose mean is the MFPT)."""
        return self.steps + self.fell.astype(self.steps.dtype)


class WalkResult(eqx.Module):
    """The chapter-5 view of a chain walk (:func:`walk`), per walker [W]: steps (int32,
    including the falling step), distance [m] (sum over the successful steps), fell (bool;
    False = censored at max_steps), final_state (int32; 0 after a fall)."""

    steps: jnp.ndarray
    distance: jnp.ndarray
    fell: jnp.ndarray
    final_state: jnp.ndarray


def init_stats(dtype, state=FALL_STATE) -> WalkStats:
    """Empty :class:`WalkStats` for one walker starting in grid state ``state``."""
    z = jnp.zeros((), dtype)
    f = jnp.zeros((), bool)
    return WalkStats(distance=z, energy=z, duration=z, steps=jnp.zeros((), jnp.int32),
                     fell=f, left_grid=f, done=f,
                     final_state=jnp.asarray(state, jnp.int32))


def accumulate(st: WalkStats, ok, d, e, t, fell, left, target_m, state) -> WalkStats:
    """Add one step to a walker's stats: ``ok`` (the step succeeded) adds d [m], e [J], t [s];
    ``fell``/``left`` latch; ``state`` is the walker's state index after the step."""
    dist = st.distance + jnp.where(ok, d, 0.0)
    return WalkStats(distance=dist, energy=st.energy + jnp.where(ok, e, 0.0),
                     duration=st.duration + jnp.where(ok, t, 0.0),
                     steps=st.steps + ok.astype(jnp.int32), fell=st.fell | fell,
                     left_grid=st.left_grid | left, done=st.done | (ok & (dist >= target_m)),
                     final_state=jnp.asarray(state, jnp.int32))


def chain_walker(key, next_pi, dist_pi, dur_pi, en_pi, logp, start, target_m,
                 max_steps: int, w_pi=None, record: bool = False, exit_pi=None):
    """One walker on the policy chain (next_pi, dist_pi, dur_pi, en_pi: [S, K]; logp [K]).

    A ``lax.scan`` of ``max_steps`` steps; the walker stops accumulating after a fall or at
    ``target_m`` (pass ``inf`` for no target). Each step samples the height k with
    ``fold_in(key, t)``. On an interpolated chain (``next_pi`` [S, K, V] with vertex weights
    ``w_pi`` [S, K, V], :mod:`compassgait.mdp.interpolation`) it then samples the vertex
    v ~ w_pi[s, k] with ``fold_in(fold_in(key, t), 1)``, so V = 1 walks equal the plain chain's.
    ``record``: also return each step's successor [max_steps] (int32; -1 where the walker had
    already stopped, FALL_STATE for the falling step): (WalkStats, successors).
    ``exit_pi`` [S, K] bool: where an end is a grid exit, not a fall; such an end sets
    ``left_grid`` instead of ``fell`` (default: every end is ``fell``).
    """

    def body(c, t):
        s, st = c
        kt = jax.random.fold_in(key, t)
        k = jax.random.categorical(kt, logp)
        active = ~st.fell & ~st.left_grid & ~st.done
        if w_pi is None:
            s_next = next_pi[s, k]
        else:
            w = w_pi[s, k]
            v = jax.random.categorical(jax.random.fold_in(kt, 1),
                                       jnp.log(jnp.where(w > 0, w, 0.0)))
            s_next = next_pi[s, k, v]
        ok = active & (s_next != FALL_STATE)
        ended = active & ~ok
        left = ended & exit_pi[s, k] if exit_pi is not None else jnp.asarray(False)
        s_new = jnp.where(ok, s_next, jnp.where(ended, FALL_STATE, st.final_state))
        st = accumulate(st, ok, dist_pi[s, k], en_pi[s, k], dur_pi[s, k], ended & ~left,
                        left, target_m, s_new)
        rec = jnp.where(active, s_next, -1).astype(jnp.int32) if record else None
        return (jnp.where(ok, s_next, s), st), rec

    start = jnp.asarray(start, jnp.int32)
    (_, st), rec = jax.lax.scan(body, (start, init_stats(dist_pi.dtype, start)),
                                jnp.arange(max_steps))
    return (st, rec) if record else st


@functools.partial(jax.jit, static_argnames=("max_steps", "record"))
def _chain_jit(key, next_index, distance, duration, energy, probs, policy, starts, target_m,
               max_steps, record=False):
    s = jnp.arange(next_index.shape[0])
    pi = (next_index[s, policy], distance[s, policy], duration[s, policy], energy[s, policy])
    keys = jax.random.split(key, starts.shape[0])
    return jax.vmap(lambda k, st: chain_walker(k, *pi, jnp.log(probs), st, target_m,
                                               max_steps, record=record))(keys, starts)


def check_walk_args(n_walkers, max_steps, target_m) -> None:
    """Walker count and step limit >= 1, target distance > 0 m (``inf``: no target)."""
    if int(n_walkers) < 1 or int(max_steps) < 1:
        raise ValueError(f"n_walkers={n_walkers}, max_steps={max_steps}: must be >= 1")
    if not target_m > 0:
        raise ValueError(f"target_m={target_m}: must be > 0 m")


def _check_table_inputs(table, probs, policy, start, n_walkers, start_name) -> jnp.ndarray:
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    st = concrete(start)
    if st is not None:
        st = np.broadcast_to(np.asarray(st, dtype=np.int32), (int(n_walkers),))
        if np.any(st < 1) or np.any(st >= table.n_states):
            raise ValueError(f"{start_name}: grid state indices must lie in "
                             f"[1, {table.n_states - 1}] "
                             "(did the start state bin off the grid?)")
    pol = concrete(policy)
    if pol is not None and pol.shape != (table.n_states,):
        raise ValueError(f"policy: expected shape [S] = [{table.n_states}], got {pol.shape}")
    p = concrete(probs)
    if p is not None and p.shape != (table.n_heights,):
        raise ValueError(f"probs: expected [K] = [{table.n_heights}], got {p.shape}")
    return jnp.broadcast_to(jnp.asarray(start, jnp.int32), (int(n_walkers),))


def chain_walks(key, table: TransitionTable, probs, policy, start_index, n_walkers: int, *,
                target_m: float = KM_M, max_steps: int = 10_000, record: bool = False):
    """``n_walkers`` walks on the discretised chain from grid state(s) ``start_index`` (an
    index 1..N, or an int array [W]), until ``target_m`` metres, a fall (successor 0, incl.
    leaving the grid) or ``max_steps``.

    policy [S]. Returns :class:`WalkStats` [W] (with ``record``: also each step's successor
    state [W, max_steps], -1 after the walker stopped; the stats are the same walks').
    ``jax.vmap`` over policies works (``_chain_jit`` is pure).
    """
    check_walk_args(n_walkers, max_steps, target_m)
    starts = _check_table_inputs(table, probs, policy, start_index, n_walkers, "start_index")
    return _chain_jit(key, table.next_index, table.distance, table.duration, table.energy,
                      jnp.asarray(probs), jnp.asarray(policy, jnp.int32), starts,
                      float(target_m), int(max_steps), bool(record))


def walk(key, table: TransitionTable, probs, policy, start, n_walkers: int,
         max_steps: int) -> WalkResult:
    """Chapter-5 walks: :func:`chain_walks` with no target distance, for up to ``max_steps``
    steps each (same keys, same walker).

    start: a grid state index (1..N) for all walkers, or an int array [W] of them.
    Returns a :class:`WalkResult` with fields of shape [W] (``steps`` includes the falling
    step, so its mean over fallen walkers estimates the MFPT).
    """
    check_walk_args(n_walkers, max_steps, float("inf"))
    starts = _check_table_inputs(table, probs, policy, start, n_walkers, "start")
    st = _chain_jit(key, table.next_index, table.distance, table.duration, table.energy,
                    jnp.asarray(probs), jnp.asarray(policy, jnp.int32), starts, float("inf"),
                    int(max_steps))
    return WalkResult(steps=st.steps_taken, distance=st.distance, fell=st.fell,
                      final_state=st.final_state)


@functools.partial(jax.jit, static_argnames=("max_steps", "record", "split_exits"))
def _policy_chain_jit(key, arrays, probs, starts, target_m, max_steps, record=False,
                      split_exits=False):
    index, weight, distance, duration, energy, ends = arrays
    keys = jax.random.split(key, starts.shape[0])
    exit_pi = (ends & ~END_FALL) != 0 if split_exits else None
    return jax.vmap(lambda k, st: chain_walker(
        k, index, distance, duration, energy, jnp.log(probs), st,
        target_m, max_steps, w_pi=weight, record=record, exit_pi=exit_pi))(keys, starts)


CHAIN_ROWS_BUCKET = 1024
"""The chain walker compiles once per row-count bucket: a chain's rows are padded up to
``CHAIN_ROWS_BUCKET`` x the next power of two (padding rows end at once and are never
entered: no successor points to them), so chains of different sizes share one program and
walk exactly as unpadded."""


def _padded_rows(chain: PolicyChain) -> tuple:
    """(index, weight, distance, duration, energy, ends) [R, ...] padded to the bucket."""
    n = int(np.shape(chain.index)[0])
    r = CHAIN_ROWS_BUCKET
    while r < n:
        r *= 2
    arrays = (chain.index, chain.weight, chain.distance, chain.duration, chain.energy,
              chain.ends)
    if r == n:
        return tuple(jnp.asarray(a) for a in arrays)
    out = []
    for i, a in enumerate(arrays):
        a = jnp.asarray(a)
        pad = jnp.zeros((r - n,) + a.shape[1:], a.dtype)
        if i == 1:  # weight: the fall vertex (slot 0, index 0) with weight 1
            pad = pad.at[..., 0].set(1)
        out.append(jnp.concatenate([a, pad]))
    return tuple(out)


def walk_chain(key, chain: PolicyChain, n_walkers: int, *, target_m: float = KM_M,
               max_steps: int = 10_000, starts=None, record: bool = False,
               split_exits: bool = False):
    """``n_walkers`` walks on any :class:`~compassgait.mdp.chain.PolicyChain` (the one
    chain walker: height k ~ probs with ``fold_in(key_w, t)``, then the vertex v ~
    weight[s, k] with ``fold_in(fold_in(key_w, t), 1)``; V = 1 gives the plain chain's walks
    exactly).

    Starts: ``starts`` [W] (points 1..N) if given; else the chain's one start point; else
    (several start points) drawn from its start weights with ``fold_in(key, 1)``. A walk
    ends at an end, ``target_m`` or ``max_steps``. An end is ``fell`` (the chains' convention
    for walks), or with ``split_exits`` ``fell`` for a fall and ``left_grid`` for a grid exit
    (the chain's ``ends`` labels, as the closed loop reports them).
    Returns :class:`WalkStats` [W] (with ``record``: also the successors [W, max_steps]).
    """
    if not isinstance(chain, PolicyChain):
        raise ValueError("chain: expected a compassgait.mdp.chain.PolicyChain")
    check_walk_args(n_walkers, max_steps, target_m)
    n = int(n_walkers)
    if starts is not None:
        st = np.broadcast_to(np.asarray(starts, np.int32), (n,))
        if np.any(st < 1) or np.any(st > chain.n_points):
            raise ValueError(f"starts: point indices must lie in [1, {chain.n_points}]")
        starts = jnp.asarray(st)
    else:
        sw = np.asarray(chain.start_weight)
        if sw.size == 0:
            raise ValueError("starts: the chain has no start point; pass starts=[W]")
        if sw.size == 1:
            starts = jnp.broadcast_to(jnp.asarray(chain.start_index, jnp.int32)[0], (n,))
        else:
            swj = jnp.asarray(sw)
            j = jax.random.categorical(jax.random.fold_in(key, 1),
                                       jnp.log(jnp.where(swj > 0, swj, 0.0)), shape=(n,))
            starts = jnp.asarray(chain.start_index, jnp.int32)[j]
    return _policy_chain_jit(key, _padded_rows(chain), jnp.asarray(chain.probs), starts,
                             float(target_m), int(max_steps), bool(record), bool(split_exits))


def monte_carlo_mfpt(result: WalkResult) -> tuple[float, float]:
    """(mean steps to fall, its standard error) over walkers that fell; ValueError if censored."""
    steps = np.asarray(result.steps)
    fell = np.asarray(result.fell)
    if not np.all(fell):
        raise ValueError(f"{int((~fell).sum())} of {fell.size} walkers did not fall within "
                         "max_steps; raise max_steps for an unbiased Monte Carlo MFPT")
    return float(steps.mean()), float(steps.std(ddof=1) / np.sqrt(steps.size))


__all__ = [
    "CHAIN_ROWS_BUCKET",
    "KM_M", "WalkResult", "WalkStats", "accumulate", "chain_walker", "chain_walks",
    "check_walk_args", "init_stats", "monte_carlo_mfpt", "walk", "walk_chain",
]
