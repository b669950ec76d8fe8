"""Interpolated solves of a saved table, and the interpolated chain's walks.

:func:`solve_interpolated` (the CLI's ``solve --interpolation``) and
:func:`solve_tradeoff_interpolated` (``walk --interpolation``) load or simulate a table's
continuous successors (:func:`compassgait.mdp.successors.successors_for_table`), build the
interpolated :class:`~compassgait.mdp.operator.TransitionOperator` and solve on it;
the policy's chain is :func:`compassgait.mdp.chain.operator_chain`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.chain import operator_chain
from compassgait.mdp.costs import expected_cost, expected_cost_terms, weighted_cost_bar
from compassgait.mdp.interpolation import fall_mass
from compassgait.mdp.mfpt import chain_mfpt
from compassgait.mdp.operator import TransitionOperator
from compassgait.mdp.successors import successors_for_table
from compassgait.mdp.value_iteration import operator_value_iteration
from compassgait.mdp.walk import walk_chain


def weighted_chain_walks(key, index, weight, table, probs, policy, starts, *,
                         target_m: float = 1000.0, max_steps: int = 10_000):
    """Walks on the interpolated chain of ``policy`` [S]: index, weight [S, A, K, V]; ``table``
    supplies the step outcomes; starts [W] grid states (e.g.
    :func:`compassgait.mdp.interpolation.sample_starts`). Returns WalkStats [W]:
    :func:`compassgait.mdp.walk.walk_chain` on :func:`compassgait.mdp.chain.operator_chain`."""
    starts = np.asarray(starts)
    if starts.ndim != 1 or starts.shape[0] < 1:
        raise ValueError(f"starts: expected grid state indices [W], got shape {starts.shape}")
    ch = operator_chain(table.grid, index, weight, table, probs, policy, rule="simplex")
    return walk_chain(key, ch, starts.shape[0], target_m=target_m, max_steps=max_steps,
                      starts=starts)


def solve_interpolated(table_path, table, probs, cost, rule: str = "simplex", *, gamma=0.9,
                       tol=1e-10, off_grid: str = "stop", return_weights: bool = False):
    """VI + MFPT of a saved table with interpolated successors (the CLI's ``solve
    --interpolation``): cost [S, A, K] (e.g. ``robustness_cost(table)``). The continuous
    successors come from :func:`compassgait.mdp.grid_fit.successors_for_table`.

    Returns (OperatorVIResult with B = 1 squeezed, MFPTResult), and with ``return_weights``
    also the successors' (index, weight) [S, A, K, V].
    """
    succ = successors_for_table(table_path)
    if succ.spec_hash != table.spec_hash:
        raise ValueError("table and successors were built from different inputs")
    idx, w = succ.weights(rule, off_grid)

    op = TransitionOperator.from_successors(idx, w)
    r = operator_value_iteration(op, probs, expected_cost(jnp.asarray(cost), jnp.asarray(probs)),
                                 gamma=gamma, tol=tol)
    r = jax.tree_util.tree_map(lambda v: v[0] if np.ndim(v) > 0 else v, r)
    ch = operator_chain(table.grid, idx, w, table, np.asarray(probs), np.asarray(r.policy),
                        rule=rule, fall=np.asarray(fall_mass(idx, w, probs)), operator=op)
    res = chain_mfpt(ch)
    return (r, res, idx, w) if return_weights else (r, res)


def solve_tradeoff_interpolated(table_path, table, probs, weights, rule: str = "simplex", *,
                                gamma=0.9, tol=1e-10, off_grid: str = "stop"):
    """Eq. 6.1 VI for one weight triple with interpolated successors of a saved table (the
    CLI's ``walk --interpolation``). Returns (policy [S], q [S, A], index, weight [S, A, K, V])."""
    succ = successors_for_table(table_path)
    if succ.spec_hash != table.spec_hash:
        raise ValueError("table and successors were built from different inputs")
    idx, w = succ.weights(rule, off_grid)
    op = TransitionOperator.from_successors(idx, w)
    probs = jnp.asarray(probs)
    cost = weighted_cost_bar(expected_cost_terms(table, probs), jnp.asarray(weights))
    r = operator_value_iteration(op, probs, cost, gamma=gamma, tol=tol)
    return np.asarray(r.policy[0]), np.asarray(r.q[0]), idx, w


__all__ = ["solve_interpolated", "solve_tradeoff_interpolated", "weighted_chain_walks"]
