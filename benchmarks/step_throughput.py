"""Step throughput: the Table 5.1 grid (25,650 Poincaré states) x one walking action
(heuristic w = 0.4 of Table 6.2, alpha_des = 27.5 deg) x the 17 thesis heights, float64.

Prints a table and writes JSON (``--json PATH``) with swings_per_second,
lane_updates_per_second (updates each lane actually needed, summed, per second),
compile_seconds, batch/chunk sizes, JAX version and devices.

    python benchmarks/step_throughput.py [--chunk 4096] [--states N] [--json out.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time


def _early_devices() -> None:
    """``--host-devices N`` must set XLA_FLAGS before jax is imported; without it (and without
    a user XLA_FLAGS) every available core becomes one XLA host device."""
    if "--host-devices" in sys.argv:
        n = sys.argv[sys.argv.index("--host-devices") + 1]
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={n}")
    else:
        from compassgait.devices import use_all_cores

        use_all_cores()
        from compassgait.compile_cache import enable_compile_cache

        enable_compile_cache()  # kept between runs (COMPASSGAIT_JAX_CACHE=off: not)


_early_devices()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from compassgait import thesis  # noqa: E402
from compassgait.batch import step_batch  # noqa: E402
from compassgait.control.action import Action  # noqa: E402
from compassgait.control.heuristic import heuristic_action  # noqa: E402
from compassgait.io import write_json  # noqa: E402
from compassgait.mdp.grid import Grid  # noqa: E402
from compassgait.model.params import ModelParams  # noqa: E402
from compassgait.step import step_unchecked  # noqa: E402

OCTAVE_SWINGS_PER_S = 7.3
"""The appendix code in GNU Octave on this kind of machine (issue 2)."""
DRAKE_PASSIVE_STEPS_PER_S = 5951.998926164171
"""Drake's median passive steps/s here (refdata timing, project masses: ~6,000)."""


def thesis_grid_states() -> np.ndarray:
    """The 25,650 Table 5.1 states [N, 4] (SI), row-major (X1, X2, X3, X4)."""
    return np.asarray(Grid.thesis().states())


def walking_action() -> Action:
    """Table 6.2 heuristic at w = 0.4, alpha_des = 27.5 deg."""
    return heuristic_action(thesis.TABLE_6_2_BOUNDS, 0.4, 27.5 * thesis.DEG)


def make_vmap_runner(params, action, heights):
    """Baseline: jit(vmap(step_unchecked)) over fixed chunks (each waits on its slowest lane)."""
    @jax.jit
    def run(xs):
        out = jax.vmap(lambda x: step_unchecked(params, x, action, heights,
                                                track_convergence=False))(xs)
        return out.fallen, out.updates
    return run


def run_vmap(run, states, chunk):
    n = states.shape[0]
    pad = (-n) % chunk
    xs = np.concatenate([states, np.repeat(states[-1:], pad, axis=0)]) if pad else states
    fallen = [np.asarray(run(jnp.asarray(xs[i:i + chunk]))[0]) for i in range(0, len(xs), chunk)]
    return np.concatenate(fallen)[:n]


def c_baseline(params, action, heights, states):
    """Compile and run benchmarks/c_baseline/swing.c on the same post-impact states.

    Returns (swings, updates, seconds) or None if no C compiler is available.
    """
    import shutil
    import subprocess
    import tempfile

    from compassgait.model.impact import impact
    from compassgait.model.kinematics import joint_state_unchecked

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "c_baseline", "swing.c")
    q_post = jax.vmap(lambda x: impact(params, joint_state_unchecked(params, x)[0],
                                       action.impulse).q_post)(jnp.asarray(states))
    ns = int(action.kp.shape[-1])
    per = np.concatenate([np.asarray(q_post), np.full((len(states), 1), float(action.alpha_des)),
                          np.tile(np.asarray(action.kp), (len(states), 1)),
                          np.tile(np.asarray(action.kd), (len(states), 1))], axis=1)
    prm = [float(params.leg_mass), float(params.hip_mass), float(params.leg_length),
           float(params.leg_com), float(params.gravity), params.dt,
           float(params.scuff_clearance), params.max_updates]
    blob = np.concatenate([[len(states), len(heights), ns], prm,
                           np.asarray(action.sector_bounds), np.asarray(heights), per.ravel()])
    with tempfile.TemporaryDirectory() as tmp:
        exe, inp = os.path.join(tmp, "swing"), os.path.join(tmp, "in.bin")
        subprocess.run([cc, "-O2", "-o", exe, src, "-lm"], check=True)
        blob.astype("<f8").tofile(inp)
        out = subprocess.run([exe, inp], check=True, capture_output=True, text=True).stdout
    n, updates, seconds, _ = out.split()
    return int(n), int(updates), float(seconds)


def timed(fn, repeats):
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t0)
    return min(walls), walls, res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pool", type=int, default=None, help="lanes per device (step_batch)")
    ap.add_argument("--refill-every", type=int, default=None)
    ap.add_argument("--chunk", type=int, default=4096, help="chunk of the vmap baseline")
    ap.add_argument("--states", type=int, default=None, help="use only N grid states (strided)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--baseline-states", type=int, default=4096,
                    help="states for the jit(vmap(step)) baseline (0 to skip)")
    ap.add_argument("--no-c-baseline", action="store_true",
                    help="skip the hand-written scalar C loop baseline")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="split the CPU into N XLA host devices (sets XLA_FLAGS; default: "
                         "one per available core unless XLA_FLAGS is set)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    params = ModelParams()
    heights = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
    action = walking_action()
    states = thesis_grid_states()
    if args.states:
        states = states[:: max(1, states.shape[0] // args.states)][: args.states]
    n = states.shape[0]
    kw = {}
    if args.pool:
        kw["pool"] = args.pool
    if args.refill_every:
        kw["refill_every"] = args.refill_every
    xs = jnp.asarray(states)
    t0 = time.perf_counter()
    jax.block_until_ready(step_batch(params, xs, action, heights, **kw))
    first_s = time.perf_counter() - t0
    wall, walls, out = timed(lambda: step_batch(params, xs, action, heights, **kw), args.repeats)
    compile_s = max(first_s - wall, 0.0)
    updates = int(np.asarray(out.updates).sum())
    res = dict(
        states=n, heights=int(heights.shape[0]), dtype="float64", integrator=params.integrator,
        dt=params.dt, max_step_time=params.max_step_time, method="compassgait.batch.step_batch",
        pool_per_device=kw.get("pool", "default"), refill_every=kw.get("refill_every", "default"),
        wall_seconds=wall, all_wall_seconds=walls, compile_seconds=compile_s,
        swings_per_second=n / wall, step_outcomes_per_second=n * int(heights.shape[0]) / wall,
        lane_updates=updates, lane_updates_per_second=updates / wall,
        mean_updates_per_swing=updates / n,
        fallen_fraction=float(np.asarray(out.fallen).mean()),
        ratio_vs_octave=n / wall / OCTAVE_SWINGS_PER_S,
        ratio_vs_drake_passive=n / wall / DRAKE_PASSIVE_STEPS_PER_S,
        jax_version=jax.__version__, devices=[str(d) for d in jax.devices()],
        n_devices=len(jax.devices()),
        machine=platform.machine(), cpu_count=os.cpu_count(),
    )
    if args.baseline_states:
        nb = min(args.baseline_states, n)
        base_states = states[:: max(1, n // nb)][:nb]
        run = make_vmap_runner(params, action, heights)
        chunk = min(args.chunk, nb)
        run_vmap(run, base_states[:chunk], chunk)  # compile
        bwall, _, _ = timed(lambda: run_vmap(run, base_states, chunk), 1)
        res.update(baseline_method="jit(vmap(step_unchecked)) in fixed chunks",
                   baseline_states=nb, baseline_chunk=chunk,
                   baseline_swings_per_second=nb / bwall,
                   speedup_vs_vmap_baseline=(n / wall) / (nb / bwall))
    if not args.no_c_baseline:
        cb = c_baseline(params, action, heights, states)
        if cb is not None:
            cn, cu, cs = cb
            res.update(c_baseline_swings_per_second=cn / cs, c_baseline_updates_per_second=cu / cs,
                       c_baseline_updates=cu,
                       lane_updates_ratio_vs_c=(updates / wall) / (cu / cs),
                       swings_ratio_vs_c=(n / wall) / (cn / cs))
    print(f"{'quantity':<34}{'value':>16}")
    for k in ("states", "heights", "compile_seconds", "wall_seconds", "swings_per_second",
              "step_outcomes_per_second", "mean_updates_per_swing", "lane_updates_per_second",
              "fallen_fraction", "ratio_vs_octave", "ratio_vs_drake_passive",
              "baseline_swings_per_second", "speedup_vs_vmap_baseline",
              "c_baseline_swings_per_second", "c_baseline_updates_per_second",
              "lane_updates_ratio_vs_c", "swings_ratio_vs_c"):
        if k not in res:
            continue
        v = res[k]
        print(f"{k:<34}{v:>16.4g}" if isinstance(v, float) else f"{k:<34}{v:>16}")
    print(f"jax {jax.__version__} on {res['devices']}")
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return res


if __name__ == "__main__":
    main()
