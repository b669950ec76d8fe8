"""step_batch throughput in text vs appendix mechanics (same process, same states).

    python benchmarks/appendix_throughput.py [--n 256] [--repeat 3] [--rows all] [--json out.json]

Prints steps/s and integration updates/s (updates the steps needed) after one warm-up call per
mechanics (best of ``--repeat`` timed calls), the per-update rate relative to the text row of
the same process, and the compile time (first call minus one timed call). The full appendix
mode integrates every swing to its 1.5 s window (``recross_falls``), so it runs more updates
per step than the text mode, which stops at the last height's crossing.

Rows: ``text``, ``appendix`` (``AppendixMechanics.full()``), ``appendix impact only`` (the five
impact switches), the variants ``appendix get_energy`` / ``appendix goa`` / ``appendix goa_ga``
(``full(variant)``), and ``impact + <switch>`` for each swing/output switch of the table step
alone on top of the impact switches. ``--rows main`` times the first three only.

The pool's updates/s counts the updates the steps needed, so it also measures how busy the
pool's lanes are (a pool of 512 lanes holds 256 states half idle; swings that all end at the
window's end keep it busier than text swings of mixed lengths). The second table
(``lane_rows``) times the per-update cost alone: ``swing_update`` vmapped over a fixed set of
``--lanes`` always-active lanes for ``--lane-updates`` updates (best of ``--repeat``).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import compassgait as cg
from compassgait import thesis
from compassgait.batch import step_batch
from compassgait.mdp.grid import Grid
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.step import swing_init, swing_update

IMPACT_SWITCHES = ("push_off_frame", "swap_rate", "impact_inertia", "impact_units",
                   "octave_kinematics")
"""The appendix's impact switches (the ``appendix impact only`` row)."""
OUTPUT_SWITCHES = ("time_limit", "hip_check_off", "recross_falls", "output_sample_early",
                   "fallen_states", "distance_row", "energy_window", "outcome_checks_off")
"""The table step's swing/output switches, each timed alone on top of the impact switches."""


def mechanics_rows(which: str = "all") -> dict:
    """label -> mechanics of the rows to time (``which``: ``"all"`` or ``"main"``)."""
    impact = {name: True for name in IMPACT_SWITCHES}
    rows = {"text": "text", "appendix": "appendix",
            "appendix impact only": cg.AppendixMechanics(**impact)}
    if which == "main":
        return rows
    for variant in ("get_energy", "goa", "goa_ga"):
        rows[f"appendix {variant}"] = cg.AppendixMechanics.full(variant)
    for name in OUTPUT_SWITCHES:
        rows[f"impact + {name}"] = cg.AppendixMechanics(**impact, **{name: True})
    return rows


def lane_update_rate(params, xs, action, heights, lanes: int, updates: int, repeat: int):
    """(lane-updates/s, compile s) of ``swing_update`` on ``lanes`` always-active lanes."""
    xs = np.resize(np.asarray(xs), (lanes, 4))
    acts = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (lanes,) + a.shape), action)
    heights = jnp.asarray(heights)

    def one(x, a):
        q_pre, physical = joint_state_unchecked(params, x)
        return swing_init(params, impact(params, q_pre, a.impulse).q_post, a, heights, physical)

    carry = jax.block_until_ready(jax.jit(jax.vmap(one))(xs, acts))
    update = jax.vmap(lambda a, c: swing_update(params, a, heights, c, True))

    @jax.jit
    def run(c, acts):
        return jax.lax.fori_loop(0, updates, lambda _, c: update(acts, c), c)

    t = time.perf_counter()
    carry = jax.block_until_ready(run(carry, acts))
    first = time.perf_counter() - t
    sec = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        carry = jax.block_until_ready(run(carry, acts))
        sec = min(sec, time.perf_counter() - t)
    return lanes * updates / sec, max(first - sec, 0.0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256, help="number of states (default 256)")
    ap.add_argument("--repeat", type=int, default=3, help="timed calls per row, best kept "
                    "(default 3)")
    ap.add_argument("--rows", choices=("all", "main"), default="all",
                    help="all rows (default) or text/appendix/impact-only only")
    ap.add_argument("--lanes", type=int, default=512, help="lanes of the fixed-width update "
                    "timing (default 512; 0: skip it)")
    ap.add_argument("--no-pool", action="store_true", help="skip the step_batch rows (time "
                    "the fixed-width updates only)")
    ap.add_argument("--lane-updates", type=int, default=128,
                    help="updates of the fixed-width timing (default 128)")
    ap.add_argument("--json", default=None, help="write the results here (default: none)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error(f"--n={args.n}: must be >= 1")
    if args.repeat < 1:
        ap.error(f"--repeat={args.repeat}: must be >= 1")
    jax.config.update("jax_enable_x64", True)
    xs = Grid.strided(3).states()[: args.n]
    action = cg.Action.ramped(27.5 * thesis.DEG, 3.558, 1.366, 1.08)
    heights = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    rows = {}
    for label, mech in (() if args.no_pool else mechanics_rows(args.rows).items()):
        params = cg.ModelParams(mechanics=mech)
        t = time.perf_counter()
        jax.block_until_ready(step_batch(params, xs, action, heights).energy)
        first = time.perf_counter() - t
        sec = np.inf
        for _ in range(args.repeat):
            t = time.perf_counter()
            out = step_batch(params, xs, action, heights)
            jax.block_until_ready(out.energy)
            sec = min(sec, time.perf_counter() - t)
        ups = int(np.sum(out.updates))
        rows[label] = {"seconds": sec, "steps_per_s": len(xs) / sec,
                       "updates_per_s": ups / sec, "mean_updates": ups / len(xs),
                       "compile_s": max(first - sec, 0.0)}
        rel = rows[label]["updates_per_s"] / rows["text"]["updates_per_s"]
        rows[label]["updates_per_s_vs_text"] = rel
        print(f"{label:30s} {sec:8.3f} s {len(xs) / sec:9.0f} steps/s "
              f"{ups / sec / 1e6:6.2f} M updates/s ({rel:4.2f} x text)  "
              f"mean updates {ups / len(xs):5.0f}  compile {rows[label]['compile_s']:6.1f} s",
              flush=True)
    lane_rows = {}
    if args.lanes > 0:
        print(f"fixed width: swing_update on {args.lanes} lanes x {args.lane_updates} updates")
    for label, mech in (mechanics_rows(args.rows).items() if args.lanes > 0 else ()):
        rate, comp = lane_update_rate(cg.ModelParams(mechanics=mech), xs, action, heights,
                                      args.lanes, args.lane_updates, args.repeat)
        rel = rate / lane_rows["text"]["lane_updates_per_s"] if lane_rows else 1.0
        lane_rows[label] = {"lane_updates_per_s": rate, "vs_text": rel, "compile_s": comp}
        print(f"{label:30s} {rate / 1e6:6.2f} M lane-updates/s ({rel:4.2f} x text)  "
              f"compile {comp:5.1f} s", flush=True)
    result = {"n_states": len(xs), "devices": len(jax.devices()), "repeat": args.repeat,
              "rows": rows, "lanes": args.lanes, "lane_updates": args.lane_updates,
              "lane_rows": lane_rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
