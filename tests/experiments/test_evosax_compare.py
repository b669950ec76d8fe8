"""optimize.fitness (the GA cost as a batched fitness) and experiments/evosax_compare."""

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import step
from compassgait.analysis.metrics import speed as speed_fn
from compassgait.experiments import evosax_compare
from compassgait.model.params import ModelParams
from compassgait.optimize import fitness, ga


def test_fitness_is_the_mean_ga_cost_over_shared_states():
    params = ModelParams(max_step_time=2.0)
    cfg = ga.GAConfig.thesis(3.0, n_test_states=2)
    key = jax.random.PRNGKey(4)
    genomes = jnp.stack([cfg.initial, cfg.initial * 1.1, cfg.upper * 2.0])  # last one clipped
    cost = np.asarray(fitness.make_fitness(params, cfg)(key, genomes))
    # oracle: each genome stepped state by state with the public step, Eq. 3.3-3.11 per step
    states = np.asarray(ga.sample_states(key, cfg.state_low, cfg.state_high, 2))
    for g, c in zip(np.clip(np.asarray(genomes), cfg.lower, cfg.upper), cost, strict=True):
        per = []
        for x in states:
            out = step(params, x, ga.genome_to_action(g, cfg.alpha_des), jnp.array([0.0]))
            spd = speed_fn(out.distance[0], out.duration[0])
            per.append(float(ga.ga_cost(out.fallen[0], out.convergence_height,
                                        out.max_backward_rate[0], out.energy[0], spd,
                                        cfg.terrain, cfg.w_energy, cfg.w_speed)))
        # same arithmetic in a different batching: float64 rounding only
        np.testing.assert_allclose(c, np.mean(per), rtol=1e-9)
    u = fitness.normalize(cfg.initial, cfg)
    np.testing.assert_allclose(fitness.denormalize(u, cfg), cfg.initial, rtol=1e-12)


def test_tiny_run_states_equal_budgets(tmp_path):
    s = evosax_compare.main(["--tiny", "--out", str(tmp_path)])
    t = evosax_compare.TINY
    assert s["budget"]["cost_evaluations_per_run"] == t["max_generations"] * t["population"]
    assert len(s["per_ratio"]) == 3
    assert (tmp_path / "convergence.png").exists()
