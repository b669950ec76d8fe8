"""Step costs of the MDP: robustness (Eq. 5.3) and the energy-speed tradeoff (Eq. 6.1).

Costs are minimised (gamma = 0.9, V(fall) = 0, digest §5). A cost tensor g [S, A, K] is the
immediate cost of action a in state s when terrain height k occurs; it is 0 whenever the
successor is the fall state. Eq. 6.1 is linear in its weights W = (W_R, W_E, W_S), so a weight
sweep precomputes the three expected terms [3, S, A] once (:func:`expected_cost_terms`) and
each triple's expected cost is a dot product (:func:`weighted_cost_bar`). There is exactly one
Eq. 6.1 here: :func:`cost_terms`; :func:`tradeoff_cost` is its weighted sum per height.

Three different things are called "weights" in the thesis; here Eq. 6.1's triple is
``tradeoff_weights`` (W_R, W_E, W_S), the heuristic's scalar is ``w`` (Eq. 4.1-4.3,
:mod:`compassgait.control.heuristic`) and the GA's pair is ``w_energy``/``w_speed``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.table import TransitionTable

N_TRADEOFF_TERMS = 3
"""Eq. 6.1's terms: distance D [m], D/E [m/J], D/t [m/s]."""


def robustness_cost(table: TransitionTable):
    """Eq. 5.3: g = -1 for every successful step (successor not the fall state), else 0 [S,A,K]."""
    return jnp.where(table.next_index != FALL_STATE, -1.0, 0.0)


def cost_terms(table: TransitionTable):
    """The three Eq. 6.1 terms per (s, a, k): (D [m], D/E [m/J], D/t [m/s]), each [S, A, K];
    0 where the successor is the fall state (or E, t not > 0)."""
    ok = table.next_index != FALL_STATE
    d, e, t = table.distance, table.energy, table.duration
    d_per_e = jnp.where(e > 0, d / jnp.where(e > 0, e, 1.0), 0.0)
    d_per_t = jnp.where(t > 0, d / jnp.where(t > 0, t, 1.0), 0.0)
    return tuple(jnp.where(ok, v, 0.0) for v in (d, d_per_e, d_per_t))


def tradeoff_cost(table: TransitionTable, w_r=thesis.TRADEOFF_WEIGHTS[0],
                  w_e=thesis.TRADEOFF_WEIGHTS[1], w_s=thesis.TRADEOFF_WEIGHTS[2]):
    """Eq. 6.1: g = -(W_R D + W_E D/E + W_S D/t) per successful step, 0 on a fall [S, A, K].

    D [m], E [J], t [s] from the table; D/E and D/t are 0 where E or t is not > 0. The weights
    may be traced (``jax.vmap`` over weight triples).
    """
    ok = table.next_index != FALL_STATE
    d, d_per_e, d_per_t = cost_terms(table)
    return jnp.where(ok, -(w_r * d + w_e * d_per_e + w_s * d_per_t), 0.0)


def expected_cost(cost, probs):
    """sum_k p_k g(s, a, k): [S, A, K], [K] -> [S, A]."""
    return jnp.einsum("sak,k->sa", cost, probs)


def expected_cost_terms(table: TransitionTable, probs):
    """sum_k p_k of each Eq. 6.1 term: [3, S, A] (D, D/E, D/t)."""
    return jnp.stack([expected_cost(v, probs) for v in cost_terms(table)])


def weighted_cost_bar(terms_bar, tradeoff_weights):
    """Expected Eq. 6.1 cost [S, A] = -(W_R D + W_E D/E + W_S D/t) for weights [3]."""
    return -jnp.einsum("i,isa->sa", jnp.asarray(tradeoff_weights, terms_bar.dtype), terms_bar)


def check_tradeoff_weights(tradeoff_weights) -> np.ndarray:
    """Weight triples [B, 3] (or one [3]) must be finite and >= 0; returns [B, 3]."""
    w = np.atleast_2d(np.asarray(tradeoff_weights, dtype=np.float64))
    if w.ndim != 2 or w.shape[1] != N_TRADEOFF_TERMS or w.shape[0] == 0:
        raise ValueError(f"weights: expected (W_R, W_E, W_S) triples [B, 3], got shape "
                         f"{np.shape(tradeoff_weights)}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"weights={w.tolist()}: every W_R, W_E, W_S must be finite and >= 0")
    return w


__all__ = [
    "N_TRADEOFF_TERMS", "check_tradeoff_weights", "cost_terms", "expected_cost",
    "expected_cost_terms", "robustness_cost", "tradeoff_cost", "weighted_cost_bar",
]
