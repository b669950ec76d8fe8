"""Closed-loop walks on 1 and on 2 XLA devices, compared walker by walker.

    python benchmarks/closed_loop_devices.py TABLE.npz [--walkers 16] [--steps 2000]
        [--sigma 0.01] [--json PATH]

TABLE.npz: a chapter-6 table on the thesis's 54 actions (e.g. a quick run's
``ch6_walking/table_printed.npz``). The thesis triple's policy (Eq. 6.1 weights, value
iteration at ``--sigma``) walks ``--walkers`` 1 km walks of at most ``--steps`` steps from the
chapter-6 start state, off-grid rule ``nearest``, once with ``devices=1`` and once with
``devices=2`` in one process (two host devices forced), same keys. Prints and writes whether
steps, distance, falls and grid exits are equal, and the largest differences of distance and
final state: each device count compiles its own program, so the floats of a step can differ in
their last bits, and a walk that later crosses a bin edge differently follows another path.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("table")
    ap.add_argument("--walkers", type=int, default=16)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--sigma", type=float, default=0.01)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from compassgait import terrain, thesis
    from compassgait.closed_loop import run_closed_loop
    from compassgait.control.heuristic import heuristic_actions
    from compassgait.mdp import load_table
    from compassgait.mdp.value_iteration import value_iteration
    from compassgait.model.params import ModelParams

    if len(jax.devices()) < 2:
        raise SystemExit("needs 2 XLA devices (unset XLA_FLAGS, or force 2 host devices)")
    table = load_table(args.table)
    probs = terrain.gaussian(args.sigma)
    vi = value_iteration(table, probs, tradeoff_weights=thesis.TRADEOFF_WEIGHTS)
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    runs = {d: run_closed_loop(jax.random.PRNGKey(7), ModelParams(max_step_time=2.0),
                               table.grid, heuristic_actions(), vi.policy, x0, probs,
                               args.walkers, heights=table.heights, target_m=1000.0,
                               max_steps=args.steps, off_grid="nearest", devices=d,
                               final_x=True)
            for d in (1, 2)}
    a, b = runs[1], runs[2]
    res = {"walkers": args.walkers, "max_steps": args.steps, "sigma_m": args.sigma}
    for f in ("steps", "distance", "fell", "left_grid"):
        res[f"{f}_equal"] = bool(np.array_equal(np.asarray(getattr(a.stats, f)),
                                                np.asarray(getattr(b.stats, f))))
    res["max_step_count_diff"] = int(np.max(np.abs(np.asarray(a.stats.steps, np.int64)
                                                   - np.asarray(b.stats.steps, np.int64))))
    res["max_distance_diff_m"] = float(np.max(np.abs(np.asarray(a.stats.distance)
                                                     - np.asarray(b.stats.distance))))
    res["max_final_state_diff"] = float(np.max(np.abs(np.asarray(a.final_x)
                                                      - np.asarray(b.final_x))))
    for k, v in res.items():
        print(f"{k:24s} {v}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return res


if __name__ == "__main__":
    main()
