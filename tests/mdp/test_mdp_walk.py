"""Walks on the chain: Monte Carlo MFPT against the linear-algebra MFPT."""

import jax
import numpy as np
import pytest
from conftest import synthetic_table

from compassgait.mdp.mfpt import mfpt
from compassgait.mdp.walk import monte_carlo_mfpt, walk


def test_monte_carlo_matches_expected_steps():
    t = synthetic_table(5, fall_prob=0.1)
    probs = np.array([0.1, 0.4, 0.3, 0.2])
    policy = np.zeros(t.n_states, np.int32)
    ref = mfpt(t, probs, policy)
    start = 3
    w = walk(jax.random.PRNGKey(0), t, probs, policy, start, 5_000, 400)
    mean, se = monte_carlo_mfpt(w)
    # expected steps ~10; 5k walkers: standard error ~0.14; allow 5 standard errors
    assert abs(mean - float(ref.per_state[start])) < 5 * se
    # starting from the quasi-stationary distribution the mean is exactly 1/(1 - lambda2)
    qsd = np.asarray(ref.qsd)
    starts = np.random.default_rng(0).choice(t.n_states, size=5_000, p=qsd)
    wq = walk(jax.random.PRNGKey(1), t, probs, policy, starts, 5_000, 400)
    mean_q, se_q = monte_carlo_mfpt(wq)
    assert abs(mean_q - float(ref.mfpt)) < 5 * se_q


def test_distance_is_sum_of_successful_steps():
    t = synthetic_table(6, fall_prob=0.2)
    probs = np.array([0.25, 0.25, 0.25, 0.25])
    policy = np.ones(t.n_states, np.int32)
    w = walk(jax.random.PRNGKey(2), t, probs, policy, 1, 500, 200)
    steps = np.asarray(w.steps)
    dist = np.asarray(w.distance)
    # every successful step in the synthetic table covers 0.2..0.6 m
    succ = steps - np.asarray(w.fell)
    assert np.all(dist >= 0.2 * succ - 1e-12) and np.all(dist <= 0.6 * succ + 1e-12)
    assert np.all(np.asarray(w.final_state)[np.asarray(w.fell)] == 0)


def test_censoring_is_reported():
    t = synthetic_table(7, fall_prob=0.01)
    w = walk(jax.random.PRNGKey(0), t, np.full(4, 0.25), np.zeros(t.n_states, np.int32), 1,
             100, 3)
    assert not np.all(np.asarray(w.fell)) and np.all(np.asarray(w.steps) <= 3)
    with pytest.raises(ValueError, match="max_steps"):
        monte_carlo_mfpt(w)
    with pytest.raises(ValueError, match="start"):
        walk(jax.random.PRNGKey(0), t, np.full(4, 0.25), np.zeros(t.n_states, np.int32), 0,
             10, 3)
