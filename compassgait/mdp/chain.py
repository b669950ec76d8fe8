"""One type for a policy's Markov chain: :class:`PolicyChain`, built by every chain evaluator.

A fixed policy on a discretised model is a Markov chain over a set of *points* (grid states,
(state, action) pairs, or mesh points). Every chain evaluator of this package builds the
same object:

- :func:`tensor_chain`: the thesis's chain, nearest binning on a
  :class:`~compassgait.mdp.table.TransitionTable` (V = 1);
- :func:`operator_chain`: the interpolated (nearest / simplex / multilinear) successors
  of an operator, each vertex taking its own action (V vertices);
- :func:`compassgait.mdp.successor_chain.successor_chain`'s pairs, via
  :func:`from_successor_chain` (the closed loop's lookup at each successor);
- :func:`compassgait.mdp.mesh.policy_mesh`'s points, via :func:`from_mesh`.

A chain over N points is factorised the way a walker samples it: from point i the terrain
height k is drawn with ``probs[k]``, then a vertex v with ``weight[i, k, v]``; the walker
moves to ``index[i, k, v]`` (0: the walk ends) and the step adds ``distance[i, k]``,
``duration[i, k]`` and ``energy[i, k]``. Row 0 is the absorbing end. The sub-stochastic
matrix over points 1..N is

    Q[i, j] = sum_{k, v : index[i, k, v] = j} probs[k] weight[i, k, v],

and ``end_prob[i] = 1 - sum_j Q[i, j]`` is the probability that a step from i ends the
walk. Why it ends is data: ``ends[i, k]`` is a bit mask over :data:`END_LABELS`, a fall
(:data:`END_FALL`) or a successor outside the grid's box on one or more axis sides (a
successor outside on two sides carries both bits), or :data:`END_OFF_GRID` where only the
fact, not the side, is known (a table built without its continuous successors).

:func:`compassgait.mdp.mfpt.chain_mfpt` gives the MFPT of any chain,
:func:`compassgait.mdp.walk.chain_walks_of` its walks and :func:`end_mass` where it ends.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from compassgait.mdp.grid import FALL_STATE, Grid, box_sides
from compassgait.mdp.table import OFF_GRID, TransitionTable

END_LABELS = ("fall", "x1_below", "x1_above", "x2_below", "x2_above", "x3_below", "x3_above",
              "x4_below", "x4_above", "off_grid")
"""Why a step ends, bit i of ``PolicyChain.ends`` <-> ``END_LABELS[i]``. The axis sides are
those of :func:`compassgait.mdp.grid.box_sides`; ``off_grid``: outside, side unknown."""
END_FALL = 1
"""Bit of a fall in ``PolicyChain.ends``."""
END_OFF_GRID = 1 << (len(END_LABELS) - 1)
"""Bit of a grid exit whose side is not known (a table without its continuous successors)."""
EXIT_LABELS = END_LABELS[1:]
"""The labels that are grid exits, not falls."""
CHAIN_KINDS = ("tensor", "interpolated", "successor_lookup", "mesh")
"""What a chain was built from (``PolicyChain.kind``)."""


class PolicyChain(eqx.Module):
    """A policy's chain over N points; row 0 is the absorbing end (module docstring).

    index [N + 1, K, V] int32 (successor point, 0 = the walk ends); weight [N + 1, K, V]
    (vertex weights, >= 0, summing to 1 over V); distance [m], duration [s], energy [J]
    [N + 1, K] of the step from each point at each height; ends [N + 1, K] int32 (bit mask over
    :data:`END_LABELS`, 0 where the step does not end); end_prob [N + 1] (the one-step end
    probability under ``probs``; 1 on row 0); probs [K] (terrain probabilities); start_index,
    start_weight [V0] (the start state's points and their weights); kind (static, one of
    :data:`CHAIN_KINDS`); merged: None, or (rows [E], cols [E], mass [E]) the chain's
    transition masses as an operator merged and summed them (rows, cols 0-based over points
    1..N): then Q is built from these, so an operator's chain has the operator's own sums bit
    for bit (see :func:`operator_chain`).
    """

    index: jnp.ndarray
    weight: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    ends: jnp.ndarray
    end_prob: jnp.ndarray
    probs: jnp.ndarray
    start_index: jnp.ndarray
    start_weight: jnp.ndarray
    kind: str = eqx.field(static=True, default="tensor")
    merged: tuple | None = None

    @property
    def n_points(self) -> int:
        """N: the chain's points, the end row not counted."""
        return int(np.shape(self.index)[0]) - 1

    @property
    def n_heights(self) -> int:
        return int(np.shape(self.index)[1])


def _check_kind(kind: str) -> str:
    if kind not in CHAIN_KINDS:
        raise ValueError(f"kind={kind!r}: must be one of {CHAIN_KINDS}")
    return kind


def _check_probs(probs, k: int) -> np.ndarray:
    p = np.asarray(probs, np.float64)
    if p.shape != (k,):
        raise ValueError(f"probs: expected [K] = [{k}], got shape {p.shape}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError("probs: must be finite and >= 0")
    return p


def side_bits(grid: Grid, next_state, fallen, *, closed: bool) -> np.ndarray:
    """:data:`END_LABELS` bit masks [...] of successors next_state [..., 4] (SI) with fallen
    [...]: :data:`END_FALL` where fallen, else one bit per axis side the successor lies
    beyond (:func:`compassgait.mdp.grid.box_sides` with ``closed``)."""
    fl = np.asarray(fallen, bool)
    below, above = box_sides(grid, np.asarray(next_state), closed=closed)  # [..., 4] each
    bits = np.zeros(fl.shape, np.int32)
    for d in range(4):
        bits |= np.where(below[..., d], 1 << (1 + 2 * d), 0).astype(np.int32)
        bits |= np.where(above[..., d], 1 << (2 + 2 * d), 0).astype(np.int32)
    return np.where(fl, END_FALL, bits).astype(np.int32)


def _with_end_row(x: np.ndarray, fill) -> np.ndarray:
    row = np.full((1, *x.shape[1:]), fill, dtype=x.dtype)
    return np.concatenate([row, x])


def make_chain(index, weight, distance, duration, energy, ends, probs, start_index,
               start_weight, *, kind: str, end_prob=None, merged=None) -> PolicyChain:
    """A :class:`PolicyChain` from its rows 1..N (NumPy): index, weight [N, K, V]; distance,
    duration, energy, ends [N, K]; probs [K]; start_index, start_weight [V0]. Row 0 (the end)
    is added here. ``end_prob`` [N]: each row's end probability where the caller computed it
    (default: sum_{k, v} probs[k] weight where index = 0)."""
    _check_kind(kind)
    index = np.asarray(index)
    n, k, v = index.shape
    weight = np.asarray(weight)
    p = _check_probs(probs, k)
    if weight.shape != index.shape:
        raise ValueError(f"weight: expected {index.shape} like index, got {weight.shape}")
    for name, arr in (("distance", distance), ("duration", duration), ("energy", energy),
                      ("ends", ends)):
        if np.shape(arr) != (n, k):
            raise ValueError(f"{name}: expected [N, K] = [{n}, {k}], got {np.shape(arr)}")
    if end_prob is None:
        end_prob = np.einsum("pkv,k->p", np.where(index == FALL_STATE, weight, 0.0), p)
    end_prob = np.clip(np.asarray(end_prob, np.float64), 0.0, 1.0)
    w0 = np.zeros((1, k, v), weight.dtype)
    w0[..., 0] = 1.0
    return PolicyChain(
        index=jnp.asarray(_with_end_row(index.astype(np.int32), FALL_STATE)),
        weight=jnp.asarray(np.concatenate([w0, weight])),
        distance=jnp.asarray(_with_end_row(np.asarray(distance), 0.0)),
        duration=jnp.asarray(_with_end_row(np.asarray(duration), 0.0)),
        energy=jnp.asarray(_with_end_row(np.asarray(energy), 0.0)),
        ends=jnp.asarray(_with_end_row(np.asarray(ends, np.int32), END_FALL)),
        end_prob=jnp.asarray(np.concatenate([[1.0], end_prob])),
        probs=jnp.asarray(p),
        start_index=jnp.asarray(np.asarray(start_index, np.int32).reshape(-1)),
        start_weight=jnp.asarray(np.asarray(start_weight, np.float64).reshape(-1)),
        kind=kind, merged=merged)


def _policy_rows(table: TransitionTable, policy: np.ndarray):
    s = np.arange(1, table.n_states)
    a = policy[1:]
    return tuple(np.asarray(x)[s, a] for x in (table.next_index, table.distance,
                                                table.duration, table.energy))


def _check_policy(policy, n_states: int, n_actions: int) -> np.ndarray:
    pol = np.asarray(policy)
    if pol.shape != (n_states,):
        raise ValueError(f"policy: expected shape [S] = [{n_states}], got {pol.shape}")
    if np.any(pol < 0) or np.any(pol >= n_actions):
        raise ValueError(f"policy: action indices must lie in [0, {n_actions})")
    return pol.astype(np.int64)


def _table_ends(table: TransitionTable, policy: np.ndarray, next_pi: np.ndarray, successors):
    """ends [N, K] of the table's policy rows: sides from the continuous successors when
    given ((next_state [S, A, K, 4], fallen [S, A, K]), binned with the table's nearest rule),
    else :data:`END_FALL` / :data:`END_OFF_GRID` from the table's status."""
    s = np.arange(1, table.n_states)
    a = policy[1:]
    if successors is not None:
        xn, fl = successors
        bits = side_bits(table.grid, np.asarray(xn)[s, a], np.asarray(fl)[s, a], closed=False)
        return np.where(next_pi == FALL_STATE, bits, 0).astype(np.int32)
    if table.status is None:  # a table without status codes: every end a fall
        return np.where(next_pi == FALL_STATE, END_FALL, 0).astype(np.int32)
    status = np.asarray(table.status)[s, a]
    bits = np.where(status == OFF_GRID, END_OFF_GRID, END_FALL)
    return np.where(next_pi == FALL_STATE, bits, 0).astype(np.int32)


def tensor_chain(table: TransitionTable, probs, policy, start_index=None, *,
                 successors=None) -> PolicyChain:
    """The thesis's chain of ``policy`` [S] on ``table`` (nearest binning, V = 1).

    probs [K]; start_index: the start's grid state (1..N; default none: walks then need
    explicit starts); successors: optional (next_state [S, A, K, 4], fallen [S, A, K]) of the
    table's steps, to label grid exits by side (else they are :data:`END_OFF_GRID`).
    """
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    pol = _check_policy(policy, table.n_states, table.n_actions)
    p = _check_probs(probs, table.n_heights)
    nxt, dist, dur, en = _policy_rows(table, pol)
    ends = _table_ends(table, pol, nxt, successors)
    end_prob = ((nxt == FALL_STATE) * p[None, :]).sum(axis=1)
    si = np.zeros(0, np.int32) if start_index is None else np.asarray([start_index])
    return make_chain(nxt[..., None], np.ones(nxt.shape + (1,)), dist, dur, en, ends, p,
                      si, np.ones(si.shape), kind="tensor", end_prob=end_prob)


def _operator_merged(op, probs, policy) -> tuple:
    """(rows, cols, mass) of the policy's rows of ``op`` (merged entries, the operator's own
    masses under ``probs``), rows and cols 0-based over points 1..N."""
    pol = np.asarray(policy)
    er = np.asarray(op.entry_row)
    ec = np.asarray(op.entry_col)
    mass = np.asarray(op.entry_probs(jnp.asarray(probs)))[:, 0]
    a_n = op.n_actions
    s = np.where(er >= 0, er // a_n, 0)
    sel = (er >= 0) & (s >= 1) & (er % a_n == pol[s]) & (mass > 0)
    return s[sel] - 1, ec[sel].astype(np.int64) - 1, mass[sel]


def operator_chain(grid: Grid, index, weight, table: TransitionTable | None, probs, policy, *,
                   rule: str, start=None, successors=None, fall=None,
                   operator=None) -> PolicyChain:
    """The interpolated chain of ``policy`` [S]: each vertex takes its own action.

    index, weight [S, A, K, V]: the successors' interpolation weights
    (``Successors.weights(rule)``); ``table`` supplies the step outcomes [S, A, K] (None: 0);
    probs [K];
    start: optional (start_index [V0], start_weight [V0]) (the start state's weights);
    successors: optional (next_state [S, A, K, 4], fallen [S, A, K]) to label exits by side
    (the box of ``rule``: closed except for ``nearest``); fall [S, A]: optional end mass per
    pair (:func:`compassgait.mdp.interpolation.fall_mass`), so the chain's end probability is
    the operator's exactly; operator: the
    :class:`~compassgait.mdp.operator.TransitionOperator` built from these weights, so the
    chain's Q is the operator's merged masses bit for bit (else Q sums the weights itself,
    equal to within rounding).
    """
    index = np.asarray(index)
    weight = np.asarray(weight)
    s_n, a_n, k_n, _ = index.shape
    pol = _check_policy(policy, s_n, a_n)
    p = _check_probs(probs, k_n)
    s = np.arange(1, s_n)
    a = pol[1:]
    idx, w = index[s, a], weight[s, a]
    dead = idx[..., 0] == FALL_STATE
    if successors is not None:
        xn, fl = successors
        bits = side_bits(grid, np.asarray(xn)[s, a], np.asarray(fl)[s, a],
                         closed=rule != "nearest")
        ends = np.where(dead, bits, 0)
    else:
        status = (np.asarray(table.status)[s, a]
                  if table is not None and table.status is not None else None)
        off = status == OFF_GRID if status is not None else np.zeros(dead.shape, bool)
        ends = np.where(dead, np.where(off, END_OFF_GRID, END_FALL), 0)
    end_prob = None if fall is None else np.asarray(fall)[s, a]
    si, sw = (np.zeros(0, np.int32), np.zeros(0)) if start is None else start
    outcome = ([np.asarray(x)[s, a] for x in (table.distance, table.duration, table.energy)]
               if table is not None else [np.zeros(idx.shape[:2])] * 3)
    merged = None if operator is None else _operator_merged(operator, p, pol)
    return make_chain(idx, w, *outcome, ends, p, si, sw, kind="interpolated",
                      end_prob=end_prob, merged=merged)


def chain_matrices(chain: PolicyChain):
    """(Q [N, N] CSR without the end row, f [N] one-step end probabilities) in NumPy/SciPy."""
    n_p = chain.n_points
    if chain.merged is not None:
        rows, cols, mass = (np.asarray(x) for x in chain.merged)
        q = sp.csr_matrix((mass, (rows, cols)), shape=(n_p, n_p))
        return q, np.asarray(chain.end_prob, np.float64)[1:]
    idx = np.asarray(chain.index)[1:]
    mass = np.asarray(chain.weight)[1:] * np.asarray(chain.probs, np.float64)[None, :, None]
    n = idx.shape[0]
    rows = np.broadcast_to(np.arange(n)[:, None, None], idx.shape)
    sel = (idx != FALL_STATE) & (mass > 0)
    q = sp.csr_matrix((mass[sel], (rows[sel], idx[sel].astype(np.int64) - 1)), shape=(n, n))
    q.sum_duplicates()
    return q, np.asarray(chain.end_prob, np.float64)[1:]


def end_mass(chain: PolicyChain, weights) -> dict:
    """Where the chain ends its walks, per step: for each label of :data:`END_LABELS`, the
    probability that a step from a point drawn with ``weights`` [N + 1] (normalised; e.g. the
    QSD, ``MFPTResult.qsd``) ends with that label (a successor outside on two sides counts on
    both), and ``"end"``, the total. Under the QSD the total is 1 / MFPT."""
    wt = np.asarray(weights, np.float64)
    if wt.shape != (chain.n_points + 1,):
        raise ValueError(f"weights: expected [N + 1] = [{chain.n_points + 1}], got {wt.shape}")
    wt = wt[1:]
    tot = wt.sum()
    wt = wt / tot if tot > 0 else wt
    p = np.asarray(chain.probs, np.float64)
    ends = np.asarray(chain.ends)[1:]
    mass = wt[:, None] * p[None, :]
    out = {lab: float(np.sum(mass[(ends & (1 << b)) != 0])) for b, lab in enumerate(END_LABELS)}
    out["end"] = float(wt @ np.asarray(chain.end_prob, np.float64)[1:])
    return out


__all__ = [
    "CHAIN_KINDS", "END_FALL", "END_LABELS", "END_OFF_GRID", "EXIT_LABELS", "PolicyChain",
    "chain_matrices", "end_mass", "make_chain", "operator_chain", "side_bits", "tensor_chain",
]
