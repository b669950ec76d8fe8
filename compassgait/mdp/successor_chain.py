"""The interpolated chain with the closed loop's policy lookup (act at the successor state).

On an interpolated operator (:mod:`compassgait.mdp.interpolation`) a continuous successor x'
of (s, a, k) spreads its probability over the vertices of the simplex that contains it. The
MDP's own chain (``policy_lookup='vertex'``) then lets each vertex v take *its* greedy action
pi(v). The closed loop on the continuous model does something else: it takes the greedy
action of the interpolated Q values at the true state, argmin_a sum_v w_v(x) Q(v, a). Where a
simplex straddles a switching surface of the policy, the two differ; the vertex chain then
walks with a policy the continuous walker never uses.

The **successor-lookup chain** applies the closed loop's rule inside the chain. Its states are
(grid state, action) pairs. From pair (s, a) at height k the successor x' = x'(s, a, k) is
known exactly (it is what the interpolation weights come from), so the next action is

    a' = argmin_b  sum_v w_v(x') Q(index_v(x'), b)           (the closed loop's lookup at x')

and the next pair is (index_v(x'), a') with probability p_k w_v(x'). Only the state is
interpolated; the action sequence is the one the continuous walker would choose from the
chain's best estimate of its state. Fallen and off-grid successors go to the fall pair 0,
exactly as on the operator.

Only the pairs reachable from the start state's pairs, (index_v(x0), a0(x0)), through heights
of positive probability are built (a breadth-first search); the MFPT (quasi-stationary
distribution, :func:`compassgait.mdp.mfpt.mfpt_matrices`) and the walks are those of the
chain on that set.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.chain import (
    END_OFF_GRID,
    PolicyChain,
    chain_matrices,
    make_chain,
    side_bits,
)
from compassgait.mdp.grid import FALL_STATE, Grid, box_sides
from compassgait.mdp.interpolation import state_weights
from compassgait.mdp.mfpt import chain_mfpt
from compassgait.mdp.walk import check_walk_args, walk_chain

LOOKUP_BLOCK = 1 << 15
"""Successors looked up per compiled block (fixed size: one compile, bounded memory)."""
MAX_BFS_LEVELS = 100_000
"""Safety stop of the reachability search (each level adds at least one pair)."""


class SuccessorChain(eqx.Module):
    """The successor-lookup chain on P reachable (state, action) pairs; pair 0 is the fall.

    state, action [P + 1] int32 (grid state and action of each pair; 0, 0 for the fall);
    index [P + 1, K, V] int32 (successor pairs, 0 = fall or off the grid) with weight
    [P + 1, K, V]; distance [m], duration [s], energy [J] [P + 1, K] of the step from each
    pair; fall [P + 1] (one-step fall mass under ``probs``); start_index, start_weight [V]
    (the start state's pairs and their interpolation weights).
    """

    state: jnp.ndarray
    action: jnp.ndarray
    index: jnp.ndarray
    weight: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    fall: jnp.ndarray
    start_index: jnp.ndarray
    start_weight: jnp.ndarray

    @property
    def n_pairs(self) -> int:
        return int(np.shape(self.state)[0]) - 1


@jax.jit
def _greedy_block(q, index, weight):
    """argmin_b sum_v weight[n, v] q[index[n, v], b] for index, weight [B, V] -> [B] int32."""
    qx = jnp.einsum("nv,nvb->nb", weight, q[index])
    return jnp.argmin(qx, axis=1).astype(jnp.int32)


def successor_actions(q, index, weight):
    """The closed loop's action at each continuous successor: index, weight [..., V] (the
    successors' interpolation weights), q [S, A] (costs, minimised) -> [...] int32 (0 where the
    successor is the fall state or off the grid: index 0 with weight 1)."""
    index = np.asarray(index)
    weight = np.asarray(weight)
    shp = index.shape[:-1]
    idx = index.reshape(-1, index.shape[-1])
    w = weight.reshape(idx.shape)
    n = idx.shape[0]
    out = np.zeros(n, np.int32)
    qj = jnp.asarray(q)
    block = min(LOOKUP_BLOCK, max(n, 1))
    for lo in range(0, n, block):
        hi = min(lo + block, n)
        ib = np.zeros((block, idx.shape[1]), np.int32)
        wb = np.zeros((block, idx.shape[1]), w.dtype)
        ib[: hi - lo], wb[: hi - lo] = idx[lo:hi], w[lo:hi]
        out[lo:hi] = np.asarray(_greedy_block(qj, jnp.asarray(ib), jnp.asarray(wb)))[: hi - lo]
    out[idx[:, 0] == FALL_STATE] = 0
    return out.reshape(shp)


def successor_chain(grid: Grid, index, weight, table, q, probs, x0, rule: str = "simplex"
                    ) -> SuccessorChain:
    """Build the successor-lookup chain (module docstring) of the greedy policy of ``q``.

    grid: the operator's grid; index, weight [S, A, K, V]: the successors' interpolation
    weights (``Successors.weights(rule)``); table: the step outcomes (distance, duration,
    energy [S, A, K]); q [S, A] (e.g. ``VIResult.q``); probs [K] (heights of zero probability
    are never taken); x0 [4] (SI) the start state, inside the grid.
    """
    index = np.asarray(index)
    weight = np.asarray(weight)
    q = np.asarray(q)
    probs = np.asarray(probs, np.float64)
    s_n, a_n, k_n, v_n = index.shape
    if weight.shape != index.shape:
        raise ValueError(f"weight: expected {index.shape} like index, got {weight.shape}")
    if q.shape != (s_n, a_n):
        raise ValueError(f"q: expected [S, A] = [{s_n}, {a_n}], got {q.shape}")
    if probs.shape != (k_n,):
        raise ValueError(f"probs: expected [K] = [{k_n}], got {probs.shape}")
    xi, xw = state_weights(grid, jnp.asarray(x0), rule)
    xi, xw = np.asarray(xi), np.asarray(xw)
    if xi[0] == FALL_STATE:
        raise ValueError(f"x0={np.asarray(x0).tolist()}: outside the grid")
    a0 = int(successor_actions(q, xi[None], xw[None])[0])
    live_k = probs > 0

    # breadth-first search over pair ids s * A + a
    start_ids = np.unique(xi[xw > 0].astype(np.int64) * a_n + a0)
    seen = {}
    order = []
    frontier = start_ids
    succ_ids, succ_w = [], []
    for _ in range(MAX_BFS_LEVELS):
        if frontier.size == 0:
            break
        for p in frontier:
            seen[int(p)] = len(order) + 1
            order.append(int(p))
        s, a = frontier // a_n, frontier % a_n
        ii = index[s, a]  # [F, K, V]
        ww = weight[s, a]
        an = successor_actions(q, ii, ww)  # [F, K]
        ids = np.where(ii == FALL_STATE, -1, ii.astype(np.int64) * a_n + an[..., None])
        ids = np.where(live_k[None, :, None] & (ww > 0), ids, -1)
        succ_ids.append(ids)
        succ_w.append(ww)
        cand = np.unique(ids[ids >= 0])
        frontier = np.array([c for c in cand if int(c) not in seen], np.int64)
    else:
        raise RuntimeError("successor_chain: reachability search did not end")
    ids = np.concatenate(succ_ids)
    ww = np.concatenate(succ_w)
    lookup = np.vectorize(lambda c: seen.get(int(c), FALL_STATE), otypes=[np.int64])
    pidx = np.where(ids >= 0, lookup(np.where(ids >= 0, ids, 0)), FALL_STATE)
    # weights are kept as they are: a fallen or off-grid successor (index 0, weight 1 in slot
    # 0) goes to the fall pair; unreached entries (p_k = 0 or weight 0) are never taken
    pw = ww
    order = np.asarray(order, np.int64)
    ps, pa = order // a_n, order % a_n
    zero_k = np.zeros((1, k_n))

    def rows(x):
        return np.concatenate([zero_k, np.asarray(x)[ps, pa]])

    fall_rows = np.einsum("pkv,k->p", np.where(pidx == FALL_STATE, pw, 0.0), probs)
    start_index = np.array([seen[int(s) * a_n + a0] if w > 0 else FALL_STATE
                            for s, w in zip(xi, xw, strict=True)], np.int32)
    return SuccessorChain(
        state=jnp.asarray(np.concatenate([[0], ps]), jnp.int32),
        action=jnp.asarray(np.concatenate([[0], pa]), jnp.int32),
        index=jnp.asarray(np.concatenate([np.zeros((1, k_n, v_n), np.int64), pidx]), jnp.int32),
        weight=jnp.asarray(np.concatenate([np.ones((1, k_n, v_n)) * (np.arange(v_n) == 0),
                                           pw])),
        distance=jnp.asarray(rows(table.distance)), duration=jnp.asarray(rows(table.duration)),
        energy=jnp.asarray(rows(table.energy)),
        fall=jnp.asarray(np.concatenate([[1.0], np.clip(fall_rows, 0.0, 1.0)])),
        start_index=jnp.asarray(start_index), start_weight=jnp.asarray(xw))


def as_policy_chain(chain: SuccessorChain, probs, *, grid: Grid | None = None,
                    successors=None, rule: str = "simplex") -> PolicyChain:
    """The successor-lookup chain as a :class:`~compassgait.mdp.chain.PolicyChain` over its
    pairs (kind ``successor_lookup``; start: the start state's pairs and weights).

    With ``grid`` and ``successors`` (next_state [S, A, K, 4], fallen [S, A, K], e.g. the
    ``Successors`` the weights came from) its ends are labelled by side (the box of ``rule``);
    otherwise every non-fall end is :data:`~compassgait.mdp.chain.END_OFF_GRID`."""
    idx = np.asarray(chain.index)[1:]
    dead = idx[..., 0] == FALL_STATE
    st, ac = np.asarray(chain.state)[1:], np.asarray(chain.action)[1:]
    if grid is not None and successors is not None:
        xn, fl = successors
        bits = side_bits(grid, np.asarray(xn)[st, ac], np.asarray(fl)[st, ac],
                         closed=rule != "nearest")
        bits = np.where(bits == 0, END_OFF_GRID, bits)
    else:
        bits = np.full(dead.shape, END_OFF_GRID, np.int32)
    return make_chain(idx, np.asarray(chain.weight)[1:], np.asarray(chain.distance)[1:],
                      np.asarray(chain.duration)[1:], np.asarray(chain.energy)[1:],
                      np.where(dead, bits, 0), probs, chain.start_index, chain.start_weight,
                      kind="successor_lookup", end_prob=np.asarray(chain.fall)[1:])


def successor_chain_matrices(chain: SuccessorChain, probs):
    """(Q [P, P] CSR without the fall pair, f [P]) of the chain (NumPy/SciPy):
    :func:`compassgait.mdp.chain.chain_matrices` of :func:`as_policy_chain`."""
    return chain_matrices(as_policy_chain(chain, probs))


def successor_chain_mfpt(chain: SuccessorChain, probs) -> dict:
    """MFPT of the successor-lookup chain as a dict (mfpt from the quasi-stationary
    distribution over the reachable pairs, per_state [P + 1], qsd [P + 1], ...,
    ``mfpt_from_start``): :func:`compassgait.mdp.mfpt.chain_mfpt` of :func:`as_policy_chain`."""
    m = chain_mfpt(as_policy_chain(chain, probs))
    return {"mfpt": m.mfpt, "lambda2": m.lambda2, "one_minus_lambda2": m.one_minus_lambda2,
            "per_state": m.per_state, "qsd": m.qsd, "iterations": m.iterations,
            "mfpt_from_start": m.mfpt_from_start}


def vertex_disagreement(chain: SuccessorChain, policy, weights) -> float:
    """Mass (``weights`` [P + 1] over pairs, e.g. the QSD) on pairs whose action is not the
    vertex's own greedy action ``policy`` [S]: how often the vertex chain acts otherwise."""
    pol = np.asarray(policy)
    wt = np.asarray(weights, np.float64)[1:]
    differs = np.asarray(chain.action)[1:] != pol[np.asarray(chain.state)[1:]]
    tot = wt.sum()
    return float(np.sum(wt[differs]) / tot) if tot > 0 else float("nan")


def exit_mass(grid: Grid, next_state, fallen, probs, states, actions, weights) -> dict:
    """Where a chain leaves the grid: for each axis side, the probability per step that the
    continuous successor of (states[i], actions[i]) lies outside the grid's closed box on that
    side, averaged over i with ``weights`` (normalised), and the probability that it falls.

    next_state [S, A, K, 4] and fallen [S, A, K]: the simulated successors (``Successors``);
    states, actions, weights [P]: e.g. a :class:`SuccessorChain`'s pairs 1..P with its QSD,
    or the grid states 1..N with a vertex policy and its QSD. Returns {"fall": ...,
    "x1_below": ..., "x1_above": ..., ..., "x4_above": ...} (a successor outside on two sides
    counts on both). Under the QSD with every exit on one side, their sum is 1 / MFPT.
    """
    s = np.asarray(states)
    a = np.asarray(actions)
    wt = np.asarray(weights, np.float64)
    tot = wt.sum()
    wt = wt / tot if tot > 0 else wt
    xn = np.asarray(next_state)[s, a]  # [P, K, 4]
    fl = np.asarray(fallen)[s, a]
    mass = wt[:, None] * np.asarray(probs, np.float64)[None, :]  # [P, K]
    below, above = box_sides(grid, xn, closed=True)
    out = {"fall": float(np.sum(mass[fl]))}
    for d in range(4):
        out[f"x{d + 1}_below"] = float(np.sum(mass[~fl & below[..., d]]))
        out[f"x{d + 1}_above"] = float(np.sum(mass[~fl & above[..., d]]))
    return out


def successor_chain_walks(key, chain: SuccessorChain, probs, n_walkers: int, *,
                          target_m: float = 1000.0, max_steps: int = 10_000):
    """``n_walkers`` walks on the successor-lookup chain from the start state's pairs (drawn
    with its interpolation weights using ``fold_in(key, 1)``; the walks use ``key``): the
    chain's walks with the closed loop's policy lookup. Returns WalkStats [W]
    (:func:`compassgait.mdp.walk.walk_chain` of :func:`as_policy_chain`)."""
    check_walk_args(n_walkers, max_steps, target_m)
    return walk_chain(key, as_policy_chain(chain, probs), n_walkers, target_m=target_m,
                      max_steps=max_steps)


__all__ = ["SuccessorChain", "as_policy_chain", "exit_mass", "successor_actions", "successor_chain",
           "successor_chain_matrices", "successor_chain_mfpt", "successor_chain_walks",
           "vertex_disagreement"]
