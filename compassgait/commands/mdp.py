"""``compassgait table | solve | sweep-roughness``: MDP tables, value iteration and MFPT."""

from __future__ import annotations

import time

from compassgait.commands import INTERPOLATIONS, add_stride, check_chain_lookup, check_stride

TABLE_CHUNK_SIZE = 65536
"""``--chunk-size`` default: compassgait.mdp.build.DEFAULT_CHUNK_SIZE, spelled out so that the
parser does not import jax before the devices are set up (a test checks they agree)."""


def _grid(name: str, stride: list[int]):
    """The ``--grid`` / ``--stride`` grid (arguments checked by :func:`check_table`)."""
    from compassgait.mdp import Grid

    return Grid.strided(check_stride(stride))


def _table_path(path: str):
    """``--table``: an existing ``.npz`` file (``ValueError`` naming it otherwise)."""
    from pathlib import Path

    p = Path(path)
    if p.suffix != ".npz":
        raise ValueError(f"--table {p}: expected a transition table file ending in .npz")
    if not p.is_file():
        raise ValueError(f"--table {p}: table file not found (build it with "
                         "'compassgait table --out ...')")
    return p


def _check_gamma(gamma) -> None:
    from compassgait._validate import require_number

    require_number("--gamma", gamma, lo=0.0, hi=1.0, lo_open=True, hi_open=True)


def _check_solve_args(args) -> None:
    from compassgait._validate import require_number, require_numbers
    from compassgait.io import check_output_path

    require_number("--sigma", args.sigma, lo=0.0, lo_open=True, unit="m")
    _check_gamma(args.gamma)
    require_number("--tol", args.tol, lo=0.0, lo_open=True, unit="cost units")
    if args.weights is not None:
        if args.cost != "tradeoff":
            raise ValueError("--weights: only used with --cost tradeoff")
        require_numbers("--weights", args.weights, lo=0.0)
    check_chain_lookup(args)
    if args.json:
        check_output_path(args.json, "--json")
    if args.out:
        check_output_path(args.out, "--out", suffix=".npz")
    _check_sample_files("--terrain-samples", [args.terrain_samples] if args.terrain_samples
                        else [])
    _table_path(args.table)


def _check_sample_files(option: str, files) -> None:
    """Terrain sample files exist (their contents are read before any solve work)."""
    from pathlib import Path

    for f in files:
        if not Path(f).is_file():
            raise ValueError(f"{option} {f}: file not found (one height in metres per line)")


def _samples_probs(option: str, path, heights):
    """The probabilities of the table's heights from a samples file (``ValueError`` naming
    the option and file: a bad line, or samples beyond the heights' outer bin edges)."""
    import numpy as np

    from compassgait import terrain

    try:
        return terrain.from_samples(terrain.read_samples(path), np.asarray(heights))
    except ValueError as exc:
        raise ValueError(f"{option} {path}: {exc}") from None


def register(sub) -> None:
    """Add ``table``, ``solve`` and ``sweep-roughness`` to the CLI's subparsers."""
    _register_table(sub)
    _register_solve(sub)
    _register_sweep(sub)


def _register_table(sub) -> None:
    p = sub.add_parser("table", help="build (or resume) an MDP transition table and save it",
                       description="Simulate every grid state x action x terrain height and "
                                   "save the transition table (.npz + .json). An interrupted "
                                   "build resumes from its finished chunks; an existing table "
                                   "with the same inputs is reused.")
    p.add_argument("--out", required=True,
                   help="table file (.npz; its metadata goes beside it as .json)")
    p.add_argument("--actions", choices=("robustness", "walking"), default="robustness",
                   help="ch. 5 PD controller x 9 step sizes, or ch. 6 9 x 6 heuristic actions "
                        "(default %(default)s)")
    p.add_argument("--grid", choices=("thesis",), default="thesis", metavar="NAME",
                   help="state grid: 'thesis' = Table 5.1, 19 x 10 x 15 x 9 states, the one "
                        "built-in grid (others: compassgait.mdp.Grid and build_table in "
                        "Python; default %(default)s)")
    add_stride(p, [1], "coarser grids build faster")
    p.add_argument("--max-step-time", type=float, default=5.0,
                   help="swing time limit > 0 [s] (default %(default)s)")
    p.add_argument("--chunk-size", type=int, default=TABLE_CHUNK_SIZE,
                   help="at most this many (state, action) pairs simulated per saved chunk, "
                        "integer >= 1; an interrupted build resumes per chunk (default "
                        "%(default)s)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-process build (jax.distributed): address of process 0; every "
                        "process runs the same command with its own --process-id, the chunks "
                        "are split over all processes' devices and process 0 writes the table "
                        "(default: one process)")
    p.add_argument("--num-processes", type=int, default=1,
                   help="number of processes with --coordinator (default %(default)s)")
    p.add_argument("--process-id", type=int, default=0,
                   help="this process's rank in [0, num-processes) (default %(default)s)")
    p.add_argument("--heartbeat-s", type=int, default=10,
                   help="with --coordinator: a process silent this many seconds (integer >= 1) "
                        "is reported lost, and every other process stops with one line naming "
                        "it and the command that resumes (default %(default)s)")
    p.add_argument("--overwrite", action="store_true",
                   help="rebuild even if --out exists with other inputs, discarding its "
                        "partial-build folder")
    p.add_argument("--no-wait", action="store_true",
                   help="if another build of --out is running (it holds <out>.lock), stop "
                        "with one line instead of waiting for it and reusing its table")
    p.set_defaults(func=run_table, check=check_table)


def _register_solve(sub) -> None:
    p = sub.add_parser("solve", help="value iteration + MFPT on a saved table (JSON out)",
                       description="Solve value iteration (Eq. 5.1) on a saved transition table "
                                   "for one terrain roughness, with the Eq. 5.3 robustness or "
                                   "the Eq. 6.1 tradeoff cost, then the mean first-passage "
                                   "time (MFPT, steps before a fall) of the greedy policy's "
                                   "chain; print them and optionally write values, policy and "
                                   "MFPT as JSON.")
    p.add_argument("--table", required=True, help="a saved transition table (.npz)")
    p.add_argument("--sigma", type=float, default=0.01,
                   help="Gaussian terrain roughness > 0 [m] (default %(default)s)")
    p.add_argument("--terrain-samples", default=None, metavar="FILE",
                   help="measured terrain in place of --sigma: one height in metres per line, "
                        "each counted at its nearest table height "
                        "(compassgait.terrain.from_samples; default: none)")
    p.add_argument("--out", default=None, metavar="POLICY.npz",
                   help="write the solved policy (policy, values, Q, grid, action set, rule, "
                        "terrain, the table's spec hash) to this file, for walk --policy and "
                        "compassgait.load_policy (default: none)")
    p.add_argument("--cost", choices=("robustness", "tradeoff"), default="robustness",
                   help="Eq. 5.3 robustness (fall = 1) or Eq. 6.1 tradeoff cost "
                        "(default %(default)s)")
    p.add_argument("--weights", type=float, nargs=3, metavar=("W_R", "W_E", "W_S"),
                   default=None, help="Eq. 6.1 tradeoff weights of the per-step cost -(W_R D + "
                                      "W_E D/E + W_S D/t), D [m], E [J], t [s]: W_R [1/m], "
                                      "W_E [J/m], W_S [s/m], finite and >= 0 (default: the "
                                      "thesis's 1 1.25 0.0325)")
    p.add_argument("--gamma", type=float, default=0.9,
                   help="discount factor in (0, 1) (default %(default)s)")
    p.add_argument("--tol", type=float, default=1e-10,
                   help="VI stops when max_s |V_new(s) - V(s)| < tol > 0, in cost units (with "
                        "--cost robustness: discounted steps; default %(default)s)")
    p.add_argument("--json", default=None,
                   help="write values, policy and MFPT to this file (default: none)")
    p.add_argument("--interpolation", choices=INTERPOLATIONS, default="nearest",
                   help="successor rule: the table's nearest bins, or Kuhn-simplex weights of "
                        "the continuous successors (re-simulated once and cached beside the "
                        "table as <stem>.successors.npz; simplex_x1_nearest: X1 to its "
                        "nearest value, the simplex over X2..X4) (default %(default)s)")
    p.add_argument("--chain-lookup", choices=("vertex", "successor"), default="vertex",
                   help="with --interpolation simplex, also report the MFPT of the chain with "
                        "the closed loop's policy lookup (greedy interpolated-Q action at "
                        "each continuous successor, from the ch. 6 walk start) beside the "
                        "vertex chain's (default %(default)s: the vertex chain only)")
    p.set_defaults(func=run_solve, check=_check_solve_args)


def _register_sweep(sub) -> None:
    p = sub.add_parser("sweep-roughness", help="MFPT vs sigma (one vmapped VI + MFPT call)",
                       description="For each terrain roughness sigma, solve the Eq. 5.3 "
                                   "robustness value iteration on a saved table and the MFPT "
                                   "of its greedy policy (all sigmas in one vmapped call); "
                                   "print the MFPT [steps] per sigma [m], optionally as JSON "
                                   "and a semi-log figure (ch. 5, Fig. 5.6).")
    p.add_argument("--table", required=True, help="a saved transition table (.npz)")
    p.add_argument("--sigmas", type=float, nargs="+",
                   default=[0.00375, 0.005, 0.0075, 0.01, 0.0125],
                   help="Gaussian terrain roughness values, each > 0 [m] (default "
                        "%(default)s)")
    p.add_argument("--terrain-samples", nargs="+", default=None, metavar="FILE",
                   help="measured terrains in place of --sigmas: files of one height in metres "
                        "per line, one MFPT per file (default: none)")
    p.add_argument("--gamma", type=float, default=0.9,
                   help="discount factor in (0, 1) (default %(default)s)")
    p.add_argument("--json", default=None,
                   help="write sigmas [m] and MFPTs [steps] to this file (default: none)")
    p.add_argument("--figure", default=None,
                   help="PNG file for the semi-log MFPT plot (default: none)")
    p.set_defaults(func=run_sweep, check=check_sweep)


def check_table(args) -> None:
    """``table``'s options and output path, before JAX is imported."""
    from compassgait._validate import require_number
    from compassgait.io import check_output_path

    check_stride(args.stride)
    require_number("--chunk-size", args.chunk_size, lo=1, integer=True)
    require_number("--max-step-time", args.max_step_time, lo=0.0, lo_open=True, unit="s")
    require_number("--heartbeat-s", args.heartbeat_s, lo=1, integer=True, unit="s")
    check_output_path(args.out, "--out", suffix=".npz")
    if not args.coordinator and (args.num_processes != 1 or args.process_id != 0):
        raise ValueError("--num-processes/--process-id: need --coordinator HOST:PORT")


def run_table(args) -> int:
    from compassgait.control.heuristic import heuristic_actions, robustness_actions
    from compassgait.mdp import build_table
    from compassgait.model.params import ModelParams

    on_lost = None
    if args.coordinator:  # join the other processes before any JAX computation
        from compassgait.devices import device_header
        from compassgait.sharding import exit_on_peer_lost, init_distributed

        init_distributed(args.coordinator, args.num_processes, args.process_id,
                         heartbeat_s=args.heartbeat_s)
        print(f"compassgait table: process {args.process_id} of {args.num_processes}; "
              f"{device_header()}")

        def on_lost(msg: str) -> None:  # one line on stderr, exit code 3
            exit_on_peer_lost(f"compassgait table: error: {msg}; resume: run on every "
                              f"process again (each with its own --process-id): "
                              f"{resume_command(args)}")

    grid = _grid(args.grid, args.stride)
    actions = robustness_actions() if args.actions == "robustness" else heuristic_actions()
    t0 = time.perf_counter()
    tab = build_table(ModelParams(max_step_time=args.max_step_time), grid, actions,
                      path=args.out, chunk_size=args.chunk_size, overwrite=args.overwrite,
                      wait=not args.no_wait, on_peer_lost=on_lost)
    print(f"table {tuple(tab.next_index.shape)} -> {args.out} in "
          f"{time.perf_counter() - t0:.1f} s (spec_hash {tab.spec_hash[:12]})")
    return 0


def resume_command(args) -> str:
    """The ``compassgait table`` command that resumes this build in this process: the same
    inputs, chunk size and processes, without ``--overwrite`` (which would discard the
    finished chunks)."""
    import shlex

    stride = args.stride if isinstance(args.stride, (list, tuple)) else [args.stride]
    cmd = ["compassgait", "table", "--out", str(args.out), "--actions", args.actions,
           "--grid", args.grid, "--stride", *map(str, stride), "--max-step-time",
           repr(float(args.max_step_time)), "--chunk-size", str(args.chunk_size)]
    if args.coordinator:
        cmd += ["--coordinator", args.coordinator, "--num-processes", str(args.num_processes),
                "--process-id", str(args.process_id), "--heartbeat-s", str(args.heartbeat_s)]
    return shlex.join(cmd)


def run_solve(args) -> int:
    import numpy as np

    from compassgait import terrain
    from compassgait.io import write_json
    from compassgait.mdp import load_table
    from compassgait.mdp.costs import robustness_cost, tradeoff_cost
    from compassgait.mdp.mfpt import mfpt
    from compassgait.mdp.value_iteration import value_iteration

    tab = load_table(_table_path(args.table))
    if getattr(args, "chain_lookup", "vertex") == "successor":
        from compassgait import thesis
        from compassgait.mdp.grid import FALL_STATE

        if int(tab.grid.bin(thesis.state_si(thesis.WALK_START_STATE))) == FALL_STATE:
            raise ValueError(f"--chain-lookup successor: the ch. 6 walk start "
                             f"{thesis.WALK_START_STATE} lies outside --table's grid")
    if args.terrain_samples:
        probs = _samples_probs("--terrain-samples", args.terrain_samples, tab.heights)
    else:
        probs = terrain.gaussian(args.sigma, np.asarray(tab.heights))
    cost = (robustness_cost(tab) if args.cost == "robustness"
            else tradeoff_cost(tab, *(args.weights or ())))
    if getattr(args, "interpolation", "nearest") != "nearest":
        from compassgait.mdp.interpolated import solve_interpolated

        r, m, idx, w = solve_interpolated(_table_path(args.table), tab, probs, cost,
                                          args.interpolation, gamma=args.gamma, tol=args.tol,
                                          return_weights=True)
    else:
        r = value_iteration(tab, probs, cost, gamma=args.gamma, tol=args.tol)
        m = mfpt(tab, probs, r.policy)
    print(f"VI: {int(r.iterations)} iterations, residual {float(r.residual):.3g}; "
          f"MFPT {float(m.mfpt):.6g} steps (1 - lambda2 = {float(m.one_minus_lambda2):.4g})")
    succ_out = None
    if getattr(args, "chain_lookup", "vertex") == "successor":
        from compassgait import thesis
        from compassgait.mdp.successor_chain import successor_chain, successor_chain_mfpt

        sc = successor_chain(tab.grid, idx, w, tab, np.asarray(r.q), probs,
                             thesis.state_si(thesis.WALK_START_STATE), args.interpolation)
        sm = successor_chain_mfpt(sc, probs)
        succ_out = {"pairs": int(sc.n_pairs), "mfpt_qsd": float(sm["mfpt"]),
                    "mfpt_from_start": float(sm["mfpt_from_start"])}
        print(f"successor-lookup chain: {sc.n_pairs} (state, action) pairs from the walk "
              f"start; MFPT {succ_out['mfpt_qsd']:.6g} steps (QSD), "
              f"{succ_out['mfpt_from_start']:.6g} from the start")
    if args.out:
        from compassgait import thesis
        from compassgait.mdp.table import read_metadata
        from compassgait.policy import actions_from_table_metadata, save_policy

        weights = (list(args.weights or thesis.TRADEOFF_WEIGHTS) if args.cost == "tradeoff"
                   else None)
        terrain_info = ({"terrain_samples": str(args.terrain_samples)} if args.terrain_samples
                        else {"sigma_m": args.sigma})
        save_policy(args.out, r, tab, actions_from_table_metadata(read_metadata(args.table)),
                    probs, interpolation=getattr(args, "interpolation", "nearest"),
                    info={"cost": args.cost, "weights": weights, "gamma": args.gamma,
                          "tol": args.tol, "table": str(args.table), **terrain_info})
        print(f"wrote policy {args.out}")
    if args.json:
        write_json(args.json, dict(sigma=args.sigma, cost=args.cost, weights=args.weights,
                                   gamma=args.gamma, iterations=r.iterations,
                                   residual=r.residual, mfpt=m.mfpt, lambda2=m.lambda2,
                                   one_minus_lambda2=m.one_minus_lambda2, values=r.values,
                                   policy=r.policy, per_state_steps=m.per_state,
                                   interpolation=getattr(args, "interpolation", "nearest"),
                                   successor_chain=succ_out,
                                   terrain_samples=args.terrain_samples, policy_out=args.out))
        print(f"wrote {args.json}")
    return 0


def check_sweep(args) -> None:
    """``sweep-roughness``'s options and paths, before JAX is imported."""
    from compassgait._validate import require_numbers
    from compassgait.io import check_output_path

    require_numbers("--sigmas", args.sigmas, lo=0.0, lo_open=True, unit="m")
    _check_sample_files("--terrain-samples", args.terrain_samples or [])
    _check_gamma(args.gamma)
    for opt in ("json", "figure"):
        if getattr(args, opt):
            check_output_path(getattr(args, opt), f"--{opt}")
    _table_path(args.table)


def run_sweep(args) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from compassgait import terrain
    from compassgait.io import write_json
    from compassgait.mdp import load_table
    from compassgait.mdp.costs import robustness_cost
    from compassgait.mdp.mfpt import mfpt
    from compassgait.mdp.value_iteration import value_iteration

    files = args.terrain_samples
    if files:  # each file is read and checked before the table is loaded and solved
        samples = [terrain.read_samples(f) for f in files]
        sig = np.asarray([np.sqrt(np.mean(x**2)) for x in samples])  # RMS height [m]
    else:
        sig = np.asarray(args.sigmas, dtype=np.float64)
    tab = load_table(_table_path(args.table))
    cost = robustness_cost(tab)

    def one_p(p):
        r = value_iteration(tab, p, cost, gamma=args.gamma)
        return mfpt(tab, p, r.policy).mfpt

    if files:
        probs = np.stack([_samples_probs("--terrain-samples", f, tab.heights) for f in files])
        mf = np.asarray(jax.jit(jax.vmap(one_p))(jnp.asarray(probs)))
        print(f"{'rms_m':>9} {'MFPT_steps':>12}  file")
        for s, m, f in zip(sig, mf, files, strict=True):
            print(f"{s:>9.5f} {m:>12.5g}  {f}")
    else:
        mf = np.asarray(jax.jit(jax.vmap(lambda s: one_p(terrain.gaussian_probs(
            s, tab.heights))))(jnp.asarray(sig)))
        print(f"{'sigma_m':>9} {'MFPT_steps':>12}")
        for s, m in zip(sig, mf, strict=True):
            print(f"{s:>9.5f} {m:>12.5g}")
    if args.json:
        write_json(args.json, {"sigmas_m": sig, "mfpt_steps": mf, "terrain_samples": files})
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        ok = np.isfinite(mf)
        ax.semilogy(sig[ok], mf[ok], "o-")
        ax.set_xlabel("terrain roughness sigma [m]")
        ax.set_ylabel("MFPT [steps]")
        ax.set_title("MFPT vs roughness (robustness VI)" +
                     (f"; {(~ok).sum()} sigma(s) with MFPT = inf not shown" if (~ok).any()
                      else ""), fontsize=9)
        fig.tight_layout()
        from pathlib import Path

        Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.figure, dpi=120)
        print(f"wrote {args.figure}")
    return 0


__all__ = ["check_sweep", "check_table", "register", "resume_command",
           "run_solve", "run_sweep", "run_table"]
