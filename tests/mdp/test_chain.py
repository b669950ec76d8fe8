"""PolicyChain (compassgait.mdp.chain) against independent oracles: gambler's-ruin closed forms
on a hand-built chain, a dense solve of a chain built by loops from a table, and walks against
the per-state MFPT (Monte Carlo, 4 standard errors)."""

import jax
import numpy as np
import pytest
from conftest import synthetic_table

from compassgait.mdp.chain import (
    END_FALL,
    END_LABELS,
    END_OFF_GRID,
    chain_matrices,
    end_mass,
    make_chain,
    tensor_chain,
)
from compassgait.mdp.grid import Grid, box_sides
from compassgait.mdp.mfpt import chain_mfpt, mfpt
from compassgait.mdp.walk import walk_chain

X1_BELOW = 1 << END_LABELS.index("x1_below")
X1_ABOVE = 1 << END_LABELS.index("x1_above")


def _ruin(n: int, p_up: float):
    """A walk on points 1..n: up with p_up, down with 1 - p_up; below 1 it falls, above n it
    leaves the grid above x1. Each step is 0.5 m, 1 s, 2 J."""
    idx = np.zeros((n, 2, 1), np.int32)
    ends = np.zeros((n, 2), np.int32)
    for i in range(n):
        up, down = i + 2, i  # point numbers (1-based rows), 0 = end
        idx[i, 0, 0] = up if up <= n else 0
        ends[i, 0] = 0 if up <= n else X1_ABOVE
        idx[i, 1, 0] = down
        ends[i, 1] = 0 if down >= 1 else END_FALL
    one = np.ones((n, 2))
    return make_chain(idx, np.ones((n, 2, 1)), 0.5 * one, one, 2.0 * one, ends,
                      [p_up, 1.0 - p_up], [1], [1.0], kind="tensor")


def _ruin_time(n: int, p: float) -> np.ndarray:
    """Expected steps to leave {1..n} from each point (closed form of the gambler's ruin on
    {0, ..., n + 1}, absorbing at both ends), p != 1/2."""
    q = 1.0 - p
    r = q / p
    i = np.arange(1, n + 1)
    big_n = n + 1
    return i / (q - p) - big_n / (q - p) * (1 - r ** i) / (1 - r ** big_n)


def test_ruin_chain_mfpt_and_end_labels_closed_form():
    n, p = 6, 0.3
    ch = _ruin(n, p)
    m = chain_mfpt(ch)
    # float64 LU with iterative refinement: the per-state times to ~1e-13 relative
    np.testing.assert_allclose(np.asarray(m.per_state)[1:], _ruin_time(n, p), rtol=1e-11)
    assert m.mfpt_from_start == pytest.approx(_ruin_time(n, p)[0], rel=1e-11)
    # Perron root of the tridiagonal Q: 2 sqrt(p q) cos(pi / (n + 1))
    lam = 2 * np.sqrt(p * (1 - p)) * np.cos(np.pi / (n + 1))
    assert float(m.lambda2) == pytest.approx(lam, rel=1e-10)
    assert mfpt(ch).mfpt == m.mfpt  # the one entry point dispatches on the chain
    e = end_mass(ch, m.qsd)
    nu = np.asarray(m.qsd)[1:]
    nu = nu / nu.sum()
    assert e["fall"] == pytest.approx(nu[0] * (1 - p), rel=1e-12)
    assert e["x1_above"] == pytest.approx(nu[-1] * p, rel=1e-12)
    assert e["end"] == pytest.approx(1.0 / m.mfpt, rel=1e-10)  # sum of ends under the QSD
    assert all(e[k] == 0.0 for k in END_LABELS if k not in ("fall", "x1_above"))


def test_ruin_walks_split_falls_from_exits():
    n, p, w = 6, 0.3, 4000
    ch = _ruin(n, p)
    st = walk_chain(jax.random.PRNGKey(3), ch, w, target_m=np.inf, max_steps=2000,
                    split_exits=True)
    fell, left = np.asarray(st.fell), np.asarray(st.left_grid)
    assert not np.any(fell & left) and np.all(fell | left)  # every walk ended, one way
    # P(leave above before falling | start 1) = (1 - r) / (1 - r^(n+1)) with r = q / p
    r = (1 - p) / p
    p_above = (1 - r) / (1 - r ** (n + 1))
    se = np.sqrt(p_above * (1 - p_above) / w)
    assert abs(left.mean() - p_above) < 4 * se + 1e-3
    steps = np.asarray(st.steps_taken)
    t = _ruin_time(n, p)[0]
    assert abs(steps.mean() - t) < 4 * steps.std() / np.sqrt(w)
    # the merged view (every end a fall) is what the unsplit walker gives, same keys
    st0 = walk_chain(jax.random.PRNGKey(3), ch, w, target_m=np.inf, max_steps=2000)
    np.testing.assert_array_equal(np.asarray(st0.fell), fell | left)
    np.testing.assert_array_equal(np.asarray(st0.steps), np.asarray(st.steps))


def test_row_padding_leaves_the_walks_unchanged():
    """walk_chain pads a chain's rows up to the compile bucket; the padded rows are never
    entered, so every walk equals the unpadded walker's under the same keys, bit for bit."""
    import jax.numpy as jnp

    from compassgait.mdp.walk import CHAIN_ROWS_BUCKET, _padded_rows, _policy_chain_jit

    ch = _ruin(6, 0.3)
    key, w = jax.random.PRNGKey(11), 256
    padded = _padded_rows(ch)
    assert padded[0].shape[0] == CHAIN_ROWS_BUCKET > ch.index.shape[0]
    raw = tuple(jnp.asarray(a) for a in (ch.index, ch.weight, ch.distance, ch.duration,
                                         ch.energy, ch.ends))
    starts = jnp.ones((w,), jnp.int32)
    ref = _policy_chain_jit(key, raw, jnp.asarray(ch.probs), starts, np.inf, 500, False, True)
    st = walk_chain(key, ch, w, target_m=np.inf, max_steps=500, split_exits=True)
    for name in ("steps", "fell", "left_grid", "distance", "energy"):
        np.testing.assert_array_equal(np.asarray(getattr(st, name)),
                                      np.asarray(getattr(ref, name)), err_msg=name)


def test_tensor_chain_matches_a_dense_loop_built_chain():
    table = synthetic_table(5)
    rng = np.random.default_rng(0)
    pol = rng.integers(0, table.n_actions, table.n_states)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    ch = tensor_chain(table, probs, pol, start_index=3)
    nxt = np.asarray(table.next_index)
    n = table.n_states - 1
    qd = np.zeros((n, n))
    for s in range(1, n + 1):
        for k in range(4):
            j = nxt[s, pol[s], k]
            if j:
                qd[s - 1, j - 1] += probs[k]
    q, f = chain_matrices(ch)
    np.testing.assert_allclose(q.toarray(), qd, atol=1e-15)
    np.testing.assert_allclose(f, 1 - qd.sum(axis=1), atol=1e-15)
    m_dense = np.linalg.solve(np.eye(n) - qd, np.ones(n))
    m = chain_mfpt(ch)
    np.testing.assert_allclose(np.asarray(m.per_state)[1:], m_dense, rtol=1e-9)
    assert m.mfpt_from_start == pytest.approx(m_dense[2], rel=1e-9)
    # the table's own MFPT (the traceable callback path) agrees
    assert float(mfpt(table, probs, pol).mfpt) == pytest.approx(float(m.mfpt), rel=1e-12)
    # no successors given: every end of this table is a fall (its status has no OFF_GRID)
    assert np.all(np.asarray(ch.ends)[np.asarray(ch.index)[..., 0] == 0] == END_FALL)


def test_box_sides_convention():
    g = Grid(x1=[0.0, 1.0], x2=[0.0, 1.0], x3=[0.0, 1.0], x4=[0.0, 1.0])
    x = np.array([[1.0, 0.5, 0.5, 0.5], [-0.1, 0.5, 0.5, 1.2], [np.nan, 0.5, 0.5, 0.5]])
    below, above = box_sides(g, x, closed=True)
    assert not above[0, 0] and below[1, 0] and above[1, 3] and not below[2].any()
    _, above_h = box_sides(g, x, closed=False)  # the nearest rule's half-open box
    assert above_h[0, 0]


def test_bad_inputs_refused():
    table = synthetic_table(1)
    with pytest.raises(ValueError, match="policy"):
        tensor_chain(table, np.ones(4) / 4, np.zeros(3, int))
    with pytest.raises(ValueError, match="probs"):
        tensor_chain(table, np.ones(3) / 3, np.zeros(table.n_states, int))
    ch = tensor_chain(table, np.ones(4) / 4, np.zeros(table.n_states, int))
    with pytest.raises(ValueError, match="starts"):
        walk_chain(jax.random.PRNGKey(0), ch, 4)  # no start point and no starts
    with pytest.raises(ValueError, match="weights"):
        end_mass(ch, np.ones(3))
    assert END_OFF_GRID == 1 << (len(END_LABELS) - 1)


def test_operator_chain_q_is_the_operators_and_a_loop_built_one():
    """The interpolated chain's Q, from the weights and from the operator's merged entries,
    against Q built by loops from the definition (sum over k, v of p_k w)."""
    from test_successor_chain import GRID, _toy, _weights

    from compassgait.mdp.chain import operator_chain
    from compassgait.mdp.operator import TransitionOperator

    x, fallen, probs, q, table = _toy(2)
    idx, w = _weights(x, fallen, "simplex")
    idx, w = np.asarray(idx), np.asarray(w)
    pol = np.argmin(q, axis=1)
    n = GRID.n_states - 1
    qd = np.zeros((n, n))
    for s in range(1, n + 1):
        for k in range(idx.shape[2]):
            for v in range(idx.shape[3]):
                if idx[s, pol[s], k, v]:
                    qd[s - 1, idx[s, pol[s], k, v] - 1] += probs[k] * w[s, pol[s], k, v]
    op = TransitionOperator.from_successors(idx, w)
    for kw in ({}, {"operator": op}):
        ch = operator_chain(GRID, idx, w, table, probs, pol, rule="simplex", **kw)
        # float64 sums of at most K V = 20 terms in another order: within 1e-15
        np.testing.assert_allclose(chain_matrices(ch)[0].toarray(), qd, atol=1e-15)
