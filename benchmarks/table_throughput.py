"""Transition-table build time per chunk size, beside the step benchmark in the same process.

    python benchmarks/table_throughput.py [--chunks 65536 8192] [--stride 1] [--json PATH]

Workload: the chapter-6 table, Table 5.1 (``--stride`` keeps every n-th value per axis; 1 =
all 25,650 states) x the 54 walking actions x the 17 heights, float64, ``max_step_time`` 5 s,
built in memory (no file) with ``build_table(..., chunk_size=C)`` for each C, after one
warm-up build of the first chunk size (compilation). First the step benchmark's workload
(``step_batch`` on the Table 5.1 states x one walking action) runs in the same process, so
``build_ratio_vs_step`` = pairs/s of the build over the step benchmark's swings/s is a
same-machine ratio. Keys: ``step_swings_per_second``, ``builds`` (``chunk_size``,
``wall_s``, ``pairs_per_second``, ``build_ratio_vs_step``, ``data_hash``: the table's
content hash, computed after the timing, so builds with other chunk sizes or other code can
be checked bit-identical), ``n_pairs``, ``n_devices``.
Without XLA_FLAGS every core is one XLA host device.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunks", type=int, nargs="+", default=[65536, 8192],
                    help="chunk sizes to time, in order (integers >= 1)")
    ap.add_argument("--stride", type=int, default=1, help="Table 5.1 stride (integer >= 1)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if any(c < 1 for c in args.chunks) or args.stride < 1:
        ap.error("--chunks and --stride must be integers >= 1")

    from compassgait.devices import use_all_cores

    use_all_cores()
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # kept between runs (COMPASSGAIT_JAX_CACHE=off: not)
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np
    import step_throughput as st

    from compassgait import thesis
    from compassgait.batch import step_batch
    from compassgait.control.heuristic import heuristic_actions
    from compassgait.io import write_json
    from compassgait.mdp.build import build_table, chunk_layout, simulate_chunk
    from compassgait.mdp.grid import Grid
    from compassgait.mdp.table import ARRAY_FIELDS, data_hash
    from compassgait.model.params import ModelParams
    from compassgait.sharding import leading_sharding, mesh_1d, put_leading

    params = ModelParams()
    heights = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
    xs = jnp.asarray(st.thesis_grid_states())
    act = st.walking_action()
    jax.block_until_ready(step_batch(params, xs, act, heights))  # compile
    t0 = time.perf_counter()
    jax.block_until_ready(step_batch(params, xs, act, heights))
    step_rate = xs.shape[0] / (time.perf_counter() - t0)
    print(f"step benchmark: {step_rate:,.0f} swings/s ({xs.shape[0]} states, same process)")

    grid = Grid.strided(args.stride)
    actions = heuristic_actions()
    n_act = int(np.shape(actions.alpha_des)[0])
    n_pairs = grid.n_grid * n_act
    builds = []
    for c in args.chunks:
        # compile this chunk shape first: one chunk of the first pairs, outside the timing
        csize, _ = chunk_layout(n_pairs, c, len(jax.devices()))
        pair = np.arange(csize) % n_pairs
        sh = leading_sharding(mesh_1d(tuple(jax.devices())))
        jax.block_until_ready(simulate_chunk(
            params, heights, actions, put_leading(np.asarray(grid.states())[pair // n_act], sh),
            put_leading((pair % n_act).astype(np.int32), sh), grid,
            devices=tuple(jax.devices())))
        t0 = time.perf_counter()
        tab = build_table(params, grid, actions, chunk_size=c, progress=False)
        jax.block_until_ready(tab.next_index)
        wall = time.perf_counter() - t0
        rate = n_pairs / wall
        arrays = {n: np.asarray(getattr(tab, n)) for n in ARRAY_FIELDS}
        arrays["heights"] = np.asarray(tab.heights, np.float64)
        builds.append({"chunk_size": c, "wall_s": wall, "pairs_per_second": rate,
                       "build_ratio_vs_step": rate / step_rate,
                       "data_hash": data_hash(arrays)})
    print(f"{'chunk':>8} {'wall s':>9} {'pairs/s':>10} {'vs step':>8}  data_hash")
    for b in builds:
        print(f"{b['chunk_size']:>8} {b['wall_s']:>9.1f} {b['pairs_per_second']:>10,.0f} "
              f"{b['build_ratio_vs_step']:>8.2f}  {b['data_hash'][:16]}")
    res = {"n_pairs": n_pairs, "grid_shape": list(grid.shape), "stride": args.stride,
           "step_swings_per_second": step_rate, "builds": builds,
           "jax_version": jax.__version__, "devices": [str(d) for d in jax.devices()],
           "n_devices": len(jax.devices()), "machine": platform.machine(),
           "cpu_count": os.cpu_count()}
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return res


if __name__ == "__main__":
    main()
