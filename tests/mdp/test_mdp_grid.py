"""Grid: Table 5.1, row-major numbering, nearest-value binning with the fall rule."""

import chex
import jax
import numpy as np
import pytest

from compassgait import thesis
from compassgait.mdp import FALL_STATE, Grid


def test_thesis_grid():
    g = Grid.thesis()
    assert g.shape == (19, 10, 15, 9)
    assert g.n_grid == 25_650 and g.n_states == 25_651
    np.testing.assert_allclose(g.x3, np.deg2rad(np.arange(-140, 1, 10)))
    np.testing.assert_allclose(g.x2, np.arange(0.16, 0.7001, 0.06))
    np.testing.assert_allclose(np.asarray(g.x1), thesis.GRID_X1_M)


def test_row_major_order_and_roundtrip():
    g = Grid([0.0, 1.0], [0.0, 1.0, 2.0], [0.0, 1.0], [0.0, 1.0, 2.0, 3.0])
    st = g.states()
    chex.assert_shape(st, (g.n_grid, 4))
    # last axis fastest: consecutive states differ in X4
    np.testing.assert_array_equal(st[0], [0, 0, 0, 0])
    np.testing.assert_array_equal(st[1], [0, 0, 0, 1])
    np.testing.assert_array_equal(st[4], [0, 0, 1, 0])
    idx = np.arange(1, g.n_states)
    np.testing.assert_array_equal(g.index_to_state(idx), st)
    np.testing.assert_array_equal(g.index_of(*g.multi_index(idx)), idx)
    with pytest.raises(ValueError, match="fall state"):
        g.index_to_state(0)


def test_binning_interior_points_map_to_themselves():
    g = Grid.thesis()
    st = g.states()
    b = np.asarray(g.bin(st))
    mi = g.multi_index(np.arange(1, g.n_states))
    interior = np.all([m < n - 1 for m, n in zip(mi, g.shape, strict=True)], axis=0)
    np.testing.assert_array_equal(b[interior], np.arange(1, g.n_states)[interior])
    # a grid point at the last value of an axis lies outside [first, last): fall (appendix rule)
    assert np.all(b[~interior] == FALL_STATE)


def test_binning_edges():
    g = Grid([0.0, 1.0, 3.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0])
    base = np.array([0.0, 0.0, 0.0, 0.0])

    def b(x1):
        x = base.copy()
        x[0] = x1
        return int(g.bin(x))

    i0, i1, i2 = (g.index_of(i, 0, 0, 0) for i in range(3))
    assert b(0.0) == i0 and b(0.49) == i0
    assert b(0.5) == i1  # exactly on a midpoint -> upper bin
    assert b(1.99) == i1 and b(2.0) == i2 and b(2.99) == i2
    assert b(-1e-12) == FALL_STATE  # below the first value
    assert b(3.0) == FALL_STATE  # at the last value: outside [first, last)
    assert b(np.nan) == FALL_STATE
    x = base.copy()
    x[3] = 1.0  # another axis at its last value
    assert int(g.bin(x)) == FALL_STATE


def test_bin_is_traceable_and_batched():
    g = Grid.thesis()
    rng = np.random.default_rng(0)
    x = rng.uniform([-0.12, 0.1, -2.6, -0.4], [0.12, 0.75, 0.1, 0.4], size=(500, 4))
    jb = np.asarray(jax.jit(lambda xx: g.bin(xx))(x))
    # reference: nearest value by argmin distance (ties impossible for random draws)
    ref = np.zeros(500, int)
    for r in range(500):
        mi, ok = [], True
        for d, ax in enumerate(g.axes):
            ok &= ax[0] <= x[r, d] < ax[-1]
            mi.append(int(np.argmin(np.abs(ax - x[r, d]))))
        ref[r] = g.index_of(*mi) if ok else 0
    np.testing.assert_array_equal(jb, ref)
    assert 0 < np.mean(jb == 0) < 1  # the sample hits both grid and fall states


@pytest.mark.parametrize("axes,match", [
    (([0.0], [0, 1], [0, 1], [0, 1]), "x1"),
    (([0, 1], [1.0, 0.0], [0, 1], [0, 1]), "increasing"),
    (([0, 1], [0, 1], [0, np.nan], [0, 1]), "NaN"),
    (([0, 1], [0, 1], [0, 1], []), "x4"),
])
def test_grid_rejects_bad_axes(axes, match):
    with pytest.raises(ValueError, match=match):
        Grid(*axes)
