"""MFPT edges against dense linear algebra and graph reachability written here in NumPy.

- Per-state expected steps to the fall are finite exactly on the states that cannot reach a
  never-falling class (then the fall is certain), and there equal the dense solve of
  (I - Q) m = 1 restricted to those states.
- The quasi-stationary distribution is the left Perron vector: nu Q = lambda2 nu.
"""

import jax.numpy as jnp
import numpy as np

import compassgait as cg

GRID = cg.Grid(*(np.arange(n, dtype=float) for n in (2, 2, 2, 3)))  # 24 grid states + fall
S = GRID.n_states
PROBS = np.array([0.15, 0.35, 0.3, 0.2])


def _table(next_pi):
    """One-action table whose chain is next_pi [S, K] (row 0 = the fall state)."""
    nxt = np.asarray(next_pi, np.int32)[:, None, :]
    z = np.where(nxt == 0, 0.0, 0.4)
    return cg.TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(z),
                              duration=jnp.asarray(z), energy=jnp.asarray(z),
                              fallen=jnp.asarray(nxt == 0),
                              heights=jnp.array([0.01, 0.0, -0.01, -0.02]), grid=GRID)


def _dense(next_pi, probs):
    """Q [N, N] over the grid states (fall state dropped) and one-step fall probability f."""
    n = next_pi.shape[0] - 1
    q = np.zeros((n, n))
    f = np.zeros(n)
    for i in range(n):
        for k, p in enumerate(probs):
            j = next_pi[i + 1, k]
            if j == 0:
                f[i] += p
            else:
                q[i, j - 1] += p
    return q, f


def _reach(q):
    """reach[i, j]: j reachable from i in >= 0 steps (boolean transitive closure)."""
    r = (q > 0) | np.eye(q.shape[0], dtype=bool)
    for _ in range(int(np.ceil(np.log2(q.shape[0]))) + 1):
        r = r | ((r.astype(int) @ r.astype(int)) > 0)
    return r


def _random_chain(seed, fall_prob):
    rng = np.random.default_rng(seed)
    nxt = rng.integers(1, S, size=(S, PROBS.size))
    nxt[rng.random(nxt.shape) < fall_prob] = 0
    nxt[0] = 0
    return nxt


def test_per_state_mfpt_finite_exactly_where_the_trap_is_unreachable():
    nxt = _random_chain(4, 0.3)
    nxt[5] = [6, 6, 6, 6]  # {5, 6}: a closed class that never falls
    nxt[6] = [5, 5, 6, 5]
    nxt[9] = 9  # a second trap: a never-falling self-loop
    nxt[11] = [9, 0, 12, 0]  # may fall, may be trapped
    # keep part of the chain away from the traps: states 13..18 only move among themselves
    # (with falls), so they must come out finite
    rng = np.random.default_rng(5)
    for s in range(13, 19):
        nxt[s] = np.where(rng.random(4) < 0.3, 0, rng.integers(13, 19, 4))
        nxt[s, 0] = 0  # every one of them can fall
    r = cg.mfpt(_table(nxt), PROBS, np.zeros(S, np.int32))
    per = np.asarray(r.per_state)
    q, f = _dense(nxt, PROBS)
    reach = _reach(q)
    never = ~np.any(reach & (f > 0)[None, :], axis=1)  # cannot reach any falling state
    reaches_trap = np.any(reach & never[None, :], axis=1)
    assert never[4] and never[5] and never[8] and reaches_trap[10]  # grid index = state - 1
    assert (~reaches_trap).sum() >= 6 and reaches_trap.sum() >= 4  # both kinds present
    np.testing.assert_array_equal(np.isfinite(per[1:]), ~reaches_trap)
    fin = np.flatnonzero(~reaches_trap)
    m = np.linalg.solve(np.eye(fin.size) - q[np.ix_(fin, fin)], np.ones(fin.size))
    # well-conditioned solves (fall probability >= 0.15 per step nearby): rounding ~1e-14.
    np.testing.assert_allclose(per[1:][fin], m, rtol=1e-10)
    assert per[0] == 0.0
    assert np.isinf(float(r.mfpt)) and float(r.lambda2) == 1.0


def test_quasi_stationary_distribution_is_the_left_perron_vector():
    nxt = _random_chain(8, 0.05)  # every state can reach a fall; lambda2 ~ 0.9
    r = cg.mfpt(_table(nxt), PROBS, np.zeros(S, np.int32))
    q, f = _dense(nxt, PROBS)
    nu = np.asarray(r.qsd)[1:]
    lam2 = float(r.lambda2)
    assert float(r.qsd[0]) == 0.0 and np.all(nu >= 0) and abs(nu.sum() - 1.0) < 1e-12
    # inverse iteration to an L1 change < 1e-14 on O(1/N) entries: residual at rounding.
    assert np.max(np.abs(nu @ q - lam2 * nu)) < 1e-12
    # lambda2 is Q's spectral radius (dense eigenvalues accurate to ~1e-14 at lambda2 ~ 0.9)
    assert abs(lam2 - np.max(np.abs(np.linalg.eigvals(q)))) < 1e-12
    assert abs(float(r.one_minus_lambda2) - nu @ f) < 1e-15
    assert 0.5 < lam2 < 1.0
