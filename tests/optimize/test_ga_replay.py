"""The GA loop by replay: every generation rebuilt from its documented ``fold_in(key, g)`` keys,
each child scored with direct ``step`` calls and the Eq. 3.3-3.11 cost re-implemented in NumPy.

The oracle is the algorithm's specification (module docstring of compassgait/optimize/ga.py:
children = clip(parent + std * N(0, 1)), states uniform in the box, generation g from
``split(fold_in(key, g))``, validation from ``fold_in(key, 2**31 - 1)``), not the pooled
evaluator or the vectorised cost under test.
"""

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import GAConfig, ModelParams, run_ga, step, sweep, thesis
from compassgait.control.action import Action

PARAMS = ModelParams(max_step_time=1.5)
# Same float64 step arithmetic through the pool vs direct calls, but different XLA programs
# may contract FMAs differently: states agree to ~1e-12 after ~1e3 updates (tests/test_step.py
# allows 1e-10), and costs of O(10-1000) follow. Measured agreement ~1e-13 relative; rtol
# 1e-10 still catches any wrong child, state or cost term (those move costs at O(1)).
TOL = 1e-10
GENOME_TOL = 1e-12  # clip(parent + std * noise): one rounding on entries <= 1146 (20 N m/deg)


def _action(genome, alpha):
    return Action(alpha_des=alpha, impulse=genome[0], kp=genome[1:11], kd=genome[11:21])


def _cost(out, cfg):
    """Eq. 3.3-3.11 for one step with one height (NumPy; caps as documented at 200)."""
    delta = float(cfg.terrain)
    h_c = float(out.convergence_height)
    fallen = bool(out.fallen[0])
    failed = fallen or h_c < delta
    v_back = float(out.max_backward_rate[0]) / thesis.DEG
    dist, dur = float(out.distance[0]), float(out.duration[0])
    speed = dist / dur if dur > 0 else 0.0
    c = 5.0 * np.exp(min(-25.0 * (h_c - delta), 200.0)) + 10.0 * np.exp(min(0.25 * v_back,
                                                                              200.0))
    if failed:
        return c + cfg.fall_penalty, failed, speed, float(out.energy[0]), dist
    return c + float(cfg.w_energy) * float(out.energy[0]) + float(cfg.w_speed) / speed, \
        failed, speed, float(out.energy[0]), dist


def _score(genome, states, cfg):
    heights = np.array([float(cfg.terrain)])
    rows = [_cost(step(PARAMS, np.asarray(x), _action(genome, cfg.alpha_des), heights), cfg)
            for x in states]
    return np.array(rows, dtype=float)  # [N, 5]: cost, failed, speed, energy, distance


def _replay(key, cfg, n_generations):
    parent = np.clip(np.asarray(cfg.initial), np.asarray(cfg.lower), np.asarray(cfg.upper))
    best_costs, best_genomes = [], []
    for g in range(n_generations):
        k_mut, k_state = jax.random.split(jax.random.fold_in(key, g))
        noise = np.asarray(jax.random.normal(k_mut, (cfg.n_offspring, 21), jnp.float64))
        children = np.clip(parent + noise * np.asarray(cfg.mutation_std), np.asarray(cfg.lower),
                           np.asarray(cfg.upper))
        states = np.asarray(jax.random.uniform(k_state, (cfg.n_test_states, 4), jnp.float64,
                                               minval=cfg.state_low, maxval=cfg.state_high))
        means = np.array([_score(ch, states, cfg)[:, 0].mean() for ch in children])
        best = int(np.argmin(means))
        best_costs.append(means[best])
        best_genomes.append(children[best])
        parent = children[best]
    return np.array(best_costs), np.array(best_genomes), parent


def _validation(key, genome, cfg):
    states = np.asarray(jax.random.uniform(jax.random.fold_in(key, 2**31 - 1),
                                           (cfg.n_validation, 4), jnp.float64,
                                           minval=cfg.state_low, maxval=cfg.state_high))
    s = _score(genome, states, cfg)
    ok = s[:, 1] == 0
    return dict(n_failed=int((~ok).sum()), speed_mean=s[ok, 2].mean(),
                energy_mean=s[ok, 3].mean(),
                sct_mean=(s[ok, 3] / (PARAMS.total_mass * PARAMS.gravity * s[ok, 4])).mean())


def _check(res, key, cfg, n_expected):
    assert int(res.n_generations) == n_expected
    costs, genomes, winner = _replay(key, cfg, n_expected)
    np.testing.assert_allclose(np.asarray(res.best_cost)[:n_expected], costs,
                               rtol=TOL, atol=TOL)
    np.testing.assert_allclose(np.asarray(res.best_genome)[:n_expected], genomes, rtol=1e-15,
                               atol=GENOME_TOL)
    np.testing.assert_allclose(np.asarray(res.genome), winner, rtol=1e-15, atol=GENOME_TOL)
    v = _validation(key, winner, cfg)
    assert int(res.validation.n_failed) == v["n_failed"]
    if v["n_failed"] < cfg.n_validation:
        for name in ("speed_mean", "energy_mean", "sct_mean"):
            np.testing.assert_allclose(float(getattr(res.validation, name)), v[name],
                                       rtol=TOL, err_msg=name)


# One static configuration for both tests, so run_ga and the one-run sweep share a compiled
# program. Window 1 with an effectively infinite tolerance: the convergence rule fires at
# generation index 1 (the first with a predecessor), so exactly 2 generations run.
STATIC = dict(n_offspring=4, n_test_states=2, max_generations=4, window=1, tolerance=1e9,
              n_validation=6)


def test_run_ga_replays_generation_by_generation():
    cfg = GAConfig.thesis(w_energy=3.0, **STATIC)
    key = jax.random.PRNGKey(7)
    res = run_ga(key, PARAMS, cfg)
    assert bool(res.converged)
    _check(res, key, cfg, 2)


def test_sweep_run_replays_with_its_split_key_and_weights():
    cfg = GAConfig.thesis(**STATIC)
    key = jax.random.PRNGKey(3)
    res, we, ws = sweep(key, PARAMS, cfg, [8.0], [2.0], n_seeds=1)
    np.testing.assert_array_equal(we, [8.0])
    np.testing.assert_array_equal(ws, [2.0])
    run = jax.tree_util.tree_map(lambda a: a[0], res)
    # documented: one key per (weight, seed) from split(key, R), weight major
    _check(run, jax.random.split(key, 1)[0],
           GAConfig.thesis(w_energy=8.0, w_speed=2.0, **STATIC), 2)
