"""evosax CMA-ES beside the thesis's GA on the same cost (Eq. 3.3-3.11) and the same budget.

For each of 3 energy:speed weight ratios and ``n_seeds`` seeds, both optimisers get exactly
``max_generations x population`` cost evaluations (one evaluation = one genome scored on
``n_test_states`` states drawn from the Table 3.2 box, new states every generation, as the
GA does):

* the GA (``compassgait.optimize.ga``, Table 3.1 settings, ``n_offspring = population``) with
  its convergence rule switched off (``tolerance = 0``) so that it spends the whole budget;
* evosax CMA-ES (population ``population``) on :func:`compassgait.optimize.fitness.ga_fitness`
  in unit-box coordinates (genomes clipped to the Table 3.1 box), started at the GA's
  initial genome with ``std_init`` in unit-box units.

Steps-to-converge is the thesis's rule (best generation cost within ``tolerance`` = 1.0 of
each of the previous 10) applied to each history after the fact, so both sides are judged by
the same rule. The final point (GA: last parent; CMA-ES: the best-of-run solution, as evosax
reports it) is validated by ``compassgait.optimize.ga.validate`` on ``n_validation`` fresh
states and scored by the same cost on one common set of states.

All runs of each optimiser are one jitted call (vmap over weights x seeds). Writes
``convergence.png``, ``summary.json``, ``config.json``.

    python experiments/evosax_compare.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import numpy as np

from compassgait.experiments._beyond import parse
from compassgait.io import write_json
from compassgait.model.params import ModelParams
from compassgait.optimize import fitness as fit
from compassgait.optimize import ga

CONFIG = {
    "seed": 0,
    "ratios": [10.0, 1.0, 1.0 / 43.0],
    "n_seeds": 3,
    "population": 50,
    "max_generations": 100,
    "n_test_states": 3,
    "n_validation": 500,
    "std_init": 0.1,
    "max_step_time_s": 5.0,
}
QUICK = {"n_seeds": 2, "max_generations": 40, "n_test_states": 2, "n_validation": 100,
         "max_step_time_s": 2.0}
TINY = {"n_seeds": 1, "population": 6, "max_generations": 3, "n_test_states": 1,
        "n_validation": 4, "max_step_time_s": 1.5}
"""Seconds-long settings on top of QUICK (``--tiny``: tests; numbers meaningless)."""

CONVERGENCE_WINDOW, CONVERGENCE_TOL = 10, 1.0
"""The thesis's GA convergence rule (window of generations, cost tolerance)."""


def _cma_runs(params, keys, configs, population: int, generations: int, std_init: float):
    """All CMA-ES runs in one jitted call: keys [R], configs with leading [R]. Returns
    (best-of-generation cost [R, G], best-so-far solution [R, 21] (SI), its cost)."""
    import jax
    import jax.numpy as jnp
    from evosax.algorithms import CMA_ES

    dummy = jnp.zeros(configs.initial.shape[-1])
    es = CMA_ES(population_size=population, solution=dummy)
    es_params = es.default_params.replace(std_init=jnp.asarray(std_init))

    def one(key, cfg):
        mean0 = fit.normalize(jnp.clip(cfg.initial, cfg.lower, cfg.upper), cfg)
        k_init, k_run = jax.random.split(jax.random.fold_in(key, 1))
        state = es.init(k_init, mean0, es_params)

        def gen(state, g):
            k_ask, k_tell = jax.random.split(jax.random.fold_in(k_run, g))
            pop, state = es.ask(k_ask, state, es_params)
            # same state stream as the GA: generation g's states from fold_in(key, g)
            _, k_states = jax.random.split(jax.random.fold_in(key, g))
            cost = fit.ga_fitness(k_states, params, fit.denormalize(pop, cfg), cfg)
            state, _ = es.tell(k_tell, pop, cost, state, es_params)
            return state, jnp.min(cost)

        state, best = jax.lax.scan(gen, state, jnp.arange(generations))
        sol = jnp.clip(fit.denormalize(state.best_solution, cfg), cfg.lower, cfg.upper)
        return best, sol, state.best_fitness

    return jax.jit(jax.vmap(one))(keys, configs)


def _side(hist, v, c, i: int, P: int) -> dict:
    """One optimiser's run i: generations and evaluations to converge, its winner's
    validation cost and validation numbers."""
    sg = ga.first_convergence(hist[i], CONVERGENCE_WINDOW, CONVERGENCE_TOL)
    return {"generations_to_converge": sg,
            "evaluations_to_converge": (sg + 1) * P if sg >= 0 else None,
            "final_cost_validation": float(c[i]),
            "validated": bool(v.validated[i]), "n_failed": int(v.n_failed[i]),
            "speed": float(v.speed_mean[i]), "sct": float(v.sct_mean[i]),
            "energy_j": float(v.energy_mean[i])}


def _runs(we, ws, S: int, P: int, ga_side, cma_side) -> list:
    """One row per run (ratio x seed): both optimisers' :func:`_side` (each side given as
    (best-cost history [R, G], validation, validation cost [R]))."""
    return [{"ratio": float(we[i] / ws[i]), "w_energy": float(we[i]), "w_speed": float(ws[i]),
             "seed": int(i % S), "ga": _side(*ga_side, i, P), "cma_es": _side(*cma_side, i, P)}
            for i in range(we.size)]


def _per_ratio(rows: list, r, S: int) -> list:
    """Medians over each ratio's seeds, and how many runs converged."""
    per_ratio = []
    for j, rr in enumerate(r):
        sel = rows[j * S:(j + 1) * S]

        def agg(side, field, sel=sel):
            vals = [s[side][field] for s in sel if s[side][field] is not None
                    and s[side][field] != -1]
            return float(np.median(vals)) if vals else None

        per_ratio.append({
            "ratio": float(rr),
            **{f"{side}_{f}": agg(side, f) for side in ("ga", "cma_es")
               for f in ("final_cost_validation", "generations_to_converge", "speed", "sct")},
            "ga_converged_runs": sum(s["ga"]["generations_to_converge"] >= 0 for s in sel),
            "cma_converged_runs": sum(s["cma_es"]["generations_to_converge"] >= 0 for s in sel),
        })
    return per_ratio


def _figure(path, plt, r, S: int, P: int, ga_hist, cma_hist) -> None:
    """Best cost per generation against cost evaluations, one panel per ratio."""
    G = ga_hist.shape[1]
    fig, axes = plt.subplots(1, len(r), figsize=(4 * len(r), 3.2), squeeze=False)
    for j, rr in enumerate(r):
        ax = axes[0, j]
        for i in range(j * S, (j + 1) * S):
            ax.plot(np.arange(1, G + 1) * P, ga_hist[i], "C0", alpha=0.7,
                    label="GA" if i == j * S else None)
            ax.plot(np.arange(1, G + 1) * P, cma_hist[i], "C1", alpha=0.7,
                    label="CMA-ES (evosax)" if i == j * S else None)
        ax.set_yscale("log")
        ax.set_title(f"w_E:w_S = {rr:.3g}")
        ax.set_xlabel("cost evaluations")
        ax.set_ylabel("best cost of generation")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    """Run the experiment (``--tiny``: the TINY settings, for tests)."""
    cfg, out_dir = parse("evosax_compare", __doc__, CONFIG, QUICK, TINY, argv)
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = ModelParams(max_step_time=cfg["max_step_time_s"])
    P, G = int(cfg["population"]), int(cfg["max_generations"])
    gcfg = ga.GAConfig.thesis(5.0, n_offspring=P, max_generations=G,
                              n_test_states=cfg["n_test_states"],
                              n_validation=cfg["n_validation"], tolerance=0.0)
    r = np.asarray(cfg["ratios"], np.float64)
    we1, ws1 = ga.WEIGHT_SUM * r / (1 + r), ga.WEIGHT_SUM / (1 + r)
    S = int(cfg["n_seeds"])
    we, ws = np.repeat(we1, S), np.repeat(ws1, S)
    keys = jax.random.split(jax.random.PRNGKey(cfg["seed"]), we.size)
    configs = ga.stack_configs(gcfg, we, ws)
    budget = G * P

    t0 = time.perf_counter()
    res = ga.run_many(keys, params, we, ws, gcfg)
    jax.block_until_ready(res)
    t_ga = time.perf_counter() - t0
    t0 = time.perf_counter()
    cma_best, cma_sol, cma_fit = _cma_runs(params, keys, configs, P, G, cfg["std_init"])
    jax.block_until_ready(cma_sol)
    t_cma = time.perf_counter() - t0

    # common final scoring: the same validation states for both winners of a run
    vkeys = jax.vmap(lambda k: jax.random.fold_in(k, ga.VALIDATION_STREAM))(keys)
    val = jax.jit(jax.vmap(lambda k, g, c: ga.validate(k, params, g, c)))
    v_ga, v_cma = val(vkeys, res.genome, configs), val(vkeys, cma_sol, configs)
    score = jax.jit(jax.vmap(lambda k, g, c: fit.ga_fitness(
        k, params, g[None], eqx_replace_n(c, cfg["n_validation"]))[0]))
    c_ga, c_cma = score(vkeys, res.genome, configs), score(vkeys, cma_sol, configs)

    ga_hist, cma_hist = np.asarray(res.best_cost), np.asarray(cma_best)
    rows = _runs(we, ws, S, P, (ga_hist, v_ga, c_ga), (cma_hist, v_cma, c_cma))
    per_ratio = _per_ratio(rows, r, S)
    _figure(out_dir / "convergence.png", plt, r, S, P, ga_hist, cma_hist)

    summary = {
        "quick": cfg["quick"],
        "budget": {"cost_evaluations_per_run": budget, "generations": G, "population": P,
                   "states_per_evaluation": cfg["n_test_states"],
                   "steps_simulated_per_run": budget * cfg["n_test_states"],
                   "note": "identical for the GA and CMA-ES"},
        "convergence_rule": {"window": CONVERGENCE_WINDOW, "tolerance": CONVERGENCE_TOL},
        "wall_s": {"ga": t_ga, "cma_es": t_cma},
        "per_ratio": per_ratio, "runs": rows,
    }
    write_json(out_dir / "summary.json", summary)
    print(f"[evosax_compare] budget {budget} cost evaluations per run "
          f"({G} generations x {P}) on both sides; GA {t_ga:.1f} s, CMA-ES {t_cma:.1f} s")
    for p in per_ratio:
        print(f"  ratio {p['ratio']:.3g}: final cost GA {p['ga_final_cost_validation']:.4g} "
              f"vs CMA-ES {p['cma_es_final_cost_validation']:.4g}; generations to converge "
              f"GA {p['ga_generations_to_converge']} vs CMA-ES "
              f"{p['cma_es_generations_to_converge']}")
    return summary


def eqx_replace_n(config, n: int):
    """``config`` with ``n_test_states = n`` (static field; the final scoring's state count)."""
    import dataclasses

    return dataclasses.replace(config, n_test_states=int(n))


__all__ = ["CONFIG", "QUICK", "TINY", "main"]
