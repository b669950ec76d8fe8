"""Interpolation weights on the grid (nearest / Kuhn simplex / multilinear) and the policy
lookup from interpolated Q values.

Oracles: the defining properties of barycentric coordinates (non-negative, sum 1, a vertex is
its own only vertex, affine functions reproduced exactly, the state reconstructed as the
weighted mean of its vertices), the Kuhn simplex's closed form for a hand-picked state, and
Grid.bin for the nearest rule.
"""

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


def _random_inside(seed, n):
    rng = np.random.default_rng(seed)
    lo = np.array([a[0] for a in GRID.axes])
    hi = np.array([a[-1] for a in GRID.axes])
    return lo + (hi - lo) * rng.random((n, 4))


@pytest.mark.parametrize("rule", ("nearest", "simplex", "multilinear"))
def test_weights_nonnegative_sum_to_one_and_shapes(rule):
    x = _random_inside(0, 500)
    idx, w = jax.jit(interpolation_weights, static_argnums=2)(GRID, x, rule)
    assert idx.shape == (500, N_VERTICES[rule]) and w.shape == idx.shape
    assert idx.dtype == jnp.int32
    assert np.all(np.asarray(w) >= 0.0)
    # sums of <= 16 terms of size <= 1: rounding well below 1e-14
    np.testing.assert_allclose(np.asarray(w).sum(axis=1), 1.0, atol=1e-14)
    assert np.all((np.asarray(idx) >= 1) & (np.asarray(idx) < GRID.n_states))


@pytest.mark.parametrize("rule", RULES_INTERP)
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


@pytest.mark.parametrize("rule", ("nearest", "simplex", "multilinear"))
def test_outside_and_nan_go_to_fall(rule):
    x = np.array([[0.2, 0.4, -1.0, 0.0],     # x1 above the last value
                  [0.0, 0.1, -1.0, 0.0],     # x2 below the first
                  [0.0, 0.4, np.nan, 0.0],
                  [0.0, 0.4, -1.0, 0.35]])   # x4 = 20.05 deg/s > 20
    idx, w = interpolation_weights(GRID, x, rule)
    np.testing.assert_array_equal(np.asarray(idx), FALL_STATE)
    np.testing.assert_array_equal(np.asarray(w)[:, 0], 1.0)
    np.testing.assert_array_equal(np.asarray(w)[:, 1:], 0.0)


def test_bad_rule_and_shape():
    with pytest.raises(ValueError, match="rule"):
        interpolation_weights(GRID, np.zeros((1, 4)), "cubic")
    with pytest.raises(ValueError, match="states"):
        interpolation_weights(GRID, np.zeros((2, 3)), "simplex")


def test_policy_lookup_nearest_matches_binned_policy_and_simplex_interpolates_q():
    rng = np.random.default_rng(4)
    q = -rng.random((GRID.n_states, 3))
    q[0] = 0.0
    x = _random_inside(5, 100)
    lookup = jax.vmap(lambda s, r: interpolated_policy_lookup(GRID, q, s, r)[:2],
                      in_axes=(0, None))
    a_n, on_n = lookup(x, "nearest")
    pol = np.argmin(q, axis=1)
    np.testing.assert_array_equal(np.asarray(a_n), pol[np.asarray(GRID.bin(x))])
    # simplex: argmin of the weighted Q rows (dense oracle)
    idx, w = interpolation_weights(GRID, x, "simplex")
    qx = np.einsum("nv,nva->na", np.asarray(w), q[np.asarray(idx)])
    a_s, on_s = jax.vmap(lambda s: interpolated_policy_lookup(GRID, q, s, "simplex")[:2])(x)
    np.testing.assert_array_equal(np.asarray(a_s), np.argmin(qx, axis=1))
    assert np.all(np.asarray(on_s))
    # off the grid: no policy unless clamped
    out = np.array([0.0, 0.4, -1.0, 0.5])
    assert not bool(interpolated_policy_lookup(GRID, q, out, "simplex")[1])
    a_c, on_c, _ = interpolated_policy_lookup(GRID, q, out, "simplex", clamp=True)
    a_in = interpolated_policy_lookup(GRID, q, np.array([0.0, 0.4, -1.0, GRID.x4[-1]]),
                                      "simplex")[0]
    assert bool(on_c) and int(a_c) == int(a_in)
