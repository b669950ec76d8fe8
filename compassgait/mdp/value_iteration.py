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
from compassgait.mdp.costs import (
    check_tradeoff_weights,
    expected_cost,
    expected_cost_terms,
    robustness_cost,
    tradeoff_cost,
    weighted_cost_bar,
)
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


def bellman_q(next_index, cost_bar, probs, values, gamma=GAMMA):
    """Q [S, A] = cost_bar [S, A] + gamma sum_k p_k V[next_index [S, A, K]]."""
    return cost_bar + gamma * jnp.einsum("sak,k->sa", values[next_index], probs)


def vi_loop(next_index, cost_bar, probs, gamma, tol, max_iters, values0) -> VIResult:
    """The one synchronous VI core: Bellman backups of the expected cost [S, A] from
    ``values0`` [S] until max|dV| < tol or ``max_iters``; traceable (vmap/lax.map it over
    probabilities, costs or weight triples)."""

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


def _vi_core(next_index, cost, probs, gamma, tol, max_iters, values0):
    return vi_loop(next_index, expected_cost(cost, probs), probs, gamma, tol, max_iters,
                   values0)


_vi_jit = jax.jit(_vi_core)


def check_vi_inputs(table, probs, cost, gamma) -> None:
    """The table's type, probs [K] a distribution over its heights, cost [S, A, K], gamma in
    [0, 1); concrete values only (tracers pass unchecked)."""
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
    check_vi_inputs(table, probs, cost, gamma)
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


DEFAULT_BATCH = 4
"""Weight triples solved per vmapped batch (bounds memory at B x [S, A, K] gathers)."""


@functools.partial(jax.jit, static_argnames=("batch_size", "max_iters"))
def _solve_weights_jit(next_index, terms_bar, probs, weights, gamma, tol, max_iters,
                       batch_size):
    def one(w):
        cost_bar = weighted_cost_bar(terms_bar, w)
        return vi_loop(next_index, cost_bar, probs, gamma, tol, max_iters,
                       jnp.zeros(next_index.shape[0], cost_bar.dtype))

    return jax.lax.map(one, weights, batch_size=batch_size)


def solve_weights(table: TransitionTable, probs, weights, *, gamma=GAMMA, tol=DEFAULT_TOL,
                  max_iters: int = 10_000, batch_size: int = DEFAULT_BATCH) -> VIResult:
    """Synchronous VI (Eq. 5.1 with the Eq. 6.1 cost) for B weight triples [B, 3] at once.

    One jitted call: ``lax.map`` over the triples with ``batch_size`` triples vmapped per
    batch. Returns a :class:`VIResult` with a leading [B] axis (values [B, S], policy [B, S],
    q [B, S, A], ...).
    """
    w = check_tradeoff_weights(weights)
    if not 0.0 <= float(gamma) < 1.0:
        raise ValueError(f"gamma={gamma}: must lie in [0, 1)")
    probs = jnp.asarray(probs)
    if probs.shape != (table.n_heights,):
        raise ValueError(f"probs: expected [K] = [{table.n_heights}], got {probs.shape}")
    terms = expected_cost_terms(table, probs)
    bs = max(1, min(int(batch_size), w.shape[0]))
    return _solve_weights_jit(table.next_index, terms, probs, jnp.asarray(w), float(gamma),
                              float(tol), int(max_iters), bs)


__all__ = [
    "DEFAULT_BATCH", "DEFAULT_MAX_ITERS", "DEFAULT_TOL", "GAMMA", "VIResult", "bellman_q",
    "check_vi_inputs", "robustness_cost", "solve_weights", "tradeoff_cost", "value_iteration",
    "vi_loop",
]
