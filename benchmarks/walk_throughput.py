"""Chapter-6 pipeline phase times: table build, VI per weight triple, chain walks, closed-loop
walker-steps per second (pooled walks), beside the step benchmark's swings/s in the same process.

    python benchmarks/walk_throughput.py [--stride 3 3 3 2] [--triples 8] [--walkers 512]
        [--steps 200] [--step-states 8192] [--scan-walkers 64] [--json PATH]

Runs on a strided Table 5.1 grid (default coarse) with the 54 thesis actions; the table is
cached at --table. ``closed_loop_walker_steps_per_second`` counts every simulated step (the
falling one included); ``closed_loop_ratio_vs_step`` divides it by ``step_swings_per_second``
(``step_batch`` on ``--step-states`` Table 5.1 states x 17 heights, the step benchmark's
workload) measured in the same run. ``--scan-walkers`` also times the per-walker ``lax.scan``
reference (every step waits for the slowest walker's swing). Without XLA_FLAGS every core is
one XLA host device. Timings are wall-clock on whatever machine runs it (noisy when shared).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stride", type=int, nargs=4, default=[3, 3, 3, 2])
    ap.add_argument("--table", default="results/walk_throughput/table.npz")
    ap.add_argument("--max-step-time", type=float, default=5.0)
    ap.add_argument("--triples", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--walkers", type=int, default=512)
    ap.add_argument("--steps", type=int, default=200, help="closed-loop steps per walker")
    ap.add_argument("--step-states", type=int, default=8192,
                    help="Table 5.1 states of the same-process step benchmark (0 to skip)")
    ap.add_argument("--scan-walkers", type=int, default=64,
                    help="walkers of the lax.scan reference timing (0 to skip)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from compassgait.devices import use_all_cores

    use_all_cores()
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # kept between runs (COMPASSGAIT_JAX_CACHE=off: not)
    from compassgait.experiment import enable_x64

    enable_x64()
    import jax
    import numpy as np

    from compassgait import terrain, thesis
    from compassgait.closed_loop import closed_loop_walks
    from compassgait.control.heuristic import heuristic_actions
    from compassgait.io import write_json
    from compassgait.mdp import build_table
    from compassgait.mdp.grid import Grid
    from compassgait.mdp.value_iteration import solve_weights
    from compassgait.mdp.walk import chain_walks
    from compassgait.model.params import ModelParams

    params = ModelParams(max_step_time=args.max_step_time)
    grid = Grid.strided(args.stride)
    acts = heuristic_actions()
    res = {"device": str(jax.devices()[0]), "n_devices": len(jax.devices()),
           "grid_shape": list(grid.shape),
           "n_actions": int(acts.alpha_des.shape[0])}
    t0 = time.perf_counter()
    try:
        table = build_table(params, grid, acts, path=args.table)
    except ValueError as exc:  # this benchmark's own cache, built by other code: rebuild it
        if "built from different inputs" not in str(exc):
            raise
        print(f"[walk_throughput] {args.table} is stale; rebuilding it")
        table = build_table(params, grid, acts, path=args.table, overwrite=True)
    res["table_s"] = time.perf_counter() - t0
    res["table_pairs"] = grid.n_grid * res["n_actions"]
    probs = terrain.gaussian(0.01)
    rng = np.random.default_rng(0)
    triples = rng.uniform(0, 1, (args.triples, 3))
    solve_weights(table, probs, triples[:1])  # compile
    t0 = time.perf_counter()
    sol = solve_weights(table, probs, triples, batch_size=args.batch_size)
    jax.block_until_ready(sol.values)
    res["vi_s_per_triple"] = (time.perf_counter() - t0) / args.triples
    res["vi_iterations_mean"] = float(np.mean(np.asarray(sol.iterations)))
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    s0 = int(grid.bin(x0))
    pol = sol.policy[0]
    chain_walks(jax.random.PRNGKey(0), table, probs, pol, s0, 500, max_steps=3000)
    t0 = time.perf_counter()
    st = chain_walks(jax.random.PRNGKey(1), table, probs, pol, s0, 500,
                             max_steps=3000)
    jax.block_until_ready(st.distance)
    res["chain_walker_steps_per_s"] = 500 * 3000 / (time.perf_counter() - t0)

    def closed(key, n_walkers):
        out = closed_loop_walks(key, params, table.grid, acts, pol, x0, probs, n_walkers,
                                heights=table.heights, max_steps=args.steps, target_m=1e9,
                                off_grid="nearest")
        jax.block_until_ready(out.distance)
        return out

    t0 = time.perf_counter()
    closed(jax.random.PRNGKey(2), args.walkers)
    res["closed_loop_first_call_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    st = closed(jax.random.PRNGKey(3), args.walkers)
    dt = time.perf_counter() - t0
    taken = int(np.asarray(st.steps_taken).sum())
    res["closed_loop_walkers"] = args.walkers
    res["closed_loop_walker_steps"] = taken
    res["closed_loop_walker_steps_per_second"] = taken / dt
    res["closed_loop_s"] = dt
    res["closed_loop_fell_fraction"] = float(np.asarray(st.fell).mean())
    if args.scan_walkers:
        # the per-walker lax.scan reference (what closed_loop_walks ran before the pool)
        import jax.numpy as jnp

        from compassgait import closed_loop

        def scan(key):
            out, _ = closed_loop._closed_jit(
                params, table.grid, acts, jnp.asarray(pol, jnp.int32), jnp.asarray(probs),
                jnp.asarray(table.heights), jax.random.split(key, args.scan_walkers),
                jnp.asarray(x0), 1e9, args.steps, None, False, "nearest", "nearest")
            jax.block_until_ready(out.distance)
            return out

        scan(jax.random.PRNGKey(2))
        t0 = time.perf_counter()
        st = scan(jax.random.PRNGKey(3))
        dts = time.perf_counter() - t0
        res["scan_walkers"] = args.scan_walkers
        res["scan_walker_steps_per_second"] = int(np.asarray(st.steps_taken).sum()) / dts
    if args.step_states:
        import jax.numpy as jnp
        from step_throughput import thesis_grid_states, walking_action

        from compassgait.batch import step_batch

        states = thesis_grid_states()
        xs = jnp.asarray(states[:: max(1, states.shape[0] // args.step_states)]
                         [: args.step_states])
        h17 = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
        sp, act = ModelParams(), walking_action()
        jax.block_until_ready(step_batch(sp, xs, act, h17))
        t0 = time.perf_counter()
        jax.block_until_ready(step_batch(sp, xs, act, h17))
        res["step_states"] = int(xs.shape[0])
        res["step_swings_per_second"] = xs.shape[0] / (time.perf_counter() - t0)
        res["closed_loop_ratio_vs_step"] = (res["closed_loop_walker_steps_per_second"]
                                            / res["step_swings_per_second"])
    print(f"{'phase':<36}{'value':>14}")
    for k, v in res.items():
        print(f"{k:<36}{v!s:>14}" if not isinstance(v, float) else f"{k:<36}{v:>14.4g}")
    if args.json:
        write_json(args.json, res)
    return res


if __name__ == "__main__":
    main()
