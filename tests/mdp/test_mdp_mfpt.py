"""MFPT: quasi-stationary method against dense eigenvalues / solves; extreme chains."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import synthetic_table

from compassgait import terrain
from compassgait.mdp import Grid, TransitionTable
from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.mfpt import chain_matrices, mfpt, policy_chain
from compassgait.mdp.value_iteration import value_iteration


def dense_reference(t, probs, policy):
    nxt = np.asarray(policy_chain(np.asarray(t.next_index), probs, np.asarray(policy)))
    s = t.n_states
    full = np.zeros((s, s))
    for i in range(s):
        for k, p in enumerate(probs):
            full[i, nxt[i, k]] += p
    q = full[1:, 1:]
    lam = np.sort(np.abs(np.linalg.eigvals(full)))[::-1]
    m = np.linalg.solve(np.eye(s - 1) - q, np.ones(s - 1))
    return lam[1], m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mfpt_matches_dense_eigen_and_solve(seed):
    t = synthetic_table(seed, fall_prob=0.08)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    policy = np.random.default_rng(seed).integers(0, t.n_actions, t.n_states)
    r = mfpt(t, probs, policy)
    lam2, m = dense_reference(t, probs, policy)
    # lambda2 ~ 0.9: dense eig is accurate to ~1e-14 absolute here
    np.testing.assert_allclose(float(r.lambda2), lam2, atol=1e-12)
    np.testing.assert_allclose(float(r.mfpt), 1.0 / (1.0 - lam2), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(r.per_state)[1:], m, rtol=1e-10)
    assert float(r.per_state[0]) == 0.0
    qsd = np.asarray(r.qsd)
    assert abs(qsd.sum() - 1) < 1e-12 and np.all(qsd >= 0)


def _leaky_chain(eps: float, n_states_axis=(2, 2, 2, 2)):
    """Every grid state moves to a random grid state w.p. 1 - eps and falls w.p. eps."""
    grid = Grid(*(np.arange(n, dtype=float) for n in n_states_axis))
    s = grid.n_states
    rng = np.random.default_rng(0)
    nxt = np.zeros((s, 1, 3), np.int32)
    nxt[1:, 0, :2] = rng.integers(1, s, (s - 1, 2))
    nxt[1:, 0, 2] = 0
    z = np.zeros(nxt.shape)
    t = TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(z),
                        duration=jnp.asarray(z), energy=jnp.asarray(z),
                        fallen=jnp.asarray(nxt == 0), heights=jnp.array([0.01, 0.0, -0.01]),
                        grid=grid)
    probs = np.array([0.5 * (1 - eps), 0.5 * (1 - eps), eps])
    return t, probs


@pytest.mark.parametrize("eps", [1e-3, 1e-11, 1e-13])
def test_mfpt_accurate_near_lambda2_one(eps):
    """Fall probability eps from every state: MFPT = 1/eps exactly, lambda2 = 1 - eps."""
    t, probs = _leaky_chain(eps)
    r = mfpt(t, probs, np.zeros(t.n_states, np.int32))
    # QSD identity: 1 - lambda2 = sum nu_i f_i = eps; only rounding of eps * (1 - ...) remains
    np.testing.assert_allclose(float(r.one_minus_lambda2), eps, rtol=1e-9)
    np.testing.assert_allclose(float(r.mfpt), 1.0 / eps, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(r.per_state)[1:], 1.0 / eps, rtol=1e-6)
    if eps < 1e-10:
        assert float(r.mfpt) > 1e10
        # a dense eigen solver cannot resolve 1 - lambda2 here (only ~1e-16 absolute)
        lam2, _ = dense_reference(t, probs, np.zeros(t.n_states, np.int32))
        assert abs(lam2 - (1 - eps)) < 1e-12


def test_never_falling_class_gives_infinite_mfpt():
    t, probs = _leaky_chain(1e-3)
    nxt = np.asarray(t.next_index).copy()
    nxt[5, 0, :] = 5  # state 5 is a trap: it never falls
    nxt[6, 0, :] = [5, 7, 0]  # state 6 may fall or be trapped
    t = TransitionTable(next_index=jnp.asarray(nxt), distance=t.distance, duration=t.duration,
                        energy=t.energy, fallen=jnp.asarray(nxt == 0), heights=t.heights,
                        grid=t.grid)
    r = mfpt(t, probs, np.zeros(t.n_states, np.int32))
    assert np.isinf(float(r.mfpt)) and float(r.lambda2) == 1.0
    per = np.asarray(r.per_state)
    assert np.isinf(per[5]) and np.isinf(per[6])
    # Finite exactly on the states that cannot reach the trap (dense reachability), and
    # there equal to the dense solve of (I - Q) m = 1 (well conditioned: rounding, 1e-10).
    q = chain_matrices(nxt[:, 0, :], probs)[0].toarray()
    reach = (q > 0) | np.eye(q.shape[0], dtype=bool)
    for _ in range(6):
        reach = reach | ((reach.astype(int) @ reach.astype(int)) > 0)
    fin = ~reach[:, 4]  # grid index 4 = state 5, the trap
    # (this chain's random successors let every grid state reach the trap, so all are
    # infinite; tests/mdp/test_mfpt_edges.py covers a chain with both kinds)
    np.testing.assert_array_equal(np.isfinite(per[1:]), fin)
    idx = np.flatnonzero(fin)
    if idx.size:
        m = np.linalg.solve(np.eye(idx.size) - q[np.ix_(idx, idx)], np.ones(idx.size))
        np.testing.assert_allclose(per[1:][idx], m, rtol=1e-10)


class MfptVmapVariantsTest(chex.TestCase):
    """VI + MFPT vmapped over sigma, jitted and not (chex variants), against a loop."""

    @pytest.fixture(autouse=True)
    def _tiny(self, tiny_table):
        self.tiny_table = tiny_table

    @chex.variants(with_jit=True, without_jit=True)
    def test_mfpt_vmaps_over_sigma(self):
        tiny_table = self.tiny_table
        h = tiny_table.heights
        cost = robustness_cost(tiny_table)
        sigmas = jnp.array([0.005, 0.015])

        def one(sig):
            p = terrain.gaussian_probs(sig, h)
            return mfpt(tiny_table, p, value_iteration(tiny_table, p, cost).policy).mfpt

        batch = np.asarray(self.variant(jax.vmap(one))(sigmas))
        chex.assert_shape(batch, (2,))
        for i, s in enumerate(np.asarray(sigmas)):
            p = terrain.gaussian(s, np.asarray(h))
            single = float(mfpt(tiny_table, p, value_iteration(tiny_table, p, cost).policy).mfpt)
            np.testing.assert_allclose(batch[i], single, rtol=1e-9)


def test_bad_policy():
    t = synthetic_table(0)
    with pytest.raises(ValueError, match="policy"):
        mfpt(t, np.full(4, 0.25), np.zeros(3, np.int32))
    with pytest.raises(ValueError, match="action indices"):
        mfpt(t, np.full(4, 0.25), np.full(t.n_states, 7))
