"""Chapter 6: the hierarchical walking controller — action sets, Eq. 6.1 learning, sustained
walks on the chain and closed loop on the continuous model, weight sweeps and clustering.

Pieces (all SI; costs minimised, gamma = 0.9, V(fall) = 0 as in :mod:`compassgait.mdp`):

* Action space: :func:`walking_action_set` = step sizes x heuristic weights w (Eq. 4.1-4.3),
  index ``a = i_step * len(weights) + i_weight``; :func:`strided_grid` coarsens Table 5.1.
* Eq. 6.1 learning: g = -(W_R D + W_E D/E + W_S D/t) per successful step. The cost is linear
  in the weights, so :func:`expected_cost_terms` precomputes the three expected terms [3, S, A]
  once and a weight triple's expected cost is a dot product; :func:`solve_weights` runs
  synchronous VI for B triples in one ``lax.map``-batched vmap (never materialising B cost
  tensors [S, A, K]). :func:`learn_on_trajectory` is the thesis's loop: asynchronous VI along
  the walker's trajectory (restart at a random grid state after a fall) until ten consecutive
  1 km walks have mean speed and SCT within 5 % (:func:`km_rule_update`).
* Walks: :func:`chain_walks` (a) on the discretised chain, :func:`closed_loop_walks` (b) on the
  continuous model — at every step the policy is looked up at the bin of the *true* state and
  :func:`compassgait.step.step_unchecked` is simulated with a sampled terrain height; walkers
  are a ``jax.vmap`` of a ``lax.scan`` over steps; a fallen (or finished) walker stops
  accumulating. :func:`walk_summary` reduces either to speed, SCT (6 kg and the thesis's 3 kg
  normalisation), steps, falls per km, energy per step and a Monte Carlo MFPT estimate.
* :func:`operating_points`: count distinct (speed, SCT) operating points with the thesis's
  0.05 m/s / 0.05 SCT tolerance (complete linkage), :func:`kmeans_points` for k centres.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait.analysis.metrics import THESIS_SCT_MASS_KG
from compassgait.control.action import Action
from compassgait.control.heuristic import base_profile, heuristic_actions
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.value_iteration import (
    DEFAULT_TOL,
    GAMMA,
    VIResult,
    bellman_q,
    on_trajectory_backup,
)
from compassgait.model.params import ModelParams
from compassgait.step import step_unchecked

KM_M = 1000.0
"""Length of one sustained walk [m] (the thesis's 1 km)."""
KM_WALKS_REQUIRED = 10
"""Consecutive 1 km walks the learning loop's stopping rule requires."""
KM_REL_TOL = 0.05
"""Largest relative deviation of each walk's speed and SCT from the ten-walk mean."""
POINT_TOL = (0.05, 0.05)
"""The thesis's lumping tolerance for operating points: (speed m/s, SCT)."""
DEFAULT_BATCH = 4
"""Weight triples solved per vmapped batch (bounds memory at B x [S, A, K] gathers)."""


# --- Action space and grids ------------------------------------------------------------------

def walking_action_set(bounds=thesis.TABLE_6_2_BOUNDS, weights=thesis.HEURISTIC_WEIGHTS,
                       step_sizes_rad=None, profile: str = "ramped") -> Action:
    """Step sizes x heuristic weights as one stacked Action [A = n_steps x n_weights].

    Default: the thesis's 9 step sizes x w in (0, .2, ..., 1) with Table 6.2 bounds (A = 54).
    Any finer ``weights`` (e.g. ``np.linspace(0, 1, 11)``) gives the larger control library
    the thesis could not afford. ``profile``: 'ramped' (Fig. 4.12) or 'flat' base gains.
    """
    kp, kd = base_profile(profile)
    return heuristic_actions(bounds, weights, step_sizes_rad, kp, kd)


def strided_grid(stride=1) -> Grid:
    """Table 5.1 keeping every ``stride``-th value per axis (int, or 4 ints: x1..x4)."""
    s = np.broadcast_to(np.asarray(stride, dtype=int), (4,))
    if np.any(s < 1):
        raise ValueError(f"stride={stride}: every axis stride must be >= 1")
    g = Grid.thesis()
    return Grid(*(np.asarray(a)[::int(k)] for a, k in zip(g.axes, s, strict=True)))


# --- Eq. 6.1 ---------------------------------------------------------------------------------

def cost_terms(table: TransitionTable):
    """The three Eq. 6.1 terms per (s, a, k): (D [m], D/E [m/J], D/t [m/s]), each [S, A, K];
    0 where the successor is the fall state (or E, t not > 0)."""
    ok = table.next_index != FALL_STATE
    d, e, t = table.distance, table.energy, table.duration
    d_per_e = jnp.where(e > 0, d / jnp.where(e > 0, e, 1.0), 0.0)
    d_per_t = jnp.where(t > 0, d / jnp.where(t > 0, t, 1.0), 0.0)
    return tuple(jnp.where(ok, v, 0.0) for v in (d, d_per_e, d_per_t))


def expected_cost_terms(table: TransitionTable, probs):
    """sum_k p_k of each Eq. 6.1 term: [3, S, A] (D, D/E, D/t)."""
    return jnp.stack([jnp.einsum("sak,k->sa", v, probs) for v in cost_terms(table)])


def weighted_cost_bar(terms_bar, weights):
    """Expected Eq. 6.1 cost [S, A] = -(W_R D + W_E D/E + W_S D/t) for weights [3]."""
    return -jnp.einsum("i,isa->sa", jnp.asarray(weights, terms_bar.dtype), terms_bar)


def check_weights(weights) -> np.ndarray:
    """Weight triples [B, 3] (or one [3]) must be finite and >= 0; returns [B, 3]."""
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] == 0:
        raise ValueError(f"weights: expected (W_R, W_E, W_S) triples [B, 3], got shape "
                         f"{np.shape(weights)}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"weights={w.tolist()}: every W_R, W_E, W_S must be finite and >= 0")
    return w


def _vi_bar(next_index, cost_bar, probs, gamma, tol, max_iters):
    """Synchronous VI on an expected cost [S, A] (the same backup as mdp.value_iteration)."""
    def cond(c):
        return (c[1] < max_iters) & (c[2] >= tol)

    def body(c):
        v, it, _ = c
        v_new = jnp.min(bellman_q(next_index, cost_bar, probs, v, gamma), axis=1)
        return v_new, it + 1, jnp.max(jnp.abs(v_new - v))

    v0 = jnp.zeros(next_index.shape[0], cost_bar.dtype)
    v, it, res = jax.lax.while_loop(cond, body, (v0, jnp.zeros((), jnp.int32),
                                                 jnp.asarray(jnp.inf, cost_bar.dtype)))
    q = bellman_q(next_index, cost_bar, probs, v, gamma)
    return VIResult(values=v, policy=jnp.argmin(q, axis=1).astype(jnp.int32), q=q,
                    iterations=it, residual=res, converged=res < tol)


@functools.partial(jax.jit, static_argnames=("batch_size", "max_iters"))
def _solve_weights_jit(next_index, terms_bar, probs, weights, gamma, tol, max_iters,
                       batch_size):
    def one(w):
        return _vi_bar(next_index, weighted_cost_bar(terms_bar, w), probs, gamma, tol,
                       max_iters)

    return jax.lax.map(one, weights, batch_size=batch_size)


def solve_weights(table: TransitionTable, probs, weights, *, gamma=GAMMA, tol=DEFAULT_TOL,
                  max_iters: int = 10_000, batch_size: int = DEFAULT_BATCH) -> VIResult:
    """Synchronous VI (Eq. 5.1 with the Eq. 6.1 cost) for B weight triples [B, 3] at once.

    One jitted call: ``lax.map`` over the triples with ``batch_size`` triples vmapped per
    batch. Returns a :class:`VIResult` with a leading [B] axis (values [B, S], policy [B, S],
    q [B, S, A], ...).
    """
    w = check_weights(weights)
    if not 0.0 <= float(gamma) < 1.0:
        raise ValueError(f"gamma={gamma}: must lie in [0, 1)")
    probs = jnp.asarray(probs)
    if probs.shape != (table.n_heights,):
        raise ValueError(f"probs: expected [K] = [{table.n_heights}], got {probs.shape}")
    terms = expected_cost_terms(table, probs)
    bs = max(1, min(int(batch_size), w.shape[0]))
    return _solve_weights_jit(table.next_index, terms, probs, jnp.asarray(w), float(gamma),
                              float(tol), int(max_iters), bs)


# --- The thesis's on-trajectory learning loop ------------------------------------------------

def km_rule_init(n_required: int = KM_WALKS_REQUIRED, dtype=jnp.float64) -> dict:
    """Empty stopping-rule state: ring buffers of the last ``n_required`` km walks."""
    return dict(speed=jnp.zeros(n_required, dtype), sct=jnp.zeros(n_required, dtype),
                streak=jnp.zeros((), jnp.int32), pos=jnp.zeros((), jnp.int32))


def km_rule_update(state: dict, speed, sct, fell_since_last, rel_tol=KM_REL_TOL):
    """Record one finished 1 km walk; returns (new state, stop).

    ``fell_since_last``: a fall happened since the previous km walk (the streak restarts at
    this walk). Stop when the last N walks (N = buffer length) are consecutive and each
    walk's speed and SCT lies within ``rel_tol`` of the N-walk mean (the thesis's "ten
    consecutive 1 km walks ... did not deviate by more than 5 %").
    """
    n = state["speed"].shape[0]
    streak = jnp.where(fell_since_last, 1, state["streak"] + 1)
    pos = state["pos"]
    sp = state["speed"].at[pos].set(speed)
    sc = state["sct"].at[pos].set(sct)

    def within(v):
        m = jnp.mean(v)
        return jnp.all(jnp.abs(v - m) <= rel_tol * jnp.abs(m))

    stop = (streak >= n) & within(sp) & within(sc)
    return dict(speed=sp, sct=sc, streak=streak, pos=(pos + 1) % n), stop


def km_rule_first_stop(speeds, scts, fell_before, n_required: int = KM_WALKS_REQUIRED,
                       rel_tol=KM_REL_TOL) -> int:
    """Index of the km walk at which the stopping rule first fires (-1 if never), for a
    sequence of km walks (speeds [R], scts [R], fell_before [R] bool). Uses
    :func:`km_rule_update`, the same code as the learning loop."""
    speeds = jnp.asarray(speeds, jnp.float64)
    if np.shape(scts) != speeds.shape or np.shape(fell_before) != speeds.shape:
        raise ValueError(f"speeds, scts, fell_before: expected equal shapes [R], got "
                         f"{speeds.shape}, {np.shape(scts)}, {np.shape(fell_before)}")

    def body(st, xs):
        st, stop = km_rule_update(st, xs[0], xs[1], xs[2], rel_tol)
        return st, stop

    _, stops = jax.lax.scan(body, km_rule_init(n_required, speeds.dtype),
                            (speeds, jnp.asarray(scts, speeds.dtype),
                             jnp.asarray(fell_before, bool)))
    stops = np.asarray(stops)
    return int(np.argmax(stops)) if stops.any() else -1


class LearnResult(eqx.Module):
    """Result of :func:`learn_on_trajectory`.

    values [S], policy [S] (greedy w.r.t. values); steps, falls: learning steps and falls
    taken; km_speed [R], km_sct [R] (6 kg SCT), km_fell_before [R]: the finished 1 km walks
    (only the first ``n_km`` entries are filled, R = ``max_km``); converged: the stopping
    rule fired (False = ``max_steps`` reached).
    """

    values: jnp.ndarray
    policy: jnp.ndarray
    steps: jnp.ndarray
    falls: jnp.ndarray
    km_speed: jnp.ndarray
    km_sct: jnp.ndarray
    km_fell_before: jnp.ndarray
    n_km: jnp.ndarray
    converged: jnp.ndarray


@functools.partial(jax.jit, static_argnames=("max_steps", "max_km", "n_required"))
def _learn_jit(key, next_index, distance, duration, energy, cost_bar, probs, gamma, mg,
               km_m, rel_tol, max_steps, max_km, n_required):
    n_states = next_index.shape[0]
    logp = jnp.log(probs)
    dtype = cost_bar.dtype

    def restart(k):
        return jax.random.randint(k, (), 1, n_states, dtype=jnp.int32)

    def cond(c):
        return (c["t"] < max_steps) & ~c["stop"]

    def body(c):
        k, k_h, k_r = jax.random.split(c["key"], 3)
        s = c["s"]
        v, a, h, s_next, fell = on_trajectory_backup(k_h, c["v"], s, next_index, cost_bar,
                                                     probs, logp, gamma)
        d = c["d"] + jnp.where(fell, 0.0, distance[s, a, h])
        e = c["e"] + jnp.where(fell, 0.0, energy[s, a, h])
        t = c["tm"] + jnp.where(fell, 0.0, duration[s, a, h])
        km_done = ~fell & (d >= km_m)
        spd = d / jnp.where(t > 0, t, 1.0)
        sct = e / (mg * jnp.where(d > 0, d, 1.0))
        rule, stop = km_rule_update(c["rule"], spd, sct, c["fell_since"], rel_tol)
        rule = jax.tree_util.tree_map(lambda a_, b_: jnp.where(km_done, a_, b_), rule,
                                      c["rule"])
        slot = jnp.where(km_done & (c["n_km"] < max_km), c["n_km"], max_km)
        reset = fell | km_done
        return dict(
            key=k, v=v, t=c["t"] + 1, falls=c["falls"] + fell.astype(jnp.int32),
            s=jnp.where(fell, restart(k_r), s_next).astype(jnp.int32),
            d=jnp.where(reset, 0.0, d), e=jnp.where(reset, 0.0, e),
            tm=jnp.where(reset, 0.0, t),
            fell_since=jnp.where(fell, True, jnp.where(km_done, False, c["fell_since"])),
            rule=rule, stop=km_done & stop,
            km_speed=c["km_speed"].at[slot].set(spd, mode="drop"),
            km_sct=c["km_sct"].at[slot].set(sct, mode="drop"),
            km_fell=c["km_fell"].at[slot].set(c["fell_since"], mode="drop"),
            n_km=c["n_km"] + km_done.astype(jnp.int32))

    k0, key = jax.random.split(key)
    zero = jnp.zeros((), dtype)
    c0 = dict(key=key, v=jnp.zeros(n_states, dtype), t=jnp.zeros((), jnp.int32),
              falls=jnp.zeros((), jnp.int32), s=restart(k0), d=zero, e=zero, tm=zero,
              fell_since=jnp.asarray(True), rule=km_rule_init(n_required, dtype),
              stop=jnp.asarray(False), km_speed=jnp.zeros(max_km, dtype),
              km_sct=jnp.zeros(max_km, dtype), km_fell=jnp.zeros(max_km, bool),
              n_km=jnp.zeros((), jnp.int32))
    c = jax.lax.while_loop(cond, body, c0)
    q = bellman_q(next_index, cost_bar, probs, c["v"], gamma)
    return LearnResult(values=c["v"], policy=jnp.argmin(q, axis=1).astype(jnp.int32),
                       steps=c["t"], falls=c["falls"], km_speed=c["km_speed"],
                       km_sct=c["km_sct"], km_fell_before=c["km_fell"], n_km=c["n_km"],
                       converged=c["stop"])


def learn_on_trajectory(key, table: TransitionTable, probs, weights=thesis.TRADEOFF_WEIGHTS,
                        *, max_steps: int = 2_000_000, params: ModelParams | None = None,
                        gamma=GAMMA, km_m: float = KM_M,
                        n_required: int = KM_WALKS_REQUIRED, rel_tol: float = KM_REL_TOL,
                        max_km: int = 1000) -> LearnResult:
    """The thesis's chapter-6 learning loop on the chain, with its stopping rule.

    From a random grid state, each step backs up V at the current state (Eq. 5.1 with the
    Eq. 6.1 cost for ``weights``), takes the greedy action, samples a height from ``probs``
    and moves; a fall restarts at a random grid state. Distance, energy and time accumulate
    since the last restart or finished walk; each ``km_m`` metres is one finished walk
    (speed D/t, SCT E/(M g D), M = total mass). Learning stops when ``n_required``
    consecutive walks (no fall in between) each lie within ``rel_tol`` of their mean speed
    and SCT, or after ``max_steps`` steps.
    """
    w = check_weights(weights)[0]
    if int(max_steps) < 1 or int(max_km) < 1 or int(n_required) < 1:
        raise ValueError(f"max_steps={max_steps}, max_km={max_km}, n_required={n_required}: "
                         "must be >= 1")
    if not km_m > 0:
        raise ValueError(f"km_m={km_m}: walk length must be > 0 m")
    params = ModelParams() if params is None else params
    probs = jnp.asarray(probs)
    cost_bar = weighted_cost_bar(expected_cost_terms(table, probs), w)
    return _learn_jit(key, table.next_index, table.distance, table.duration, table.energy,
                      cost_bar, probs, float(gamma),
                      float(params.total_mass * params.gravity), float(km_m), float(rel_tol),
                      int(max_steps), int(max_km), int(n_required))


# --- Sustained walks -------------------------------------------------------------------------

class WalkStats(eqx.Module):
    """Per walker [W] (or [B, W]): distance [m], energy [J], duration [s] and steps over the
    successful steps; fell: a step fell (or, on the chain, left the grid); left_grid: the
    closed-loop walker's true state binned outside the grid (no policy there; counted as a
    termination, not a physical fall); done: reached the target distance."""

    distance: jnp.ndarray
    energy: jnp.ndarray
    duration: jnp.ndarray
    steps: jnp.ndarray
    fell: jnp.ndarray
    left_grid: jnp.ndarray
    done: jnp.ndarray


def _init_stats(dtype):
    z = jnp.zeros((), dtype)
    f = jnp.zeros((), bool)
    return WalkStats(distance=z, energy=z, duration=z, steps=jnp.zeros((), jnp.int32),
                     fell=f, left_grid=f, done=f)


def _accumulate(st: WalkStats, ok, d, e, t, fell, left, target_m) -> WalkStats:
    dist = st.distance + jnp.where(ok, d, 0.0)
    return WalkStats(distance=dist, energy=st.energy + jnp.where(ok, e, 0.0),
                     duration=st.duration + jnp.where(ok, t, 0.0),
                     steps=st.steps + ok.astype(jnp.int32), fell=st.fell | fell,
                     left_grid=st.left_grid | left, done=st.done | (ok & (dist >= target_m)))


def _chain_walker(key, next_pi, dist_pi, dur_pi, en_pi, logp, start, target_m, max_steps):
    def body(c, t):
        s, st = c
        k = jax.random.categorical(jax.random.fold_in(key, t), logp)
        active = ~st.fell & ~st.done
        s_next = next_pi[s, k]
        ok = active & (s_next != FALL_STATE)
        st = _accumulate(st, ok, dist_pi[s, k], en_pi[s, k], dur_pi[s, k],
                         active & ~ok, jnp.asarray(False), target_m)
        return (jnp.where(ok, s_next, s), st), None

    (_, st), _ = jax.lax.scan(body, (start, _init_stats(dist_pi.dtype)), jnp.arange(max_steps))
    return st


@functools.partial(jax.jit, static_argnames=("max_steps",))
def _chain_jit(key, next_index, distance, duration, energy, probs, policy, starts, target_m,
               max_steps):
    s = jnp.arange(next_index.shape[0])
    pi = (next_index[s, policy], distance[s, policy], duration[s, policy], energy[s, policy])
    keys = jax.random.split(key, starts.shape[0])
    return jax.vmap(lambda k, st: _chain_walker(k, *pi, jnp.log(probs), st, target_m,
                                                max_steps))(keys, starts)


def chain_walks(key, table: TransitionTable, probs, policy, start_index, n_walkers: int, *,
                target_m: float = KM_M, max_steps: int = 10_000) -> WalkStats:
    """(a) ``n_walkers`` walks on the discretised chain from grid state ``start_index``,
    until ``target_m`` metres, a fall (successor 0, incl. leaving the grid) or ``max_steps``.

    policy [S]. Heights are sampled per step with ``fold_in(key_w, t)``. Returns
    :class:`WalkStats` [W]. ``jax.vmap`` over policies works (``_chain_jit`` is pure).
    """
    _check_walk_args(n_walkers, max_steps, target_m)
    if not 1 <= int(start_index) < table.n_states:
        raise ValueError(f"start_index={start_index}: must be a grid state in "
                         f"[1, {table.n_states - 1}] (did the start state bin off the grid?)")
    starts = jnp.full((int(n_walkers),), int(start_index), jnp.int32)
    return _chain_jit(key, table.next_index, table.distance, table.duration, table.energy,
                      jnp.asarray(probs), jnp.asarray(policy, jnp.int32), starts,
                      float(target_m), int(max_steps))


def _check_walk_args(n_walkers, max_steps, target_m):
    if int(n_walkers) < 1 or int(max_steps) < 1:
        raise ValueError(f"n_walkers={n_walkers}, max_steps={max_steps}: must be >= 1")
    if not target_m > 0:
        raise ValueError(f"target_m={target_m}: must be > 0 m")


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
                     off_grid: str = "stop"):
    """One closed-loop step of one walker: bin the true state x [4] (see
    :func:`lookup_state`), take ``policy`` there, simulate the true step at ``height``.
    Returns (on_grid, action index, StepOutcome [1])."""
    s = lookup_state(grid, x, off_grid)
    on_grid = s != FALL_STATE
    a = policy[s]
    act = jax.tree_util.tree_map(lambda v: v[a], actions)
    # Off the grid (no policy) the step is skipped: a non-physical input returns at once.
    x_in = jnp.where(on_grid, x, 0.0)
    out = step_unchecked(params, x_in, act, jnp.reshape(height, (1,)), track_convergence=False)
    return on_grid, a, out


def _closed_walker(params, grid, actions, policy, logp, heights, key, x0, target_m,
                   max_steps, continuous_sigma, record, off_grid):
    def body(c, t):
        x, st = c
        active = ~st.fell & ~st.left_grid & ~st.done
        h = sample_height(jax.random.fold_in(key, t), logp, heights, continuous_sigma)
        # finished walkers feed a non-physical state: their swing ends immediately
        on_grid, a, out = closed_loop_step(params, grid, actions, policy,
                                           jnp.where(active, x, 0.0), h, off_grid)
        fallen = out.fallen[0]
        ok = active & on_grid & ~fallen
        st = _accumulate(st, ok, out.distance[0], out.energy[0], out.duration[0],
                         active & on_grid & fallen, active & ~on_grid, target_m)
        x_new = jnp.where(ok, out.next_state[0], x)
        rec = (x, h, a, active) if record else None
        return (x_new, st), rec

    (_, st), rec = jax.lax.scan(body, (x0, _init_stats(x0.dtype)), jnp.arange(max_steps))
    return st, rec


@functools.partial(jax.jit, static_argnames=("max_steps", "continuous_sigma", "record",
                                             "off_grid"))
def _closed_jit(params, grid, actions, policy, probs, heights, keys, x0, target_m, max_steps,
                continuous_sigma, record, off_grid):
    logp = jnp.log(probs)
    return jax.vmap(lambda k: _closed_walker(params, grid, actions, policy, logp, heights, k,
                                             x0, target_m, max_steps, continuous_sigma,
                                             record, off_grid))(keys)


class WalkRecord(eqx.Module):
    """Per-step record of closed-loop walkers [W, T]: pre-step state x [W, T, 4], terrain
    height [m], action index, active (the step was taken)."""

    x: jnp.ndarray
    height: jnp.ndarray
    action: jnp.ndarray
    active: jnp.ndarray


def closed_loop_walks(key, params: ModelParams, table_or_grid, actions: Action, policy, x0,
                      probs, n_walkers: int, *, heights=None, target_m: float = KM_M,
                      max_steps: int = 4000, continuous_sigma: float | None = None,
                      record: bool = False, off_grid: str = "stop"):
    """(b) ``n_walkers`` closed-loop walks on the continuous model from state x0 [4] (SI).

    At every step: s = grid.bin(true x); a = policy[s]; height sampled from ``probs`` over
    ``heights`` (default the table's) with ``fold_in(key_w, t)`` (key_w = ``split(key, W)``),
    or from N(0, continuous_sigma^2); the true step ``step_unchecked(params, x, actions[a],
    [h])``. A walker stops at a fall, when its state bins off the grid (``left_grid``), at
    ``target_m`` or after ``max_steps``; ``off_grid='nearest'`` instead looks the policy up
    at the nearest edge bin and walks on (see :func:`lookup_state`). Returns
    :class:`WalkStats` [W] (and a :class:`WalkRecord` if ``record``).
    """
    if off_grid not in OFF_GRID_MODES:
        raise ValueError(f"off_grid={off_grid!r}: must be one of {OFF_GRID_MODES}")
    _check_walk_args(n_walkers, max_steps, target_m)
    if isinstance(table_or_grid, TransitionTable):
        grid = table_or_grid.grid
        heights = table_or_grid.heights if heights is None else heights
    else:
        grid = table_or_grid
    if heights is None:
        raise ValueError("heights: required when a Grid (not a table) is given")
    x0 = jnp.asarray(x0, jnp.float64)
    if x0.shape != (4,):
        raise ValueError(f"x0: expected one Poincaré state [4], got shape {x0.shape}")
    if int(grid.bin(x0)) == FALL_STATE:
        raise ValueError(f"x0={np.asarray(x0).tolist()}: bins off the grid (no policy there)")
    policy = jnp.asarray(policy, jnp.int32)
    if policy.shape != (grid.n_states,):
        raise ValueError(f"policy: expected [S] = [{grid.n_states}], got {policy.shape}")
    if continuous_sigma is not None and not continuous_sigma > 0:
        raise ValueError(f"continuous_sigma={continuous_sigma}: must be > 0 m or None")
    keys = jax.random.split(key, int(n_walkers))
    st, rec = _closed_jit(params, grid, actions, policy, jnp.asarray(probs, jnp.float64),
                          jnp.asarray(heights, jnp.float64), keys, x0, float(target_m),
                          int(max_steps),
                          None if continuous_sigma is None else float(continuous_sigma),
                          bool(record), off_grid)
    if record:
        return st, WalkRecord(x=rec[0], height=rec[1], action=rec[2], active=rec[3])
    return st


def walk_summary(stats: WalkStats, params: ModelParams | None = None,
                 target_m: float = KM_M) -> dict:
    """Reduce walks [W] to the chapter-6 numbers (plain floats).

    speed = total distance / total time [m/s]; sct_total_mass = E / (M g D) with M the total
    mass, sct_thesis_3g = E / (3 g D); mean_steps per walker; falls_per_km = terminations
    (falls + leaving the grid) per km walked; energy_per_step_j; completed fraction;
    mfpt_censored_mle = (steps + terminations) / terminations — the geometric-time MLE of the
    mean steps to a fall from censored walks (inf when nothing fell; valid only when the
    per-step fall chance is roughly constant along the walk).
    """
    params = ModelParams() if params is None else params
    d = np.asarray(stats.distance, np.float64).ravel()
    e = np.asarray(stats.energy, np.float64).ravel()
    t = np.asarray(stats.duration, np.float64).ravel()
    n = np.asarray(stats.steps).ravel()
    fell = np.asarray(stats.fell).ravel()
    left = np.asarray(stats.left_grid).ravel()
    done = np.asarray(stats.done).ravel()
    g = float(params.gravity)
    dsum, esum, tsum, nsum = d.sum(), e.sum(), t.sum(), n.sum()
    term = int(fell.sum() + left.sum())
    per_walker_speed = np.where(t > 0, d / np.where(t > 0, t, 1), np.nan)
    per_walker_sct = np.where(d > 0, e / (float(params.total_mass) * g * np.where(d > 0, d, 1)),
                              np.nan)
    return {
        "n_walkers": int(d.size), "target_m": float(target_m),
        "completed_fraction": float(done.mean()),
        "falls": int(fell.sum()), "left_grid": int(left.sum()),
        "distance_total_m": float(dsum), "mean_distance_m": float(d.mean()),
        "speed_mps": float(dsum / tsum) if tsum > 0 else 0.0,
        "speed_mps_walker_mean": float(np.nanmean(per_walker_speed))
        if np.any(np.isfinite(per_walker_speed)) else 0.0,
        "sct_total_mass": float(esum / (float(params.total_mass) * g * dsum))
        if dsum > 0 else float("inf"),
        "sct_thesis_3g": float(esum / (THESIS_SCT_MASS_KG * g * dsum)) if dsum > 0
        else float("inf"),
        "sct_total_mass_walker_mean": float(np.nanmean(per_walker_sct))
        if np.any(np.isfinite(per_walker_sct)) else float("inf"),
        "mean_steps": float(n.mean()),
        "step_length_m": float(dsum / nsum) if nsum > 0 else 0.0,
        "falls_per_km": float(term / (dsum / KM_M)) if dsum > 0 else float("inf"),
        "energy_per_step_j": float(esum / nsum) if nsum > 0 else 0.0,
        "mfpt_censored_mle": float((nsum + term) / term) if term > 0 else float("inf"),
    }


# --- Operating points ------------------------------------------------------------------------

def operating_points(speed, sct, tol=POINT_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Lump (speed, SCT) points the thesis's way: complete-linkage clusters in which every
    pair differs by at most 2 tol per coordinate (so each member lies within ~tol of the
    cluster mean). Returns (labels [B] in 0..C-1, centres [C, 2]). Non-finite points get -1.
    """
    from scipy.cluster.hierarchy import fcluster, linkage

    pts = np.stack([np.asarray(speed, float), np.asarray(sct, float)], axis=1)
    ok = np.all(np.isfinite(pts), axis=1)
    labels = np.full(pts.shape[0], -1)
    if ok.sum() == 0:
        return labels, np.zeros((0, 2))
    if ok.sum() == 1:
        labels[ok] = 0
        return labels, pts[ok]
    scaled = pts[ok] / np.asarray(tol, float)
    lab = fcluster(linkage(scaled, method="complete", metric="chebyshev"), t=2.0,
                   criterion="distance") - 1
    labels[ok] = lab
    centres = np.array([pts[ok][lab == c].mean(0) for c in range(lab.max() + 1)])
    return labels, centres


def kmeans_points(speed, sct, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """k-means (scipy.cluster.vq.kmeans2, '++' init) of the finite (speed, SCT) points;
    returns (labels [B], -1 for non-finite; centres [k', 2], k' = min(k, #points))."""
    from scipy.cluster.vq import kmeans2

    pts = np.stack([np.asarray(speed, float), np.asarray(sct, float)], axis=1)
    ok = np.all(np.isfinite(pts), axis=1)
    labels = np.full(pts.shape[0], -1)
    kk = int(min(k, ok.sum()))
    if kk < 1:
        return labels, np.zeros((0, 2))
    cent, lab = kmeans2(pts[ok], kk, minit="++", seed=seed)
    labels[ok] = lab
    return labels, cent


def start_state() -> np.ndarray:
    """The chapter-6 start state X = (0, 0.46 m, -70 deg/s, 0) in SI."""
    return thesis.state_si(thesis.WALK_START_STATE)


__all__ = [
    "KM_M", "KM_REL_TOL", "KM_WALKS_REQUIRED", "LearnResult", "WalkRecord", "WalkStats",
    "chain_walks", "check_weights", "closed_loop_step", "closed_loop_walks", "cost_terms",
    "expected_cost_terms", "km_rule_first_stop", "km_rule_init", "km_rule_update",
    "kmeans_points", "learn_on_trajectory", "lookup_state", "OFF_GRID_MODES",
    "operating_points", "sample_height",
    "solve_weights", "start_state", "strided_grid", "walk_summary", "walking_action_set",
    "weighted_cost_bar",
]
