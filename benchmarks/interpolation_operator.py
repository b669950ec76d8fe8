"""Memory and time of the simplex (and nearest) transition operator on the full Table 5.1 grid.

The successors are synthetic (simulating the real ones takes as long as building the table):
every grid state x action x height gets the grid state moved by a Gaussian offset of one
median axis spacing per coordinate, and a fraction ``--fall`` of them fall (the real
54-action walking table: 65 % of entries point to the fall state). The operator's size and
sweep cost depend on how many distinct vertices each (s, a) reaches, which this mimics; the
numbers are labelled synthetic.

    python benchmarks/interpolation_operator.py [--actions 9] [--json PATH]

Prints a table; ``--json`` writes weights_s, build_s, sweep_ms (segment-sum VI sweep, after
compilation), stored entries, contributions, operator_mb, peak_rss_mb, n_devices per rule.
"""

from __future__ import annotations

import argparse
import resource
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actions", type=int, default=9, help="actions A (default 9; 54 = ch. 6)")
    ap.add_argument("--fall", type=float, default=0.65, help="fraction of falling steps")
    ap.add_argument("--rules", nargs="+", default=["nearest", "simplex"])
    ap.add_argument("--sweeps", type=int, default=5, help="timed sweeps (default 5)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from compassgait.devices import use_all_cores

    use_all_cores()
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    from compassgait.io import write_json
    from compassgait.mdp.grid import Grid
    from compassgait.mdp.grid_fit import Successors
    from compassgait.mdp.value_iteration import operator_value_iteration
    from compassgait.terrain import gaussian, thesis_heights

    g = Grid.thesis()
    s_n, a_n, k_n = g.n_states, int(args.actions), 17
    rng = np.random.default_rng(0)
    h = np.array([np.median(np.diff(np.asarray(a))) for a in g.axes])
    base = np.concatenate([np.zeros((1, 4)), g.states()])
    nxt = np.empty((s_n, a_n, k_n, 4))
    for a in range(a_n):  # per action: bounded temporaries
        nxt[:, a] = base[:, None, :] + h * rng.standard_normal((s_n, k_n, 4))
    fallen = rng.random((s_n, a_n, k_n)) < args.fall
    fallen[0] = True
    z = np.zeros((s_n, a_n, k_n))
    succ = Successors(next_state=jnp.asarray(nxt), fallen=jnp.asarray(fallen),
                      distance=jnp.asarray(z), duration=jnp.asarray(z),
                      energy=jnp.asarray(z), heights=jnp.asarray(thesis_heights()), grid=g)
    del nxt
    probs = gaussian(0.01)
    cost = -jnp.ones((s_n, a_n))
    out = {"grid": list(g.shape), "n_states": s_n, "n_actions": a_n, "n_heights": k_n,
           "synthetic": True, "fall_fraction": args.fall, "n_devices": len(jax.devices()),
           "rules": {}}
    for rule in args.rules:
        t0 = time.perf_counter()
        idx, w = succ.weights(rule, "stop")
        t_w = time.perf_counter() - t0
        from compassgait.mdp.operator import TransitionOperator

        t0 = time.perf_counter()
        op = TransitionOperator.from_successors(idx, w)
        t_b = time.perf_counter() - t0
        del idx, w
        mb = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(op)) / 2**20
        stored = int(np.sum(np.asarray(op.entry_row) >= 0))
        operator_value_iteration(op, probs, cost, max_iters=1)  # compile
        t0 = time.perf_counter()
        r = operator_value_iteration(op, probs, cost, max_iters=int(args.sweeps), tol=1e-300)
        jax.block_until_ready(r.values)
        t_s = (time.perf_counter() - t0) / int(args.sweeps) * 1e3
        out["rules"][rule] = {
            "weights_s": t_w, "build_s": t_b, "sweep_ms": t_s, "stored_entries": stored,
            "contributions": int(np.shape(op.contrib_entry)[0]), "operator_mb": mb,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    print(f"{'rule':<10}{'weights s':>11}{'build s':>9}{'sweep ms':>10}{'entries':>12}"
          f"{'contrib':>12}{'op MB':>8}{'peak RSS MB':>13}")
    for rule, v in out["rules"].items():
        print(f"{rule:<10}{v['weights_s']:>11.1f}{v['build_s']:>9.1f}{v['sweep_ms']:>10.1f}"
              f"{v['stored_entries']:>12,}{v['contributions']:>12,}{v['operator_mb']:>8.0f}"
              f"{v['peak_rss_mb']:>13.0f}")
    if args.json:
        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
