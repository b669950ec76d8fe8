"""Chapter-6 pipeline phase times: table build, VI per weight triple, chain walks, closed-loop
walker-steps per second.

    python benchmarks/walk_throughput.py [--stride 3 3 3 2] [--triples 8] [--walkers 16]
        [--steps 500] [--json PATH]

Runs on a strided Table 5.1 grid (default coarse) with the 54 thesis actions; the table is
cached at --table. Timings are wall-clock on whatever machine runs it (noisy when shared).
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stride", type=int, nargs=4, default=[3, 3, 3, 2])
    ap.add_argument("--table", default="results/walk_throughput/table.npz")
    ap.add_argument("--max-step-time", type=float, default=5.0)
    ap.add_argument("--triples", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--walkers", type=int, default=16)
    ap.add_argument("--steps", type=int, default=500, help="closed-loop steps per walker")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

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
    res = {"device": str(jax.devices()[0]), "grid_shape": list(grid.shape),
           "n_actions": int(acts.alpha_des.shape[0])}
    t0 = time.perf_counter()
    table = build_table(params, grid, acts, path=args.table)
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

    def closed(key):
        out = closed_loop_walks(key, params, table.grid, acts, pol, x0, probs,
                                        args.walkers, heights=table.heights, max_steps=args.steps,
                                        target_m=1e9, off_grid="nearest")
        jax.block_until_ready(out.distance)
        return out

    t0 = time.perf_counter()
    closed(jax.random.PRNGKey(2))
    res["closed_loop_first_call_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    st = closed(jax.random.PRNGKey(3))
    dt = time.perf_counter() - t0
    taken = int(np.asarray(st.steps).sum())
    res["closed_loop_walker_steps"] = taken
    res["closed_loop_walker_steps_per_s"] = taken / dt
    res["closed_loop_s"] = dt
    print(f"{'phase':<36}{'value':>14}")
    for k, v in res.items():
        print(f"{k:<36}{v!s:>14}" if not isinstance(v, float) else f"{k:<36}{v:>14.4g}")
    if args.json:
        write_json(args.json, res)
    return res


if __name__ == "__main__":
    main()
