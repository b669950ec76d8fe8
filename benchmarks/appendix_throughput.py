"""step_batch throughput in text vs appendix mechanics (same process, same states).

    python benchmarks/appendix_throughput.py [--n 256] [--json out.json]

Prints steps/s and integration updates/s (updates the steps needed) after one warm-up call per
mechanics. The full appendix mode integrates every swing to its 1.5 s window
(``recross_falls``), so it runs more updates per step than the text mode, which stops at the
last height's crossing.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

import compassgait as cg
from compassgait import thesis
from compassgait.batch import step_batch
from compassgait.mdp.grid import Grid


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=256, help="number of states (default 256)")
    ap.add_argument("--json", default=None, help="write the results here (default: none)")
    args = ap.parse_args(argv)
    if args.n < 1:
        ap.error(f"--n={args.n}: must be >= 1")
    jax.config.update("jax_enable_x64", True)
    xs = Grid.strided(3).states()[: args.n]
    action = cg.Action.ramped(27.5 * thesis.DEG, 3.558, 1.366, 1.08)
    heights = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    rows = {}
    for label, mech in (("text", "text"), ("appendix", "appendix"),
                        ("appendix impact only", cg.AppendixMechanics(
                            push_off_frame=True, swap_rate=True, impact_inertia=True,
                            impact_units=True, octave_kinematics=True))):
        params = cg.ModelParams(mechanics=mech)
        jax.block_until_ready(step_batch(params, xs, action, heights).energy)
        t = time.perf_counter()
        out = step_batch(params, xs, action, heights)
        jax.block_until_ready(out.energy)
        sec = time.perf_counter() - t
        ups = int(np.sum(out.updates))
        rows[label] = {"seconds": sec, "steps_per_s": len(xs) / sec,
                       "updates_per_s": ups / sec, "mean_updates": ups / len(xs)}
        print(f"{label:22s} {sec:8.3f} s {len(xs) / sec:9.0f} steps/s "
              f"{ups / sec / 1e6:6.2f} M updates/s  mean updates {ups / len(xs):.0f}")
    result = {"n_states": len(xs), "devices": len(jax.devices()), "rows": rows}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
