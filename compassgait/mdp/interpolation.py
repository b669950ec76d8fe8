"""Interpolation of continuous Poincaré states on the grid: nearest bin, Kuhn simplex, multilinear.

A continuous state x [4] (SI) is written as a convex combination of grid states,

    x  ~  sum_v w_v  grid_state(index_v),      w_v >= 0,  sum_v w_v = 1,

over the grid-state numbering of :mod:`compassgait.mdp.grid` (0 = fall, 1..N = grid states).
A successor that spreads its probability this way turns the Bellman backup from rounding
(V at the nearest bin) into interpolation (Munos & Moore 2002; Drake's ``BarycentricMesh``).

Rules (``V`` = vertices per state):

- ``nearest`` (V = 1): :meth:`Grid.bin` (nearest value per axis, inside = ``[first, last)`` of
  every axis), the thesis's rule and the one the transition table stores.
- ``simplex`` (V = 5 = d + 1): the Kuhn (Freudenthal) triangulation of each cell. With the
  cell's lower corner c and the fractional coordinates f_d in [0, 1], order the axes by
  descending f (ties by axis number); vertex 0 is c, vertex j adds one step along the j-th
  axis of that order; the weights are 1 - f_(1), f_(1) - f_(2), ..., f_(4) (successive
  differences of the sorted fractions). Piecewise-linear, exact for affine functions.
- ``multilinear`` (V = 16 = 2^d): the cell's corners with weights prod_d (f_d or 1 - f_d).
  Exact for functions that are affine in each coordinate separately.
- ``simplex_x1_nearest`` (V = 4): X1 to its nearest axis value (the upper one on a tie), the
  Kuhn simplex of the remaining 3-D cell over X2, X3, X4. For grids whose X1 axis is the
  terrain lattice (:func:`compassgait.mdp.grid_fit.fit_walk_axes`: after a step onto height
  h, X1 is -h plus about a millimetre): the walker's X1 then sits a few per cent of a cell
  from one lattice value, and ``simplex`` gives those per cent to the state after a step
  onto the *neighbouring* height, a different step. Exact for affine functions of X2..X4 at
  each X1 value.

For ``simplex``, ``multilinear`` and ``simplex_x1_nearest`` a state is inside when every
coordinate lies in the closed ``[first, last]`` of its axis. A state outside the grid (or
with a NaN) gets index 0 with weight 1 in the first slot (and index 0, weight 0 in the
others). Inside, every index is a
grid state (1..N); vertices with weight 0 keep their (valid) grid index.

Everything is pure ``jax.numpy`` on one state (:func:`state_weights`) and vmapped over states
at the call site (:func:`interpolation_weights` does that for [N, 4]).
"""

from __future__ import annotations

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.value_iteration import VIResult

RULES = ("nearest", "simplex", "multilinear", "simplex_x1_nearest")
"""Interpolation rules, see the module docstring."""
N_VERTICES = {"nearest": 1, "simplex": 5, "multilinear": 16, "simplex_x1_nearest": 4}
"""V per rule (4-D grid)."""
_CORNERS = np.array(list(itertools.product((0, 1), repeat=4)), dtype=np.int32)  # [16, 4]


def check_rule(rule: str) -> str:
    if rule not in RULES:
        raise ValueError(f"rule={rule!r}: interpolation rule must be one of {RULES}")
    return rule


def _strides(shape) -> np.ndarray:
    """Row-major strides of the (x1, x2, x3, x4) grid (flat index = sum i_d stride_d)."""
    return np.array([int(np.prod(shape[d + 1:])) for d in range(4)], dtype=np.int32)


def _cell(grid: Grid, x):
    """Lower cell corner i [4] (int32, in 0..n_d - 2), fractions f [4] in [0, 1], inside."""
    idx, frac, inside = [], [], jnp.asarray(True)
    for d in range(4):
        a = jnp.asarray(grid.axes[d])
        v = x[d]
        i = jnp.clip(jnp.searchsorted(a, v, side="right") - 1, 0, a.shape[0] - 2)
        lo, hi = a[i], a[i + 1]
        idx.append(i.astype(jnp.int32))
        frac.append(jnp.clip((v - lo) / (hi - lo), 0.0, 1.0))
        inside = inside & (v >= a[0]) & (v <= a[-1])  # False for NaN
    return jnp.stack(idx), jnp.stack(frac), inside


def state_weights(grid: Grid, x, rule: str = "simplex"):
    """One state x [4] (SI) -> (index [V] int32, weight [V]) for ``rule`` (module docstring).

    Traceable; ``rule`` is static. Outside the grid: index 0 everywhere, weight (1, 0, ...).
    """
    check_rule(rule)
    x = jnp.asarray(x)
    dtype = jnp.result_type(x.dtype, jnp.float32)
    if rule == "nearest":
        s = grid.bin(x)
        return jnp.reshape(s, (1,)).astype(jnp.int32), jnp.ones((1,), dtype)
    i, f, inside = _cell(grid, x)
    f = f.astype(dtype)
    strides = jnp.asarray(_strides(grid.shape))
    base = 1 + jnp.sum(i * strides)
    if rule in ("simplex", "simplex_x1_nearest"):
        if rule == "simplex_x1_nearest":  # X1 to its nearest value; the simplex of X2..X4
            base = base + jnp.where(f[0] >= 0.5, strides[0], 0)
            f, strides = f[1:], strides[1:]
        order = jnp.argsort(-f, stable=True)  # axes by descending fraction, ties by axis
        fs = f[order]
        offsets = jnp.concatenate([jnp.zeros((1,), jnp.int32),
                                   jnp.cumsum(strides[order]).astype(jnp.int32)])
        index = base + offsets
        weight = jnp.concatenate([1.0 - fs[:1], fs[:-1] - fs[1:], fs[-1:]])
    else:  # multilinear
        corners = jnp.asarray(_CORNERS)
        index = base + corners @ strides
        weight = jnp.prod(jnp.where(corners == 1, f, 1.0 - f), axis=1)
    v = index.shape[0]
    out_w = jnp.zeros((v,), dtype).at[0].set(1.0)
    index = jnp.where(inside, index, FALL_STATE).astype(jnp.int32)
    weight = jnp.where(inside, jnp.maximum(weight, 0.0), out_w)
    return index, weight


def interpolation_weights(grid: Grid, states, rule: str = "simplex"):
    """States [N, 4] (SI; any leading shape [..., 4]) -> (index [N, V] int32, weight [N, V]).

    V = 1 (``nearest``), 5 (``simplex``), 16 (``multilinear``) or 4 (``simplex_x1_nearest``).
    Weights are >= 0 and sum to 1 per state; a state outside the grid gets index 0 (the fall
    state) with weight 1. Pure ``jnp``: jit it or vmap it (``rule`` static).
    """
    check_rule(rule)
    if not isinstance(grid, Grid):
        raise ValueError("grid: expected a compassgait.mdp.Grid")
    x = jnp.asarray(states)
    if x.ndim < 1 or x.shape[-1] != 4:
        raise ValueError(f"states: expected shape [N, 4] (SI Poincaré states), got {x.shape}")
    lead = x.shape[:-1]
    idx, w = _weights_batch(grid, jnp.reshape(x, (-1, 4)), rule)
    v = N_VERTICES[rule]
    return jnp.reshape(idx, (*lead, v)), jnp.reshape(w, (*lead, v))


@functools.partial(jax.jit, static_argnames=("rule",))
def _weights_batch(grid, flat, rule):
    return jax.vmap(lambda s: state_weights(grid, s, rule))(flat)


def interpolate(values, index, weight):
    """sum_v weight[..., v] values[index[..., v]] (values [S]); e.g. V at continuous states."""
    return jnp.sum(jnp.asarray(values)[index] * weight, axis=-1)


def clamp_to_grid(grid: Grid, x):
    """Project x [..., 4] onto the grid's box [first, last] per axis (NaN stays NaN)."""
    lo = jnp.stack([jnp.asarray(a)[0] for a in grid.axes])
    hi = jnp.stack([jnp.asarray(a)[-1] for a in grid.axes])
    if not isinstance(x, jax.Array):
        x = jnp.asarray(x)
    return jnp.clip(x, lo, hi)


def interpolated_policy_lookup(grid: Grid, q, x, rule: str = "simplex", clamp: bool = False):
    """Greedy action at a continuous state from interpolated Q values (one state x [4]).

    q [S, A]: state-action costs (minimised, e.g. ``VIResult.q``). Q(x, a) = sum_v w_v
    q[index_v, a] with the ``rule`` weights of x; the action is argmin_a Q(x, a) (lowest index
    on ties). ``nearest`` reproduces ``policy[grid.bin(x)]`` for the greedy policy of q.
    With ``clamp`` the state is first projected onto the grid's box (the closed loop's
    'nearest' off-grid mode); otherwise a state outside has no policy.

    Returns (action int32, on_grid bool, q_x [A]). Off the grid: action 0, on_grid False.
    """
    if clamp:
        x = clamp_to_grid(grid, x)
    if rule == "nearest" and clamp:
        # the nearest rule's box is half-open: stay strictly below each axis' last value
        hi = jnp.stack([jnp.nextafter(jnp.asarray(a)[-1], -jnp.inf) for a in grid.axes])
        x = jnp.minimum(x, hi)
    index, weight = state_weights(grid, x, rule)
    on_grid = index[0] != FALL_STATE
    q_x = jnp.einsum("v,va->a", weight, jnp.asarray(q)[index])
    a = jnp.where(on_grid, jnp.argmin(q_x), 0).astype(jnp.int32)
    return a, on_grid, q_x


# --- Value iteration, MFPT and chain walks on an interpolated operator ---------------------
#
# The operator is :class:`compassgait.mdp.operator.TransitionOperator` built from the weights
# (``TransitionOperator.from_successors(index, weight)``, or ``Successors.operator``); the
# functions below solve, evaluate and walk the chain it defines for any V (V = 1 is the
# nearest-bin chain of the table).


OperatorVIResult = VIResult
"""VI on an operator for B costs returns the synchronous VI's result type, with a leading [B]
axis: values [B, S], policy [B, S] (int32, argmin Q, lowest index on ties), q [B, S, A],
iterations [B], residual [B], converged [B]."""


def operator_value_iteration(op, probs, cost_bar, gamma=0.9, tol=1e-10,
                             max_iters: int = 10_000) -> OperatorVIResult:
    """Synchronous VI (Eq. 5.1, V(fall) = 0) on ``op`` for expected costs cost_bar [S, A] or
    [B, S, A] (all B problems share ``probs`` [K]).

    The same core as :func:`compassgait.mdp.value_iteration.value_iteration` (the B problems
    swept together, each frozen at its own convergence,
    :meth:`~compassgait.mdp.operator.TransitionOperator.sweep_min`), for costs already
    averaged over the heights. An interpolated operator (rows of up to 5 K entries)
    gets the padded bucket layout from ``TransitionOperator.from_successors``
    (``layout="auto"``), whose unrolled terms stay bounded whatever the row widths.
    """
    from compassgait.mdp.value_iteration import _vi_jit

    c = jnp.asarray(cost_bar)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1:] != (op.n_states, op.n_actions):
        raise ValueError(f"cost_bar: expected [B, S, A] with S, A = {op.n_states}, "
                         f"{op.n_actions}, got {tuple(np.shape(cost_bar))}")
    if not 0.0 <= float(gamma) < 1.0:
        raise ValueError(f"gamma={gamma}: must lie in [0, 1)")
    p = jnp.asarray(probs, c.dtype)
    if p.shape != (op.n_heights,):
        raise ValueError(f"probs: expected [K] = [{op.n_heights}], got {tuple(p.shape)}")
    op.check_probs_support(np.asarray(p))
    mass = None if op.single_height else op.entry_probs(p, c.dtype)
    return _vi_jit(op, c, p[None], mass, jnp.asarray(gamma, c.dtype), jnp.asarray(tol, c.dtype),
                   jnp.asarray(max_iters, jnp.int32),
                   jnp.zeros((c.shape[0], op.n_states), c.dtype))


def fall_mass(index, weight, probs):
    """Probability that (s, a) ends in the fall state (a fall, or off the grid under the
    'fall' rule): sum_k p_k sum_v weight [index == 0]; index, weight [S, A, K, V] -> [S, A]."""
    w0 = jnp.where(jnp.asarray(index) == FALL_STATE, jnp.asarray(weight), 0.0)
    return jnp.einsum("sakv,k->sa", w0, jnp.asarray(probs, w0.dtype))


def policy_chain_matrices(op, probs, policy, fall):
    """The policy's chain without the fall state: (Q [N, N] CSR, f [N]) in NumPy.

    op: the operator; probs [K]; policy [S]; fall [S, A] (:func:`fall_mass`)."""
    import scipy.sparse as sp

    pol = np.asarray(policy)
    er = np.asarray(op.entry_row)
    ec = np.asarray(op.entry_col)
    mass = np.asarray(op.entry_probs(jnp.asarray(probs)))[:, 0]
    a_n = op.n_actions
    s = np.where(er >= 0, er // a_n, 0)
    sel = (er >= 0) & (s >= 1) & (er % a_n == pol[s]) & (mass > 0)
    n = op.n_states - 1
    q = sp.csr_matrix((mass[sel], (s[sel] - 1, ec[sel].astype(np.int64) - 1)), shape=(n, n))
    f = np.asarray(fall)[np.arange(1, op.n_states), pol[1:]]
    return q, np.clip(f, 0.0, 1.0)


def operator_mfpt(op, probs, policy, fall) -> dict:
    """MFPT (quasi-stationary distribution, per-state steps) of ``policy`` on the operator's
    chain (see :func:`compassgait.mdp.mfpt.mfpt_matrices`): dict with mfpt, lambda2,
    one_minus_lambda2, per_state [S], qsd [S]."""
    from compassgait.mdp.mfpt import mfpt_matrices

    return mfpt_matrices(*policy_chain_matrices(op, probs, policy, fall))


def weighted_chain_walker(key, idx_pi, w_pi, dist_pi, dur_pi, en_pi, logp, start, target_m,
                          max_steps: int):
    """One walker on a weighted chain: idx_pi, w_pi [S, K, V]; dist/dur/en_pi [S, K].

    :func:`compassgait.mdp.walk.chain_walker` with vertex weights (V = 1 gives the plain
    chain's walks exactly). Returns WalkStats.
    """
    from compassgait.mdp.walk import chain_walker

    return chain_walker(key, idx_pi, dist_pi, dur_pi, en_pi, logp, start, target_m, max_steps,
                        w_pi=w_pi)


@functools.partial(jax.jit, static_argnames=("max_steps",))
def _weighted_walks_jit(key, index, weight, distance, duration, energy, probs, policy, starts,
                        target_m, max_steps):
    s = jnp.arange(index.shape[0])
    pi = (index[s, policy], weight[s, policy], distance[s, policy], duration[s, policy],
          energy[s, policy])
    keys = jax.random.split(key, starts.shape[0])
    return jax.vmap(lambda k, st: weighted_chain_walker(k, *pi, jnp.log(probs), st, target_m,
                                                        max_steps))(keys, starts)


def weighted_chain_walks(key, index, weight, table, probs, policy, starts, *,
                         target_m: float = 1000.0, max_steps: int = 10_000):
    """Walks on the interpolated chain: index, weight [S, A, K, V]; ``table`` supplies the step
    outcomes (distance, duration, energy [S, A, K]); policy [S]; starts [W] grid states
    (e.g. sampled from the start state's interpolation weights). Returns WalkStats [W]."""
    starts = jnp.asarray(starts, jnp.int32)
    if starts.ndim != 1 or starts.shape[0] < 1:
        raise ValueError(f"starts: expected grid state indices [W], got shape {starts.shape}")
    if int(max_steps) < 1 or not target_m > 0:
        raise ValueError(f"max_steps={max_steps}, target_m={target_m}: must be >= 1 and > 0")
    return _weighted_walks_jit(key, jnp.asarray(index), jnp.asarray(weight), table.distance,
                               table.duration, table.energy, jnp.asarray(probs),
                               jnp.asarray(policy, jnp.int32), starts, float(target_m),
                               int(max_steps))


def solve_interpolated(table_path, table, probs, cost, rule: str = "simplex", *, gamma=0.9,
                       tol=1e-10, off_grid: str = "fall", return_weights: bool = False):
    """VI + MFPT of a saved table with interpolated successors (the CLI's ``solve
    --interpolation``): cost [S, A, K] (e.g. ``robustness_cost(table)``). The continuous
    successors come from :func:`compassgait.mdp.grid_fit.successors_for_table`.

    Returns (OperatorVIResult with B = 1 squeezed, MFPTResult), and with ``return_weights``
    also the successors' (index, weight) [S, A, K, V].
    """
    from compassgait.mdp.costs import expected_cost
    from compassgait.mdp.grid_fit import successors_for_table
    from compassgait.mdp.mfpt import MFPTResult

    succ = successors_for_table(table_path)
    if succ.spec_hash != table.spec_hash:
        raise ValueError("table and successors were built from different inputs")
    idx, w = succ.weights(rule, off_grid)
    from compassgait.mdp.operator import TransitionOperator

    op = TransitionOperator.from_successors(idx, w)
    r = operator_value_iteration(op, probs, expected_cost(jnp.asarray(cost), jnp.asarray(probs)),
                                 gamma=gamma, tol=tol)
    r = jax.tree_util.tree_map(lambda v: v[0] if np.ndim(v) > 0 else v, r)
    m = operator_mfpt(op, probs, np.asarray(r.policy), np.asarray(fall_mass(idx, w, probs)))
    res = MFPTResult(mfpt=m["mfpt"], lambda2=m["lambda2"],
                     one_minus_lambda2=m["one_minus_lambda2"], per_state=m["per_state"],
                     qsd=m["qsd"], iterations=m["iterations"])
    return (r, res, idx, w) if return_weights else (r, res)


def solve_tradeoff_interpolated(table_path, table, probs, weights, rule: str = "simplex", *,
                                gamma=0.9, tol=1e-10, off_grid: str = "fall"):
    """Eq. 6.1 VI for one weight triple with interpolated successors of a saved table (the
    CLI's ``walk --interpolation``). Returns (policy [S], q [S, A], index, weight [S, A, K, V])."""
    from compassgait.mdp.costs import expected_cost_terms, weighted_cost_bar
    from compassgait.mdp.grid_fit import successors_for_table
    from compassgait.mdp.operator import TransitionOperator

    succ = successors_for_table(table_path)
    if succ.spec_hash != table.spec_hash:
        raise ValueError("table and successors were built from different inputs")
    idx, w = succ.weights(rule, off_grid)
    op = TransitionOperator.from_successors(idx, w)
    probs = jnp.asarray(probs)
    cost = weighted_cost_bar(expected_cost_terms(table, probs), jnp.asarray(weights))
    r = operator_value_iteration(op, probs, cost, gamma=gamma, tol=tol)
    return np.asarray(r.policy[0]), np.asarray(r.q[0]), idx, w


def sample_starts(key, grid: Grid, x0, n: int, rule: str = "simplex"):
    """n grid states drawn from the interpolation weights of the continuous state x0 [4]
    (the chain's start distribution); ValueError if x0 is outside the grid."""
    idx, w = state_weights(grid, jnp.asarray(x0), rule)
    if int(idx[0]) == FALL_STATE:
        raise ValueError(f"x0={np.asarray(x0).tolist()}: outside the grid")
    v = jax.random.categorical(key, jnp.log(jnp.where(w > 0, w, 0.0)), shape=(int(n),))
    return idx[v]


__all__ = ["N_VERTICES", "OperatorVIResult", "RULES", "check_rule", "clamp_to_grid",
           "fall_mass", "interpolate", "interpolated_policy_lookup", "interpolation_weights",
           "operator_mfpt", "operator_value_iteration", "policy_chain_matrices",
           "sample_starts", "solve_interpolated", "solve_tradeoff_interpolated",
           "state_weights", "weighted_chain_walker",
           "weighted_chain_walks"]
