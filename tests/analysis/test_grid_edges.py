"""'Where the grid decides the answer' (issue 10, item 3): grid-edge fractions of chain
successors, Table 5.1's box for closed-loop states, recorded chain successors.

Oracles are hand-built: states placed by multi-index on known edges, true states placed just
inside / outside the box, and :meth:`Grid.bin` (the binning the walks use) for "outside".
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait.analysis.walks import (
    edge_fractions,
    off_box_fractions,
    representative,
    successor_counts,
)
from compassgait.mdp import Grid, TransitionTable
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.walk import chain_walks

GRID = Grid(x1=[0.0, 1.0, 2.0], x2=[0.0, 1.0, 2.0, 3.0], x3=[-2.0, -1.0, 0.0],
            x4=[0.0, 1.0, 2.0])


def idx(i):
    return 1 + int(np.ravel_multi_index(i, GRID.shape))


def test_edge_fractions_hand_built():
    counts = np.zeros(GRID.n_states, np.int64)
    counts[idx((1, 1, 1, 1))] = 5   # interior
    counts[idx((1, 2, 0, 1))] = 3   # X3 first value
    counts[idx((2, 1, 1, 1))] = 1   # X1 last value
    counts[idx((0, 3, 1, 1))] = 1   # X1 first and X2 last (counted once in "any")
    counts[FALL_STATE] = 100        # falls are not visits
    e = edge_fractions(GRID, counts)
    assert e["n"] == 10
    assert e["any"] == pytest.approx(5 / 10)
    assert e["x3"] == {"low": pytest.approx(0.3), "high": 0.0}
    assert e["x1"] == {"low": pytest.approx(0.1), "high": pytest.approx(0.1)}
    assert e["x2"] == {"low": 0.0, "high": pytest.approx(0.1)}
    assert e["x4"] == {"low": 0.0, "high": 0.0}
    assert np.isnan(edge_fractions(GRID, np.zeros(GRID.n_states))["any"])
    with pytest.raises(ValueError, match="counts"):
        edge_fractions(GRID, np.zeros(3))


def test_off_box_fractions_hand_built():
    x = np.array([
        [1.0, 1.0, -1.0, 1.0],    # inside, interior bin
        [1.0, 1.0, -2.3, 1.0],    # below X3's first value: outside, X3 low
        [2.0, 1.0, -1.0, 1.0],    # X1 exactly at its last value: outside ([first, last))
        [1.0, 1.0, -1.9, 1.0],    # inside, bins to X3's first value (edge, not outside)
        [1.0, 1.0, 9.0, 1.0],     # X3 high, but not active: ignored
    ])
    active = np.array([True, True, True, True, False])
    f = off_box_fractions(GRID, x, active)
    assert f["n"] == 4
    outside = np.asarray(GRID.bin(jnp.asarray(x[active]))) == FALL_STATE  # the walks' rule
    assert f["any"] == pytest.approx(outside.mean()) == pytest.approx(0.5)
    assert f["x3"]["low"] == pytest.approx(0.25) and f["x3"]["high"] == 0.0
    assert f["x1"]["high"] == pytest.approx(0.25) and f["x1"]["low"] == 0.0
    # nearest-edge lookup: rows 1 and 3 clamp/bin to X3's first value, row 2 to X1's last
    assert f["x3"]["edge_low"] == pytest.approx(0.5)
    assert f["x1"]["edge_high"] == pytest.approx(0.25)
    assert f["x2"] == {"low": 0.0, "high": 0.0, "edge_low": 0.0, "edge_high": 0.0}
    # [W, T, 4] records reduce the same way
    g = off_box_fractions(GRID, x[None], active[None])
    assert g == f
    with pytest.raises(ValueError, match="active"):
        off_box_fractions(GRID, x, active[:2])


def test_representative_is_member_nearest_the_centre():
    labels = np.array([0, 0, 1, 0, -1])
    speed = np.array([1.0, 1.04, 2.0, 0.98, np.nan])
    sct = np.array([0.5, 0.5, 0.3, 0.52, np.nan])
    centres = np.array([[1.0, 0.51], [2.0, 0.3]])
    assert representative(labels, speed, sct, centres) == [0, 2]


def _deterministic_table(succ):
    """One action, two heights, every state moves to ``succ[s]`` (0 = fall), 0.5 m per step."""
    nxt = np.repeat(np.asarray(succ, np.int32)[:, None, None], 2, axis=2)
    nxt[0] = 0
    d = np.where(nxt > 0, 0.5, 0.0)
    return TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(d),
                           duration=jnp.asarray(d), energy=jnp.asarray(d),
                           fallen=jnp.asarray(nxt == 0), heights=jnp.array([0.01, -0.01]),
                           grid=GRID)


def test_recorded_chain_successors():
    interior, edge, other = idx((1, 1, 1, 1)), idx((1, 1, 0, 1)), idx((1, 2, 1, 1))
    succ = np.full(GRID.n_states, edge)
    succ[other] = interior
    succ[interior] = 0          # interior falls
    t = _deterministic_table(succ)
    pol = np.zeros(t.n_states, np.int32)
    probs = np.array([0.5, 0.5])
    # from `other`: interior, then fall; then nothing (-1)
    st, rec = chain_walks(jax.random.PRNGKey(0), t, probs, pol, other, 3, target_m=100.0,
                          max_steps=5, record=True)
    assert np.asarray(rec).tolist() == [[interior, 0, -1, -1, -1]] * 3
    c = successor_counts(rec, t.n_states)
    assert c[interior] == 3 and c[FALL_STATE] == 3 and c.sum() == 6
    assert edge_fractions(GRID, c)["any"] == 0.0
    # from `edge`: stays on the X3 edge until the 2 m target (4 steps of 0.5 m)
    st2, rec2 = chain_walks(jax.random.PRNGKey(1), t, probs, pol, edge, 2, target_m=2.0,
                            max_steps=6, record=True)
    assert np.asarray(rec2).tolist() == [[edge] * 4 + [-1, -1]] * 2
    e = edge_fractions(GRID, successor_counts(rec2, t.n_states))
    assert e["any"] == 1.0 and e["x3"]["low"] == 1.0
    # recording does not change the walks
    plain = chain_walks(jax.random.PRNGKey(1), t, probs, pol, edge, 2, target_m=2.0,
                        max_steps=6)
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(st2),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_exit_side_counts_by_hand():
    import pytest

    from compassgait.analysis.walks import exit_side_counts
    from compassgait.mdp import Grid

    g = Grid([0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0])
    x = np.array([[-0.5, 0.5, 0.5, 0.5],   # X1 below its first value
                  [0.5, 0.5, 1.0, 2.0],    # X3 at its last value (the upper edge is
                                           # exclusive) and X4 above: counts on both
                  [0.5, -1.0, 0.5, 0.5],   # X2 below, but this walker did not leave
                  [0.5, 0.5, 0.5, 0.5]])
    c = exit_side_counts(g, x, [True, True, False, False])
    assert c == {"x1_below": 1, "x1_above": 0, "x2_below": 0, "x2_above": 0,
                 "x3_below": 0, "x3_above": 1, "x4_below": 0, "x4_above": 1}
    with pytest.raises(ValueError, match="left_grid"):
        exit_side_counts(g, x, [True, False])
