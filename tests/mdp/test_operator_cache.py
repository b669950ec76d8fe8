"""One operator per table (compassgait.mdp.operator.table_operator): value_iteration without
operator= reuses it, gives the numbers a fresh operator and operator= give (bit for bit), and a
changed table never meets a stale operator (checked against a dense NumPy VI)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from conftest import synthetic_table

from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.operator import (
    OPERATOR_CACHE_SIZE,
    TransitionOperator,
    clear_operator_cache,
    successor_digest,
    table_operator,
)
from compassgait.mdp.value_iteration import value_iteration

GAMMA = 0.9


def _dense_vi(nxt, cost, probs, tol=1e-13):
    """Independent oracle: dense synchronous VI, V(fall = 0) = 0, in NumPy."""
    nxt, cost = np.asarray(nxt), np.asarray(cost)
    cbar = (cost * probs).sum(2)
    v = np.zeros(nxt.shape[0])
    for _ in range(10_000):
        vn = (cbar + GAMMA * (v[nxt] * probs).sum(2)).min(1)
        vn[0] = 0.0
        if np.max(np.abs(vn - v)) < tol:
            return vn
        v = vn
    raise AssertionError("dense VI did not converge")


def _vi(table, probs, **kw):
    return value_iteration(table, probs, robustness_cost(table), gamma=GAMMA, **kw)


def test_cached_fresh_and_operator_argument_give_identical_values():
    clear_operator_cache()
    t = synthetic_table(3)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    first = _vi(t, probs)                                        # builds and caches
    again = _vi(t, probs)                                        # from the cache
    fresh = _vi(t, probs, operator=TransitionOperator.from_table(t))
    for r in (again, fresh):
        np.testing.assert_array_equal(np.asarray(r.values), np.asarray(first.values))
        np.testing.assert_array_equal(np.asarray(r.policy), np.asarray(first.policy))
        assert int(r.iterations) == int(first.iterations)
    # VI stops at max|dV| < 1e-10, so |V - V*| <= 1e-10 * 0.9 / 0.1 = 9e-10
    np.testing.assert_allclose(np.asarray(first.values),
                               _dense_vi(t.next_index, robustness_cost(t), probs), atol=2e-9)


def test_one_operator_per_table_content_support_and_layout():
    clear_operator_cache()
    t = synthetic_table(4)
    op = table_operator(t)
    assert table_operator(t) is op
    # another table object with the same content (as a reload gives): the same operator
    same = eqx.tree_at(lambda x: x.next_index, t, jnp.asarray(np.asarray(t.next_index)))
    assert same.next_index is not t.next_index and table_operator(same) is op
    assert table_operator(t, support=[True] * t.n_heights) is op  # None = every height
    narrow = table_operator(t, support=[True, True, False, True])
    assert narrow is not op and narrow.support == (True, True, False, True)
    assert table_operator(t, layout="buckets").layout == "buckets"


def test_a_changed_table_never_hits_a_stale_operator():
    clear_operator_cache()
    t = synthetic_table(5)
    probs = np.array([0.25, 0.25, 0.25, 0.25])
    before = _vi(t, probs)
    nxt = np.asarray(t.next_index).copy()
    nxt[1:, :, 0] = np.roll(nxt[1:, :, 0], 1, axis=0)  # other successors at height 0
    nxt[0] = 0
    changed = eqx.tree_at(lambda x: x.next_index, t, jnp.asarray(nxt))
    after = _vi(changed, probs)
    np.testing.assert_allclose(np.asarray(after.values),
                               _dense_vi(nxt, robustness_cost(changed), probs), atol=2e-9)
    assert not np.array_equal(np.asarray(after.values), np.asarray(before.values))
    # a NumPy array modified in place gets a new digest (it is hashed on every call)
    a = np.asarray(t.next_index).copy()
    d0 = successor_digest(a)
    a[1, 0, 0] = 0
    assert successor_digest(a) != d0


def test_the_cache_is_bounded():
    clear_operator_cache()
    tables = [synthetic_table(10 + i) for i in range(OPERATOR_CACHE_SIZE + 1)]
    first = table_operator(tables[0])
    for t in tables[1:]:
        table_operator(t)
    assert table_operator(tables[0]) is not first  # dropped (least recently used), rebuilt


def _leaves(op):
    leaves, tree = __import__("jax").tree_util.tree_flatten(op)
    return [np.asarray(x) for x in leaves], tree


def test_the_table_builder_gives_the_general_builders_arrays():
    """from_table's direct slots build (no sort of the entries) against the general
    from_successors build of the same successors: every array, dtype and static field equal;
    where two heights of one (s, a) share a successor it falls back to the general layout."""
    rng = np.random.default_rng(0)
    s_n, a_n, k_n = 40, 3, 6
    nxt = np.stack([[rng.permutation(np.arange(1, s_n))[:k_n] for _ in range(a_n)]
                    for _ in range(s_n)]).astype(np.int32)          # distinct per (s, a)
    nxt[rng.random(nxt.shape) < 0.2] = 0
    nxt[0] = 0
    for support in (None, [True, False, True, True, False, True]):
        fast = TransitionOperator.from_table(_Tab(nxt), support=support)
        general = TransitionOperator.from_successors(nxt[..., None], None, support=support)
        assert fast.layout == general.layout == "slots"
        (lf, tf), (lg, tg) = _leaves(fast), _leaves(general)
        assert tf == tg
        for a, b in zip(lf, lg, strict=True):
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
    shared = nxt.copy()
    shared[5, 1, :2] = 7  # two heights of (5, 1) reach state 7: merged, not single-height
    op = TransitionOperator.from_table(_Tab(shared))
    assert op.layout != "slots" and not op.single_height


class _Tab:
    """The one field from_table reads."""

    def __init__(self, nxt):
        self.next_index = jnp.asarray(nxt)
