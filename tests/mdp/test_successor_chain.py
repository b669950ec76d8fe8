"""The successor-lookup chain (compassgait.mdp.successor_chain) against independent oracles:
the closed loop's own lookup function, a dense pair chain built by loops from the definition and
solved with numpy.linalg, and the vertex chain where the two lookups must agree (nearest)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait.mdp import FALL_STATE, Grid
from compassgait.mdp.chain import operator_chain
from compassgait.mdp.interpolation import (
    interpolated_policy_lookup,
    interpolation_weights,
)
from compassgait.mdp.mfpt import chain_mfpt
from compassgait.mdp.successor_chain import (
    exit_mass,
    successor_actions,
    successor_chain,
    successor_chain_mfpt,
    successor_chain_walks,
    vertex_disagreement,
)
from compassgait.mdp.table import TransitionTable

GRID = Grid(x1=[0.0, 1.0, 2.0], x2=[0.0, 1.0], x3=[0.0, 1.0], x4=[0.0, 0.5, 1.0])
X0 = np.array([0.4, 0.3, 0.6, 0.2])


def _toy(seed, n_actions=3, n_heights=4, fall_prob=0.15, off_prob=0.05):
    """Random continuous successors [S, A, K, 4] of every grid state x action x height (some
    fall, some leave the box), random step outcomes and random Q costs [S, A]."""
    rng = np.random.default_rng(seed)
    s_n = GRID.n_states
    lo = np.array([a[0] for a in GRID.axes])
    hi = np.array([a[-1] for a in GRID.axes])
    x = lo + (hi - lo) * rng.random((s_n, n_actions, n_heights, 4))
    off = rng.random(x.shape[:3]) < off_prob
    x[off, 1] = hi[1] + 0.5  # beyond the box on X2
    fallen = rng.random(x.shape[:3]) < fall_prob
    fallen[0] = True
    probs = rng.random(n_heights) + 0.2
    probs /= probs.sum()
    q = rng.uniform(0.0, 1.0, (s_n, n_actions))
    table = TransitionTable(
        next_index=jnp.zeros(x.shape[:3], jnp.int32),
        distance=jnp.asarray(rng.uniform(0.2, 0.6, x.shape[:3])),
        duration=jnp.asarray(rng.uniform(0.3, 1.0, x.shape[:3])),
        energy=jnp.asarray(rng.uniform(1.0, 10.0, x.shape[:3])),
        fallen=jnp.asarray(fallen), heights=jnp.arange(n_heights, dtype=float), grid=GRID)
    return x, fallen, probs, q, table


def _weights(x, fallen, rule):
    idx, w = interpolation_weights(GRID, jnp.asarray(x.reshape(-1, 4)), rule)
    v = idx.shape[-1]
    idx = np.array(idx).reshape(*x.shape[:3], v)
    w = np.array(w).reshape(*x.shape[:3], v)
    idx[fallen] = FALL_STATE
    w[fallen] = np.arange(v) == 0
    return idx, w


def test_successor_actions_are_the_closed_loops_lookup():
    x, fallen, _, q, _ = _toy(0)
    idx, w = _weights(x, fallen, "simplex")
    got = successor_actions(q, idx, w)
    flat = x.reshape(-1, 4)
    want, on_grid, _ = jax.vmap(lambda s: interpolated_policy_lookup(GRID, q, s, "simplex"))(
        jnp.asarray(flat))
    want = np.where(np.asarray(on_grid) & ~fallen.ravel(), np.asarray(want), 0)
    np.testing.assert_array_equal(got.ravel(), want)


def _dense_oracle(x, fallen, probs, q, rule):
    """Expected steps to the fall from x0 and the QSD MFPT of the pair chain, by loops over
    every (s, a) pair and a dense solve (numpy.linalg) on the pairs reachable from x0."""
    s_n, a_n, k_n, _ = x.shape
    n = s_n * a_n

    def lookup(state):
        i, ww = interpolation_weights(GRID, jnp.asarray(state[None]), rule)
        i, ww = np.asarray(i)[0], np.asarray(ww)[0]
        if i[0] == FALL_STATE:
            return None, None, None
        qx = sum(ww[v] * q[i[v]] for v in range(i.size))
        return i, ww, int(np.argmin(qx))

    p = np.zeros((n, n))
    for s in range(1, s_n):
        for a in range(a_n):
            for k in range(k_n):
                if fallen[s, a, k]:
                    continue
                i, ww, an = lookup(x[s, a, k])
                if i is None:
                    continue
                for v in range(i.size):
                    p[s * a_n + a, i[v] * a_n + an] += probs[k] * ww[v]
    i0, w0, a0 = lookup(X0)
    start = np.zeros(n)
    for v in range(i0.size):
        start[i0[v] * a_n + a0] += w0[v]
    reach = start > 0
    for _ in range(n):  # closure of the start pairs under positive transitions
        reach = reach | ((reach.astype(float) @ p) > 0)
    r = np.flatnonzero(reach)
    pr = p[np.ix_(r, r)]
    m = np.linalg.solve(np.eye(r.size) - pr, np.ones(r.size))
    lam = np.max(np.abs(np.linalg.eigvals(pr)))
    return float(start[r] @ m), 1.0 / (1.0 - lam), r.size


@pytest.mark.parametrize("seed", [1, 2])
def test_mfpt_matches_a_dense_pair_chain_from_the_definition(seed):
    x, fallen, probs, q, table = _toy(seed)
    idx, w = _weights(x, fallen, "simplex")
    ch = successor_chain(GRID, idx, w, table, q, probs, X0)
    m = successor_chain_mfpt(ch, probs)
    from_start, qsd_mfpt, n_reach = _dense_oracle(x, fallen, probs, q, "simplex")
    assert ch.n_pairs == n_reach
    # float64 dense solve vs sparse LU with refinement on ~50 pairs: agree to rounding
    np.testing.assert_allclose(m["mfpt_from_start"], from_start, rtol=1e-9)
    np.testing.assert_allclose(m["mfpt"], qsd_mfpt, rtol=1e-7)  # eigvals: ~1e-12 relative
    # every pair's row is a probability distribution once the fall is counted
    mass = np.asarray(ch.weight)[1:].sum(-1) @ probs
    np.testing.assert_allclose(mass, 1.0, atol=1e-12)


def test_exit_mass_under_the_qsd_is_one_over_the_mfpt():
    """Under the QSD the chain ends each step with probability 1 - lambda2 = 1 / MFPT: the
    falls plus the exits (the toy's off-grid successors all lie above X2, one side each)."""
    x, fallen, probs, q, table = _toy(6, off_prob=0.1)
    idx, w = _weights(x, fallen, "simplex")
    ch = successor_chain(GRID, idx, w, table, q, probs, X0)
    m = successor_chain_mfpt(ch, probs)
    e = exit_mass(GRID, x, fallen, probs, np.asarray(ch.state)[1:], np.asarray(ch.action)[1:],
                  np.asarray(m["qsd"])[1:])
    assert e["x2_above"] > 0.0
    assert all(v == 0.0 for k, v in e.items() if k not in ("fall", "x2_above"))
    np.testing.assert_allclose(e["fall"] + e["x2_above"], 1.0 / m["mfpt"], rtol=1e-9)


def test_nearest_lookup_is_the_vertex_chain():
    """With nearest weights the action at a successor is the policy of its bin: the pair chain
    is the vertex chain on the reachable states (same per-state MFPT)."""
    x, fallen, probs, q, table = _toy(3)
    idx, w = _weights(x, fallen, "nearest")
    ch = successor_chain(GRID, idx, w, table, q, probs, X0, rule="nearest")
    pol = np.argmin(q, axis=1)
    assert vertex_disagreement(ch, pol, np.ones(ch.n_pairs + 1)) == 0.0
    fall = np.einsum("sakv,k->sa", np.where(idx == FALL_STATE, w, 0.0), probs)
    ref = chain_mfpt(operator_chain(GRID, idx, w, table, probs, pol, rule="nearest", fall=fall))
    m = successor_chain_mfpt(ch, probs)
    s = np.asarray(ch.state)[1:]
    np.testing.assert_allclose(np.asarray(m["per_state"])[1:], np.asarray(ref.per_state)[s],
                               rtol=1e-10)


def test_walks_match_the_mfpt_and_record_the_pairs_outcomes():
    x, fallen, probs, q, table = _toy(4, fall_prob=0.25)
    idx, w = _weights(x, fallen, "simplex")
    ch = successor_chain(GRID, idx, w, table, q, probs, X0)
    m = successor_chain_mfpt(ch, probs)
    st = successor_chain_walks(jax.random.PRNGKey(0), ch, probs, 4000, target_m=float("inf"),
                               max_steps=400)
    assert np.all(np.asarray(st.fell))  # MFPT of a few steps: every walk ends within 400
    steps = np.asarray(st.steps) + 1  # including the falling step, as the MFPT counts it
    se = steps.std() / np.sqrt(steps.size)
    assert abs(steps.mean() - m["mfpt_from_start"]) < 4 * se  # 4 standard errors
    # each successful step's distance is one of the table's outcomes (0.2..0.6 m)
    n_ok = np.asarray(st.steps)
    d = np.asarray(st.distance)[n_ok > 0] / n_ok[n_ok > 0]
    assert np.all((d >= 0.2 - 1e-12) & (d <= 0.6 + 1e-12))


def test_bad_input_names_the_field():
    x, fallen, probs, q, table = _toy(5)
    idx, w = _weights(x, fallen, "simplex")
    with pytest.raises(ValueError, match="q: expected"):
        successor_chain(GRID, idx, w, table, q[:, :2], probs, X0)
    with pytest.raises(ValueError, match="probs: expected"):
        successor_chain(GRID, idx, w, table, q, probs[:2], X0)
    with pytest.raises(ValueError, match="x0="):
        successor_chain(GRID, idx, w, table, q, probs, X0 + 5.0)
    with pytest.raises(ValueError, match="weight: expected"):
        successor_chain(GRID, idx, w[..., :2], table, q, probs, X0)
