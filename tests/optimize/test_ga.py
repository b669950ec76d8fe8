"""GA pieces: cost terms by hand, mutation statistics and clipping, the convergence rule, and
the vmapped GA against separate runs (tiny settings)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import thesis
from compassgait.model.params import ModelParams
from compassgait.optimize import ga

DEG = thesis.DEG


def test_cost_terms_by_hand():
    # successful step: h_c 0.02 m, v_back -10 deg/s, E 5 J, S 0.5 m/s, w_E 4, w_S 6
    c = ga.ga_cost(False, 0.02, -10 * DEG, 5.0, 0.5, 0.0, 4.0, 6.0)
    expect = 5 * np.exp(-25 * 0.02) + 10 * np.exp(0.25 * -10) + 4 * 5.0 + 6 / 0.5
    np.testing.assert_allclose(c, expect, rtol=1e-12)
    # fallen: penalty replaces the energy and speed terms (S = 0 must not give inf)
    c = ga.ga_cost(True, 0.01, 20 * DEG, 5.0, 0.0, 0.0, 4.0, 6.0)
    expect = 5 * np.exp(-25 * 0.01) + 10 * np.exp(0.25 * 20) + 500.0
    np.testing.assert_allclose(c, expect, rtol=1e-12)
    # converging below the terrain counts as a failure even without a fall
    c = ga.ga_cost(False, -0.01, -10 * DEG, 5.0, 0.5, 0.0, 4.0, 6.0)
    expect = 5 * np.exp(25 * 0.01) + 10 * np.exp(-2.5) + 500.0
    np.testing.assert_allclose(c, expect, rtol=1e-12)
    # absurd inputs stay finite (exponent cap)
    assert np.isfinite(ga.ga_cost(True, -1e3, 1e5, 0.0, 0.0, 0.0, 1.0, 1.0))


def test_mutation_statistics_and_clipping():
    key = jax.random.PRNGKey(3)
    parent = jnp.full((21,), 10.0)
    std = jnp.full((21,), 0.5)
    kids = ga.mutate(key, parent, std, jnp.zeros(21), jnp.full(21, 100.0), 4000)
    d = np.asarray(kids - parent)
    # 4000 x 21 samples: mean error ~ 0.5/sqrt(84000) ~ 0.002; allow 5 sigma
    assert abs(d.mean()) < 0.01
    np.testing.assert_allclose(d.std(), 0.5, rtol=0.02)
    clipped = ga.mutate(key, jnp.zeros(21), jnp.full(21, 1.0), jnp.zeros(21), jnp.full(21, 0.3),
                        500)
    c = np.asarray(clipped)
    assert c.min() >= 0.0 and c.max() <= 0.3
    # about half the draws are negative and land exactly on the lower bound
    assert 0.4 < np.mean(c == 0.0) < 0.6


def test_thesis_config_units():
    cfg = ga.GAConfig.thesis(3.0)
    assert float(cfg.w_speed) == pytest.approx(7.0)
    np.testing.assert_allclose(cfg.initial[ga.KP_SLICE], 5.0 * thesis.PER_DEG_TO_SI)
    np.testing.assert_allclose(cfg.upper[ga.KD_SLICE], 5.0 * thesis.PER_DEG_TO_SI)
    np.testing.assert_allclose(cfg.mutation_std[0], 0.125)
    np.testing.assert_allclose(cfg.state_low[2], -61 * DEG)
    with pytest.raises(ValueError, match="n_offspring"):
        ga.GAConfig.thesis(3.0, n_offspring=0)
    with pytest.raises(ValueError, match="w_energy"):
        ga.GAConfig.thesis(-1.0)


def test_convergence_rule_on_synthetic_costs():
    # strictly decreasing by 2 per generation: never within 1.0 of the previous one
    assert ga.first_convergence(np.arange(40.0, 0, -2.0)) == -1
    # drops, then flat with jitter < 1: fires once ten previous generations are all close
    costs = np.concatenate([np.array([100.0, 80.0, 60.0]), 50 + 0.3 * np.sin(np.arange(20))])
    # generation 3 is the first flat one; 10 more flat ones are needed -> generation 13
    assert ga.first_convergence(costs) == 13
    # a single outlier inside the window delays it
    costs2 = costs.copy()
    costs2[8] = 52.0
    assert ga.first_convergence(costs2) == 19
    assert ga.first_convergence(costs, window=3) == 6


TINY = dict(n_offspring=3, n_test_states=2, max_generations=4, n_validation=4, window=1,
            tolerance=1.0)
# run 0 has no energy/speed terms (cost ~ C_tf + C_fb, moves < 1 per generation: converges at
# generation 1); run 1 has large weights (cost ~ 10 E, moves > 1: runs to the cap of 4)
WEIGHTS_E, WEIGHTS_S = np.array([0.0, 10.0]), np.array([0.0, 10.0])


@pytest.fixture(scope="module")
def batch():
    params = ModelParams(max_step_time=1.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    cfg = ga.GAConfig.thesis(5.0, **TINY)
    return params, keys, cfg, ga.run_many(params, keys, WEIGHTS_E, WEIGHTS_S, cfg)


def test_vmapped_runs_equal_separate_runs(batch):
    params, keys, cfg, res = batch
    for r in range(2):
        single = ga.run_ga(params, keys[r], ga.GAConfig.thesis(WEIGHTS_E[r], WEIGHTS_S[r],
                                                               **TINY))
        np.testing.assert_allclose(res.best_cost[r], single.best_cost, rtol=1e-10)
        np.testing.assert_allclose(res.genome[r], single.genome, rtol=1e-10)
        np.testing.assert_allclose(res.validation.speed_mean[r], single.validation.speed_mean,
                                   rtol=1e-10)
        assert int(res.n_generations[r]) == int(single.n_generations)
    assert res.best_genome.shape == (2, 4, 21)
    assert np.all(np.asarray(res.best_genome) >= np.asarray(cfg.lower) - 1e-12)
    assert np.all(np.isfinite(np.asarray(res.best_cost)))


def test_runs_of_different_length_batch(batch):
    _, _, _, res = batch
    n = np.asarray(res.n_generations)
    assert n[0] < n[1]
    for r in range(2):
        valid = np.asarray(res.generation_valid[r])
        assert valid.sum() == n[r] and np.all(valid[: n[r]])
        # padding repeats the last valid generation
        np.testing.assert_allclose(res.best_cost[r, n[r]:], res.best_cost[r, n[r] - 1])
    assert bool(res.converged[0])


def test_sweep_weights():
    we, ws = ga.sweep_weights(10.0, 1 / 43, 5)
    np.testing.assert_allclose(we + ws, 10.0)
    np.testing.assert_allclose(we[0] / ws[0], 10.0)
    np.testing.assert_allclose(we[-1] / ws[-1], 1 / 43)
