"""Optimisation throughput: one GA run to convergence, the 55-point GA sweep as one vmapped call,
and one 64-probe tuner descent (Table 4.1), float64, thesis settings (50 offspring, 3 test states
per generation, <= 100 generations, 500 validation states; max_step_time 5 s).

Prints a table and writes JSON (``--json PATH``): wall and compile seconds, steps simulated and
steps per second for each piece. The thesis needed ~20 minutes per GA point (one point ~ one
GA run). ``--quick`` uses an 11-run sweep and a 5-iteration descent.

    python benchmarks/optimize_throughput.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from compassgait import thesis  # noqa: E402
from compassgait.io import write_json  # noqa: E402
from compassgait.model.params import ModelParams  # noqa: E402
from compassgait.optimize import ga, tuner  # noqa: E402

THESIS_MINUTES_PER_GA_POINT = 20.0


def ga_steps(res, cfg: ga.GAConfig) -> int:
    """Steps simulated by GA run(s): generations x offspring x test states + validation."""
    n = np.asarray(res.n_generations)
    return int(n.sum() * cfg.n_offspring * cfg.n_test_states + n.size * cfg.n_validation)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(out)
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    params = ModelParams()
    cfg = ga.GAConfig.thesis(5.0)
    rows = {}

    key = jax.random.PRNGKey(0)
    _, t_first = timed(lambda: ga.run_ga(params, key, cfg))
    res, t = timed(lambda: ga.run_ga(params, jax.random.PRNGKey(1), cfg))
    s = ga_steps(res, cfg)
    rows["ga_single_run"] = {"wall_s": t, "compile_plus_run_s": t_first, "steps": s,
                             "steps_per_s": s / t, "generations": int(res.n_generations),
                             "speedup_vs_thesis_point": THESIS_MINUTES_PER_GA_POINT * 60 / t}

    n_ratios, n_seeds = (11, 1) if args.quick else (11, 5)
    we, ws = ga.sweep_weights(n_ratios=n_ratios)
    # one call, timed once (it includes its compile, ~ the single run's compile_plus_run_s
    # minus wall_s; running it twice would double the benchmark's length)
    (res, _, _), t = timed(lambda: ga.sweep(params, jax.random.PRNGKey(2), cfg, we, ws,
                                            n_seeds))
    s = ga_steps(res, cfg)
    rows["ga_sweep"] = {"runs": n_ratios * n_seeds, "wall_s": t, "includes_compile": True,
                        "steps": s, "steps_per_s": s / t,
                        "max_generations_run": int(np.max(res.n_generations)),
                        "seconds_per_point": t / (n_ratios * n_seeds),
                        "thesis_seconds_per_point": THESIS_MINUTES_PER_GA_POINT * 60}

    tab = thesis.TABLE_4_1
    x = thesis.state_si(tab["state"])
    alpha = tab["alpha_des_deg"] * thesis.DEG
    iters = 5 if args.quick else 50
    tuner.descend(params, x, alpha, 0.0, max_iterations=1)  # compile
    d = tuner.descend(params, x, alpha, 0.0, max_iterations=iters)
    rows["tuner_descent"] = {"wall_s": d.wall_s, "steps": d.steps,
                             "steps_per_s": d.steps / d.wall_s, "iterations": d.iterations,
                             "converged_on_revisit": d.converged,
                             "steps_per_iteration": 64 * tuner.NUM_CURVE_POINTS}

    print(f"{'piece':<16} {'wall_s':>9} {'steps':>9} {'steps/s':>10}")
    for k, v in rows.items():
        print(f"{k:<16} {v['wall_s']:>9.2f} {v['steps']:>9d} {v['steps_per_s']:>10.0f}")
    out = {"rows": rows, "quick": args.quick, "jax": jax.__version__,
           "devices": [str(dv) for dv in jax.devices()], "platform": platform.platform(),
           "processor": platform.processor(), "float64": True}
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
