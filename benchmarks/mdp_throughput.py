"""MDP solver throughput: one Bellman sweep, a full VI and a batched 12-sigma VI on the
TransitionOperator, each beside SciPy in the same run.

    python benchmarks/mdp_throughput.py --table /work/tables/walking54.npz [--json PATH]
        [--tol 1e-10] [--repeat 5] [--float32] [--simplex] [--layout auto]
        [--also-layout buckets]

SciPy baseline (the strong one): one CSR matrix [S * A, S] per terrain distribution with
duplicate successors summed and zero-probability heights and fall successors dropped;
a sweep is ``Q = gbar + gamma * (M @ V)`` then the min over actions; the batch is B such VIs
run one after another. Robustness cost (Eq. 5.3), gamma = 0.9, sigma = 0.01 m for the single
solve, sigma in linspace(0.00375, 0.0125, 12) for the batch. Without ``--table`` a small
strided table is built (a smoke run, not a measurement).

``--layout`` picks the operator's sweep layout (default ``auto``: ``slots`` for a table whose
heights never share a successor); ``--also-layout L`` times one sweep, the full VI and the
batch with layout L too, in the same process (JSON ``also_layout``: ``layout``, ``sweep_ms``,
``vi_s``, ``batched_vi_s``, and the same-run speed-ups of the main layout over it).

``--successors PATH`` reads a saved successors file (``grid_fit.save_successors``, e.g. the
discretisation study's ``<out>/successors/<hash>.npz``) instead of ``--table``: the table is
its nearest binning (identical to ``build_table``) and ``--simplex`` needs no simulation.
``--simplex`` (issue 11) also measures the simplex (Kuhn/barycentric) operator of the same
table: its continuous successors (loaded from ``<table>.successors.npz``, else simulated and
saved there; the simulation time is recorded apart), the interpolation weights, the operator
build, its memory (operator arrays, weights, peak RSS) and its contributions per (s, a) before
merging (at most 5 K), then one sweep and a full VI beside SciPy on the same merged weights
(CSR [S * A, S], fall and zero entries dropped). JSON: the ``simplex`` object.
"""

from __future__ import annotations

import argparse
import functools
import resource
import time
from pathlib import Path

LAYOUT_CHOICES = ("auto", "slots", "buckets", "padded", "segments")
"""``compassgait.mdp.operator.LAYOUTS``, spelled out: argparse runs before jax may be imported
(the host's device split is set first); checked against it after the import."""


@functools.cache
def _jitted():
    """The timed sweep pieces, jitted with the operator as an argument (as value iteration
    passes it), so its arrays are inputs of the program, not constants folded into it."""
    import equinox as eqx

    return (eqx.filter_jit(lambda o, c: o.sweep_constants(c)),
            eqx.filter_jit(lambda o, p: o.entry_probs(p)[:, 0]),
            eqx.filter_jit(lambda o, v, c, ms, gamma: o.sweep_min(v, c, gamma, mass=ms)),
            eqx.filter_jit(lambda o, v, c, p, gamma: o.sweep_min(v, c, gamma, probs=p)))


def _constants_jit(op, cost_bar):
    return _jitted()[0](op, cost_bar)


def _mass_jit(op, probs):
    return _jitted()[1](op, probs)


def _sweep_mass_jit(op, v, c, ms, gamma):
    return _jitted()[2](op, v, c, ms, gamma)


def _sweep_probs_jit(op, v, c, p, gamma):
    return _jitted()[3](op, v, c, p, gamma)


def _sweep_of(op, probs, gamma):
    """(sweep(v, consts, arg), arg) of operator ``op`` for probs [K]: a single-height operator
    forms P = p_k per slot; one that merges heights (duplicate successors across heights)
    reads the entry masses, formed once per solve."""
    if op.single_height:
        return functools.partial(_sweep_probs_jit, op, gamma=gamma), probs
    return functools.partial(_sweep_mass_jit, op, gamma=gamma), _mass_jit(op, probs)


def _best(fn, repeat):
    out = fn()
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def scipy_matrix(nxt, probs):
    """Merged CSR [S * A, S]: zero-probability heights and fall successors dropped."""
    import numpy as np
    import scipy.sparse as sp

    s_n, a_n, k_n = nxt.shape
    keep = (nxt != 0) & (probs[None, None, :] > 0)
    keep[0] = False
    flat = np.flatnonzero(keep.ravel())
    m = sp.csr_matrix((probs[flat % k_n], (flat // k_n, nxt.ravel()[flat])),
                      shape=(s_n * a_n, s_n))
    m.sum_duplicates()
    return m


def scipy_vi(m, cbar, gamma, tol, max_iters=10_000):
    import numpy as np

    s_n, a_n = cbar.shape
    v = np.zeros(s_n)
    flat = cbar.ravel()
    for it in range(1, max_iters + 1):  # noqa: B007 (it is returned)
        v_new = (flat + gamma * (m @ v)).reshape(s_n, a_n).min(axis=1)
        res = np.max(np.abs(v_new - v))
        v = v_new
        if res < tol:
            break
    q = (flat + gamma * (m @ v)).reshape(s_n, a_n)
    return v, q.argmin(axis=1), it


def scipy_weighted_matrix(index, weight, probs):
    """Merged CSR [S * A, S] of interpolated successors: index, weight [S, A, K, V]; entry
    (s, a) -> j sums p_k w over (k, v) with index j; fall (0), zero-weight, zero-probability
    entries and row s = 0 dropped."""
    import numpy as np
    import scipy.sparse as sp

    s_n, a_n, k_n, v_n = index.shape
    keep = (index != 0) & (weight > 0) & (probs[None, None, :, None] > 0)
    keep[0] = False
    flat = np.flatnonzero(keep.ravel())
    del keep
    data = probs[(flat // v_n) % k_n] * weight.ravel()[flat]
    m = sp.csr_matrix((data, (flat // (k_n * v_n), index.ravel()[flat])),
                      shape=(s_n * a_n, s_n))
    m.sum_duplicates()
    return m


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def simplex_section(table_path, table, p1, cost, gamma, tol, repeat, succ=None) -> dict:
    """The simplex operator of ``table`` (its successors ``succ``, else those cached beside
    ``table_path`` or simulated) measured beside SciPy (see the module docstring)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from compassgait.mdp.costs import expected_cost
    from compassgait.mdp.grid_fit import successors_for_table, successors_path
    from compassgait.mdp.interpolation import N_VERTICES
    from compassgait.mdp.operator import TransitionOperator
    from compassgait.mdp.value_iteration import operator_value_iteration, value_iteration

    rss0 = _peak_rss_mb()
    t0 = time.perf_counter()
    if succ is None:
        cached = successors_path(table_path).exists()
        succ = successors_for_table(table_path)
    else:
        cached = True
    succ_s = time.perf_counter() - t0
    if succ.spec_hash != table.spec_hash:
        raise ValueError("table and successors were built from different inputs")
    t0 = time.perf_counter()
    idx, w = succ.weights("simplex", "stop")
    idx, w = np.asarray(idx), np.asarray(w)
    weights_s = time.perf_counter() - t0
    del succ
    s_n, a_n, k_n, v_n = idx.shape
    contrib = ((idx != 0) & (w > 0)).reshape(s_n * a_n, k_n * v_n)
    contrib[:a_n] = False  # row s = 0 (the fall state) has no successors
    per_row = contrib.sum(axis=1)
    del contrib
    t0 = time.perf_counter()
    op = TransitionOperator.from_successors(idx, w)
    jax.block_until_ready(op.out_order)
    build_s = time.perf_counter() - t0
    op_mb = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(op)) / 2**20
    cbar = expected_cost(cost, jnp.asarray(p1))

    def jvi():
        return jax.block_until_ready(operator_value_iteration(op, p1, cbar, gamma=gamma,
                                                              tol=tol))

    # one sweep as value iteration runs it (per-solve constants and entry masses formed once)
    consts = _constants_jit(op, cbar)
    mass = _mass_jit(op, jnp.asarray(p1))
    sweep = functools.partial(_sweep_mass_jit, op, gamma=gamma)
    v0 = jnp.asarray(np.random.default_rng(0).uniform(-10, 0, op.n_states)).at[0].set(0.0)
    sweep_s, out = _best(lambda: jax.block_until_ready(sweep(v0, consts, mass)), 10 * repeat)
    jvi()
    vi_s, r = _best(jvi, repeat)
    m = scipy_weighted_matrix(idx, w, np.asarray(p1))
    cb = np.asarray(cbar)
    v = np.asarray(r.values[0])
    vn = np.asarray(v0)
    scipy_sweep_s, ref = _best(
        lambda: (cb.ravel() + gamma * (m @ vn)).reshape(cb.shape).min(1), 10 * repeat)
    sweep_err = float(np.max(np.abs(np.asarray(out) - ref)))
    scipy_vi_s, (sv, spol, sit) = _best(lambda: scipy_vi(m, cb, gamma, tol), 1)
    near = value_iteration(table, p1, cost, tol=tol)
    # the other sweep layouts of the same operator, one sweep each (same process)
    layouts = {op.layout: {"build_s": build_s, "sweep_ms": 1e3 * sweep_s,
                           "operator_mb": op_mb, "n_entries": int(op.n_entries)}}
    for lay in ("padded", "segments"):
        if lay in layouts:
            continue
        t0 = time.perf_counter()
        op2 = TransitionOperator.from_successors(idx, w, layout=lay)
        jax.block_until_ready(op2.out_order)
        b2 = time.perf_counter() - t0
        c2 = _constants_jit(op2, cbar)
        m2 = _mass_jit(op2, jnp.asarray(p1))
        sw2 = functools.partial(_sweep_mass_jit, op2, gamma=gamma)
        t2, out2 = _best(lambda f=sw2, c=c2, ms=m2: jax.block_until_ready(f(v0, c, ms)),
                         10 * repeat)
        layouts[lay] = {"build_s": b2, "sweep_ms": 1e3 * t2, "n_entries": int(op2.n_entries),
                        "operator_mb": sum(np.asarray(x).nbytes for x in
                                           jax.tree_util.tree_leaves(op2)) / 2**20,
                        "sweep_max_abs_diff_vs_auto": float(np.max(np.abs(
                            np.asarray(out2) - np.asarray(out))))}
        del op2, c2, m2
    return {
        "layout": op.layout, "layouts": layouts,
        "rule": "simplex", "off_grid": "fall", "vertices": int(N_VERTICES["simplex"]),
        "successors_s": succ_s, "successors_cached": bool(cached),
        "weights_s": weights_s, "build_s": build_s, "operator_mb": op_mb,
        "weights_mb": (idx.nbytes + w.nbytes) / 2**20,
        "contributions": int(np.shape(op.contrib_entry)[0]),
        "stored_entries": int(np.sum(np.asarray(op.entry_row) >= 0)),
        "padded_entries": int(op.n_entries), "scipy_nnz": int(m.nnz),
        "max_contributions_per_row": int(per_row.max()), "bound_5k": int(v_n * k_n),
        "peak_rss_before_mb": rss0, "peak_rss_mb": _peak_rss_mb(),
        "sweep_ms": 1e3 * sweep_s, "scipy_sweep_ms": 1e3 * scipy_sweep_s,
        "sweep_max_abs_diff": sweep_err,
        "vi_s": vi_s, "vi_iterations": int(r.iterations[0]), "scipy_vi_s": scipy_vi_s,
        "scipy_vi_iterations": int(sit),
        "vi_value_max_abs_diff": float(np.max(np.abs(v - sv))),
        "vi_policy_states_differing": int(np.sum(np.asarray(r.policy[0]) != spol)),
        "nearest_policy_states_differing": int(np.sum(np.asarray(r.policy[0])
                                                      != np.asarray(near.policy))),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--table", default=None, help="a saved table (.npz), e.g. the 54-action one")
    ap.add_argument("--tol", type=float, default=1e-10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--float32", action="store_true", help="also time float32 values "
                    "(tol 1e-5) and report its policy disagreement with float64")
    ap.add_argument("--successors", default=None, help="a saved successors file (.npz, "
                    "grid_fit.save_successors) instead of --table: the table is its nearest "
                    "binning, and --simplex reuses it without simulating")
    ap.add_argument("--simplex", action="store_true", help="also measure the simplex operator "
                    "of the table (successors, weights, build, memory, sweep and VI vs SciPy)")
    ap.add_argument("--layout", default="auto", choices=LAYOUT_CHOICES,
                    help="operator layout (default auto)")
    ap.add_argument("--also-layout", default=None, choices=LAYOUT_CHOICES,
                    help="also time this layout in the same process (e.g. buckets)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from compassgait.devices import use_all_cores

    use_all_cores()  # every core as an XLA host device unless XLA_FLAGS is set (the solver
    # itself runs on device 0; n_devices is recorded)
    from compassgait.experiment import enable_x64

    enable_x64()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from compassgait import terrain
    from compassgait.io import write_json
    from compassgait.mdp import load_table
    from compassgait.mdp.costs import expected_cost, robustness_cost
    from compassgait.mdp.operator import LAYOUTS, TransitionOperator
    from compassgait.mdp.value_iteration import GAMMA, value_iteration

    if LAYOUT_CHOICES != LAYOUTS:
        raise RuntimeError(f"LAYOUT_CHOICES {LAYOUT_CHOICES} != operator LAYOUTS {LAYOUTS}")

    table_path, succ = args.table, None
    if args.successors:
        from compassgait.mdp.grid_fit import load_successors

        if args.table:
            raise SystemExit("mdp_throughput: give --table or --successors, not both")
        succ = load_successors(args.successors)
        if succ is None:
            raise SystemExit(f"mdp_throughput: --successors {args.successors}: not a readable "
                             "successors file")
        table = succ.table("stop")  # identical to build_table on the same inputs
    elif args.table:
        table = load_table(args.table)
    else:
        import tempfile

        from compassgait.control.heuristic import robustness_actions
        from compassgait.mdp import Grid, build_table
        from compassgait.model.params import ModelParams

        table_path = str(Path(tempfile.mkdtemp()) / "smoke.npz")
        table = build_table(ModelParams(), Grid.strided(4), robustness_actions(),
                            progress=False, path=table_path)
    heights = np.asarray(table.heights)
    nxt = np.asarray(table.next_index)
    sigmas = np.linspace(0.00375, 0.0125, 12)
    p1 = np.asarray(terrain.gaussian(0.01, heights))
    pb = np.stack([np.asarray(terrain.gaussian(s, heights)) for s in sigmas])
    cost = robustness_cost(table)
    gamma = float(GAMMA)

    t0 = time.perf_counter()
    op = TransitionOperator.from_table(table, layout=args.layout)
    jax.block_until_ready(op.out_order)
    build_s = time.perf_counter() - t0

    # --- one sweep
    cbar1 = expected_cost(cost, jnp.asarray(p1))
    # the sweep value iteration runs in its loop (Q for rows with entries, then the min stage;
    # the per-solve constants are formed once per solve, outside the loop)
    consts1 = _constants_jit(op, cbar1)
    sweep, sweep_arg = _sweep_of(op, jnp.asarray(p1), gamma)
    v = jnp.asarray(np.random.default_rng(0).uniform(-10, 0, table.n_states)).at[0].set(0.0)
    sweep_s, out = _best(lambda: jax.block_until_ready(sweep(v, consts1, sweep_arg)),
                         10 * args.repeat)
    m1 = scipy_matrix(nxt, p1)
    cb1 = np.asarray(cbar1)
    vn = np.asarray(v)
    scipy_sweep_s, ref = _best(
        lambda: (cb1.ravel() + gamma * (m1 @ vn)).reshape(cb1.shape).min(axis=1),
        10 * args.repeat)
    sweep_err = float(np.max(np.abs(np.asarray(out) - ref)))

    # --- full VI
    def jvi():
        r = value_iteration(table, p1, cost, tol=args.tol, operator=op)
        return jax.block_until_ready(r)

    t0 = time.perf_counter()
    r1 = jvi()
    vi_first_s = time.perf_counter() - t0
    vi_s, r1 = _best(jvi, args.repeat)
    scipy_vi_s, (sv, spol, sit) = _best(lambda: scipy_vi(m1, cb1, gamma, args.tol), 1)
    vi_value_err = float(np.max(np.abs(np.asarray(r1.values) - sv)))
    vi_policy_diff = int(np.sum(np.asarray(r1.policy) != spol))

    # --- batched 12-sigma VI
    def jbatch():
        r = value_iteration(table, pb, cost, tol=args.tol, operator=op)
        return jax.block_until_ready(r)

    t0 = time.perf_counter()
    rb = jbatch()
    batched_first_s = time.perf_counter() - t0
    batched_s, rb = _best(jbatch, max(1, args.repeat - 1))
    t0 = time.perf_counter()
    sref = []
    for i in range(len(sigmas)):
        m = scipy_matrix(nxt, pb[i])
        cb = np.asarray(expected_cost(cost, jnp.asarray(pb[i])))
        sref.append(scipy_vi(m, cb, gamma, args.tol))
    scipy_batched_s = time.perf_counter() - t0
    batch_value_err = max(float(np.max(np.abs(np.asarray(rb.values[i]) - sref[i][0])))
                          for i in range(len(sigmas)))

    import os

    res = {
        "device": str(jax.devices()[0]), "n_devices": len(jax.devices()),
        "load_average_at_end": list(os.getloadavg()),
        "table": args.table, "successors": args.successors, "shape": list(nxt.shape),
        "tol": args.tol,
        "operator_build_s": build_s, "operator_entries": int(op.n_entries),
        "dense_entries": int(nxt.size), "scipy_nnz_sigma_0.01": int(m1.nnz),
        "sweep_ms": 1e3 * sweep_s, "scipy_sweep_ms": 1e3 * scipy_sweep_s,
        "sweep_max_abs_diff": sweep_err,
        "vi_s": vi_s, "vi_first_call_s": vi_first_s, "vi_iterations": int(r1.iterations),
        "scipy_vi_s": scipy_vi_s, "scipy_vi_iterations": int(sit),
        "vi_value_max_abs_diff": vi_value_err, "vi_policy_states_differing": vi_policy_diff,
        "batched_vi_s": batched_s, "batched_vi_first_call_s": batched_first_s,
        "scipy_batched_vi_s": scipy_batched_s, "batch": len(sigmas),
        "batched_value_max_abs_diff": batch_value_err,
        "batched_iterations": np.asarray(rb.iterations).tolist(),
        "layout": op.layout,
    }
    if args.also_layout:
        op2 = TransitionOperator.from_table(table, layout=args.also_layout)
        sw2, arg2 = _sweep_of(op2, jnp.asarray(p1), gamma)
        c2 = _constants_jit(op2, cbar1)
        sweep2_s, _ = _best(lambda: jax.block_until_ready(sw2(v, c2, arg2)), 10 * args.repeat)

        def run2(p):
            return jax.block_until_ready(value_iteration(table, p, cost, tol=args.tol,
                                                         operator=op2))

        run2(p1)
        vi2_s, r2 = _best(lambda: run2(p1), args.repeat)
        run2(pb)
        batch2_s, rb2 = _best(lambda: run2(pb), max(1, args.repeat - 1))
        res["also_layout"] = {
            "layout": op2.layout, "operator_entries": int(op2.n_entries),
            "sweep_ms": 1e3 * sweep2_s, "vi_s": vi2_s, "batched_vi_s": batch2_s,
            "sweep_speedup_of_main": sweep2_s / sweep_s, "vi_speedup_of_main": vi2_s / vi_s,
            "batched_speedup_of_main": batch2_s / batched_s,
            "vi_value_max_abs_diff_vs_main": float(np.max(np.abs(
                np.asarray(r2.values) - np.asarray(r1.values)))),
            "batched_value_max_abs_diff_vs_main": float(np.max(np.abs(
                np.asarray(rb2.values) - np.asarray(rb.values)))),
            "vi_policy_states_differing_vs_main": int(np.sum(
                np.asarray(r2.policy) != np.asarray(r1.policy)))}
    if args.float32:
        def jvi32():
            r = value_iteration(table, p1, cost, tol=1e-5, operator=op, dtype=jnp.float32)
            return jax.block_until_ready(r)

        jvi32()
        vi32_s, r32 = _best(jvi32, args.repeat)
        res.update({"vi_float32_s": vi32_s, "vi_float32_iterations": int(r32.iterations),
                    "float32_policy_states_differing": int(np.sum(
                        np.asarray(r32.policy) != np.asarray(r1.policy))),
                    "float32_value_max_abs_diff": float(np.max(np.abs(
                        np.asarray(r32.values, np.float64) - np.asarray(r1.values))))})
    if args.simplex:
        res["simplex"] = simplex_section(table_path, table, p1, cost, gamma, args.tol,
                                         args.repeat, succ)
    print(f"{'piece':<28} {'JAX':>10} {'SciPy':>10} {'ratio':>7}")
    for name, a, b, unit in (("one sweep [ms]", res["sweep_ms"], res["scipy_sweep_ms"], ""),
                             ("full VI [s]", vi_s, scipy_vi_s, ""),
                             (f"batched {len(sigmas)}-sigma VI [s]", batched_s,
                              scipy_batched_s, "")):
        print(f"{name:<28} {a:>10.3f} {b:>10.3f} {b / a:>6.2f}x{unit}")
    for k in ("operator_build_s", "vi_iterations", "scipy_vi_iterations",
              "vi_value_max_abs_diff", "vi_policy_states_differing",
              "batched_value_max_abs_diff", "n_devices", "layout"):
        print(f"  {k}: {res[k]}")
    if args.also_layout:
        al = res["also_layout"]
        print(f"  layout {al['layout']}, same run: sweep {al['sweep_ms']:.2f} ms, VI "
              f"{al['vi_s']:.3f} s, batch {al['batched_vi_s']:.3f} s; {res['layout']} is "
              f"{al['sweep_speedup_of_main']:.2f}x / {al['vi_speedup_of_main']:.2f}x / "
              f"{al['batched_speedup_of_main']:.2f}x faster (max |dV| "
              f"{al['batched_value_max_abs_diff_vs_main']:.1e}, "
              f"{al['vi_policy_states_differing_vs_main']} greedy actions differ)")
    if args.float32:
        for k in ("vi_float32_s", "vi_float32_iterations", "float32_policy_states_differing",
                  "float32_value_max_abs_diff"):
            print(f"  {k}: {res[k]}")
    if args.simplex:
        sx = res["simplex"]
        print("simplex operator (same table, sigma = 0.01 m, robustness cost):")
        for name, a, b in (("  one sweep [ms]", sx["sweep_ms"], sx["scipy_sweep_ms"]),
                           ("  full VI [s]", sx["vi_s"], sx["scipy_vi_s"])):
            print(f"{name:<28} {a:>10.3f} {b:>10.3f} {b / a:>6.2f}x")
        for lay, d in sx["layouts"].items():
            print(f"  layout {lay}: sweep {d['sweep_ms']:.1f} ms, build {d['build_s']:.1f} s, "
                  f"{d['n_entries']:,} entries, {d['operator_mb']:.0f} MB")
        for k in ("layout", "successors_s", "successors_cached", "weights_s", "build_s",
                  "operator_mb",
                  "weights_mb", "contributions", "stored_entries",
                  "max_contributions_per_row", "bound_5k", "peak_rss_mb", "vi_iterations",
                  "scipy_vi_iterations", "vi_value_max_abs_diff", "vi_policy_states_differing",
                  "nearest_policy_states_differing"):
            print(f"  {k}: {sx[k]}")
    if args.json:
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
