"""The learning loop and value iteration against a synchronous VI written here in NumPy.

Oracle: the Eq. 6.1 cost g = -(W_R D + W_E D/E + W_S D/t) (0 on a fall) computed from the
table's arrays, and plain dense Bellman iteration V <- min_a [c(s, a) + gamma sum_k p_k
V(next)] iterated to its fixed point. Uses only top-level ``compassgait`` names.
"""

import jax
import jax.numpy as jnp
import numpy as np

import compassgait as cg

WEIGHTS = (1.0, 1.25, 0.0325)
GAMMA = 0.9


def _table(seed, fall_prob=0.1, shape=(2, 2, 2, 2), n_actions=3, n_heights=4):
    rng = np.random.default_rng(seed)
    grid = cg.Grid(*(np.arange(n, dtype=float) for n in shape))
    s = grid.n_states
    nxt = rng.integers(1, s, size=(s, n_actions, n_heights)).astype(np.int32)
    nxt[rng.random(nxt.shape) < fall_prob] = 0
    nxt[0] = 0
    dist = np.where(nxt > 0, rng.uniform(0.2, 0.6, nxt.shape), 0.0)
    dur = np.where(nxt > 0, rng.uniform(0.3, 1.0, nxt.shape), 0.0)
    en = np.where(nxt > 0, rng.uniform(1.0, 10.0, nxt.shape), 0.0)
    return cg.TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(dist),
                              duration=jnp.asarray(dur), energy=jnp.asarray(en),
                              fallen=jnp.asarray(nxt == 0),
                              heights=jnp.linspace(0.01, -0.01, n_heights), grid=grid)


def _cost(t, w=WEIGHTS):
    d, tm, e = np.asarray(t.distance), np.asarray(t.duration), np.asarray(t.energy)
    ok = np.asarray(t.next_index) > 0
    g = -(w[0] * d + w[1] * np.where(e > 0, d / np.where(e > 0, e, 1), 0)
          + w[2] * np.where(tm > 0, d / np.where(tm > 0, tm, 1), 0))
    return np.where(ok, g, 0.0)


def _dense_vi(t, probs, cost, iters=2000, v0=None):
    nxt = np.asarray(t.next_index)
    cbar = cost @ probs
    v = np.zeros(nxt.shape[0]) if v0 is None else np.asarray(v0, float).copy()
    for _ in range(iters):
        v = np.min(cbar + GAMMA * (v[nxt] @ probs), axis=1)
    q = cbar + GAMMA * (v[nxt] @ probs)
    return v, q


def test_tradeoff_cost_matches_eq_6_1():
    t = _table(0)
    np.testing.assert_allclose(np.asarray(cg.tradeoff_cost(t, *WEIGHTS)), _cost(t), rtol=1e-15,
                               atol=1e-15)


def test_learned_values_equal_synchronous_vi_on_visited_states():
    t = _table(1)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    # km_m huge: the stopping rule never fires, so the loop runs all max_steps backups.
    res = cg.learn_on_trajectory(jax.random.PRNGKey(0), t, probs, WEIGHTS, max_steps=80_000,
                                 gamma=GAMMA, km_m=1e9)
    assert not bool(res.converged) and int(res.steps) == 80_000
    v_star, _ = _dense_vi(t, probs, _cost(t))
    v = np.asarray(res.values)
    visited = v != 0.0  # every backup of a grid state gives a strictly negative value
    assert visited[1:].sum() >= 10  # a random restart after each fall reaches most states
    assert v[0] == 0.0
    # Asynchronous VI converges to V* on states backed up infinitely often (each pass over
    # them contracts the error by gamma). Measured on this chain: max error 3.5e-2 after 5k
    # steps, 1.1e-2 after 20k (few falls, so slow mixing), 1.8e-15 after 80k (121 falls and
    # restarts); 1e-9 leaves margin while a wrong gamma, cost term or weight moves the values
    # at O(0.1-1).
    np.testing.assert_allclose(v[visited], v_star[visited], atol=1e-9, rtol=0)
    vi = cg.value_iteration(t, probs, jnp.asarray(_cost(t)), gamma=GAMMA, tol=1e-13)
    np.testing.assert_allclose(np.asarray(vi.values), v_star, atol=1e-11, rtol=0)


def test_value_iteration_values0_and_max_iters_without_convergence():
    t = _table(2)
    probs = np.array([0.25, 0.25, 0.25, 0.25])
    cost = _cost(t)
    v0 = np.random.default_rng(3).uniform(-5, 0, t.n_states)
    v0[0] = 0.0
    for n in (1, 3):
        r = cg.value_iteration(t, probs, jnp.asarray(cost), gamma=GAMMA, max_iters=n,
                               values0=jnp.asarray(v0))
        v_ref, q_ref = _dense_vi(t, probs, cost, iters=n, v0=v0)
        assert int(r.iterations) == n and not bool(r.converged)
        # n Bellman backups from v0 in float64, same sums in another order: ~1e-15.
        np.testing.assert_allclose(np.asarray(r.values), v_ref, atol=1e-12, rtol=0)
        np.testing.assert_allclose(np.asarray(r.q), q_ref, atol=1e-12, rtol=0)
        # the residual is that of the last backup
        v_prev, _ = _dense_vi(t, probs, cost, iters=n - 1, v0=v0)
        assert abs(float(r.residual) - np.max(np.abs(v_ref - v_prev))) < 1e-12
    # starting from the fixed point converges in one backup
    v_star, _ = _dense_vi(t, probs, cost)
    r = cg.value_iteration(t, probs, jnp.asarray(cost), gamma=GAMMA, values0=jnp.asarray(v_star))
    assert bool(r.converged) and int(r.iterations) == 1


def test_value_iteration_argmin_breaks_ties_to_the_first_action():
    t = _table(4, n_actions=3)
    nxt = np.asarray(t.next_index).copy()
    nxt[:, 2] = nxt[:, 0]  # action 2 duplicates action 0 exactly (same successors, costs)
    fields = {k: np.asarray(getattr(t, k)).copy() for k in ("distance", "duration", "energy")}
    for a in fields.values():
        a[:, 2] = a[:, 0]
    t2 = cg.TransitionTable(next_index=jnp.asarray(nxt), fallen=jnp.asarray(nxt == 0),
                            heights=t.heights, grid=t.grid,
                            **{k: jnp.asarray(v) for k, v in fields.items()})
    cost = _cost(t2)
    probs = np.array([0.25, 0.25, 0.25, 0.25])
    r = cg.value_iteration(t2, probs, jnp.asarray(cost), gamma=GAMMA)
    _, q = _dense_vi(t2, probs, cost)
    pol = np.asarray(r.policy)
    assert np.all(pol != 2)  # never the later of two identical actions
    np.testing.assert_array_equal(pol[1:], np.argmin(q, axis=1)[1:])
    # the fall state: all actions tie at 0, so action 0
    assert pol[0] == 0
