"""Step throughput: the Table 5.1 grid (25,650 Poincaré states) x one walking action
(heuristic w = 0.4 of Table 6.2, alpha_des = 27.5 deg) x the 17 thesis heights, float64.

Prints a table and writes JSON (``--json PATH``) with swings_per_second,
lane_updates_per_second (updates each lane actually needed, summed, per second),
compile_seconds, batch/chunk sizes, JAX version and devices.

    python benchmarks/step_throughput.py [--chunk 4096] [--states N] [--json out.json]
"""

from __future__ import annotations

import argparse
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from compassgait import thesis  # noqa: E402
from compassgait.control.action import Action  # noqa: E402
from compassgait.io import write_json  # noqa: E402
from compassgait.model.params import ModelParams  # noqa: E402
from compassgait.step import step_unchecked  # noqa: E402

OCTAVE_SWINGS_PER_S = 7.3
"""The appendix code in GNU Octave on this kind of machine (issue 2)."""
DRAKE_PASSIVE_STEPS_PER_S = 5951.998926164171
"""Drake's median passive steps/s here (refdata timing, project masses: ~6,000)."""


def thesis_grid_states() -> np.ndarray:
    axes = thesis.grid_axes_si()
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


def walking_action() -> Action:
    b, w = thesis.TABLE_6_2_BOUNDS, 0.4
    return Action.ramped(27.5 * thesis.DEG, b[0] + w * (b[1] - b[0]),
                         b[2] + w * (b[3] - b[2]), b[4] + w * (b[5] - b[4]))


def make_runner(params, action, heights):
    @jax.jit
    def run(xs):
        out = jax.vmap(lambda x: step_unchecked(params, x, action, heights,
                                                track_convergence=False))(xs)
        return out.fallen, out.crossing_updates, out.updates, out.energy
    return run


def run_all(run, states, chunk):
    n = states.shape[0]
    pad = (-n) % chunk
    xs = np.concatenate([states, np.repeat(states[-1:], pad, axis=0)]) if pad else states
    updates = 0
    fallen = []
    for i in range(0, xs.shape[0], chunk):
        f, _, u, _ = run(jnp.asarray(xs[i:i + chunk]))
        fallen.append(np.asarray(f))
        updates += int(np.asarray(u)[: max(0, min(chunk, n - i))].sum())
    return np.concatenate(fallen)[:n], updates


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--states", type=int, default=None, help="use only the first N grid states")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    params = ModelParams()
    heights = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
    states = thesis_grid_states()
    if args.states:
        states = states[: args.states]
    run = make_runner(params, walking_action(), heights)
    t0 = time.perf_counter()
    jax.block_until_ready(run(jnp.asarray(states[: args.chunk].repeat(1, 0)
                                          if states.shape[0] >= args.chunk
                                          else np.resize(states, (args.chunk, 4)))))
    compile_s = time.perf_counter() - t0
    walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        fallen, updates = run_all(run, states, args.chunk)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    n = states.shape[0]
    res = dict(
        states=n, heights=int(heights.shape[0]), chunk=args.chunk, dtype="float64",
        integrator=params.integrator, dt=params.dt, max_step_time=params.max_step_time,
        wall_seconds=wall, all_wall_seconds=walls, compile_seconds=compile_s,
        swings_per_second=n / wall, step_outcomes_per_second=n * int(heights.shape[0]) / wall,
        lane_updates=updates, lane_updates_per_second=updates / wall,
        mean_updates_per_swing=updates / n, fallen_fraction=float(fallen.mean()),
        ratio_vs_octave=n / wall / OCTAVE_SWINGS_PER_S,
        ratio_vs_drake_passive=n / wall / DRAKE_PASSIVE_STEPS_PER_S,
        jax_version=jax.__version__, devices=[str(d) for d in jax.devices()],
        machine=platform.machine(), cpu_count=__import__("os").cpu_count(),
    )
    print(f"{'quantity':<32}{'value':>16}")
    for k in ("states", "heights", "chunk", "compile_seconds", "wall_seconds", "swings_per_second",
              "step_outcomes_per_second", "mean_updates_per_swing", "lane_updates_per_second",
              "fallen_fraction", "ratio_vs_octave", "ratio_vs_drake_passive"):
        v = res[k]
        print(f"{k:<32}{v:>16.4g}" if isinstance(v, float) else f"{k:<32}{v:>16}")
    print(f"jax {jax.__version__} on {res['devices']}")
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return res


if __name__ == "__main__":
    main()
