"""Your own walker and action set -> transition table -> value iteration -> walks.

What it shows: the whole chapter-5/6 pipeline on a model and an action set of your own,
through the public API only (``import compassgait as cg``):

1. a ``ModelParams`` with other masses than the thesis's (SI units throughout);
2. an action set: the Table 6.2 heuristic at a few weights and step sizes;
3. the transition table on a strided Table 5.1 grid (every state x action x terrain height);
4. value iteration with the thesis's tradeoff cost (Eq. 6.1) at terrain roughness 1 cm;
5. the policy walked twice: on the table's nearest-bin Markov chain, and closed loop on the
   continuous model (the policy looked up at the true state after every step). The two
   usually disagree: see docs/findings.md.

How long: ``--tiny`` took 41 s of CPU time on a 2-core machine, mostly JAX compilation
(1-3 min of wall time on a shared machine). The default settings
(420-state grid, 9 actions) run longer and are not timed.

    python examples/custom_model_walk.py --tiny
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="seconds-long settings (for tests)")
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # float64 at the entry point, as the CLI does
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import numpy as np

    import compassgait as cg

    # 1. the walker: lighter legs, heavier hip (total mass 6 kg as in the thesis)
    params = cg.ModelParams(leg_mass=1.8, hip_mass=2.4, max_step_time=2.0 if args.tiny else 5.0)

    # 2. the action set: heuristic weights x target step angles (radians inside the library)
    weights = (0.2, 0.8) if args.tiny else (0.0, 0.4, 0.8)
    step_deg = (27.5,) if args.tiny else (25.0, 27.5, 30.0)
    actions = cg.heuristic_actions(cg.thesis.TABLE_6_2_BOUNDS, weights, np.deg2rad(step_deg))

    # 3. the table on a strided Table 5.1 grid
    grid = cg.Grid.strided((6, 4, 6, 4) if args.tiny else 3)
    table = cg.build_table(params, grid, actions, progress=False)
    print(f"table: {grid.n_states} states x {table.n_actions} actions x "
          f"{len(table.heights)} heights")

    # 4. value iteration: Gaussian terrain with sigma = 1 cm, Eq. 6.1 with the thesis's weights
    probs = cg.terrain.gaussian(0.01)
    vi = cg.value_iteration(table, probs, cg.tradeoff_cost(table))
    print(f"value iteration: {int(vi.iterations)} sweeps, converged {bool(vi.converged)}")

    # 5. walks from the chapter-6 start state
    x0 = cg.thesis.state_si(cg.thesis.WALK_START_STATE)
    n, km, steps = (8, 20.0, 40) if args.tiny else (100, 1000.0, 4000)
    chain = cg.chain_walks(jax.random.PRNGKey(0), table, probs, vi.policy, int(grid.bin(x0)),
                           n, target_m=km, max_steps=steps)
    closed = cg.closed_loop_walks(jax.random.PRNGKey(1), params, grid, actions, vi.policy, x0,
                                  probs, n, heights=table.heights, target_m=km, max_steps=steps,
                                  off_grid="nearest")
    out = {}
    for name, st in (("chain", chain), ("closed loop", closed)):
        s = cg.walk_summary(st, params, km)
        out[name] = s
        print(f"{name:>11}: {s['completed_fraction']:.0%} of {n} walks reach {km:g} m, "
              f"speed {s['speed_mps']:.3f} m/s, SCT {s['sct_total_mass']:.3f}")
    return out


if __name__ == "__main__":
    main()
