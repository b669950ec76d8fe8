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


def fall_mass(index, weight, probs):
    """Probability that (s, a) ends in the fall state (a fall, or off the grid under the
    'stop' rule): sum_k p_k sum_v weight [index == 0]; index, weight [S, A, K, V] -> [S, A]."""
    w0 = jnp.where(jnp.asarray(index) == FALL_STATE, jnp.asarray(weight), 0.0)
    return jnp.einsum("sakv,k->sa", w0, jnp.asarray(probs, w0.dtype))


def sample_starts(key, grid: Grid, x0, n: int, rule: str = "simplex"):
    """n grid states drawn from the interpolation weights of the continuous state x0 [4]
    (the chain's start distribution); ValueError if x0 is outside the grid."""
    idx, w = state_weights(grid, jnp.asarray(x0), rule)
    if int(idx[0]) == FALL_STATE:
        raise ValueError(f"x0={np.asarray(x0).tolist()}: outside the grid")
    v = jax.random.categorical(key, jnp.log(jnp.where(w > 0, w, 0.0)), shape=(int(n),))
    return idx[v]


__all__ = ["N_VERTICES", "RULES", "check_rule", "clamp_to_grid", "fall_mass", "interpolate",
           "interpolated_policy_lookup", "interpolation_weights", "sample_starts",
           "state_weights"]
