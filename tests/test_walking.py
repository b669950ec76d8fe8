"""Chapter-6 walking: Eq. 6.1 terms by hand, weight-sweep VI, the stopping rule, chain and
closed-loop walks (closed loop == a Python loop of checked ``step`` calls)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import terrain, thesis
from compassgait.analysis.walks import kmeans_points, operating_points, walk_summary
from compassgait.closed_loop import closed_loop_walks, lookup_state, run_closed_loop
from compassgait.control.heuristic import heuristic_actions
from compassgait.mdp import Grid, TransitionTable, build_table
from compassgait.mdp.costs import cost_terms, expected_cost_terms, tradeoff_cost, weighted_cost_bar
from compassgait.mdp.learning import KM_WALKS_REQUIRED, km_rule_first_stop, learn_on_trajectory
from compassgait.mdp.value_iteration import solve_weights, value_iteration
from compassgait.mdp.walk import chain_walks
from compassgait.model.params import ModelParams
from compassgait.step import step

PARAMS = ModelParams(max_step_time=1.5)
HEIGHTS = np.array([0.01, 0.0, -0.01])


def tiny_table():
    """S = 17 (fall + 16 states), A = 2, K = 2, random outcomes with one E = 0 entry."""
    grid = Grid([0.0, 1.0], [0.1, 0.2], [-1.0, 0.0], [0.0, 1.0])  # N = 16
    s, a, k = grid.n_states, 2, 2
    rng = np.random.default_rng(0)
    nxt = rng.integers(0, s, size=(s, a, k)).astype(np.int32)
    nxt[0] = 0
    dist = rng.uniform(0.3, 0.6, (s, a, k))
    dur = rng.uniform(0.4, 0.8, (s, a, k))
    en = rng.uniform(2.0, 20.0, (s, a, k))
    en[1, 0, 0] = 0.0  # E = 0: D/E must count as 0
    fallen = nxt == 0
    for arr in (dist, dur, en):
        arr[0] = 0.0
    return TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(dist),
                           duration=jnp.asarray(dur), energy=jnp.asarray(en),
                           fallen=jnp.asarray(fallen), heights=jnp.asarray([0.0, 0.01]),
                           grid=grid)


def test_eq_6_1_terms_by_hand():
    tab = tiny_table()
    d, de, dt = (np.asarray(v) for v in cost_terms(tab))
    nxt, dist = np.asarray(tab.next_index), np.asarray(tab.distance)
    en, dur = np.asarray(tab.energy), np.asarray(tab.duration)
    w = (0.7, 1.25, 0.3)
    for s in range(tab.n_states):
        for a in range(tab.n_actions):
            for k in range(tab.n_heights):
                ok = nxt[s, a, k] != 0
                want = (dist[s, a, k] if ok else 0.0,
                        dist[s, a, k] / en[s, a, k] if ok and en[s, a, k] > 0 else 0.0,
                        dist[s, a, k] / dur[s, a, k] if ok else 0.0)
                np.testing.assert_allclose((d[s, a, k], de[s, a, k], dt[s, a, k]), want,
                                           rtol=1e-14)  # same float ops: round-off only
    p = np.array([0.3, 0.7])
    bar = weighted_cost_bar(expected_cost_terms(tab, p), w)
    ref = np.einsum("sak,k->sa", np.asarray(tradeoff_cost(tab, *w)), p)
    np.testing.assert_allclose(np.asarray(bar), ref, rtol=1e-13, atol=1e-15)


def test_solve_weights_matches_value_iteration_per_triple():
    tab = tiny_table()
    p = np.array([0.4, 0.6])
    ws = np.array([[1.0, 1.25, 0.0325], [0.0, 1.0, 0.0], [1.0, 0.0, 1.0]])
    res = solve_weights(tab, p, ws, tol=1e-12, batch_size=2)
    for i, w in enumerate(ws):
        ref = value_iteration(tab, p, tradeoff_cost(tab, *w), tol=1e-12)
        # both stop at max|dV| < 1e-12; V differs by at most tol*gamma/(1-gamma) ~ 1e-11
        np.testing.assert_allclose(np.asarray(res.values[i]), np.asarray(ref.values),
                                   atol=1e-10)
        np.testing.assert_array_equal(np.asarray(res.policy[i]), np.asarray(ref.policy))


def test_bad_weights_and_gamma():
    tab = tiny_table()
    with pytest.raises(ValueError, match="W_R"):
        solve_weights(tab, np.array([0.5, 0.5]), [[1.0, -1.0, 0.0]])
    with pytest.raises(ValueError, match="triples"):
        solve_weights(tab, np.array([0.5, 0.5]), [[1.0, 1.0]])
    with pytest.raises(ValueError, match="gamma"):
        solve_weights(tab, np.array([0.5, 0.5]), [1, 1, 1], gamma=1.0)


def test_stopping_rule_on_synthetic_sequence():
    n = KM_WALKS_REQUIRED
    # 9 unsettled walks (0.5 / 1.0 m/s alternating; a fall before walk 5), then settled ones
    speeds = np.concatenate([np.tile([0.5, 1.0], 5)[:9], np.full(20, 0.8)])
    scts = np.full(speeds.size, 0.3)
    fell = np.zeros(speeds.size, bool)
    fell[5] = True
    first_settled = 9
    got = km_rule_first_stop(speeds, scts, fell)
    assert got == first_settled + n - 1
    # a fall inside the settled run restarts the streak
    fell2 = fell.copy()
    fell2[first_settled + 3] = True
    assert km_rule_first_stop(speeds, scts, fell2) == first_settled + 3 + n - 1
    # a 6 % SCT outlier in the window delays the stop until it leaves the window
    scts3 = scts.copy()
    scts3[first_settled + 2] = 0.3 * 1.12
    assert km_rule_first_stop(speeds, scts3, fell) == first_settled + 2 + n
    # never settles
    assert km_rule_first_stop(np.linspace(0.1, 1, speeds.size), scts, fell) == -1


@pytest.fixture(scope="module")
def small_walk_setup():
    grid = Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
                np.deg2rad([-140.0, -100.0, -60.0, -20.0]), np.deg2rad([-20.0, 0.0, 20.0]))
    acts = heuristic_actions(weights=(0.0, 1.0),
                                      step_sizes_rad=np.deg2rad([25.0, 30.0]))
    tab = build_table(PARAMS, grid, acts, HEIGHTS, progress=False, chunk_size=192)
    p = terrain.discrete([0.25, 0.5, 0.25], HEIGHTS)
    pol = solve_weights(tab, p, [1.0, 1.25, 0.0325]).policy[0]
    return tab, acts, p, pol


def test_closed_loop_equals_python_loop_of_step(small_walk_setup):
    tab, acts, p, pol = small_walk_setup
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    n_walk, n_steps = 3, 4
    key = jax.random.PRNGKey(7)
    res_cl = run_closed_loop(key, PARAMS, tab.grid, acts, pol, x0, p, n_walk,
                             heights=tab.heights,
                                     max_steps=n_steps, record=True, off_grid="nearest")
    st, rec = res_cl.stats, res_cl.records
    logp = jnp.log(jnp.asarray(p))
    for w, kw in enumerate(jax.random.split(key, n_walk)):
        x = np.asarray(x0)
        dist = energy = 0.0
        steps = 0
        for t in range(n_steps):
            h = HEIGHTS[int(jax.random.categorical(jax.random.fold_in(kw, t), logp))]
            s = int(lookup_state(tab.grid, x, "nearest"))
            a = int(pol[s])
            np.testing.assert_allclose(np.asarray(rec.x[w, t]), x, rtol=1e-12, atol=1e-12)
            assert int(rec.action[w, t]) == a and float(rec.height[w, t]) == h
            act = jax.tree_util.tree_map(lambda v, a=a: v[a], acts)
            out = step(PARAMS, x, act, np.array([h]), track_convergence=False)
            if bool(out.fallen[0]):
                break
            dist += float(out.distance[0])
            energy += float(out.energy[0])
            steps += 1
            x = np.asarray(out.next_state[0])
        # the same jitted core under vmap/scan: agreement to round-off
        np.testing.assert_allclose(float(st.distance[w]), dist, rtol=1e-12)
        np.testing.assert_allclose(float(st.energy[w]), energy, rtol=1e-12)
        assert int(st.steps[w]) == steps


def test_walks_stop_accumulating_and_summary(small_walk_setup):
    tab, acts, p, pol = small_walk_setup
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    s0 = int(tab.grid.bin(x0))
    ch = chain_walks(jax.random.PRNGKey(0), tab, p, pol, s0, 50, target_m=3.0,
                             max_steps=40)
    d = np.asarray(ch.distance)
    # walkers that finished stop at the first step past 3 m (steps < 0.8 m each)
    assert np.all(d[np.asarray(ch.done)] >= 3.0) and np.all(d < 3.0 + 0.8)
    assert not np.any(np.asarray(ch.done) & np.asarray(ch.fell))
    summ = walk_summary(ch, PARAMS, target_m=3.0)
    total_d = d.sum()
    np.testing.assert_allclose(summ["sct_total_mass"] * 2, summ["sct_thesis_3g"], rtol=1e-12)
    np.testing.assert_allclose(summ["falls_per_km"],
                               np.asarray(ch.fell).sum() / (total_d / 1000.0), rtol=1e-12)
    with pytest.raises(ValueError, match="start_index"):
        chain_walks(jax.random.PRNGKey(0), tab, p, pol, 0, 2)
    with pytest.raises(ValueError, match="off_grid"):
        closed_loop_walks(jax.random.PRNGKey(0), PARAMS, tab.grid, acts, pol, x0, p, 2,
                          heights=tab.heights,
                                  off_grid="wrap")


def test_learning_loop_stops_by_its_rule(small_walk_setup):
    tab, _, p, _ = small_walk_setup
    res = learn_on_trajectory(jax.random.PRNGKey(3), tab, p, max_steps=200_000,
                                      km_m=5.0, n_required=3, rel_tol=0.5)
    n = int(res.n_km)
    if bool(res.converged):
        sp, sc = np.asarray(res.km_speed[:n]), np.asarray(res.km_sct[:n])
        fb = np.asarray(res.km_fell_before[:n])
        # the loop stopped exactly where the pure rule fires on its own km sequence
        assert km_rule_first_stop(sp, sc, fb, 3, 0.5) == n - 1
    else:
        assert int(res.steps) == 200_000


def test_operating_points_and_kmeans():
    rng = np.random.default_rng(0)
    centres = np.array([[0.5, 0.2], [0.8, 0.4], [1.1, 0.7]])
    pts = np.concatenate([c + rng.uniform(-0.02, 0.02, (10, 2)) for c in centres])
    labels, found = operating_points(pts[:, 0], pts[:, 1])
    assert found.shape[0] == 3
    lab_k, cent_k = kmeans_points(pts[:, 0], pts[:, 1], 3)
    assert np.allclose(np.sort(cent_k[:, 0]), centres[:, 0], atol=0.03)
    assert len(set(labels[:10])) == 1 and len(set(lab_k[:10])) == 1
    lab, c = operating_points([0.5, np.inf], [0.2, 0.3])
    assert lab.tolist() == [0, -1] and c.shape == (1, 2)
