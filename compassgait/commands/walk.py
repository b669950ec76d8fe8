"""``compassgait walk | animate | reproduce``: the chapter-6 hierarchical controller."""

from __future__ import annotations

import time
from pathlib import Path


def _add_common(p) -> None:
    p.add_argument("--table", default="results/walk/table.npz",
                   help="ch. 6 transition table (.npz); built (and cached) if missing")
    p.add_argument("--stride", type=int, nargs="+", default=[3, 3, 3, 2],
                   help="grid stride per axis X1..X4 when building (1 1 1 1 = Table 5.1; "
                        "the default is a coarse grid, minutes to build)")
    p.add_argument("--fine-weights", type=int, default=0,
                   help="use linspace(0, 1, n) heuristic weights instead of the thesis's 6")
    p.add_argument("--max-step-time", type=float, default=5.0, help="swing time limit [s]")
    p.add_argument("--sigma", type=float, default=0.01, help="Gaussian roughness [m]")
    p.add_argument("--weights", type=float, nargs=3, metavar=("W_R", "W_E", "W_S"),
                   default=[1.0, 1.25, 0.0325], help="Eq. 6.1 weights")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--off-grid", choices=("stop", "nearest"), default="stop",
                   help="closed loop: stop a walker whose state leaves the grid, or use the "
                        "nearest edge bin's action")


def register(sub) -> None:
    p = sub.add_parser("walk", help="learn a ch. 6 policy (Eq. 6.1 VI) and walk 1 km on the "
                                    "chain and closed loop on the continuous model",
                       description="Build/reuse the transition table, solve Eq. 6.1 value "
                                   "iteration for the weights, then walk: (a) on the chain, "
                                   "(b) closed loop on the continuous model.")
    _add_common(p)
    p.add_argument("--walkers", type=int, default=16, help="closed-loop walkers")
    p.add_argument("--chain-walkers", type=int, default=500)
    p.add_argument("--km", type=float, default=1.0, help="walk length [km]")
    p.add_argument("--max-steps", type=int, default=4000)
    p.add_argument("--learn", action="store_true",
                   help="use the thesis's on-trajectory learning loop instead of sync VI")
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--figure", default=None, help="PNG of the closed-loop state trajectory")
    p.set_defaults(func=run_walk)

    p = sub.add_parser("animate", help="stick-figure GIF of a closed-loop walk")
    _add_common(p)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--fps", type=int, default=20)
    p.add_argument("--out", default="results/walk/walk.gif")
    p.add_argument("--plot", default=None, help="also save the state-trajectory PNG here")
    p.set_defaults(func=run_animate)

    p = sub.add_parser("reproduce", help="run every experiment (ch. 3-6) and write summary.md",
                       description="Runs experiments/ch3..ch6 in order (skipping complete "
                                   "ones, so an interrupted run resumes), then writes "
                                   "<out>/summary.md with the thesis's values beside ours.")
    p.add_argument("--quick", action="store_true",
                   help="coarse grids / few runs (about 10 minutes on 2 cores)")
    p.add_argument("--out", default="results/reproduce")
    p.add_argument("--only", nargs="+", default=None, help="subset of the experiments")
    p.add_argument("--force", action="store_true", help="rerun complete experiments")
    p.set_defaults(func=run_reproduce)


def _setup(args):
    from compassgait import terrain, walking
    from compassgait.mdp import build_table
    from compassgait.model.params import ModelParams

    if len(args.stride) not in (1, 4):
        raise ValueError(f"--stride {args.stride}: give 1 or 4 integers")
    if args.sigma <= 0:
        raise ValueError(f"--sigma={args.sigma}: must be > 0 m")
    params = ModelParams(max_step_time=args.max_step_time)
    grid = walking.strided_grid(args.stride if len(args.stride) == 4 else args.stride[0])
    import numpy as np

    ws = (np.linspace(0, 1, args.fine_weights) if args.fine_weights > 1
          else np.asarray((0.0, 0.2, 0.4, 0.6, 0.8, 1.0)))
    acts = walking.walking_action_set(weights=ws)
    Path(args.table).parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    table = build_table(params, grid, acts, path=args.table)
    print(f"table {tuple(table.next_index.shape)} ready in {time.perf_counter() - t0:.1f} s")
    probs = terrain.gaussian(args.sigma)
    return params, acts, table, probs


def _policy(args, table, probs, params):
    import jax

    from compassgait import walking

    if getattr(args, "learn", False):
        r = walking.learn_on_trajectory(jax.random.PRNGKey(args.seed), table, probs,
                                        args.weights, params=params)
        print(f"learning loop: {int(r.steps)} steps, {int(r.falls)} falls, stopping rule "
              f"{'met' if bool(r.converged) else 'NOT met'}")
        return r.policy
    return walking.solve_weights(table, probs, args.weights).policy[0]


def run_walk(args) -> int:
    import jax

    from compassgait import walking
    from compassgait.io import write_json

    params, acts, table, probs = _setup(args)
    if args.km <= 0 or args.walkers < 1 or args.chain_walkers < 1:
        raise ValueError("--km must be > 0 and --walkers/--chain-walkers >= 1")
    pol = _policy(args, table, probs, params)
    x0 = walking.start_state()
    s0 = int(table.grid.bin(x0))
    target = 1000.0 * args.km
    t0 = time.perf_counter()
    ch = walking.chain_walks(jax.random.PRNGKey(args.seed + 1), table, probs, pol, s0,
                             args.chain_walkers, target_m=target,
                             max_steps=max(args.max_steps, 10))
    a = walking.walk_summary(ch, params, target)
    st = walking.closed_loop_walks(jax.random.PRNGKey(args.seed + 2), params, table, acts, pol,
                                   x0, probs, args.walkers, target_m=target,
                                   max_steps=args.max_steps, off_grid=args.off_grid)
    b = walking.walk_summary(st, params, target)
    wall = time.perf_counter() - t0
    keys = ("completed_fraction", "speed_mps", "sct_total_mass", "sct_thesis_3g",
            "mean_steps", "falls_per_km", "energy_per_step_j", "mfpt_censored_mle")
    print(f"{'quantity':<22}{'chain (a)':>14}{'closed loop (b)':>18}")
    for k in keys:
        print(f"{k:<22}{a[k]:>14.4g}{b[k]:>18.4g}")
    print(f"walks: {wall:.1f} s")
    if args.json:
        write_json(args.json, {"weights": args.weights, "sigma": args.sigma, "chain": a,
                               "closed_loop": b, "off_grid": args.off_grid})
    if args.figure:
        _animate(args, params, acts, table, probs, pol, steps=20, gif=None, plot=args.figure)
    return 0


def _animate(args, params, acts, table, probs, pol, *, steps, gif, plot, fps=20):
    import jax
    import numpy as np

    from compassgait import walking
    from compassgait.analysis.animation import animate_walk, plot_state_trajectory

    _, rec = walking.closed_loop_walks(jax.random.PRNGKey(args.seed + 3), params, table, acts,
                                       pol, walking.start_state(), probs, 1, max_steps=steps,
                                       record=True, off_grid="nearest")
    n = max(1, int(np.asarray(rec.active[0]).sum()))
    xs, hs = np.asarray(rec.x[0])[:n], np.asarray(rec.height[0])[:n]
    aa = np.asarray(rec.action[0])[:n]
    sa = jax.tree_util.tree_map(lambda v: v[aa], acts)
    if gif:
        animate_walk(gif, params, xs, hs, sa, fps=fps)
        print(f"wrote {gif}")
    if plot:
        plot_state_trajectory(plot, params, xs, hs, sa)
        print(f"wrote {plot}")


def run_animate(args) -> int:
    if args.steps < 1:
        raise ValueError(f"--steps={args.steps}: must be >= 1")
    params, acts, table, probs = _setup(args)
    pol = _policy(args, table, probs, params)
    _animate(args, params, acts, table, probs, pol, steps=args.steps, gif=args.out,
             plot=args.plot, fps=args.fps)
    return 0


def run_reproduce(args) -> int:
    from compassgait.reproduce import MAIN_FIGURE, reproduce

    t0 = time.perf_counter()
    status = reproduce(args.out, quick=args.quick, only=args.only, force=args.force)
    print(f"reproduce: {status}; {time.perf_counter() - t0:.0f} s; see {args.out}/summary.md "
          f"and {args.out}/{MAIN_FIGURE}")
    return 0
