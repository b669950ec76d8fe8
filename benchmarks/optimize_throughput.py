"""Optimisation throughput: one GA run to convergence, the 55-point GA sweep as one vmapped call,
and one 64-probe tuner descent (Table 4.1), float64, thesis settings (50 offspring, 3 test states
per generation, <= 100 generations, 500 validation states; max_step_time 5 s).

Prints a table and writes JSON (``--json PATH``): wall and compile seconds, steps simulated,
steps per second and lane-updates per second (integration updates the steps needed, summed,
per second; the step benchmark's unit) for each piece, and ``n_devices``. The sweep also runs a
step-benchmark subset (``--step-states`` Table 5.1 states x 17 heights through ``step_batch``)
in the same process, so ``ga_sweep.lane_updates_ratio_vs_step`` compares like with like on a
loaded machine. The thesis needed ~20 minutes per GA point (one point ~ one GA run).
``--quick`` uses an 11-run sweep and a 5-iteration descent. Without XLA_FLAGS, every core is one
XLA host device (compassgait.devices.use_all_cores).

    python benchmarks/optimize_throughput.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from compassgait.devices import use_all_cores  # noqa: E402

use_all_cores()
from compassgait.compile_cache import enable_compile_cache  # noqa: E402

enable_compile_cache()  # kept between runs (COMPASSGAIT_JAX_CACHE=off: not)

import jax  # noqa: E402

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


def step_lane_updates_per_second(n_states: int) -> float:
    """The step benchmark's lane-updates/s on ``n_states`` strided Table 5.1 states (same
    process, same devices; compile excluded); nan if ``n_states`` is 0."""
    if not n_states:
        return float("nan")
    import jax.numpy as jnp
    from step_throughput import thesis_grid_states, walking_action

    from compassgait.batch import step_batch

    states = thesis_grid_states()
    xs = jnp.asarray(states[:: max(1, states.shape[0] // n_states)][:n_states])
    heights = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
    params, action = ModelParams(), walking_action()
    jax.block_until_ready(step_batch(params, xs, action, heights))
    out, t = timed(lambda: step_batch(params, xs, action, heights))
    return int(np.asarray(out.updates).sum()) / t


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(out)
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--step-states", type=int, default=8192,
                    help="Table 5.1 states of the same-process step benchmark (0 to skip)")
    args = ap.parse_args(argv)
    params = ModelParams()
    cfg = ga.GAConfig.thesis(5.0)
    rows = {}

    key = jax.random.PRNGKey(0)
    _, t_first = timed(lambda: ga.run_ga(key, params, cfg))
    res, t = timed(lambda: ga.run_ga(jax.random.PRNGKey(1), params, cfg))
    s = ga_steps(res, cfg)
    u = int(np.asarray(res.updates).sum())
    rows["ga_single_run"] = {"wall_s": t, "compile_plus_run_s": t_first, "steps": s,
                             "steps_per_s": s / t, "lane_updates": u,
                             "lane_updates_per_second": u / t,
                             "generations": int(res.n_generations),
                             "speedup_vs_thesis_point": THESIS_MINUTES_PER_GA_POINT * 60 / t}

    n_ratios, n_seeds = (11, 1) if args.quick else (11, 5)
    we, ws = ga.sweep_weights(n_ratios=n_ratios)
    # ga.sweep is split into its compile (ahead of time, timed apart) and one timed run of the
    # compiled call with exactly the arguments ga.sweep passes (same keys and configs)
    t0 = time.perf_counter()
    n_runs = n_ratios * n_seeds
    keys = jax.random.split(jax.random.PRNGKey(2), n_runs)
    configs = ga.stack_configs(cfg, np.repeat(we, n_seeds), np.repeat(ws, n_seeds))
    compiled = ga._run_many_jit.lower(keys, params, configs, len(jax.devices()),
                                      ga.DEFAULT_POOL, ga.DEFAULT_REFILL_EVERY).compile()
    t_compile = time.perf_counter() - t0
    res, t = timed(lambda: compiled(keys, params, configs))
    s = ga_steps(res, cfg)
    u = int(np.asarray(res.updates).sum())
    step_lups = step_lane_updates_per_second(args.step_states)
    rows["ga_sweep"] = {"runs": n_runs, "wall_s": t, "compile_s": t_compile,
                        "includes_compile": False,
                        "steps": s, "steps_per_s": s / t, "lane_updates": u,
                        "lane_updates_per_second": u / t,
                        "step_benchmark_lane_updates_per_second": step_lups,
                        "lane_updates_ratio_vs_step": u / t / step_lups,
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

    print(f"{'piece':<16} {'wall_s':>9} {'steps':>9} {'steps/s':>10} {'lane-upd/s':>11}")
    for k, v in rows.items():
        print(f"{k:<16} {v['wall_s']:>9.2f} {v['steps']:>9d} {v['steps_per_s']:>10.0f} "
              f"{v.get('lane_updates_per_second', float('nan')):>11.4g}")
    sw = rows["ga_sweep"]
    print(f"ga_sweep lane-updates/s vs step benchmark (same run): "
          f"{sw['lane_updates_ratio_vs_step']:.2f} ({len(jax.devices())} devices)")
    out = {"rows": rows, "quick": args.quick, "jax": jax.__version__,
           "devices": [str(dv) for dv in jax.devices()], "n_devices": len(jax.devices()),
           "platform": platform.platform(),
           "processor": platform.processor(), "float64": True}
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
