"""MDP throughput: table build, Bellman sweep, full VI, vmapped roughness sweep, MFPT, and the
same Bellman sweep with scipy.sparse CSR matrices as a baseline (same run, same machine).

    python benchmarks/mdp_throughput.py [--table results/ch5_robustness/table.npz]
        [--build-states 200] [--full-build] [--json PATH]

Without ``--table`` the sweep/VI/MFPT timings use a synthetic table of the full thesis shape
(25,651 states x A x 17, random successors, 30 % falls). Table build time is measured on the
first ``--build-states`` grid states x all actions and extrapolated linearly to the full grid
(``--full-build`` builds the real 9-action table instead, minutes on CPU).
"""

from __future__ import annotations

import argparse
import time


def _best(fn, repeat=3):
    import jax

    out = fn()
    jax.block_until_ready(out)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t0)
    return best


def _synthetic(n_actions, seed=0):
    import jax.numpy as jnp
    import numpy as np

    from compassgait.mdp import Grid, TransitionTable

    grid = Grid.thesis()
    s, k = grid.n_states, 17
    rng = np.random.default_rng(seed)
    nxt = rng.integers(1, s, (s, n_actions, k)).astype(np.int32)
    nxt[rng.random(nxt.shape) < 0.3] = 0
    nxt[0] = 0
    z = rng.uniform(0.2, 0.6, nxt.shape)
    z[0] = 0
    return TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(z),
                           duration=jnp.asarray(z), energy=jnp.asarray(z * 10),
                           fallen=jnp.asarray(nxt == 0), heights=jnp.asarray(
                               np.array([0.05, 0.04, 0.03, 0.025, 0.02, 0.015, 0.01, 0.005, 0.0,
                                         -0.005, -0.01, -0.015, -0.02, -0.025, -0.03, -0.04,
                                         -0.05])), grid=grid)


def bench_solvers(table, label, sigmas, with_mfpt=True):
    import jax
    import jax.numpy as jnp
    import numpy as np
    import scipy.sparse as sp

    from compassgait import terrain
    from compassgait.mdp.mfpt import mfpt
    from compassgait.mdp.value_iteration import (
        bellman_q,
        expected_cost,
        robustness_cost,
        value_iteration,
    )

    probs = terrain.gaussian(0.01, np.asarray(table.heights))
    cost = robustness_cost(table)
    cbar = expected_cost(cost, probs)
    v = jnp.zeros(table.n_states)
    sweep = jax.jit(lambda vv: jnp.min(bellman_q(table.next_index, cbar, probs, vv, 0.9),
                                       axis=1))
    t_sweep = _best(lambda: sweep(v), repeat=10)

    # scipy CSR baseline: one [S, S] matrix per action, Q[:, a] = cbar[:, a] + gamma T_a V
    nxt = np.asarray(table.next_index)
    s_n, a_n, k_n = nxt.shape
    rows = np.repeat(np.arange(s_n), k_n)
    mats = [sp.csr_matrix((np.tile(probs, s_n), (rows, nxt[:, a, :].ravel())),
                          shape=(s_n, s_n)) for a in range(a_n)]
    cb = np.asarray(cbar)
    vn = np.zeros(s_n)

    def scipy_sweep():
        q = np.stack([cb[:, a] + 0.9 * (mats[a] @ vn) for a in range(a_n)], axis=1)
        return q.min(axis=1)

    t_scipy = _best(scipy_sweep, repeat=10)
    t0 = time.perf_counter()
    r = value_iteration(table, probs, cost)
    jax.block_until_ready(r.values)
    t_vi_first = time.perf_counter() - t0
    t_vi = _best(lambda: value_iteration(table, probs, cost).values, repeat=2)
    sig = jnp.asarray(sigmas)

    def one(sg):
        return value_iteration(table, terrain.gaussian_probs(sg, table.heights), cost).policy

    vm = jax.jit(jax.vmap(one))
    t_sweep12 = _best(lambda: vm(sig), repeat=1)
    pol = r.policy
    # random synthetic successors make the sparse LU fill in densely: MFPT on real tables only
    t_mfpt = _best(lambda: mfpt(table, probs, pol).mfpt, repeat=2) if with_mfpt else None
    return {"label": label, "shape": list(nxt.shape), "bellman_sweep_s": t_sweep,
            "scipy_csr_sweep_s": t_scipy, "speedup_vs_scipy": t_scipy / t_sweep,
            "vi_s": t_vi, "vi_first_call_s": t_vi_first, "vi_iterations": int(r.iterations),
            "vmapped_sigma_sweep_s": t_sweep12, "n_sigmas": int(sig.size), "mfpt_s": t_mfpt}


def bench_build(n_states, full):
    import numpy as np

    from compassgait.mdp import Grid, build_table, robustness_actions, walking_actions
    from compassgait.model.params import ModelParams

    out = []
    grid = Grid.thesis()
    for name, acts in (("ch5 (9 actions)", robustness_actions()),
                       ("ch6 (54 actions)", walking_actions())):
        n_act = int(np.shape(acts.alpha_des)[0])
        if full and n_act == 9:
            t0 = time.perf_counter()
            build_table(ModelParams(), grid, acts, progress=False)
            dt = time.perf_counter() - t0
            out.append({"table": name, "pairs": grid.n_grid * n_act, "seconds": dt,
                        "measured": "full"})
            continue
        # a sub-grid with the same axes except X1 restricted so that it has ~n_states states
        sub = Grid(grid.x1[:max(2, n_states // 1350)], grid.x2, grid.x3, grid.x4)
        build_table(ModelParams(), sub, acts, progress=False, chunk_size=2048)  # compile
        t0 = time.perf_counter()
        build_table(ModelParams(), sub, acts, progress=False, chunk_size=2048)
        dt = time.perf_counter() - t0
        pairs = sub.n_grid * n_act
        out.append({"table": name, "pairs_measured": pairs, "seconds_measured": dt,
                    "pairs_per_s": pairs / dt,
                    "extrapolated_full_s": grid.n_grid * n_act / (pairs / dt),
                    "measured": f"sub-grid X1[:{sub.shape[0]}] (X1 rows differ in fall "
                                "rates: extrapolation is approximate)"})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default=None, help="a saved 9-action table for the solver runs")
    ap.add_argument("--build-states", type=int, default=2700)
    ap.add_argument("--full-build", action="store_true")
    ap.add_argument("--skip-build", action="store_true")
    ap.add_argument("--synthetic-actions", default="9,54",
                    help="comma-separated action counts of synthetic full-size tables to time "
                         "('' for none)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from compassgait.experiment import enable_x64

    enable_x64()
    import jax
    import numpy as np

    from compassgait.io import write_json
    from compassgait.mdp import load_table

    sigmas = np.linspace(0.00375, 0.0125, 12)
    res = {"device": str(jax.devices()[0]), "n_devices": len(jax.devices()), "solvers": []}
    if args.table:
        res["solvers"].append(bench_solvers(load_table(args.table), "thesis table (9 actions)",
                                            sigmas))
    for a in [int(v) for v in args.synthetic_actions.split(",") if v.strip()]:
        res["solvers"].append(bench_solvers(_synthetic(a), f"synthetic ({a} actions)", sigmas,
                                            with_mfpt=False))
    print(f"{'table':<28} {'sweep ms':>9} {'scipy ms':>9} {'x':>6} {'VI s':>7} {'iters':>6} "
          f"{'12-sigma s':>10} {'MFPT s':>7}")
    for r in res["solvers"]:
        print(f"{r['label']:<28} {1e3 * r['bellman_sweep_s']:>9.2f} "
              f"{1e3 * r['scipy_csr_sweep_s']:>9.2f} {r['speedup_vs_scipy']:>6.1f} "
              f"{r['vi_s']:>7.2f} {r['vi_iterations']:>6d} {r['vmapped_sigma_sweep_s']:>10.2f} "
              f"{r['mfpt_s'] if r['mfpt_s'] is not None else float('nan'):>7.2f}")
    if not args.skip_build:
        res["build"] = bench_build(args.build_states, args.full_build)
        for b in res["build"]:
            print(b)
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
