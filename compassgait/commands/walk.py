"""``compassgait walk | animate | reproduce``: the chapter-6 hierarchical controller."""

from __future__ import annotations

import time
from pathlib import Path

from compassgait.commands import INTERPOLATIONS, add_stride, check_chain_lookup, check_stride


def _add_common(p) -> None:
    p.add_argument("--table", default="results/walk/table.npz",
                   help="ch. 6 transition table (.npz); built (and cached) if missing "
                        "(default %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="rebuild --table if it exists but was built from other inputs")
    add_stride(p, [3, 3, 3, 2], "used when --table is built; the default is a coarse grid, "
                                "minutes to build")
    p.add_argument("--fine-weights", type=int, default=0,
                   help="use linspace(0, 1, n) heuristic weights, n >= 2, instead of the "
                        "thesis's 6 (default %(default)s = the thesis's)")
    p.add_argument("--max-step-time", type=float, default=5.0,
                   help="swing time limit > 0 [s] (default %(default)s)")
    p.add_argument("--sigma", type=float, default=0.01,
                   help="Gaussian terrain roughness > 0 [m] (default %(default)s)")
    p.add_argument("--terrain-samples", default=None, metavar="FILE",
                   help="measured terrain in place of --sigma: one height in metres per line, "
                        "each counted at its nearest table height "
                        "(compassgait.terrain.from_samples; default: none)")
    p.add_argument("--weights", type=float, nargs=3, metavar=("W_R", "W_E", "W_S"),
                   default=[1.0, 1.25, 0.0325],
                   help="Eq. 6.1 weights, finite and >= 0 (default %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="PRNG seed, integer >= 0 (default %(default)s)")
    p.add_argument("--off-grid", choices=("stop", "nearest"), default="stop",
                   help="closed loop: stop a walker whose state leaves the grid, or use the "
                        "nearest edge bin's action (default %(default)s)")
    p.add_argument("--interpolation", choices=INTERPOLATIONS, default="nearest",
                   help="successor rule of the chain and policy lookup of the closed loop: "
                        "nearest bin, or Kuhn-simplex weights / interpolated Q "
                        "(simplex_x1_nearest: X1 to its nearest value, the simplex over "
                        "X2..X4) (walk only; default %(default)s)")


def register(sub) -> None:
    """Add ``walk``, ``animate`` and ``reproduce`` to the CLI's subparsers."""
    _register_walk(sub)
    _register_animate(sub)
    _register_reproduce(sub)


def _register_walk(sub) -> None:
    p = sub.add_parser("walk", help="learn a ch. 6 policy (Eq. 6.1 VI) and walk 1 km on the "
                                    "chain and closed loop on the continuous model",
                       description="Build/reuse the transition table, solve Eq. 6.1 value "
                                   "iteration for the weights, then walk: (a) on the chain, "
                                   "(b) closed loop on the continuous model.")
    _add_common(p)
    p.add_argument("--walkers", type=int, default=16,
                   help="closed-loop walkers on the continuous model, >= 1 (default "
                        "%(default)s)")
    p.add_argument("--chain-walkers", type=int, default=500,
                   help="walkers on the MDP chain, >= 1 (default %(default)s)")
    p.add_argument("--km", type=float, default=1.0,
                   help="walk length > 0 [km] (default %(default)s)")
    p.add_argument("--max-steps", type=int, default=4000,
                   help="step limit per walker, >= 1 (default %(default)s)")
    p.add_argument("--chain-lookup", choices=("vertex", "successor"), default="vertex",
                   help="policy of the interpolated chain (a): each vertex's own greedy "
                        "action, or the closed loop's lookup (greedy interpolated Q) at each "
                        "continuous successor (compassgait.mdp.successor_chain; needs "
                        "--interpolation simplex; default %(default)s)")
    p.add_argument("--learn", action="store_true",
                   help="use the thesis's on-trajectory learning loop instead of sync VI")
    p.add_argument("--end-rate", action="store_true",
                   help="also estimate the closed loop's MFPT from each recorded step's end "
                        "probability over every height (compassgait.analysis.end_rate; "
                        "needs --off-grid stop and --walkers >= 2)")
    p.add_argument("--mesh-radius", type=float, nargs="+", default=None,
                   help="also evaluate the closed loop's policy on Saglam & Byl meshes of the "
                        "states it reaches, snapping within each radius > 0 in grid cells: "
                        "its MFPT without Monte Carlo (compassgait.mdp.mesh; give two or more "
                        "to see it converge; needs --off-grid stop; default: off)")
    p.add_argument("--policy", default=None, metavar="FILE",
                   help="walk this saved policy (compassgait solve --out) without re-solving; "
                        "refused unless it belongs to --table (spec hash, grid, actions, "
                        "--interpolation) (default: solve it)")
    p.add_argument("--profile", default=None, metavar="FILE",
                   help="also walk the closed loop over this terrain profile, one height in "
                        "metres per line, step i onto height i; reports the steps, distance "
                        "and why it stopped (default: none)")
    p.add_argument("--json", default=None, help="write the results to this file (default: none)")
    p.add_argument("--figure", default=None,
                   help="PNG file of the closed-loop state trajectory (default: none)")
    p.set_defaults(func=run_walk, check=check_walk)


def _register_animate(sub) -> None:
    p = sub.add_parser("animate", help="stick-figure GIF of a closed-loop walk",
                       description="Build/reuse the transition table, solve Eq. 6.1 value "
                                   "iteration for the weights, walk closed loop on the "
                                   "continuous model from the ch. 6 start state and write a "
                                   "stick-figure GIF of the steps (optionally the state "
                                   "trajectory as PNG).")
    _add_common(p)
    p.add_argument("--steps", type=int, default=10,
                   help="steps to animate, >= 1 (default %(default)s)")
    p.add_argument("--fps", type=int, default=20,
                   help="GIF frames per second, >= 1 (default %(default)s)")
    p.add_argument("--out", default="results/walk/walk.gif",
                   help="GIF file (default %(default)s)")
    p.add_argument("--plot", default=None,
                   help="also save the state-trajectory PNG to this file (default: none)")
    p.set_defaults(func=run_animate, check=check_animate)


def _register_reproduce(sub) -> None:
    p = sub.add_parser("reproduce", help="run every experiment (ch. 3-6) and write summary.md",
                       description="Runs the experiments ch3..ch6 in order (reusing complete "
                                   "ones with the same arguments and code, so an interrupted run "
                                   "resumes), then writes <out>/summary.md with the thesis's "
                                   "values beside ours.")
    from compassgait.reproduce import EXPERIMENTS

    p.add_argument("--quick", action="store_true",
                   help="coarse grids / few runs (its measured run time: docs/reproduce.md)")
    p.add_argument("--out", default=None,
                   help="output folder (default results/reproduce/quick or "
                        "results/reproduce/full; quick and full never share a folder)")
    p.add_argument("--only", nargs="+", default=None, choices=EXPERIMENTS, metavar="NAME",
                   help="run only these experiments, from: " + ", ".join(EXPERIMENTS) +
                        " (default: all, in that order)")
    p.add_argument("--force", action="store_true", help="rerun complete experiments")
    p.add_argument("--budget-minutes", type=float, default=None, metavar="N",
                   help="pick the largest settings predicted to fit in N > 0 minutes [min] (cost "
                        "model in compassgait/costmodel.py; prints what it chose and why; "
                        "default: none, the --quick or full settings as asked)")
    p.add_argument("--record", default=None, metavar="PATH",
                   help="also copy <out>/record.json here, e.g. docs/results/full.json "
                        "(default: none)")
    p.add_argument("--publish-figures", default=None, metavar="DIR",
                   help="copy the published figures (Fig. 3.3, 4.12, 4.18, 4.20, 5.6, 6.1) "
                        "to DIR as <name>_<mode>.png, e.g. docs/img (default: none)")
    p.set_defaults(func=run_reproduce, check=check_reproduce)


def _check_common(args) -> None:
    """Validate the options shared by walk and animate (before any table build)."""
    from compassgait._validate import require_number, require_numbers
    from compassgait.io import check_output_path

    check_stride(args.stride)
    if args.fine_weights != 0:
        require_number("--fine-weights", args.fine_weights, lo=2, integer=True)
    require_number("--max-step-time", args.max_step_time, lo=0.0, lo_open=True, unit="s")
    require_number("--sigma", args.sigma, lo=0.0, lo_open=True, unit="m")
    require_numbers("--weights", args.weights, lo=0.0)
    require_number("--seed", args.seed, lo=0, integer=True)
    check_output_path(args.table, "--table", suffix=".npz")
    for opt in ("terrain_samples", "policy", "profile"):
        f = getattr(args, opt, None)
        if f is not None and not Path(f).is_file():
            raise ValueError(f"--{opt.replace('_', '-')} {f}: file not found")


def _check_cached_table(path, params, grid, acts) -> None:
    """A cached ``--table`` built from other inputs: one line naming the fix (CLI options)."""
    from compassgait.mdp.table import read_metadata, spec_hash, table_spec
    from compassgait.terrain import thesis_heights

    if not Path(path).exists():
        return
    spec = table_spec(params, grid, acts, thesis_heights())
    meta = read_metadata(path)
    if meta.get("spec_hash") != spec_hash(spec):
        diff = sorted(k for k in spec if meta.get("spec", {}).get(k) != spec[k])
        raise ValueError(f"--table {path} was built from different inputs (differing: {diff}); "
                         "pass --overwrite to rebuild it, delete it, or choose another --table")


def _terrain_probs(args):
    """``--terrain-samples`` binned on the thesis's heights (the walk tables' heights), or
    ``--sigma``'s Gaussian; read and checked before any table work."""
    from compassgait import terrain

    if getattr(args, "terrain_samples", None):
        try:
            return terrain.from_samples(terrain.read_samples(args.terrain_samples))
        except ValueError as exc:
            raise ValueError(f"--terrain-samples {args.terrain_samples}: {exc}") from None
    return terrain.gaussian(args.sigma)


def _setup(args, before_build=None):
    from compassgait.control.heuristic import heuristic_actions
    from compassgait.mdp import build_table
    from compassgait.mdp.grid import Grid
    from compassgait.model.params import ModelParams

    _check_common(args)
    params = ModelParams(max_step_time=args.max_step_time)
    grid = Grid.strided(args.stride if len(args.stride) == 4 else args.stride[0])
    import numpy as np

    ws = (np.linspace(0, 1, args.fine_weights) if args.fine_weights > 1
          else np.asarray((0.0, 0.2, 0.4, 0.6, 0.8, 1.0)))
    acts = heuristic_actions(weights=ws)
    probs = _terrain_probs(args)
    if before_build is not None:
        before_build(grid, acts)
    if not args.overwrite:
        _check_cached_table(args.table, params, grid, acts)
    Path(args.table).parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    table = build_table(params, grid, acts, path=args.table, overwrite=args.overwrite)
    print(f"table {tuple(table.next_index.shape)} ready in {time.perf_counter() - t0:.1f} s")
    return params, acts, table, probs


def _policy(args, table, probs, params):
    """(policy [S], values [S]) of ``--weights`` on the table: Eq. 6.1 VI, or the learning
    loop with ``--learn``."""
    import jax

    from compassgait.mdp.learning import learn_on_trajectory
    from compassgait.mdp.value_iteration import solve_weights

    if getattr(args, "learn", False):
        r = learn_on_trajectory(jax.random.PRNGKey(args.seed), table, probs,
                                        args.weights, params=params)
        print(f"learning loop: {int(r.steps)} steps, {int(r.falls)} falls, stopping rule "
              f"{'met' if bool(r.converged) else 'NOT met'}")
        return r.policy, r.values
    r = solve_weights(table, probs, args.weights)
    return r.policy[0], r.values[0]


def check_walk(args) -> None:
    """``walk``'s options and output paths, before JAX is imported."""
    from compassgait._validate import require_number
    from compassgait.io import check_output_path

    _check_common(args)
    require_number("--km", args.km, lo=0.0, lo_open=True, unit="km")
    require_number("--walkers", args.walkers, lo=1, integer=True)
    require_number("--chain-walkers", args.chain_walkers, lo=1, integer=True)
    require_number("--max-steps", args.max_steps, lo=1, integer=True)
    for opt in ("json", "figure"):
        if getattr(args, opt):
            check_output_path(getattr(args, opt), f"--{opt}")
    check_chain_lookup(args)
    end_rate = bool(getattr(args, "end_rate", False))
    if end_rate and args.off_grid != "stop":
        raise ValueError("--end-rate: needs --off-grid stop (its ends are falls and grid exits)")
    if end_rate and args.walkers < 2:
        raise ValueError(f"--end-rate: needs --walkers >= 2 (its interval comes from the "
                         f"walkers), got {args.walkers}")
    mesh_r = getattr(args, "mesh_radius", None)
    if mesh_r is not None:
        for r in mesh_r:
            require_number("--mesh-radius", r, lo=0.0, lo_open=True, unit="grid cells")
        if args.off_grid != "stop":
            raise ValueError("--mesh-radius: needs --off-grid stop (the mesh chain ends where "
                             "the closed loop leaves the grid)")
    if getattr(args, "policy", None) and getattr(args, "learn", False):
        raise ValueError("--policy: walks a saved policy; --learn would learn another")


def run_walk(args) -> int:
    import jax
    import numpy as np

    from compassgait import thesis
    from compassgait.evaluate import Chain, ClosedLoop, evaluate_policy
    from compassgait.io import write_json

    lookup_rule = check_chain_lookup(args)
    end_rate = bool(getattr(args, "end_rate", False))
    mesh_r = getattr(args, "mesh_radius", None)
    interp = getattr(args, "interpolation", "nearest")
    loaded = None
    if getattr(args, "policy", None):
        from compassgait.policy import load_policy

        loaded = load_policy(args.policy)

        def before_build(grid, acts):  # refuse a foreign policy before building the table
            loaded.check_matches(grid=grid, actions=acts, interpolation=interp,
                                 name=f"--policy {args.policy}")
    else:
        before_build = None
    profile = None
    if getattr(args, "profile", None):
        from compassgait.closed_loop import check_profile
        from compassgait.terrain import read_samples

        profile = check_profile(read_samples(args.profile), 1)[0]
    params, acts, table, probs = _setup(args, before_build)
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    target = 1000.0 * args.km
    t0 = time.perf_counter()
    chain_key = jax.random.PRNGKey(args.seed + 1)
    chain_steps = max(args.max_steps, 10)
    policy, kind, successors = _walk_policy(args, params, acts, table, probs, loaded, interp,
                                            lookup_rule)
    evaluators = [Chain(kind=kind, n_walkers=args.chain_walkers, max_steps=chain_steps,
                        key=chain_key),
                  ClosedLoop(n_walkers=args.walkers, max_steps=args.max_steps,
                             off_grid=args.off_grid, end_rate=end_rate,
                             key=jax.random.PRNGKey(args.seed + 2))]
    evaluators += [Chain(kind="mesh", radius=float(r), n_walkers=args.chain_walkers,
                         max_steps=chain_steps, key=jax.random.fold_in(chain_key, 11))
                   for r in mesh_r or []]
    ev = evaluate_policy(jax.random.PRNGKey(args.seed), policy, evaluators, params=params,
                         x0=x0, table=table, successors=successors, target_m=target,
                         probs=probs, heights=table.heights)
    if kind == "successor_lookup":
        print(f"successor-lookup chain: {ev[kind].extra['pairs']} reachable (state, action) "
              "pairs")
    a, b = ev[kind].summary, ev["closed_loop"].summary
    rate = ev["closed_loop"].extra.get("end_rate")
    exits = _exit_sides(table.grid, ev["closed_loop"].extra["final_x"],
                        ev["closed_loop"].stats.left_grid)
    meshes = [{k: v for k, v in ev[e.name].extra.items() if k != "lambda2"}
              for e in evaluators[2:]] or None
    wall = time.perf_counter() - t0
    _print_evaluation(ev, kind, exits, rate, meshes)
    profile_walk = None
    if profile is not None:
        profile_walk = _profile_walk(args, params, table, acts, policy, x0, profile, target)
    print(f"walks: {wall:.1f} s")
    if args.json:
        write_json(args.json, {"weights": args.weights, "sigma": args.sigma, "chain": a,
                               "closed_loop": b, "closed_loop_exit_sides": exits,
                               "closed_loop_end_rate": rate, "mesh_chains": meshes,
                               "off_grid": args.off_grid,
                               "interpolation": interp, "chain_lookup": lookup_rule,
                               "terrain_samples": getattr(args, "terrain_samples", None),
                               "policy_file": getattr(args, "policy", None),
                               "profile_walk": profile_walk,
                               "evaluation": ev.to_record()})
    if args.figure:
        _animate(args, params, acts, table, probs, np.asarray(policy.policy), steps=20,
                 gif=None, plot=args.figure)
    return 0


def _walk_policy(args, params, acts, table, probs, loaded, interp: str, lookup_rule: str):
    """The policy ``walk`` evaluates: ``(Policy, chain kind, successors or None)``. A saved
    policy (``loaded``) is checked against the table, not re-solved; otherwise the
    nearest-bin VI of the table (``interp`` 'nearest'), or the interpolated-Q solve of the
    table's successors."""
    import jax.numpy as jnp
    import numpy as np

    from compassgait.mdp.interpolated import solve_tradeoff_interpolated
    from compassgait.mdp.successors import successors_for_table
    from compassgait.policy import Policy

    successors = None
    if loaded is not None:
        loaded.check_matches(table=table, actions=acts, interpolation=interp,
                             name=f"--policy {args.policy}")
        print(f"policy {args.policy} ({loaded.meta}) walked without re-solving")
        pol, values = np.asarray(loaded.policy), np.asarray(loaded.values)
        q = None if loaded.q is None else np.asarray(loaded.q)
        if interp == "nearest":
            kind = "tensor"
        else:
            successors = successors_for_table(args.table)
            kind = "successor_lookup" if lookup_rule == "successor" else "interpolated"
    elif interp == "nearest":
        pol, values = _policy(args, table, probs, params)
        q = None
        kind = "tensor"
    else:  # simplex successors on the chain, interpolated-Q lookup in the loop
        if getattr(args, "learn", False):
            raise ValueError("--learn: only with --interpolation nearest")
        pol, q, _, _ = solve_tradeoff_interpolated(args.table, table, probs, args.weights,
                                                   interp)
        values = np.min(q, axis=1)
        successors = successors_for_table(args.table)
        kind = "successor_lookup" if lookup_rule == "successor" else "interpolated"
    policy = Policy(policy=jnp.asarray(pol, jnp.int32), values=jnp.asarray(values),
                    q=None if q is None else jnp.asarray(q), grid=table.grid, actions=acts,
                    heights=table.heights, probs=jnp.asarray(probs), interpolation=interp,
                    table_spec_hash=table.spec_hash)
    return policy, kind, successors


def _print_evaluation(ev, kind: str, exits: dict, rate, meshes) -> None:
    """The chain (a) beside the closed loop (b), their falls and grid exits, the closed
    loop's end rate and the mesh chains, as ``walk`` prints them."""
    a, b = ev[kind].summary, ev["closed_loop"].summary
    cl = ev["closed_loop"]
    keys = ("completed_fraction", "speed_mps", "sct_total_mass", "sct_thesis_3g",
            "mean_steps", "falls_per_km", "energy_per_step_j", "mfpt_censored_mle")
    print(f"{'quantity':<22}{'chain (a)':>14}{'closed loop (b)':>18}")
    for k in keys:
        print(f"{k:<22}{a[k]:>14.4g}{b[k]:>18.4g}")
    print(f"{'falls / grid exits':<22}{ev[kind].falls:>8} / {ev[kind].grid_exits:<5}"
          f"{cl.falls:>12} / {cl.grid_exits}")
    if exits:
        print("closed loop left the grid: " + ", ".join(f"{k} {v}" for k, v in exits.items()))
    if rate is not None:
        lo, hi = rate["mfpt_95"]
        print(f"closed loop end rate: MFPT {rate['mfpt']:.4g} steps (95 % {lo:.4g}-{hi:.4g}) "
              f"from {rate['end_sum']:.4g} expected ends in {rate['steps_on_grid']} on-grid "
              f"steps ({rate['ends_counted']} counted)")
    for mesh in meshes or []:
        print(f"mesh chain (radius {mesh['radius']:g} cells, {mesh['points']} points): MFPT "
              f"{mesh['mfpt_qsd']:.4g} steps (from the start {mesh['mfpt_from_start']:.4g}); "
              f"snap / move {mesh['snap_over_move_qsd']:.2f}")


def _profile_walk(args, params, table, acts, policy, x0, profile, target: float) -> dict:
    """One closed-loop walk over the ``--profile`` terrain samples (its steps, distance,
    energy and why it stopped), printed and returned for the JSON."""
    import jax

    from compassgait.closed_loop import STOP_REASONS, closed_loop_walks, stop_reasons

    st = closed_loop_walks(jax.random.PRNGKey(args.seed + 3), params, table.grid, acts,
                           policy, x0, None, 1, profile=profile, target_m=target,
                           max_steps=args.max_steps, off_grid=args.off_grid)
    walk = {"profile": args.profile, "profile_steps": int(profile.size),
            "steps": int(st.steps[0]), "distance_m": float(st.distance[0]),
            "energy_j": float(st.energy[0]),
            "stopped": STOP_REASONS[int(stop_reasons(st, args.max_steps, profile.size)[0])]}
    print(f"profile {args.profile}: {walk['steps']} of {profile.size} steps, "
          f"{walk['distance_m']:.3f} m, stopped: {walk['stopped']}")
    return walk


def _exit_sides(grid, x_end, left_grid) -> dict:
    """The closed loop's grid exits per axis side, the sides with none left out."""
    from compassgait.analysis.walks import exit_side_counts

    return {k: v for k, v in exit_side_counts(grid, x_end, left_grid).items() if v}


def _animate(args, params, acts, table, probs, pol, *, steps, gif, plot, fps=20):
    import jax
    import numpy as np

    from compassgait import thesis
    from compassgait.analysis.animation import animate_walk, plot_state_trajectory
    from compassgait.closed_loop import run_closed_loop

    rec = run_closed_loop(jax.random.PRNGKey(args.seed + 3), params, table.grid, acts, pol,
                          thesis.state_si(thesis.WALK_START_STATE), probs, 1,
                          heights=table.heights, max_steps=steps, record=True,
                          off_grid="nearest").records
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


def check_animate(args) -> None:
    """``animate``'s options and output paths, before JAX is imported."""
    from compassgait._validate import require_number
    from compassgait.io import check_output_path

    _check_common(args)
    require_number("--steps", args.steps, lo=1, integer=True)
    require_number("--fps", args.fps, lo=1, integer=True)
    check_output_path(args.out, "--out")
    if args.plot:
        check_output_path(args.plot, "--plot")


def run_animate(args) -> int:
    params, acts, table, probs = _setup(args)
    pol, _ = _policy(args, table, probs, params)
    _animate(args, params, acts, table, probs, pol, steps=args.steps, gif=args.out,
             plot=args.plot, fps=args.fps)
    return 0


def check_reproduce(args) -> None:
    """``reproduce``'s options and output folder, before JAX is imported."""
    from compassgait._validate import require_number
    from compassgait.io import check_output_path
    from compassgait.reproduce import default_out

    if args.budget_minutes is not None:
        if args.quick:
            raise ValueError("--budget-minutes: picks the settings itself; drop --quick")
        require_number("--budget-minutes", args.budget_minutes, lo=0.0, lo_open=True,
                       unit="min")
    if args.out is not None:
        check_output_path(args.out, "--out", directory=True)
    elif args.budget_minutes is None:
        check_output_path(default_out(args.quick), "--out", directory=True)


def run_reproduce(args) -> int:
    from compassgait.io import check_output_path
    from compassgait.reproduce import MAIN_FIGURE, default_out, reproduce

    quick, overrides, choice = args.quick, None, None
    if args.budget_minutes is not None:  # a budget picks the settings (compassgait.costmodel)
        from compassgait.costmodel import choose, explain
        from compassgait.reproduce import EXPERIMENTS

        choice = choose(60.0 * args.budget_minutes, args.only or EXPERIMENTS)
        print(explain(choice))
        quick, overrides = choice["quick"], choice["overrides"]
    out = default_out(quick) if args.out is None else args.out
    check_output_path(out, "--out", directory=True)
    t0 = time.perf_counter()
    status = reproduce(out, quick=quick, only=args.only, force=args.force,
                       overrides=overrides, budget=choice, record=args.record,
                       publish_figures=args.publish_figures)
    main_figure = Path(out) / MAIN_FIGURE  # absent when --only left the continuous phase out
    print(f"reproduce: {status}; {time.perf_counter() - t0:.0f} s; see {out}/summary.md"
          + (f" and {main_figure}" if main_figure.is_file() else ""))
    return 0


__all__ = [
    "check_animate", "check_reproduce", "check_walk", "register", "run_animate", "run_reproduce",
    "run_walk",
]
