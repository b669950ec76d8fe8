"""float32 vs float64: error and speed of the step on a strided sample of the Table 5.1 grid.

float32 mode is JAX's default precision (x64 disabled); the library's code is the same. This
script runs the float32 half in a subprocess (x64 cannot be switched off after use) and
compares fall flags, crossing updates, next states and energies with float64.

    python benchmarks/float32_error.py [--states 2565] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def run(precision: str, n_states: int, out_path: str) -> None:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import jax.numpy as jnp

    from compassgait import Grid, ModelParams, heuristic_action, thesis
    from compassgait.batch import step_batch

    states = np.asarray(Grid.thesis().states())
    states = states[:: max(1, len(states) // n_states)][:n_states]
    params = ModelParams()
    action = heuristic_action(thesis.TABLE_6_2_BOUNDS, 0.4, 27.5 * thesis.DEG)
    heights = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
    xs = jnp.asarray(states)
    jax.block_until_ready(step_batch(params, xs, action, heights))
    t0 = time.perf_counter()
    out = jax.block_until_ready(step_batch(params, xs, action, heights))
    wall = time.perf_counter() - t0
    np.savez(out_path, fallen=np.asarray(out.fallen), n=np.asarray(out.crossing_updates),
             x=np.asarray(out.next_state, np.float64), e=np.asarray(out.energy, np.float64),
             wall=wall, dtype=str(out.next_state.dtype))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=2565)
    ap.add_argument("--json", default=None)
    ap.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--_out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    from compassgait.devices import n_devices, use_all_cores

    use_all_cores()  # before jax initialises (children inherit XLA_FLAGS)
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # kept between runs (COMPASSGAIT_JAX_CACHE=off: not)
    if args._child:
        run(args._child, args.states, args._out)
        return None
    res = {}
    with tempfile.TemporaryDirectory() as tmp:
        for prec in ("float64", "float32"):
            path = os.path.join(tmp, f"{prec}.npz")
            subprocess.run([sys.executable, __file__, "--states", str(args.states),
                            "--_child", prec, "--_out", path], check=True)
            res[prec] = dict(np.load(path))
    a, b = res["float64"], res["float32"]
    both = ~a["fallen"] & ~b["fallen"]
    dn = np.abs(a["n"] - b["n"])[both]
    dx = np.abs(a["x"] - b["x"])[both]
    de = np.abs(a["e"] - b["e"])[both]
    summary = dict(
        states=args.states, dtype_float32_run=str(b["dtype"]),
        fall_flag_agreement=float(np.mean(a["fallen"] == b["fallen"])),
        crossing_update_agreement=float(np.mean(dn == 0)), max_crossing_update_diff=int(dn.max()),
        median_abs_dx=np.median(dx, 0).tolist(), p99_abs_dx=np.percentile(dx, 99, 0).tolist(),
        max_abs_dx=dx.max(0).tolist(), p99_abs_energy_j=float(np.percentile(de, 99)),
        wall_float64_s=float(a["wall"]), wall_float32_s=float(b["wall"]),
        speedup_float32=float(a["wall"] / b["wall"]), n_devices=n_devices())
    for k, v in summary.items():
        print(f"{k:<28} {v}")
    if args.json:
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        from compassgait.io import write_json

        write_json(args.json, summary)
    return summary


if __name__ == "__main__":
    main()
