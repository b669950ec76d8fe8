"""Continuous successors (and the table binned from them) and the fitted grid.

Oracles: build_table on the same inputs (an independent code path through the table builder),
direct counting of the mass inside a box, and the construction rules of the fit (ranges from
quantiles, base spacing continued outward, midpoints inserted where mass concentrates).
"""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import TINY_GRID, TINY_HEIGHTS, TINY_PARAMS, tiny_actions

from compassgait.mdp import FALL_STATE, Grid
from compassgait.mdp.grid_fit import coverage, fit_axes, simulate_successors


@pytest.fixture(scope="module")
def tiny_successors():
    return simulate_successors(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS,
                               chunk_size=64)


def test_successors_bin_to_the_built_table(tiny_successors, tiny_table):
    t = tiny_successors.table("stop")
    assert t.spec_hash == tiny_table.spec_hash
    np.testing.assert_array_equal(np.asarray(t.next_index), np.asarray(tiny_table.next_index))
    np.testing.assert_array_equal(np.asarray(t.fallen), np.asarray(tiny_table.fallen))
    # same evaluator, possibly a different XLA program: floats agree to rounding
    for name in ("distance", "duration", "energy"):
        np.testing.assert_allclose(np.asarray(getattr(t, name)),
                                   np.asarray(getattr(tiny_table, name)), atol=1e-12)


def test_weights_follow_status_and_off_grid_rule(tiny_successors):
    s = tiny_successors
    fallen = np.asarray(s.fallen)
    for off in ("stop", "nearest"):
        idx, w = (np.asarray(a) for a in s.weights("simplex", off))
        assert idx.shape == (*fallen.shape, 5)
        np.testing.assert_allclose(w.sum(-1), 1.0, atol=1e-14)
        assert np.all(idx[fallen] == FALL_STATE) and np.all(w[fallen][:, 0] == 1.0)
    # nearest weights are the table's successors
    idx, w = s.weights("nearest", "stop")
    np.testing.assert_array_equal(np.asarray(idx)[..., 0], np.asarray(s.table().next_index))
    # clamp: no successor of a standing step goes to the fall state
    idx_c, _ = s.weights("simplex", "nearest")
    assert np.all(np.asarray(idx_c)[~fallen][:, 0] != FALL_STATE)
    assert np.all(np.asarray(s.table("nearest").next_index)[~fallen] != FALL_STATE)


def test_older_off_grid_names_warn_and_mean_the_same_rule(tiny_successors):
    s = tiny_successors
    for old, new in (("fall", "stop"), ("clamp", "nearest")):
        with pytest.warns(DeprecationWarning, match=f"use '{new}'"):
            t_old = s.table(old)
        np.testing.assert_array_equal(np.asarray(t_old.next_index),
                                      np.asarray(s.table(new).next_index))
        with pytest.warns(DeprecationWarning):
            i_old, w_old = s.weights("simplex", old)
        i_new, w_new = s.weights("simplex", new)
        np.testing.assert_array_equal(np.asarray(i_old), np.asarray(i_new))
        np.testing.assert_array_equal(np.asarray(w_old), np.asarray(w_new))
    with pytest.raises(ValueError, match=r"off_grid='edge': must be one of \('stop', 'nearest'\)"):
        s.table("edge")


def test_fit_covers_the_cloud_and_follows_it():
    rng = np.random.default_rng(0)
    base = Grid(np.linspace(0, 1, 5), np.linspace(0, 1, 5), np.linspace(0, 1, 5),
                np.linspace(0, 1, 5))
    # axis 0 wider than the base, axis 1 narrower, axis 2 dense around 0.3, axis 3 as base
    x = np.stack([rng.uniform(-0.6, 1.7, 20000), rng.uniform(0.2, 0.6, 20000),
                  0.3 + 0.02 * rng.standard_normal(20000), rng.uniform(0, 1, 20000)], 1)
    g = Grid.fit(x, base=base, coverage=0.999, max_gap_mass=0.2, max_added=6,
                 min_spacing=0.02)
    ones = np.ones(x.shape[0])
    assert coverage(g, x, ones.astype(bool), ones) >= 0.999  # direct count
    # extended with the base spacing 0.25 beyond [0, 1]
    a0 = np.asarray(g.x1)
    assert a0[0] < -0.5 and a0[-1] > 1.6
    np.testing.assert_allclose(np.diff(a0)[1:-1][:2], 0.25)
    # shrunk to the cloud's range
    a1 = np.asarray(g.x2)
    assert 0.19 < a1[0] < 0.21 and 0.59 < a1[-1] < 0.61
    # refined where dense: the spacing next to 0.3 is finer than the base's
    a2 = np.asarray(g.x3)
    j = np.searchsorted(a2, 0.3)
    assert a2[j] - a2[j - 1] < 0.25 / 2


def test_fit_validates():
    with pytest.raises(ValueError, match="coverage"):
        fit_axes(np.zeros((3, 4)), coverage=1.0)
    with pytest.raises(ValueError, match="states"):
        fit_axes(np.zeros((0, 4)))


def test_policy_cloud_weights_states_by_their_distribution(tiny_successors):
    s = tiny_successors
    n = s.grid.n_states
    pol = np.arange(n) % 2
    nu = np.zeros(n)
    nu[[3, 7]] = (0.25, 0.75)  # only two states visited
    probs = np.array([0.1, 0.2, 0.4, 0.2, 0.1])
    x, w = s.policy_cloud(probs, pol, nu)
    fallen = np.asarray(s.fallen)
    keep = [(st, k) for st in (3, 7) for k in range(5) if not fallen[st, pol[st], k]]
    assert x.shape == (len(keep), 4)
    expect = np.array([nu[st] * probs[k] for st, k in keep])
    np.testing.assert_allclose(np.sort(w), np.sort(expect / expect.sum()), rtol=1e-12)
    np.testing.assert_allclose(
        np.sort(x[:, 0]), np.sort([np.asarray(s.next_state)[st, pol[st], k, 0] for st, k in keep]))


def test_fit_walk_axes_meshes_the_visited_states():
    from compassgait import thesis
    from compassgait.mdp.grid_fit import fit_walk_axes

    rng = np.random.default_rng(3)
    heights = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    n = 4000
    # a walker's visited states: X1 = -h + a residual in [0, 1.6 mm], the rest a tight cloud
    h = rng.choice(heights, n)
    x = np.stack([-h + rng.uniform(0.0, 0.0016, n), rng.normal(0.67, 0.006, n),
                  rng.normal(-2.0, 0.15, n), rng.normal(0.0, 0.05, n)], axis=1)
    x0 = thesis.state_si(thesis.WALK_START_STATE)  # X2 = 0.46 m: far below the cloud
    g = fit_walk_axes(x, x0, heights, refine=(4, 2, 2))
    # every visited state and the start lie inside (the upper edge is exclusive in Grid.bin)
    assert np.all(np.asarray(g.bin(jnp.asarray(x))) != FALL_STATE)
    assert int(g.bin(jnp.asarray(x0))) != FALL_STATE
    # X1: one value per height, the interior at -h plus the median residual
    x1 = np.asarray(g.x1)
    lattice = np.unique(-heights)
    assert x1.size == lattice.size
    np.testing.assert_allclose(np.diff(x1)[1:-1], np.diff(lattice)[1:-1], atol=1e-12)
    # X2..X4: Table 5.1's median spacing / refine where the cloud is
    base = Grid.thesis()
    for d, r in zip((1, 2, 3), (4, 2, 2), strict=True):
        a = np.asarray(g.axes[d])
        fine = np.median(np.diff(np.asarray(base.axes[d]))) / r
        inside = a[(a > np.quantile(x[:, d], 0.01)) & (a < np.quantile(x[:, d], 0.99))]
        np.testing.assert_allclose(np.diff(inside), fine, rtol=1e-9)
        assert a[-1] > max(np.max(x[:, d]), x0[d]) and a[0] <= min(np.min(x[:, d]), x0[d])
    # margin: exactly that many more base-spacing values beyond each end, the rest unchanged
    mg = [[0, 1], [2, 0], [0, 3]]
    gm = fit_walk_axes(x, x0, heights, refine=(4, 2, 2), margin=mg)
    np.testing.assert_array_equal(np.asarray(gm.x1), x1)
    for d in (1, 2, 3):
        a, am = np.asarray(g.axes[d]), np.asarray(gm.axes[d])
        step = np.median(np.diff(np.asarray(base.axes[d])))
        lo, hi = mg[d - 1]
        assert am.size == a.size + lo + hi
        np.testing.assert_allclose(am[lo: am.size - hi], a, atol=1e-12)
        np.testing.assert_allclose(np.diff(am[:lo + 1]), step, rtol=1e-9)
        np.testing.assert_allclose(np.diff(am[am.size - hi - 1:]), step, rtol=1e-9)
    # margin_spacing="fine": the same count of values, spaced by the axis's fine spacing
    gf = fit_walk_axes(x, x0, heights, refine=(4, 2, 2), margin=mg, margin_spacing="fine")
    for d, r in zip((1, 2, 3), (4, 2, 2), strict=True):
        a, af = np.asarray(g.axes[d]), np.asarray(gf.axes[d])
        fine = np.median(np.diff(np.asarray(base.axes[d]))) / r
        lo, hi = mg[d - 1]
        assert af.size == a.size + lo + hi
        np.testing.assert_allclose(af[lo: af.size - hi], a, atol=1e-12)
        np.testing.assert_allclose(np.diff(af[:lo + 1]), fine, rtol=1e-9)
        np.testing.assert_allclose(np.diff(af[af.size - hi - 1:]), fine, rtol=1e-9)
    with pytest.raises(ValueError, match="margin_spacing"):
        fit_walk_axes(x, x0, heights, margin=mg, margin_spacing="coarse")
    with pytest.raises(ValueError, match="margin"):
        fit_walk_axes(x, x0, heights, margin=[[0, -1], [0, 0], [0, 0]])
    with pytest.raises(ValueError, match="margin"):
        fit_walk_axes(x, x0, heights, margin=[0, 1])
    with pytest.raises(ValueError, match="refine"):
        fit_walk_axes(x, x0, heights, refine=(0.5, 1, 1))
    with pytest.raises(ValueError, match="states"):
        fit_walk_axes(np.zeros((0, 4)), x0, heights)
    with pytest.raises(ValueError, match="x0"):
        fit_walk_axes(x, [0.0, np.nan, 0.0, 0.0], heights)
