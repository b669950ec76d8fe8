"""Policies as files: solve once, save the policy, load it elsewhere and walk without re-solving.

What it shows: ``compassgait.save_policy`` writes a solved policy with its Q values, grid,
action set, interpolation rule, terrain distribution and the spec hash of the table it came
from to one ``.npz``; ``compassgait.load_policy`` reads it back (no table, no value iteration
needed), the closed loop walks it, and using it with a different action set is refused with
one line naming what differs.

How long: ``--tiny`` (a 144-state grid, 4 actions, 3 heights) took 83 s of wall time (38 s of
CPU, mostly JAX compilation) on the shared 2-core machine at load ~16. The default settings
(the 2,000-state stride-2 grid, the 54 chapter-6 actions, 17 heights) run longer and are not
timed.

    python examples/byo_policy.py --tiny
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="seconds-long settings (for tests)")
    p.add_argument("--out", default=None, help="policy file to write (default: a temp file)")
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # float64 at the entry point
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import numpy as np

    import compassgait as cg
    from compassgait.control.heuristic import heuristic_actions

    if args.tiny:
        heights = np.array([0.01, 0.0, -0.01])
        grid = cg.Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
                       np.deg2rad([-140.0, -100.0, -60.0, -20.0]),
                       np.deg2rad([-20.0, 0.0, 20.0]))
        acts = heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 30.0]))
        params = cg.ModelParams(max_step_time=1.5)
    else:
        heights = cg.terrain.thesis_heights()
        grid, acts, params = cg.Grid.strided(2), heuristic_actions(), cg.ModelParams()
    probs = cg.terrain.gaussian(0.005, heights)

    # solve once (Eq. 6.1 tradeoff cost) and save
    table = cg.build_table(params, grid, acts, heights, progress=False)
    weights = cg.thesis.TRADEOFF_WEIGHTS
    vi = cg.value_iteration(table, probs, cg.tradeoff_cost(table, *weights))
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) / "policy.npz"
    cg.save_policy(out, vi, table, acts, probs,
                   info={"cost": "tradeoff", "weights": list(weights), "sigma_m": 0.005})
    print(f"wrote {out} ({out.stat().st_size} bytes)")

    # later / elsewhere: load and walk, no table and no value iteration
    pol = cg.load_policy(out)
    x0 = cg.thesis.state_si(cg.thesis.WALK_START_STATE)
    st = cg.closed_loop_walks(jax.random.PRNGKey(1), params, pol.grid, pol.actions, pol, x0,
                              pol.probs, 8, heights=pol.heights,
                              max_steps=10 if args.tiny else 500)
    print(f"loaded policy ({pol.n_states} states, {pol.n_actions} actions, solved for "
          f"{pol.meta}): {int(np.sum(st.steps))} steps by 8 walkers, "
          f"{int(np.sum(st.fell))} falls")
    # the wrong action set is refused before any walking
    other = jax.tree_util.tree_map(lambda v: v[::-1], acts)
    try:
        cg.closed_loop_walks(jax.random.PRNGKey(1), params, pol.grid, other, pol, x0,
                             pol.probs, 8, heights=pol.heights)
    except ValueError as exc:
        print(f"refused: {exc}")
    return {"steps": int(np.sum(st.steps))}


if __name__ == "__main__":
    main()
