"""The thesis's convergence rule for Fig. 5.6 (three successive MFPT checks within 5 %) and the
asynchronous VI it stops, against hand sequences and a dense eigenvalue oracle."""

import jax
import numpy as np
import pytest
from conftest import synthetic_table

from compassgait import thesis
from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.learning import (
    async_value_iteration,
    async_vi_thesis_stop,
    stable_window_end,
)

PROBS = np.array([0.1, 0.4, 0.3, 0.2])


@pytest.mark.parametrize(("values", "expected"), [
    ([100.0, 200.0, 205.0, 206.0, 300.0], 3),  # 200..206: spread 6 <= 5 % of 200
    ([100.0, 105.0, 100.0], 2),  # spread exactly 5 % of the smallest: converged
    ([100.0, 105.1, 100.0, 90.0], -1),  # 5.1 % then 16.8 %: never
    ([np.inf, np.inf, np.inf, 1.0], -1),  # an infinite MFPT has no spread
    ([1.0, 1.0], -1),  # fewer checks than the window
])
def test_stable_window_end_on_hand_sequences(values, expected):
    assert stable_window_end(values) == expected


def test_stable_window_end_refuses_bad_rule():
    with pytest.raises(ValueError, match="n_checks"):
        stable_window_end([1.0, 1.0, 1.0], n_checks=1)
    with pytest.raises(ValueError, match="rel_tol"):
        stable_window_end([1.0, 1.0, 1.0], rel_tol=1.5)


def dense_qsd_mfpt(t, policy):
    """1 / (1 - lambda2) of the policy's chain, from a dense eigen-decomposition (inf where
    lambda2 is 1 to float64: a closed class that never falls)."""
    nxt = np.asarray(t.next_index)
    s = t.n_states
    full = np.zeros((s, s))
    for i in range(s):
        for k, p in enumerate(PROBS):
            full[i, nxt[i, int(policy[i]), k]] += p
    lam = np.sort(np.abs(np.linalg.eigvals(full)))[::-1]
    gap = 1.0 - lam[1]
    return np.inf if gap < 1e-12 else 1.0 / gap


def test_stops_at_the_first_stable_window_of_dense_mfpts():
    t = synthetic_table(7, fall_prob=0.2)
    cost = robustness_cost(t)
    key = jax.random.PRNGKey(4)
    r = async_vi_thesis_stop(key, t, PROBS, cost, 2000, check_every=20)
    # the oracle: every greedy policy of the same learning run, its MFPT by a dense eigen-solve
    full = async_value_iteration(key, t, PROBS, cost, 2000, record_every=20,
                                 record_policies=True)
    dense = np.array([dense_qsd_mfpt(t, p) for p in np.asarray(full.curve_policy)])
    first = -1
    for i in range(2, dense.size):
        w = dense[i - 2:i + 1]
        if np.all(np.isfinite(w)) and w.max() - w.min() <= thesis.MFPT_STOP_REL_TOL * w.min():
            first = i
            break
    assert first >= 2, "the synthetic chain must converge within 2000 steps for this test"
    assert r.converged and r.stop_step == 20 * (first + 1)
    # MFPT ~ 28 (lambda2 ~ 0.96): eigvals accurate to ~1e-14, the MFPT to ~1e-12 relative
    np.testing.assert_allclose(r.check_mfpt, dense[:first + 1], rtol=1e-9)
    assert r.mfpt_steps == r.check_mfpt[-1]
    np.testing.assert_array_equal(r.check_steps, 20 * np.arange(1, first + 2))
    # stopping the learning there gives the same policy (the scan's prefix does not depend on
    # how long it runs on)
    short = async_value_iteration(key, t, PROBS, cost, r.stop_step, record_every=20)
    np.testing.assert_array_equal(np.asarray(short.policy), np.asarray(r.policy))


def test_never_fires_within_max_steps_reports_the_last_check():
    t = synthetic_table(3, fall_prob=0.05)
    cost = robustness_cost(t)
    # rel_tol 0: only three bit-identical MFPTs would stop it
    r = async_vi_thesis_stop(jax.random.PRNGKey(4), t, PROBS, cost, 65, check_every=20,
                             rel_tol=0.0)
    assert r.stop_step == 60 and r.check_steps.tolist() == [20, 40, 60]  # rounded down to 60
    assert r.check_mfpt.shape == (3,)
    if not r.converged:
        assert r.mfpt_steps == r.check_mfpt[-1]
    with pytest.raises(ValueError, match="max_steps"):
        async_vi_thesis_stop(jax.random.PRNGKey(0), t, PROBS, cost, 10, check_every=20)
