"""TransitionOperator: the sparse backup against a dense [S, A, K] gather written here in
NumPy (an independent oracle), for tables and for generic weighted successors."""

import equinox as eqx
import numpy as np
import pytest
from conftest import synthetic_table

from compassgait import terrain
from compassgait.mdp.operator import TransitionOperator

# float64 sums of <= K * V products of O(10) values: differences are summation order only
TIGHT = 1e-12


@eqx.filter_jit
def call(op, method: str, *args, **kwargs):
    """``op.<method>(*args, **kwargs)`` compiled as one program, as the solvers run it (inside
    their jit); called eagerly, each of the sweep's slices and gathers would compile a program
    of its own (hundreds per operator)."""
    return getattr(op, method)(*args, **kwargs)


def dense_expected_next(index, weight, probs, values):
    """sum_k p_k sum_v w V(index) by explicit loops over (s, a); row 0 and index 0 give 0."""
    s_n, a_n, k_n, v_n = index.shape
    out = np.zeros((s_n, a_n))
    for s in range(1, s_n):
        for a in range(a_n):
            for k in range(k_n):
                for v in range(v_n):
                    j = index[s, a, k, v]
                    if j != 0:
                        out[s, a] += probs[k] * weight[s, a, k, v] * values[j]
    return out


def _values(rng, s_n):
    v = rng.uniform(-10.0, 0.0, s_n)
    v[0] = 0.0
    return v


@pytest.mark.parametrize("seed", [0, 1])
def test_table_backup_matches_dense_gather(seed):
    t = synthetic_table(seed, n_heights=5, fall_prob=0.3)
    nxt = np.asarray(t.next_index)
    rng = np.random.default_rng(seed)
    probs = np.array([0.0, 0.2, 0.5, 0.3, 0.0])  # two zero-probability heights
    values = _values(rng, t.n_states)
    ref = dense_expected_next(nxt[..., None], np.ones(nxt.shape + (1,)), probs, values)
    cbar = rng.normal(size=(t.n_states, t.n_actions))
    for support in (None, probs > 0):
        op = TransitionOperator.from_table(t, support=support)
        mass = call(op, "entry_probs", probs)
        ev = np.asarray(call(op, "expected_next", values[:, None], mass))[:, 0]
        np.testing.assert_allclose(ev.reshape(ref.shape), ref, rtol=0, atol=TIGHT)
        if op.single_height:
            v_new, q = call(op, "backup_1d", values, cbar, 0.9, probs=probs)
        else:
            v_new, q = call(op, "backup_1d", values, cbar, 0.9, mass=mass[:, 0])
        np.testing.assert_allclose(np.asarray(q), cbar + 0.9 * ref, rtol=0, atol=TIGHT)
        np.testing.assert_allclose(np.asarray(v_new), (cbar + 0.9 * ref).min(axis=1), atol=TIGHT)
    # the support drops the zero-probability heights' entries from the layout
    full = TransitionOperator.from_table(t)
    cut = TransitionOperator.from_table(t, support=probs > 0)
    assert cut.n_entries < full.n_entries


def test_simulated_table_is_single_height_and_matches_dense(tiny_table):
    nxt = np.asarray(tiny_table.next_index)
    op = TransitionOperator.from_table(tiny_table)
    probs = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    rng = np.random.default_rng(3)
    values = _values(rng, tiny_table.n_states)
    ref = dense_expected_next(nxt[..., None], np.ones(nxt.shape + (1,)), probs, values)
    mass = call(op, "entry_probs", probs)
    ev = np.asarray(call(op, "expected_next", values[:, None], mass))[:, 0]
    np.testing.assert_allclose(ev.reshape(ref.shape), ref, atol=TIGHT)
    if op.single_height:
        ev1 = np.asarray(call(op, "expected_next_1d", values, probs=probs))
        np.testing.assert_allclose(ev1.reshape(ref.shape), ref, atol=TIGHT)
    # merged entries = distinct (s, a, j) among non-fall successors of grid states
    keep = nxt != 0
    keep[0] = False
    s, a, _ = np.nonzero(keep)
    distinct = len({(int(x), int(y), int(z)) for x, y, z in zip(s, a, nxt[keep], strict=True)})
    assert int(np.sum(np.asarray(op.entry_row) >= 0)) == distinct


def test_weighted_successors_match_dense_and_merge():
    rng = np.random.default_rng(11)
    s_n, a_n, k_n, v_n = 12, 3, 4, 3
    index = rng.integers(0, s_n, (s_n, a_n, k_n, v_n))
    weight = rng.random((s_n, a_n, k_n, v_n))
    weight /= weight.sum(-1, keepdims=True)
    op = TransitionOperator.from_successors(index, weight)
    assert not op.single_height  # 12 states, 12 successors per row: heights share some
    for probs in (np.array([0.1, 0.2, 0.3, 0.4]), np.array([[0.25] * 4, [0.0, 0.5, 0.5, 0.0]])):
        p2 = np.atleast_2d(probs)
        vals = np.stack([_values(rng, s_n) for _ in range(p2.shape[0])], axis=1)
        ev = np.asarray(call(op, "expected_next", vals, call(op, "entry_probs", probs)))
        for b in range(p2.shape[0]):
            ref = dense_expected_next(index, weight, p2[b], vals[:, b])
            np.testing.assert_allclose(ev[:, b].reshape(s_n, a_n), ref, atol=TIGHT)
    # V = 1 with unit weights is the table form
    idx1 = index[..., :1]
    a = TransitionOperator.from_successors(idx1)
    b = TransitionOperator.from_successors(idx1, np.ones(idx1.shape))
    vals = _values(rng, s_n)[:, None]
    p = np.array([0.1, 0.2, 0.3, 0.4])
    ev_a = call(a, "expected_next", vals, call(a, "entry_probs", p))
    ev_b = call(b, "expected_next", vals, call(b, "entry_probs", p))
    np.testing.assert_array_equal(np.asarray(ev_a), np.asarray(ev_b))


def test_bad_successors():
    idx = np.zeros((3, 2, 2, 1), np.int32)
    with pytest.raises(ValueError, match="index"):
        TransitionOperator.from_successors(idx[..., 0])
    with pytest.raises(ValueError, match="index"):
        TransitionOperator.from_successors(idx + 3)
    with pytest.raises(ValueError, match="weight"):
        TransitionOperator.from_successors(idx, -np.ones(idx.shape))
    with pytest.raises(ValueError, match="support"):
        TransitionOperator.from_successors(idx, support=[True])


@pytest.mark.parametrize("weighted", [False, True])
def test_sweep_min_equals_min_of_dense_q(weighted):
    """The VI loop's sweep (Q formed only for rows with entries, min stage over states ordered
    by row count) against the dense NumPy Q's row minimum, with rows of every kind: all-fall
    rows (cost only), states whose rows are all empty, and states with no empty row."""
    rng = np.random.default_rng(7)
    s_n, a_n, k_n, v_n = 23, 4, 3, (2 if weighted else 1)
    index = rng.integers(1, s_n, size=(s_n, a_n, k_n, v_n))
    index[rng.random(index.shape) < 0.4] = 0  # falls
    index[5] = 0  # a state whose every row falls
    index[6, :, 0, 0] = 3  # a state with no empty row
    weight = rng.uniform(0.1, 1.0, index.shape) if weighted else np.ones(index.shape)
    probs = np.array([0.2, 0.5, 0.3])
    values = _values(rng, s_n)
    cbar = rng.normal(size=(s_n, a_n))
    cbar[0] = 0.0
    ref = (cbar + 0.9 * dense_expected_next(index, weight, probs, values)).min(axis=1)
    op = TransitionOperator.from_successors(index, weight if weighted else None,
                                            layout="buckets")
    consts = call(op, "sweep_constants", cbar)
    if op.single_height:
        got = call(op, "sweep_min", values, consts, 0.9, probs=probs)
    else:
        got = call(op, "sweep_min", values, consts, 0.9, mass=call(op, "entry_probs", probs)[:, 0])
    np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=TIGHT)
    # the min stage's padding: one column per state, one row per non-empty row of the state
    # with the most, padded with R (the +inf past the results), which every all-fall state
    # reads alone
    pad = np.asarray(op.min_pad)
    n_ne = (index != 0).any(axis=(2, 3))  # non-empty rows [S, A] (every weight is > 0)
    n_ne[0] = False  # the fall state's row is dropped
    assert pad.shape == (n_ne.sum(axis=1).max(), s_n)
    assert np.all((pad != op.n_results).sum(axis=0) == n_ne.sum(axis=1))
    assert np.all(pad[:, 5] == op.n_results)


@pytest.mark.parametrize("weighted", [False, True])
def test_segment_layout_matches_dense(weighted):
    """The segment-sum and padded layouts give the dense NumPy backup, like the bucketed one
    (rows of up to 20 entries here: the padded layout pads the wider ones)."""
    rng = np.random.default_rng(11)
    s_n, a_n, k_n, v_n = 19, 3, 4, (5 if weighted else 1)
    index = rng.integers(0, s_n, size=(s_n, a_n, k_n, v_n))
    weight = rng.uniform(0.1, 1.0, index.shape) if weighted else np.ones(index.shape)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    values = _values(rng, s_n)
    cbar = rng.normal(size=(s_n, a_n))
    cbar[0] = 0.0
    q_ref = cbar + 0.9 * dense_expected_next(index, weight, probs, values)
    for layout in ("buckets", "padded", "segments"):
        op = TransitionOperator.from_successors(index, weight if weighted else None,
                                                layout=layout)
        assert op.layout == layout
        kw = ({"probs": probs} if op.single_height
              else {"mass": call(op, "entry_probs", probs)[:, 0]})
        v_new, q = call(op, "backup_1d", values, cbar, 0.9, **kw)
        np.testing.assert_allclose(np.asarray(q), q_ref, rtol=0, atol=TIGHT)
        got = call(op, "sweep_min", values, call(op, "sweep_constants", cbar), 0.9, **kw)
        np.testing.assert_allclose(np.asarray(got), q_ref.min(axis=1), rtol=0, atol=TIGHT)
    with pytest.raises(ValueError, match="layout"):
        TransitionOperator.from_successors(index, layout="csr")


def test_width_classes_bound_the_padding():
    """Each row's class is >= its width, exact up to EXACT_WIDTHS, at most PAD_RATIO x its
    width (+1 for the ceiling) above, and the widest row keeps its own width."""
    from compassgait.mdp.operator import EXACT_WIDTHS, PAD_RATIO, width_classes

    w = np.arange(0, 86)
    c = width_classes(w)
    assert c[0] == 0 and np.all(c[1:] >= w[1:])
    assert np.array_equal(c[1:EXACT_WIDTHS + 1], w[1:EXACT_WIDTHS + 1])
    assert np.all(c[1:] <= np.ceil(PAD_RATIO * w[1:]) + 1)
    assert c[-1] == 85 and np.all(np.diff(c[1:]) >= 0)
    assert len(np.unique(c[1:])) < 20  # few buckets: bounded unrolling


@pytest.mark.parametrize("weighted", [False, True])
def test_padded_layout_pads_and_matches_dense(weighted):
    """Rows wider than EXACT_WIDTHS are padded (padding slots: successor 0, mass 0, entry_row
    -1), and the sweep, the entry masses and the flat entries still give the dense backup."""
    rng = np.random.default_rng(5)
    s_n, a_n, k_n, v_n = 29, 3, 12, (3 if weighted else 1)
    index = rng.integers(1, s_n, size=(s_n, a_n, k_n, v_n))
    index[rng.random(index.shape) < 0.3] = 0
    weight = rng.uniform(0.1, 1.0, index.shape) if weighted else np.ones(index.shape)
    probs = rng.dirichlet(np.ones(k_n))
    values = _values(rng, s_n)
    cbar = rng.normal(size=(s_n, a_n))
    q_ref = cbar + 0.9 * dense_expected_next(index, weight, probs, values)
    exact = TransitionOperator.from_successors(index, weight if weighted else None,
                                               layout="buckets")
    op = TransitionOperator.from_successors(index, weight if weighted else None,
                                            layout="padded")
    er = np.asarray(op.entry_row)
    assert op.n_entries > exact.n_entries and np.sum(er >= 0) == exact.n_entries
    assert np.all(np.asarray(op.entry_col)[er < 0] == 0)
    kw = ({"probs": probs} if op.single_height else {"mass": call(op, "entry_probs", probs)[:, 0]})
    if not op.single_height:
        assert np.all(np.asarray(kw["mass"])[er < 0] == 0.0)
    v_new, q = call(op, "backup_1d", values, cbar, 0.9, **kw)
    np.testing.assert_allclose(np.asarray(q), q_ref, rtol=0, atol=TIGHT)
    got = call(op, "sweep_min", values, call(op, "sweep_constants", cbar), 0.9, **kw)
    np.testing.assert_allclose(np.asarray(got), q_ref.min(axis=1), rtol=0, atol=TIGHT)


def test_constant_slot_heights_read_the_probability_as_a_scalar():
    """Rows whose successors rise with the height (as a table's full rows do) put height i in
    slot i: the bucket records it (``slot_heights``), and its sweep, which then reads p_k as a
    scalar, still gives the dense NumPy backup; rows with falls keep per-entry heights."""
    rng = np.random.default_rng(3)
    s_n, a_n, k_n = 31, 4, 5
    index = np.sort(rng.choice(np.arange(1, s_n), size=(s_n, a_n, k_n)), axis=2)[..., None]
    index = np.where(np.diff(index[..., 0], axis=2, prepend=0)[..., None] == 0, 0, index)
    index[rng.random(index.shape) < 0.2] = 0  # falls (rows of every width)
    probs = rng.dirichlet(np.ones(k_n))
    values = _values(rng, s_n)
    cbar = rng.normal(size=(s_n, a_n))
    q_ref = cbar + 0.9 * dense_expected_next(index, np.ones(index.shape), probs, values)
    op = TransitionOperator.from_successors(index, layout="buckets")
    full = [b for b in op.buckets if b.width == k_n]
    assert full and full[0].slot_heights == tuple(range(k_n))
    assert any(-1 in b.slot_heights for b in op.buckets)  # some slot mixes heights
    got = call(op, "sweep_min", values, call(op, "sweep_constants", cbar), 0.9, probs=probs)
    np.testing.assert_allclose(np.asarray(got), q_ref.min(axis=1), rtol=0, atol=TIGHT)


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("layout", ["buckets", "padded", "segments"])
def test_batched_sweep_matches_dense_per_problem(weighted, layout):
    """values [S, B] with per-problem probabilities (B' = B) or shared ones (B' = 1): every
    column of the batched sweep is its problem's dense NumPy backup minimum."""
    rng = np.random.default_rng(13)
    s_n, a_n, k_n, v_n, b_n = 21, 3, 4, (3 if weighted else 1), 3
    index = rng.integers(0, s_n, size=(s_n, a_n, k_n, v_n))
    index[4] = 0  # a state whose every row falls
    weight = rng.uniform(0.1, 1.0, index.shape) if weighted else np.ones(index.shape)
    probs = rng.dirichlet(np.ones(k_n), size=b_n)  # [B, K]
    values = np.stack([_values(rng, s_n) for _ in range(b_n)], axis=1)  # [S, B]
    cbar = rng.normal(size=(b_n, s_n, a_n))
    op = TransitionOperator.from_successors(index, weight if weighted else None,
                                            layout=layout)
    consts = call(op, "sweep_constants", cbar)
    assert consts[0].shape == (op.n_results + 1, b_n) and consts[1].shape == (s_n, b_n)
    for shared in (False, True):
        pr = probs[:1] if shared else probs
        kw = ({"probs": pr.T} if op.single_height else {"mass": call(op, "entry_probs", pr)})
        got = np.asarray(call(op, "sweep_min", values, consts, 0.9, **kw))
        assert got.shape == (s_n, b_n)
        for b in range(b_n):
            p_b = pr[0 if shared else b]
            ref = (cbar[b] + 0.9 * dense_expected_next(index, weight, p_b, values[:, b]))
            np.testing.assert_allclose(got[:, b], ref.min(axis=1), rtol=0, atol=TIGHT)


def _distinct_successors(rng, s_n, a_n, k_n, fall_frac):
    """index [S, A, K, 1] whose heights never share a successor within a row (single-height),
    with falls (index 0) in a fraction of the entries and a state (4) whose every row falls."""
    index = np.stack([np.stack([rng.choice(np.arange(1, s_n), k_n, replace=False)
                                for _ in range(a_n)]) for _ in range(s_n)])[..., None]
    index[rng.random(index.shape) < fall_frac] = 0
    index[4] = 0
    return index


@pytest.mark.parametrize("use_support", [False, True])
def test_slots_layout_matches_dense(use_support):
    """The height-slot layout (slot i = height i, rows in (s, a) order, absent heights read an
    appended zero row): its 1-D and batched sweeps, Q, entry masses and flat entries against
    the dense NumPy backup. V(0) is set non-zero here, so a padding slot that read the fall
    state's value instead of the zero row would show."""
    rng = np.random.default_rng(21)
    s_n, a_n, k_n, b_n = 27, 4, 5, 3
    index = _distinct_successors(rng, s_n, a_n, k_n, 0.3)
    probs = rng.dirichlet(np.ones(k_n), size=b_n)
    probs[:, 1] = 0.0
    probs /= probs.sum(axis=1, keepdims=True)
    support = (probs > 0).any(axis=0) if use_support else None
    op = TransitionOperator.from_successors(index, support=support)
    assert op.layout == "slots" and op.single_height  # chosen by "auto"
    ones = np.ones(index.shape)
    values = np.stack([_values(rng, s_n) for _ in range(b_n)], axis=1)
    values[0] = 5.0
    cbar = rng.normal(size=(b_n, s_n, a_n))
    refs = [cbar[b] + 0.9 * dense_expected_next(index, ones, probs[b], values[:, b])
            for b in range(b_n)]
    consts = call(op, "sweep_constants", cbar)
    got = np.asarray(call(op, "sweep_min", values, consts, 0.9, probs=probs.T))
    for b in range(b_n):
        np.testing.assert_allclose(got[:, b], refs[b].min(axis=1), rtol=0, atol=TIGHT)
        consts_b = call(op, "sweep_constants", cbar[b])
        v1 = call(op, "sweep_min", values[:, b], consts_b, 0.9, probs=probs[b])
        np.testing.assert_allclose(np.asarray(v1), refs[b].min(axis=1), rtol=0, atol=TIGHT)
        mass_b = call(op, "entry_probs", probs[b])[:, 0]
        _, q = call(op, "backup_1d", values[:, b], cbar[b], 0.9, mass=mass_b)
        np.testing.assert_allclose(np.asarray(q), refs[b], rtol=0, atol=TIGHT)
    # the flat entries are the non-fall successors of grid states, once each
    keep = index[..., 0] != 0
    keep[0] = False
    if use_support:
        keep &= support[None, None, :]
    er = np.asarray(op.entry_row)
    assert int(np.sum(er >= 0)) == int(keep.sum())
    # min stage: a state's padding repeats one of its own rows; the all-fall state 4 is masked
    pad = np.asarray(op.min_pad)
    res_row = np.asarray(op.result_row)
    assert np.all(res_row[pad[:, 3]] // a_n == 3)
    assert not bool(np.asarray(op.min_valid)[4])


def test_slots_layout_needs_single_height_unit_weights():
    rng = np.random.default_rng(2)
    index = rng.integers(1, 4, size=(6, 2, 5, 1))  # 5 heights onto 3 states: shared successors
    with pytest.raises(ValueError, match="slots"):
        TransitionOperator.from_successors(index, layout="slots")
    distinct = _distinct_successors(rng, 9, 2, 3, 0.2)
    with pytest.raises(ValueError, match="slots"):
        TransitionOperator.from_successors(distinct, np.full(distinct.shape, 0.5),
                                           layout="slots")
    assert TransitionOperator.from_successors(index).layout == "buckets"  # auto falls back
