"""Bring your own terrain: measured heights -> a terrain distribution -> policy -> a given walk.

What it shows: ``compassgait.terrain.from_samples`` turns measured heights (here, synthetic
samples of a heavy-tailed terrain, written to a text file with one height per line as a user
would have them) into the probability of each table height, refusing samples outside the
heights' outer bin edges unless asked to clip them. The distribution drives value iteration;
then ``closed_loop_walks(..., profile=...)`` walks the policy over the measured sequence itself,
step i onto height i, and reports why each walker stopped (fall, grid exit, end of profile).

How long: ``--tiny`` (a 144-state grid, 4 actions, 3 heights) took 91 s of wall time (36 s of
CPU, mostly JAX compilation) on the shared 2-core machine at load ~16. The default settings
(the 2,000-state stride-2 grid, 54 actions, 17 heights) run longer and are not timed.

    python examples/byo_terrain.py --tiny
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="seconds-long settings (for tests)")
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # float64 at the entry point
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import numpy as np

    import compassgait as cg
    from compassgait.closed_loop import STOP_REASONS, stop_reasons
    from compassgait.control.heuristic import heuristic_actions

    rng = np.random.default_rng(0)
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

    # "measured" terrain: Laplace-distributed heights, saved one per line
    measured = rng.laplace(0.0, 0.003, 500)
    path = Path(tempfile.mkdtemp()) / "heights.txt"
    path.write_text("\n".join(f"{h:.6f}" for h in measured) + "\n")
    samples = cg.terrain.read_samples(path)
    try:
        probs = cg.terrain.from_samples(samples, heights)
    except ValueError as exc:  # a few samples beyond the outer bins: say so, then clip them
        print(f"refused: {exc}")
        probs = cg.terrain.from_samples(samples, heights, clip=True)
    print("P(height):", {f"{h * 100:+.1f} cm": round(float(q), 4)
                         for h, q in zip(heights, probs, strict=True)})
    print("a Laplace family of the same spread:",
          np.round(cg.terrain.laplace(0.003, heights), 4).tolist())

    table = cg.build_table(params, grid, acts, heights, progress=False)
    vi = cg.value_iteration(table, probs, cg.robustness_cost(table))
    x0 = cg.thesis.state_si(cg.thesis.WALK_START_STATE)
    # three walkers, each over its own 20-step window of the measured sequence, snapped to
    # the table's heights (the profile could be any heights: the closed loop is continuous);
    # off the grid the policy is looked up at the nearest edge bin (the tiny grid is small)
    snap = heights[np.argmin(np.abs(samples[:, None] - heights[None, :]), axis=1)]
    profiles = np.stack([snap[i * 20:(i + 1) * 20] for i in range(3)])
    st = cg.closed_loop_walks(jax.random.PRNGKey(0), params, grid, acts, vi.policy, x0, None,
                              3, profile=profiles, max_steps=1000, off_grid="nearest")
    why = [STOP_REASONS[r] for r in stop_reasons(st, 1000, profiles.shape[1])]
    for w in range(3):
        print(f"walker {w}: {int(st.steps[w])} steps, {float(st.distance[w]):.2f} m, "
              f"stopped: {why[w]}")
    return {"probs": probs.tolist(), "steps": np.asarray(st.steps).tolist(), "why": why}


if __name__ == "__main__":
    main()
