"""Value iteration on the sparse transition tensor (Eq. 5.1), its costs, and the thesis's
on-trajectory asynchronous variant.

Costs are minimised, with gamma = 0.9 and V(fall) = 0 (digest §5). A cost tensor g [S, A, K]
gives the immediate cost of taking action a in state s when terrain height k occurs; it is 0
whenever the successor is the fall state (the fall state's own row is 0 too, so V(0) = 0).

Synchronous VI (:func:`value_iteration`) repeats the Bellman backup

    Q(s, a) = sum_k p_k [g(s, a, k) + gamma V(next(s, a, k))],   V(s) = min_a Q(s, a)

as gathers over the [S, A, K] index tensor in a jitted ``lax.while_loop``. Everything is
traceable: ``jax.vmap`` it over terrain probabilities (roughness sweeps) or over cost tensors
(weight sweeps). :func:`async_value_iteration` is the thesis's learning loop (Fig. 5.4):
update only the visited state with its greedy backup, take the greedy action, sample the
terrain, restart after a fall; it returns a learning curve.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait._validate import concrete
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.table import TransitionTable

GAMMA = thesis.GAMMA
"""Discount factor of chapters 5-6."""
DEFAULT_TOL = 1e-10
"""Stop when max_s |V_new(s) - V(s)| < tol (then |V - V*| <= tol gamma / (1 - gamma))."""
DEFAULT_MAX_ITERS = 10_000


class VIResult(eqx.Module):
    """Result of :func:`value_iteration`.

    values [S]: V (costs, <= 0); policy [S] (int32): greedy action index (argmin Q, lowest
    index on ties); q [S, A]; iterations: backups run; residual: last max |V_new - V|;
    converged: residual < tol.
    """

    values: jnp.ndarray
    policy: jnp.ndarray
    q: jnp.ndarray
    iterations: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray


class AsyncVIResult(eqx.Module):
    """Result of :func:`async_value_iteration` (R = n_steps // record_every records).

    values [S], policy [S]: after the last step (policy = greedy w.r.t. values).
    curve_steps [R]: steps done at each record; curve_falls [R]: cumulative falls;
    curve_residual [R]: max_s |(T V)(s) - V(s)| (Bellman residual of the current V);
    curve_value [R]: mean of V over the grid states; curve_policy [R, S] greedy policies
    (None unless ``record_policies``).
    """

    values: jnp.ndarray
    policy: jnp.ndarray
    curve_steps: jnp.ndarray
    curve_falls: jnp.ndarray
    curve_residual: jnp.ndarray
    curve_value: jnp.ndarray
    curve_policy: jnp.ndarray | None


# --- Costs --------------------------------------------------------------------------------

def robustness_cost(table: TransitionTable):
    """Eq. 5.3: g = -1 for every successful step (successor not the fall state), else 0 [S,A,K]."""
    return jnp.where(table.next_index != FALL_STATE, -1.0, 0.0)


def tradeoff_cost(table: TransitionTable, w_r=thesis.TRADEOFF_WEIGHTS[0],
                  w_e=thesis.TRADEOFF_WEIGHTS[1], w_s=thesis.TRADEOFF_WEIGHTS[2]):
    """Eq. 6.1: g = -(W_R D + W_E D/E + W_S D/t) per successful step, 0 on a fall [S, A, K].

    D [m], E [J], t [s] from the table; D/E and D/t are 0 where E or t is not > 0. The weights
    may be traced (``jax.vmap`` over weight triples).
    """
    ok = table.next_index != FALL_STATE
    d, e, t = table.distance, table.energy, table.duration
    d_per_e = jnp.where(e > 0, d / jnp.where(e > 0, e, 1.0), 0.0)
    d_per_t = jnp.where(t > 0, d / jnp.where(t > 0, t, 1.0), 0.0)
    return jnp.where(ok, -(w_r * d + w_e * d_per_e + w_s * d_per_t), 0.0)


# --- Synchronous VI -----------------------------------------------------------------------

def expected_cost(cost, probs):
    """sum_k p_k g(s, a, k): [S, A, K], [K] -> [S, A]."""
    return jnp.einsum("sak,k->sa", cost, probs)


def bellman_q(next_index, cost_bar, probs, values, gamma=GAMMA):
    """Q [S, A] = cost_bar [S, A] + gamma sum_k p_k V[next_index [S, A, K]]."""
    return cost_bar + gamma * jnp.einsum("sak,k->sa", values[next_index], probs)


def _vi_core(next_index, cost, probs, gamma, tol, max_iters, values0):
    cost_bar = expected_cost(cost, probs)

    def cond(c):
        _, it, res = c
        return (it < max_iters) & (res >= tol)

    def body(c):
        v, it, _ = c
        v_new = jnp.min(bellman_q(next_index, cost_bar, probs, v, gamma), axis=1)
        return v_new, it + 1, jnp.max(jnp.abs(v_new - v))

    inf = jnp.asarray(jnp.inf, values0.dtype)
    v, it, res = jax.lax.while_loop(cond, body, (values0, jnp.zeros((), jnp.int32), inf))
    q = bellman_q(next_index, cost_bar, probs, v, gamma)
    return VIResult(values=v, policy=jnp.argmin(q, axis=1).astype(jnp.int32), q=q,
                    iterations=it, residual=res, converged=res < tol)


_vi_jit = jax.jit(_vi_core)


def _check_common(table, probs, cost, gamma):
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    p = concrete(probs)
    if p is not None:
        from compassgait.terrain import discrete

        discrete(p, np.asarray(table.heights))
    shp = np.shape(cost)
    if shp != np.shape(table.next_index):
        raise ValueError(f"cost: expected shape [S, A, K] = {np.shape(table.next_index)}, "
                         f"got {shp}")
    g = concrete(gamma)
    if g is not None and not (0.0 <= float(g) < 1.0):
        raise ValueError(f"gamma={float(g)}: discount factor must lie in [0, 1)")


def value_iteration(table: TransitionTable, probs, cost, gamma=GAMMA, tol=DEFAULT_TOL,
                    max_iters: int = DEFAULT_MAX_ITERS, values0=None) -> VIResult:
    """Synchronous value iteration from V = 0 (or ``values0`` [S]) until max|dV| < tol.

    probs [K]: terrain probabilities; cost [S, A, K]: e.g. :func:`robustness_cost`. Jitted;
    ``jax.vmap`` over ``probs`` (roughness sweep) or ``cost`` (weight sweep) works.
    """
    _check_common(table, probs, cost, gamma)
    t = concrete(tol)
    if t is not None and not float(t) > 0:
        raise ValueError(f"tol={float(t)}: must be > 0")
    if concrete(max_iters) is not None and int(max_iters) < 1:
        raise ValueError(f"max_iters={max_iters}: must be >= 1")
    dtype = jnp.result_type(jnp.asarray(cost).dtype, jnp.float32)
    v0 = (jnp.zeros(table.n_states, dtype) if values0 is None
          else jnp.asarray(values0, dtype))
    return _vi_jit(table.next_index, jnp.asarray(cost, dtype), jnp.asarray(probs, dtype),
                   jnp.asarray(gamma, dtype), jnp.asarray(tol, dtype),
                   jnp.asarray(max_iters, jnp.int32), v0)


def greedy_policy(table: TransitionTable, probs, cost, values, gamma=GAMMA):
    """Greedy policy [S] (int32) and Q [S, A] with respect to ``values`` [S]."""
    q = bellman_q(table.next_index, expected_cost(cost, probs), probs, values, gamma)
    return jnp.argmin(q, axis=1).astype(jnp.int32), q


# --- Asynchronous on-trajectory VI (the thesis's learning loop) ----------------------------

def on_trajectory_backup(key, values, s, next_index, cost_bar, probs, logp, gamma):
    """One step of the thesis's on-trajectory learning at state ``s``: back up V(s) with the
    greedy action's value, take that action, sample the terrain (``key``).

    Returns (values, action, height index, next state, fell).
    """
    q_s = cost_bar[s] + gamma * (values[next_index[s]] @ probs)
    a = jnp.argmin(q_s)
    values = values.at[s].set(q_s[a])
    h = jax.random.categorical(key, logp)
    s_next = next_index[s, a, h]
    return values, a, h, s_next, s_next == FALL_STATE


@functools.partial(jax.jit, static_argnames=("n_records", "record_every", "record_policies"))
def _async_core(key, next_index, cost, probs, gamma, start_state, values0, n_records,
                record_every, record_policies):
    n_states = next_index.shape[0]
    cost_bar = expected_cost(cost, probs)
    logp = jnp.log(probs)

    def restart(k):
        rand = jax.random.randint(k, (), 1, n_states, dtype=jnp.int32)
        return jnp.where(start_state > 0, start_state, rand).astype(jnp.int32)

    def one_step(c, t):
        v, s, falls, k = c
        k, k_terrain, k_restart = jax.random.split(k, 3)
        v, a, h, s_next, fell = on_trajectory_backup(k_terrain, v, s, next_index, cost_bar,
                                                     probs, logp, gamma)
        s_next = jnp.where(fell, restart(k_restart), s_next)
        return (v, s_next, falls + fell.astype(jnp.int32), k), None

    def record(c, _):
        c, _ = jax.lax.scan(one_step, c, None, length=record_every)
        v = c[0]
        q = bellman_q(next_index, cost_bar, probs, v, gamma)
        tv = jnp.min(q, axis=1)
        pol = jnp.argmin(q, axis=1).astype(jnp.int32)
        out = (c[2], jnp.max(jnp.abs(tv - v)), jnp.mean(v[1:]),
               pol if record_policies else jnp.zeros((), jnp.int32))
        return c, out

    k0, key = jax.random.split(key)
    c0 = (values0, restart(k0), jnp.zeros((), jnp.int32), key)
    c, (falls, res, vmean, pols) = jax.lax.scan(record, c0, None, length=n_records)
    q = bellman_q(next_index, cost_bar, probs, c[0], gamma)
    steps = (jnp.arange(n_records, dtype=jnp.int32) + 1) * record_every
    return AsyncVIResult(values=c[0], policy=jnp.argmin(q, axis=1).astype(jnp.int32),
                         curve_steps=steps, curve_falls=falls, curve_residual=res,
                         curve_value=vmean, curve_policy=pols if record_policies else None)


def async_value_iteration(key, table: TransitionTable, probs, cost, n_steps: int, *,
                          gamma=GAMMA, start_state: int | None = None,
                          record_every: int = 1000, values0=None,
                          record_policies: bool = False) -> AsyncVIResult:
    """The thesis's on-trajectory asynchronous value iteration (Fig. 5.4), with a learning curve.

    Each step at the current state s: Q(s, .) by Eq. 5.1 with the current V; V(s) <- min Q;
    take the greedy action; sample a terrain height from ``probs``; move to the binned
    successor. After a fall the walker restarts at ``start_state`` (a grid index 1..N) or, if
    None, at a uniformly random grid state (as in chapter 6). ``n_steps`` must be a multiple
    of ``record_every``; every ``record_every`` steps the curve records cumulative falls, the
    Bellman residual of V, the mean value and (``record_policies``) the greedy policy, so that
    e.g. the MFPT of the policy can be plotted against steps (the thesis's convergence check).
    """
    _check_common(table, probs, cost, gamma)
    if record_every < 1 or n_steps < record_every or n_steps % record_every:
        raise ValueError(f"n_steps={n_steps}, record_every={record_every}: n_steps must be a "
                         "positive multiple of record_every >= 1")
    n_grid = table.n_states - 1
    if start_state is not None and not 1 <= int(start_state) <= n_grid:
        raise ValueError(f"start_state={start_state}: must be a grid state index in "
                         f"[1, {n_grid}] (0 is the fall state) or None")
    dtype = jnp.result_type(jnp.asarray(cost).dtype, jnp.float32)
    v0 = (jnp.zeros(table.n_states, dtype) if values0 is None
          else jnp.asarray(values0, dtype))
    return _async_core(key, table.next_index, jnp.asarray(cost, dtype),
                       jnp.asarray(probs, dtype), jnp.asarray(gamma, dtype),
                       jnp.asarray(0 if start_state is None else int(start_state), jnp.int32),
                       v0, n_steps // record_every, int(record_every), bool(record_policies))


__all__ = [
    "AsyncVIResult", "DEFAULT_MAX_ITERS", "DEFAULT_TOL", "GAMMA", "VIResult",
    "async_value_iteration", "bellman_q", "expected_cost", "greedy_policy",
    "robustness_cost", "tradeoff_cost", "value_iteration",
]
