"""Interpolation weights on the grid (nearest / Kuhn simplex / multilinear) and the policy
lookup from interpolated Q values.

Oracles: the defining properties of barycentric coordinates (non-negative, sum 1, a vertex is
its own only vertex, affine functions reproduced exactly, the state reconstructed as the
weighted mean of its vertices), the Kuhn simplex's closed form for a hand-picked state, and
Grid.bin for the nearest rule.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait.mdp import FALL_STATE, Grid
from compassgait.mdp.interpolation import (
    N_VERTICES,
    interpolate,
    interpolated_policy_lookup,
    interpolation_weights,
)

# A small non-uniform grid (x1 spacing varies, like Table 5.1's) in SI-like ranges.
GRID = Grid(x1=[-0.1, -0.03, 0.0, 0.01, 0.1], x2=[0.16, 0.34, 0.52, 0.7],
            x3=np.deg2rad([-140.0, -100.0, -60.0, -20.0, 0.0]), x4=np.deg2rad([-20.0, 0.0, 20.0]))
RULES_INTERP = ("simplex", "multilinear")
ALL_INTERP = RULES_INTERP + ("simplex_x1_nearest",)


def _random_inside(seed, n):
    rng = np.random.default_rng(seed)
    lo = np.array([a[0] for a in GRID.axes])
    hi = np.array([a[-1] for a in GRID.axes])
    return lo + (hi - lo) * rng.random((n, 4))


@pytest.mark.parametrize("rule", ("nearest", "simplex", "multilinear", "simplex_x1_nearest"))
def test_weights_nonnegative_sum_to_one_and_shapes(rule):
    x = _random_inside(0, 500)
    idx, w = jax.jit(interpolation_weights, static_argnums=2)(GRID, x, rule)
    chex.assert_shape([idx, w], (500, N_VERTICES[rule]))
    assert idx.dtype == jnp.int32
    assert np.all(np.asarray(w) >= 0.0)
    # sums of <= 16 terms of size <= 1: rounding well below 1e-14
    np.testing.assert_allclose(np.asarray(w).sum(axis=1), 1.0, atol=1e-14)
    assert np.all((np.asarray(idx) >= 1) & (np.asarray(idx) < GRID.n_states))


@pytest.mark.parametrize("rule", ALL_INTERP)
def test_vertex_maps_to_itself_alone(rule):
    st = GRID.states()  # includes the upper edges (closed box for these rules)
    idx, w = interpolation_weights(GRID, st, rule)
    idx, w = np.asarray(idx), np.asarray(w)
    expected = np.arange(1, GRID.n_states)
    # the vertex's own weight is exactly 1 and every other weight exactly 0 (fractions are
    # 0 or 1 exactly on a vertex)
    own = np.where(idx == expected[:, None], w, 0.0).sum(axis=1)
    np.testing.assert_array_equal(own, 1.0)
    np.testing.assert_array_equal(np.where(idx == expected[:, None], 0.0, w), 0.0)


def test_nearest_is_grid_bin():
    x = np.concatenate([_random_inside(1, 300), GRID.states()])
    idx, w = interpolation_weights(GRID, x, "nearest")
    np.testing.assert_array_equal(np.asarray(idx)[:, 0], np.asarray(GRID.bin(x)))
    np.testing.assert_array_equal(np.asarray(w), 1.0)


@pytest.mark.parametrize("rule", RULES_INTERP)
def test_affine_function_interpolated_exactly(rule):
    c = np.array([3.0, -2.0, 0.7, 1.9])
    f_grid = np.concatenate([[np.nan], GRID.states() @ c + 0.3])  # index 0 never used inside
    x = _random_inside(2, 400)
    idx, w = interpolation_weights(GRID, x, rule)
    got = np.asarray(interpolate(f_grid, idx, w))
    # |f| ~ 1; error ~ a few ulp per term
    np.testing.assert_allclose(got, x @ c + 0.3, rtol=0, atol=1e-12)
    # barycentric reconstruction: the weighted mean of the vertices is the state itself
    verts = np.concatenate([np.zeros((1, 4)), GRID.states()])[np.asarray(idx)]
    np.testing.assert_allclose(np.einsum("nv,nvd->nd", np.asarray(w), verts), x, atol=1e-12)


def test_multilinear_exact_on_bilinear_simplex_is_not():
    # x1 * x3 is affine in each coordinate: multilinear reproduces it, a simplex does not
    f_grid = np.concatenate([[0.0], GRID.states()[:, 0] * GRID.states()[:, 2]])
    x = _random_inside(3, 200)
    ml = np.asarray(interpolate(f_grid, *interpolation_weights(GRID, x, "multilinear")))
    sx = np.asarray(interpolate(f_grid, *interpolation_weights(GRID, x, "simplex")))
    np.testing.assert_allclose(ml, x[:, 0] * x[:, 2], atol=1e-13)
    assert np.max(np.abs(sx - x[:, 0] * x[:, 2])) > 1e-4


def test_simplex_closed_form_one_cell():
    # unit grid: fractions (0.2, 0.7, 0.1, 0.5) in cell (0, 1, 0, 0). Kuhn: axes by descending
    # fraction 2, 4, 1, 3; weights 1-.7, .7-.5, .5-.2, .2-.1, .1; vertices walk c, +e2, +e4,
    # +e1, +e3.
    g = Grid(*(np.arange(3.0) for _ in range(4)))
    x = np.array([[0.2, 1.7, 0.1, 0.5]])
    idx, w = interpolation_weights(g, x, "simplex")
    corners = [(0, 1, 0, 0), (0, 2, 0, 0), (0, 2, 0, 1), (1, 2, 0, 1), (1, 2, 1, 1)]
    np.testing.assert_array_equal(np.asarray(idx)[0], [g.index_of(*c) for c in corners])
    np.testing.assert_allclose(np.asarray(w)[0], [0.3, 0.2, 0.3, 0.1, 0.1], atol=1e-15)


@pytest.mark.parametrize("rule", ("nearest", "simplex", "multilinear", "simplex_x1_nearest"))
def test_outside_and_nan_go_to_fall(rule):
    x = np.array([[0.2, 0.4, -1.0, 0.0],     # x1 above the last value
                  [0.0, 0.1, -1.0, 0.0],     # x2 below the first
                  [0.0, 0.4, np.nan, 0.0],
                  [0.0, 0.4, -1.0, 0.35]])   # x4 = 20.05 deg/s > 20
    idx, w = interpolation_weights(GRID, x, rule)
    np.testing.assert_array_equal(np.asarray(idx), FALL_STATE)
    np.testing.assert_array_equal(np.asarray(w)[:, 0], 1.0)
    np.testing.assert_array_equal(np.asarray(w)[:, 1:], 0.0)


def test_simplex_x1_nearest_snaps_x1_and_interpolates_the_rest():
    x = _random_inside(4, 400)
    idx, w = interpolation_weights(GRID, x, "simplex_x1_nearest")
    idx, w = np.asarray(idx), np.asarray(w)
    verts = np.concatenate([np.zeros((1, 4)), GRID.states()])[idx]  # [N, 4, 4]
    # every vertex carries X1's nearest axis value (by distance, computed here directly)
    a1 = np.asarray(GRID.x1)
    near = a1[np.argmin(np.abs(x[:, :1] - a1[None, :]), axis=1)]
    np.testing.assert_array_equal(verts[:, :, 0], np.broadcast_to(near[:, None], (400, 4)))
    # X2..X4: the 3-D Kuhn simplex reproduces the state (barycentric), hence affine functions
    # of X2..X4 (float64 rounding of sums of 4 terms)
    np.testing.assert_allclose(np.einsum("nv,nvd->nd", w, verts)[:, 1:], x[:, 1:], atol=1e-12)
    # and it is simplex's 3-D closed form: on a unit grid at X1 fraction 0.3 (nearest: the
    # lower value), fractions (0.7, 0.1, 0.5) -> axes 2, 4, 3; weights .3, .2, .4, .1
    g = Grid(*(np.arange(3.0) for _ in range(4)))
    i1, w1 = interpolation_weights(g, np.array([[1.3, 0.7, 1.1, 0.5]]), "simplex_x1_nearest")
    corners = [(1, 0, 1, 0), (1, 1, 1, 0), (1, 1, 1, 1), (1, 1, 2, 1)]
    np.testing.assert_array_equal(np.asarray(i1)[0], [g.index_of(*c) for c in corners])
    np.testing.assert_allclose(np.asarray(w1)[0], [0.3, 0.2, 0.4, 0.1], atol=1e-15)
    # a tie goes to the upper value
    i2, _ = interpolation_weights(g, np.array([[0.5, 0.0, 0.0, 0.0]]), "simplex_x1_nearest")
    assert int(np.asarray(i2)[0, 0]) == g.index_of(1, 0, 0, 0)


def test_bad_rule_and_shape():
    with pytest.raises(ValueError, match="rule"):
        interpolation_weights(GRID, np.zeros((1, 4)), "cubic")
    with pytest.raises(ValueError, match="states"):
        interpolation_weights(GRID, np.zeros((2, 3)), "simplex")


class PolicyLookupVariantsTest(chex.TestCase):
    """The vmapped policy lookup, jitted and not (chex variants), against dense oracles."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_policy_lookup_nearest_matches_binned_policy_and_simplex_interpolates_q(self):
        rng = np.random.default_rng(4)
        q = -rng.random((GRID.n_states, 3))
        q[0] = 0.0
        x = _random_inside(5, 100)
        a_n, on_n = self.variant(jax.vmap(lambda s: interpolated_policy_lookup(GRID, q, s,
                                                                                "nearest")[:2]))(x)
        chex.assert_shape([a_n, on_n], (100,))
        pol = np.argmin(q, axis=1)
        np.testing.assert_array_equal(np.asarray(a_n), pol[np.asarray(GRID.bin(x))])
        # simplex: argmin of the weighted Q rows (dense oracle)
        idx, w = interpolation_weights(GRID, x, "simplex")
        qx = np.einsum("nv,nva->na", np.asarray(w), q[np.asarray(idx)])
        a_s, on_s = self.variant(jax.vmap(
            lambda s: interpolated_policy_lookup(GRID, q, s, "simplex")[:2]))(x)
        np.testing.assert_array_equal(np.asarray(a_s), np.argmin(qx, axis=1))
        assert np.all(np.asarray(on_s))
        # off the grid: no policy unless clamped
        out = np.array([0.0, 0.4, -1.0, 0.5])
        assert not bool(interpolated_policy_lookup(GRID, q, out, "simplex")[1])
        a_c, on_c, _ = interpolated_policy_lookup(GRID, q, out, "simplex", clamp=True)
        a_in = interpolated_policy_lookup(GRID, q, np.array([0.0, 0.4, -1.0, GRID.x4[-1]]),
                                          "simplex")[0]
        assert bool(on_c) and int(a_c) == int(a_in)


# --- the interpolated chain: MFPT, VI and walks on the operator ------------------------------

def _toy_line():
    """A 1-D chain on the x1 axis (0, 1, 2) of a 3 x 2 x 2 x 2 grid (other coordinates at
    their first value, so only x1 interpolates). Successors: 0 -> 0.5, 1 -> 1.25, 2 -> 2.5
    (off the grid = fall); every state off the line falls at once."""
    from compassgait.mdp.operator import TransitionOperator

    g = Grid([0.0, 1.0, 2.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0])
    line = [int(g.index_of(i, 0, 0, 0)) for i in range(3)]
    nxt = np.full((g.n_states, 1, 1, 4), np.nan)  # NaN: outside -> index 0 weight 1 (fall)
    for s, x in zip(line, (0.5, 1.25, 2.5), strict=True):
        nxt[s, 0, 0] = (x, 0.0, 0.0, 0.0)
    ops = {}
    for rule in ("nearest", "simplex"):
        idx, w = interpolation_weights(g, nxt, rule)
        ops[rule] = (TransitionOperator.from_successors(np.asarray(idx), np.asarray(w)),
                     idx, w)
    return g, line, ops


def test_toy_chain_mfpt_by_hand():
    from compassgait.mdp.chain import operator_chain
    from compassgait.mdp.interpolation import fall_mass
    from compassgait.mdp.mfpt import chain_mfpt

    g, line, ops = _toy_line()
    probs = np.array([1.0])
    pol = np.zeros(g.n_states, np.int32)
    op, idx, w = ops["simplex"]
    r = chain_mfpt(operator_chain(g, idx, w, None, probs, pol, rule="simplex",
                                  fall=np.asarray(fall_mass(idx, w, probs))))
    # By hand: Q on the line = [[.5, .5, 0], [0, .75, .25], [0, 0, 0]], state 2 falls surely.
    # m2 = 1; m1 = 1 + .75 m1 + .25 m2 -> 5; m0 = 1 + .5 m0 + .5 m1 -> 7. Perron root of Q is
    # .75 (QSD (0, 3/4, 1/4)), so MFPT = 1 / (1 - .75) = 4.
    np.testing.assert_allclose(r.per_state[line], [7.0, 5.0, 1.0], rtol=1e-12)
    np.testing.assert_allclose(r.mfpt, 4.0, rtol=1e-10)
    np.testing.assert_allclose(r.qsd[line], [0.0, 0.75, 0.25], atol=1e-10)
    # nearest: 0.5 -> x1 = 1 (midpoint to the upper bin), 1.25 -> 1 itself: a closed class
    # that never falls, MFPT = inf (the binning artefact the interpolation removes)
    op_n, idx_n, w_n = ops["nearest"]
    rn = chain_mfpt(operator_chain(g, idx_n, w_n, None, probs, pol, rule="nearest",
                                   fall=np.asarray(fall_mass(idx_n, w_n, probs))))
    assert np.isinf(rn.mfpt) and np.isinf(rn.per_state[line[1]])


def test_toy_chain_walks_match_per_state_mfpt():
    from compassgait.mdp import TransitionTable
    from compassgait.mdp.interpolated import weighted_chain_walks

    g, line, ops = _toy_line()
    _, idx, w = ops["simplex"]
    z = jnp.zeros((g.n_states, 1, 1))
    tab = TransitionTable(next_index=jnp.zeros((g.n_states, 1, 1), jnp.int32), distance=z + 1.0,
                          duration=z + 1.0, energy=z + 1.0, fallen=z > 0,
                          heights=jnp.zeros(1), grid=g)
    n = 4000
    st = weighted_chain_walks(jax.random.PRNGKey(0), idx, w, tab, jnp.ones(1),
                              jnp.zeros(g.n_states, jnp.int32), jnp.full(n, line[0]),
                              target_m=1e9, max_steps=200)
    steps = np.asarray(st.steps) + np.asarray(st.fell)  # including the falling step
    assert np.all(np.asarray(st.fell))
    # m0 = 7 by hand; steps = 1 + Geom(1/2) + Geom(1/4) - ... : variance 2 + 12 = 14
    assert abs(steps.mean() - 7.0) < 5 * np.sqrt(14.0 / n)


def test_weighted_walks_with_one_vertex_are_the_chain_walks():
    from conftest import synthetic_table

    from compassgait import chain_walks
    from compassgait.mdp.interpolated import weighted_chain_walks

    tab = synthetic_table(1)
    rng = np.random.default_rng(0)
    pol = rng.integers(0, tab.n_actions, tab.n_states).astype(np.int32)
    probs = jnp.asarray([0.1, 0.4, 0.3, 0.2])
    key = jax.random.PRNGKey(3)
    a = chain_walks(key, tab, probs, pol, 2, 64, target_m=5.0, max_steps=40)
    b = weighted_chain_walks(key, tab.next_index[..., None], jnp.ones(tab.next_index.shape + (1,)),
                             tab, probs, pol, jnp.full(64, 2), target_m=5.0, max_steps=40)
    for f in ("steps", "fell", "done", "final_state"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    np.testing.assert_allclose(np.asarray(a.distance), np.asarray(b.distance), rtol=1e-15)


def test_operator_vi_matches_dense_vi():
    from compassgait.mdp.operator import TransitionOperator
    from compassgait.mdp.value_iteration import operator_value_iteration

    rng = np.random.default_rng(7)
    s_n, a_n, k_n, v_n = 30, 3, 4, 5
    idx = rng.integers(0, s_n, (s_n, a_n, k_n, v_n))
    w = rng.random((s_n, a_n, k_n, v_n))
    w /= w.sum(-1, keepdims=True)
    probs = np.array([0.1, 0.2, 0.3, 0.4])
    cost = -rng.random((2, s_n, a_n))
    cost[:, 0] = 0.0
    op = TransitionOperator.from_successors(idx, w)
    r = operator_value_iteration(op, probs, cost, gamma=0.9, tol=1e-13)
    # dense oracle: P[s, a, j] = sum_k p_k sum_v w [idx == j]; V(fall) = 0; row 0 is the fall
    p = np.zeros((s_n, a_n, s_n))
    for s in range(1, s_n):
        for a in range(a_n):
            for k in range(k_n):
                for v in range(v_n):
                    p[s, a, idx[s, a, k, v]] += probs[k] * w[s, a, k, v]
    p[:, :, 0] = 0.0
    for b in range(2):
        v = np.zeros(s_n)
        for _ in range(400):
            v = np.min(cost[b] + 0.9 * p @ v, axis=1)
        # 400 sweeps: 0.9^400 ~ 5e-19 of |V| <= 10
        np.testing.assert_allclose(np.asarray(r.values[b]), v, atol=1e-11)
        np.testing.assert_array_equal(np.asarray(r.policy[b]),
                                      np.argmin(cost[b] + 0.9 * p @ v, axis=1))
