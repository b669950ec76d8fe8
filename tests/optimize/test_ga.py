"""GA pieces: cost terms by hand, mutation statistics and clipping, the convergence rule, and
the pooled GA driver against the vmapped per-example core (tiny settings)."""

import chex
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
# The pooled evaluator and a vmap of step_unchecked run the same float64 arithmetic, but XLA
# fuses (and contracts into FMAs) differently, so energies, convergence heights and rates can
# differ in the last bit or two (measured: <= 7e-15 J, 4e-16 rad/s; tests/test_step.py uses
# the same argument). Every decision must agree exactly: the children are the same bits
# (same keys), so the selected genomes, generation counts, flags and failure counts are
# compared with ==, and the float records with a relative 1e-12 (>> ulp, << any cost gap).
RTOL = 1e-12


@pytest.fixture(scope="module")
def batch():
    params = ModelParams(max_step_time=1.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    cfg = ga.GAConfig.thesis(5.0, **TINY)
    return params, keys, cfg, ga.run_many(keys, params, WEIGHTS_E, WEIGHTS_S, cfg)


def _assert_same_runs(a, b):
    for name in ("best_genome", "genome", "n_generations", "converged", "generation_valid",
                 "updates"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    np.testing.assert_array_equal(a.validation.n_failed, b.validation.n_failed)
    for name in ("best_cost", "best_speed", "best_energy", "best_failed_fraction"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=RTOL, atol=0,
                                   err_msg=name)
    for x, y in zip(jax.tree_util.tree_leaves(a.validation),
                    jax.tree_util.tree_leaves(b.validation)):
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=RTOL,
                                   atol=1e-15)


def test_pooled_runs_equal_vmapped_core(batch):
    """run_many (pooled generations) == jit(vmap(run_ga_unchecked)) (the vmapped-step core)."""
    params, keys, cfg, res = batch
    configs = ga.stack_configs(cfg, WEIGHTS_E, WEIGHTS_S)
    ref = jax.jit(jax.vmap(ga.run_ga_unchecked, in_axes=(0, None, 0)))(keys, params, configs)
    _assert_same_runs(res, ref)
    chex.assert_shape(res.best_genome, (2, 4, 21))
    assert np.all(np.asarray(res.best_genome) >= np.asarray(cfg.lower) - 1e-12)
    chex.assert_tree_all_finite(res.best_cost)


def test_runs_do_not_interact(batch):
    """A run's result does not depend on the other runs of its batch (here: their order)."""
    params, keys, cfg, res = batch
    flipped = ga.run_many(keys[::-1], params, WEIGHTS_E[::-1], WEIGHTS_S[::-1], cfg)
    _assert_same_runs(res, jax.tree_util.tree_map(lambda a: a[::-1], flipped))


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
    # throughput accounting: each step needs >= 1 update, and at most max_updates
    steps = n * TINY["n_offspring"] * TINY["n_test_states"] + TINY["n_validation"]
    upd = np.asarray(res.updates)
    assert np.all(upd >= steps) and np.all(upd <= steps * 1000)


def test_run_ga_checks_devices(batch):
    params, keys, cfg, _ = batch
    with pytest.raises(ValueError, match="devices"):
        ga.run_ga(keys[0], params, cfg, devices=len(jax.devices()) + 1)
    with pytest.raises(ValueError, match="keys"):
        ga.run_many(keys[:1], params, WEIGHTS_E, WEIGHTS_S, cfg)


def test_run_models_equals_run_many_per_model(batch):
    """run_models (lax.map over stacked models, pooled runs) == run_many per model; the models
    differ (leg mass 2 vs 1 kg), so a model axis mixed up with the run axis would show."""
    from compassgait.model.params import stack_params

    params, keys, cfg, res = batch
    other = ModelParams(max_step_time=1.0, leg_mass=1.0)
    out = ga.run_models(keys, stack_params([params, other]), WEIGHTS_E, WEIGHTS_S, cfg)
    chex.assert_shape(out.genome, (2, 2, 21))
    _assert_same_runs(jax.tree_util.tree_map(lambda a: a[0], out), res)
    ref_other = ga.run_many(keys, other, WEIGHTS_E, WEIGHTS_S, cfg)
    _assert_same_runs(jax.tree_util.tree_map(lambda a: a[1], out), ref_other)
    assert not np.array_equal(np.asarray(out.best_cost[0]), np.asarray(out.best_cost[1]))
    with pytest.raises(ValueError, match="stacked ModelParams"):
        ga.run_models(keys, params, WEIGHTS_E, WEIGHTS_S, cfg)


def test_sweep_weights():
    we, ws = ga.sweep_weights(10.0, 1 / 43, 5)
    np.testing.assert_allclose(we + ws, 10.0)
    np.testing.assert_allclose(we[0] / ws[0], 10.0)
    np.testing.assert_allclose(we[-1] / ws[-1], 1 / 43)
