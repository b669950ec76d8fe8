"""Value iteration against a plain NumPy implementation; costs; vmaps; asynchronous VI."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import synthetic_table

from compassgait import terrain
from compassgait.mdp.costs import robustness_cost, tradeoff_cost
from compassgait.mdp.learning import async_value_iteration
from compassgait.mdp.value_iteration import value_iteration

# VI stops at max|dV| < 1e-12, so |V - V*| <= 1e-12 * 0.9 / 0.1 ~ 1e-11 for both solvers
VALUE_ATOL = 1e-9


def numpy_vi(next_index, cost, probs, gamma=0.9, tol=1e-12):
    """Reference: explicit loops over states/actions/heights (no gathers, no einsum)."""
    s_n, a_n, k_n = next_index.shape
    v = np.zeros(s_n)
    while True:
        q = np.zeros((s_n, a_n))
        for s in range(s_n):
            for a in range(a_n):
                q[s, a] = sum(probs[k] * (cost[s, a, k] + gamma * v[next_index[s, a, k]])
                              for k in range(k_n))
        v_new = q.min(axis=1)
        if np.max(np.abs(v_new - v)) < tol:
            return v_new, q
        v = v_new


@pytest.mark.parametrize("seed", [0, 1])
def test_vi_matches_numpy_on_synthetic_tables(seed):
    t = synthetic_table(seed)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    for cost in (robustness_cost(t), tradeoff_cost(t, 1.0, 1.25, 0.0325)):
        r = value_iteration(t, probs, cost, tol=1e-12)
        v_ref, q_ref = numpy_vi(np.asarray(t.next_index), np.asarray(cost), probs)
        assert bool(r.converged) and int(r.iterations) > 10
        np.testing.assert_allclose(np.asarray(r.values), v_ref, atol=VALUE_ATOL)
        np.testing.assert_allclose(np.asarray(r.q), q_ref, atol=VALUE_ATOL)
        # the greedy policy attains the minimum of the reference Q
        qs = q_ref[np.arange(t.n_states), np.asarray(r.policy)]
        np.testing.assert_allclose(qs, q_ref.min(axis=1), atol=VALUE_ATOL)
        assert float(r.values[0]) == 0.0


def test_vi_on_simulated_table(tiny_table):
    probs = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    cost = robustness_cost(tiny_table)
    r = value_iteration(tiny_table, probs, cost, tol=1e-12)
    v_ref, _ = numpy_vi(np.asarray(tiny_table.next_index), np.asarray(cost), probs)
    np.testing.assert_allclose(np.asarray(r.values), v_ref, atol=VALUE_ATOL)
    # robustness values lie in [-1/(1-gamma), 0]
    assert np.all(np.asarray(r.values) <= 0) and np.all(np.asarray(r.values) >= -10 - 1e-9)


def test_costs():
    t = synthetic_table(3)
    g = np.asarray(robustness_cost(t))
    nxt = np.asarray(t.next_index)
    np.testing.assert_array_equal(g, np.where(nxt != 0, -1.0, 0.0))
    w = (0.5, 2.0, 0.1)
    d, e, dt = (np.asarray(x) for x in (t.distance, t.energy, t.duration))
    with np.errstate(divide="ignore", invalid="ignore"):
        ref = np.where(nxt != 0, -(w[0] * d + w[1] * d / e + w[2] * d / dt), 0.0)
    np.testing.assert_allclose(np.asarray(tradeoff_cost(t, *w)), ref, rtol=1e-14)
    assert np.all(np.isfinite(np.asarray(tradeoff_cost(t, *w))))


def test_vmap_over_sigma_and_weights(tiny_table):
    sigmas = jnp.array([0.005, 0.01, 0.02])
    h = tiny_table.heights
    cost = robustness_cost(tiny_table)

    def solve(sig):
        return value_iteration(tiny_table, terrain.gaussian_probs(sig, h), cost).values

    batch = np.asarray(jax.vmap(solve)(sigmas))
    for i, s in enumerate(np.asarray(sigmas)):
        single = value_iteration(tiny_table, terrain.gaussian(s, np.asarray(h)), cost).values
        # the vmapped while_loop runs extra (converged) iterations: tiny differences only
        np.testing.assert_allclose(batch[i], np.asarray(single), atol=VALUE_ATOL)
    assert not np.allclose(batch[0], batch[2])  # roughness matters

    w = jnp.array([[1.0, 1.25, 0.0325], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    probs = terrain.gaussian(0.01, np.asarray(h))
    vw = jax.vmap(lambda ww: value_iteration(tiny_table, probs,
                                             tradeoff_cost(tiny_table, *ww)).values)(w)
    single = value_iteration(tiny_table, probs, tradeoff_cost(tiny_table, 1.0, 0.0, 0.0))
    np.testing.assert_allclose(np.asarray(vw[1]), np.asarray(single.values), atol=VALUE_ATOL)


def test_async_vi_approaches_synchronous_values():
    t = synthetic_table(4, fall_prob=0.05)
    # height 0 always falls (p = 0.1): walkers restart often and visit every state
    t = eqx.tree_at(lambda tt: tt.next_index, t, t.next_index.at[:, :, 0].set(0))
    probs = np.array([0.1, 0.3, 0.3, 0.3])
    cost = robustness_cost(t)
    ref = value_iteration(t, probs, cost, tol=1e-12)
    a = async_value_iteration(jax.random.PRNGKey(0), t, probs, cost, 40_000,
                              record_every=50, record_policies=True)
    res = np.asarray(a.curve_residual)
    assert res.shape == (800,) and np.asarray(a.curve_policy).shape == (800, t.n_states)
    # 24 states visited ~1700 times each: the asynchronous backups converge to V*
    # (a contraction applied state by state; 1e-6 after ~1700 sweeps' worth)
    np.testing.assert_allclose(np.asarray(a.values), np.asarray(ref.values), atol=1e-6)
    assert res[-1] < 1e-6 < res[0]
    falls = np.asarray(a.curve_falls)
    assert np.all(np.diff(falls) >= 0) and falls[-1] > 0
    np.testing.assert_array_equal(np.asarray(a.curve_steps), np.arange(1, 801) * 50)


def test_bad_inputs():
    t = synthetic_table(0)
    cost = robustness_cost(t)
    with pytest.raises(ValueError, match="sum to 1"):
        value_iteration(t, np.array([0.5, 0.5, 0.5, 0.5]), cost)
    with pytest.raises(ValueError, match="shape"):
        value_iteration(t, np.array([0.5, 0.5]), cost)
    with pytest.raises(ValueError, match="cost"):
        value_iteration(t, np.full(4, 0.25), cost[:, :1])
    with pytest.raises(ValueError, match="gamma"):
        value_iteration(t, np.full(4, 0.25), cost, gamma=1.0)
    with pytest.raises(ValueError, match="multiple"):
        async_value_iteration(jax.random.PRNGKey(0), t, np.full(4, 0.25), cost, 10,
                              record_every=3)
    with pytest.raises(ValueError, match="start_state"):
        async_value_iteration(jax.random.PRNGKey(0), t, np.full(4, 0.25), cost, 10,
                              record_every=5, start_state=0)


# --- batched solves, the policy's Bellman equation, weight triples, float32 -----------------

def test_batched_equals_loop_of_single_solves(tiny_table):
    h = np.asarray(tiny_table.heights)
    probs = np.stack([np.asarray(terrain.gaussian(s, h)) for s in (0.005, 0.01, 0.02)])
    cost = robustness_cost(tiny_table)
    batch = value_iteration(tiny_table, probs, cost, tol=1e-12)
    assert np.shape(batch.values) == (3, tiny_table.n_states)
    assert np.shape(batch.q) == (3, tiny_table.n_states, tiny_table.n_actions)
    for i in range(3):
        one = value_iteration(tiny_table, probs[i], cost, tol=1e-12)
        # converged problems are frozen, so each batch member runs exactly its own sweeps
        assert int(batch.iterations[i]) == int(one.iterations)
        np.testing.assert_allclose(np.asarray(batch.values[i]), np.asarray(one.values),
                                   atol=1e-14)
        np.testing.assert_array_equal(np.asarray(batch.policy[i]), np.asarray(one.policy))
    # a batch of cost tensors with shared probs, and a batch_size smaller than B
    costs = np.stack([np.asarray(tradeoff_cost(tiny_table, *w))
                      for w in ((1.0, 1.25, 0.0325), (1.0, 0.0, 0.0))])
    bc = value_iteration(tiny_table, probs[1], costs, tol=1e-12, batch_size=1)
    for i in range(2):
        one = value_iteration(tiny_table, probs[1], costs[i], tol=1e-12)
        np.testing.assert_allclose(np.asarray(bc.values[i]), np.asarray(one.values),
                                   atol=1e-14)


def test_fixed_point_solves_the_policys_bellman_equation(tiny_table):
    """V* = (I - gamma P_pi)^-1 gbar_pi with a dense linear solve, and pi greedy w.r.t. it."""
    nxt = np.asarray(tiny_table.next_index)
    s_n, a_n, k_n = nxt.shape
    probs = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    for cost in (robustness_cost(tiny_table), tradeoff_cost(tiny_table, 1.0, 1.25, 0.0325)):
        g = np.asarray(cost)
        r = value_iteration(tiny_table, probs, cost, tol=1e-13)
        pol = np.asarray(r.policy)
        p_pi = np.zeros((s_n, s_n))
        gbar = np.zeros(s_n)
        for s in range(1, s_n):
            for k in range(k_n):
                gbar[s] += probs[k] * g[s, pol[s], k]
                if nxt[s, pol[s], k] != 0:  # V(fall) = 0: the fall column is dropped
                    p_pi[s, nxt[s, pol[s], k]] += probs[k]
        v_pi = np.linalg.solve(np.eye(s_n) - 0.9 * p_pi, gbar)
        # VI stops at max|dV| < 1e-13: |V - V*| <= 1e-13 * 0.9 / 0.1 ~ 1e-12
        np.testing.assert_allclose(np.asarray(r.values), v_pi, atol=1e-10)
        q = np.einsum("sak,sak->sa", probs[None, None, :] * np.ones_like(g), g)
        q = q + 0.9 * np.einsum("sak,k->sa", v_pi[nxt] * (nxt != 0), probs)
        np.testing.assert_allclose(q[np.arange(s_n), pol], q.min(axis=1), atol=1e-10)


def test_weight_triples_match_per_triple_cost_tensors(tiny_table):
    from compassgait.mdp.value_iteration import solve_weights

    probs = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    ws = np.array([[1.0, 1.25, 0.0325], [1.0, 0.0, 0.0], [0.0, 2.0, 0.5]])
    r = solve_weights(tiny_table, probs, ws, tol=1e-12)
    rw = value_iteration(tiny_table, probs, tradeoff_weights=ws, tol=1e-12)
    for i, w in enumerate(ws):
        ref = value_iteration(tiny_table, probs, tradeoff_cost(tiny_table, *w), tol=1e-12)
        # Eq. 6.1 is linear in W: sum_i W_i E[term_i] vs E[sum_i W_i term_i], 1e-14 apart
        np.testing.assert_allclose(np.asarray(r.values[i]), np.asarray(ref.values), atol=1e-11)
        np.testing.assert_allclose(np.asarray(rw.values[i]), np.asarray(ref.values),
                                   atol=1e-11)


def test_float32_values_option(tiny_table):
    probs = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    cost = robustness_cost(tiny_table)
    r64 = value_iteration(tiny_table, probs, cost, tol=1e-12)
    r32 = value_iteration(tiny_table, probs, cost, tol=1e-5, dtype=jnp.float32)
    assert r32.values.dtype == jnp.float32 and bool(r32.converged)
    # float32 eps ~ 6e-8 relative on |V| <= 10, stopped at 1e-5: |dV| <= 1e-4
    np.testing.assert_allclose(np.asarray(r32.values), np.asarray(r64.values), atol=2e-4)


def test_batch_input_errors(tiny_table):
    cost = robustness_cost(tiny_table)
    p = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    with pytest.raises(ValueError, match="batch sizes"):
        value_iteration(tiny_table, np.stack([p, p]), np.stack([cost] * 3))
    with pytest.raises(ValueError, match="exactly one"):
        value_iteration(tiny_table, p)
    with pytest.raises(ValueError, match="W_R"):
        value_iteration(tiny_table, p, tradeoff_weights=[1.0, -1.0, 0.0])


def test_mfpt_batch_matches_dense_expected_steps(tiny_table):
    from compassgait.mdp.mfpt import mfpt_batch

    h = np.asarray(tiny_table.heights)
    probs = np.stack([np.asarray(terrain.gaussian(s, h)) for s in (0.01, 0.02)])
    pols = np.asarray(value_iteration(tiny_table, probs, robustness_cost(tiny_table)).policy)
    r = mfpt_batch(tiny_table, probs, pols)
    nxt = np.asarray(tiny_table.next_index)
    n = tiny_table.n_states
    for b in range(2):
        q = np.zeros((n, n))
        for s in range(1, n):
            for k in range(len(h)):
                q[s, nxt[s, pols[b, s], k]] += probs[b, k]
        q = q[1:, 1:]  # without the fall state
        per = np.asarray(r.per_state[b])[1:]
        fin = np.isfinite(per)
        if fin.any():  # dense oracle: (I - Q) m = 1 on the states that surely fall
            idx = np.flatnonzero(fin)
            m = np.linalg.solve(np.eye(idx.size) - q[np.ix_(idx, idx)], np.ones(idx.size))
            np.testing.assert_allclose(per[idx], m, rtol=1e-9)
        lam = np.max(np.abs(np.linalg.eigvals(q)))
        np.testing.assert_allclose(float(r.lambda2[b]), lam, atol=1e-9)


def test_batch_split_over_two_devices_equals_single_solves():
    """A batch split over two forced host devices (B = 3: one padded copy) gives each
    problem's single-device solve: the same sweeps, iterations and policy, values to float64
    rounding (the per-device program is compiled separately). In a subprocess: the device
    flag must precede the jax import."""
    import os
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import jax
        jax.config.update("jax_enable_x64", True)
        assert len(jax.devices()) == 2, jax.devices()
        import numpy as np
        from conftest import synthetic_table
        from compassgait import terrain
        from compassgait.mdp.costs import robustness_cost
        from compassgait.mdp.value_iteration import value_iteration
        t = synthetic_table(3, n_heights=5, fall_prob=0.2)
        h = np.asarray(t.heights)
        probs = np.stack([np.asarray(terrain.gaussian(s, h)) for s in (0.004, 0.01, 0.03)])
        cost = robustness_cost(t)
        b = value_iteration(t, probs, cost, tol=1e-12, devices=jax.devices())
        assert b.values.shape == (3, t.n_states)
        # by default a CPU host keeps the batch on one device (its threads use every core)
        d = value_iteration(t, probs, cost, tol=1e-12)
        assert np.array_equal(np.asarray(d.iterations), np.asarray(b.iterations))
        assert np.array_equal(np.asarray(d.policy), np.asarray(b.policy))
        for i in range(3):
            one = value_iteration(t, probs[i], cost, tol=1e-12, devices=jax.devices()[:1])
            assert int(b.iterations[i]) == int(one.iterations), (i, b.iterations, one.iterations)
            assert np.array_equal(np.asarray(b.policy[i]), np.asarray(one.policy)), i
            # the same float64 sweeps compiled per device: rounding only
            assert np.max(np.abs(np.asarray(b.values[i]) - np.asarray(one.values))) < 1e-13
        print("ok")
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip().endswith("ok")


def test_return_q_false_drops_q_and_keeps_the_solution(tiny_table):
    """A weight sweep solved in chunks with return_q=False holds no Q; its values, policies
    and iterations are those of the full result."""
    from compassgait.mdp.value_iteration import solve_weights

    p = np.asarray(terrain.gaussian(0.01, np.asarray(tiny_table.heights)))
    w = np.array([[1.0, 1.25, 0.0325], [1.0, 0.0, 0.0], [0.5, 2.0, 0.1]])
    full = solve_weights(tiny_table, p, w, batch_size=2)
    lean = solve_weights(tiny_table, p, w, batch_size=2, return_q=False)
    assert lean.q is None and np.shape(full.q) == (3, tiny_table.n_states, tiny_table.n_actions)
    for f in ("values", "policy", "iterations"):
        np.testing.assert_array_equal(np.asarray(getattr(lean, f)), np.asarray(getattr(full, f)))


def test_batch_member_stopped_by_max_iters_is_frozen(tiny_table):
    """In a batch, a problem that reaches max_iters stops there while the others sweep on:
    each member's iterations, residual and values are those of its own single solve with the
    same max_iters (unconverged where max_iters cut it short), whatever the batch's longest
    solve does."""
    h = np.asarray(tiny_table.heights)
    probs = np.stack([np.asarray(terrain.gaussian(s, h)) for s in (0.005, 0.01, 0.02)])
    cost = robustness_cost(tiny_table)
    free = value_iteration(tiny_table, probs, cost, tol=1e-12)
    its = np.asarray(free.iterations)
    cap = int(np.sort(its)[1])  # the middle solve's count: the longest one is cut short
    assert its.max() > cap
    batch = value_iteration(tiny_table, probs, cost, tol=1e-12, max_iters=cap)
    for i in range(3):
        one = value_iteration(tiny_table, probs[i], cost, tol=1e-12, max_iters=cap)
        assert int(batch.iterations[i]) == int(one.iterations) == min(int(its[i]), cap)
        assert bool(batch.converged[i]) == bool(one.converged) == (its[i] <= cap)
        # the same sweeps on the same numbers: equal to float64 rounding
        np.testing.assert_allclose(np.asarray(batch.values[i]), np.asarray(one.values),
                                   rtol=0, atol=1e-14)
        np.testing.assert_allclose(float(batch.residual[i]), float(one.residual), rtol=1e-12,
                                   atol=1e-15)
