"""Latency where a user waits: the CLI's answers, one step, one solve, and value iteration
without ``operator=`` beside SciPy, cold and warm.

    python benchmarks/latency.py --table T.npz [--json PATH] [--repeat 5] [--skip-cli]

``T.npz``: the real table, ``compassgait table --actions walking --out T.npz`` (25,651 states
x 54 actions x 17 heights, Table 5.1 at stride 1). Without ``--table`` the solve and VI
sections are skipped.

Sections (every command is a fresh process unless said otherwise; wall times; "cold" = an
empty compilation-cache folder, "warm" = the same command again with the folder the cold run
filled, ``--jax-cache DIR``):

- ``cli``: ``compassgait --help``, ``--version`` and a refused argument (``step --w 2``),
  best of ``--repeat``; none imports JAX (tests/test_cli.py checks that).
- ``step``: ``compassgait step`` cold, then warm (best of 2).
- ``solve``: ``compassgait solve --table T`` (σ = 0.01 m, robustness VI + MFPT) cold, then
  warm; ``ratio_to_vi`` = warm wall / the in-process VI time below.
- ``vi`` (one process, after one warm-up call of each shape): ``value_iteration(table, probs,
  cost)`` with no ``operator=`` (the operator then comes from
  ``compassgait.mdp.operator.table_operator``), for one σ and for 12 σ in one call, against
  SciPy's merged-CSR VI with its matrix build (one CSR per σ, as benchmarks/mdp_throughput.py);
  also the operator build alone (``TransitionOperator.from_table``, twice) and the call with
  the operator cache cleared (build included).
- ``vi_first``: a fresh process with the warm compilation cache: its first
  ``value_iteration(table, probs, cost)`` (operator build and loading the compiled program
  included) against SciPy's VI with its build in the same process.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SIGMA_M = 0.01
SIGMAS_M = [0.00375 + i * (0.0125 - 0.00375) / 11 for i in range(12)]


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("compassgait")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "compassgait.cli"]


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _run(argv, env=None, ok=(0,)) -> tuple[float, float]:
    """(wall, CPU user + system) seconds of one command (its output discarded; a bad exit
    code raises). The CPU time does not grow when other processes share the cores."""
    c0 = _children_cpu()
    t0 = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    cpu = _children_cpu() - c0
    if r.returncode not in ok:
        raise SystemExit(f"latency: {' '.join(map(str, argv))} exited {r.returncode}:\n"
                         f"{r.stderr[-2000:]}")
    return wall, cpu


def cli_section(repeat: int) -> dict:
    cmds = {"help": (["--help"], (0,)), "version": (["--version"], (0,)),
            "argument_error": (["step", "--w", "2"], (2,))}
    out = {}
    for name, (argv, ok) in cmds.items():
        runs = [_run(_cli() + argv, ok=ok) for _ in range(repeat)]
        out[name] = {"wall_s": min(w for w, _ in runs), "cpu_s": min(c for _, c in runs)}
    return out


def cold_warm(argv_tail: list[str], cache: Path, warm_repeat: int = 1) -> dict:
    """One cold run (empty ``cache``), then the best of ``warm_repeat`` warm runs."""
    shutil.rmtree(cache, ignore_errors=True)
    cold, cold_cpu = _run(_cli() + ["--jax-cache", str(cache)] + argv_tail)
    warm_runs = [_run(_cli() + ["--jax-cache", str(cache)] + argv_tail)
                 for _ in range(warm_repeat)]
    warm, warm_cpu = min(w for w, _ in warm_runs), min(c for _, c in warm_runs)
    size = sum(p.stat().st_size for p in cache.rglob("*") if p.is_file())
    return {"cold_s": cold, "warm_s": warm, "cold_over_warm": cold / warm,
            "cold_cpu_s": cold_cpu, "warm_cpu_s": warm_cpu,
            "cache_entries": len(list(cache.glob("*-cache"))), "cache_mb": size / 2**20}


def _scipy_vi_with_build(nxt, cost, probs, gamma, tol):
    """SciPy's merged-CSR VI for one distribution, its matrix and expected cost included."""
    import numpy as np
    from mdp_throughput import scipy_matrix, scipy_vi

    m = scipy_matrix(nxt, probs)
    cbar = np.einsum("sak,k->sa", cost, probs)
    return scipy_vi(m, cbar, gamma, tol)


def vi_section(table_path: str, repeat: int) -> dict:
    """In this process (after the caller's warm-up rules; see the module docstring)."""
    import jax
    import numpy as np

    from compassgait import terrain
    from compassgait.mdp import load_table
    from compassgait.mdp.costs import robustness_cost
    from compassgait.mdp.operator import TransitionOperator, clear_operator_cache
    from compassgait.mdp.value_iteration import DEFAULT_TOL, GAMMA, value_iteration

    table = load_table(table_path)
    heights = np.asarray(table.heights)
    nxt = np.asarray(table.next_index)
    cost = robustness_cost(table)
    cost_np = np.asarray(cost)
    p1 = np.asarray(terrain.gaussian(SIGMA_M, heights))
    pb = np.stack([np.asarray(terrain.gaussian(s, heights)) for s in SIGMAS_M])
    gamma, tol = float(GAMMA), float(DEFAULT_TOL)

    def timed(fn):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        return time.perf_counter() - t0, out

    builds = [timed(lambda: TransitionOperator.from_table(table))[0] for _ in range(2)]
    vi1 = lambda: value_iteration(table, p1, cost)
    vib = lambda: value_iteration(table, pb, cost)
    first_1, _ = timed(vi1)        # compile + build: the warm-up
    first_b, _ = timed(vib)
    ours_1, r1 = min((timed(vi1) for _ in range(repeat)), key=lambda x: x[0])
    ours_b, rb = min((timed(vib) for _ in range(max(1, repeat - 1))), key=lambda x: x[0])
    clear_operator_cache()
    rebuilt_1, _ = timed(vi1)      # the operator built again inside the call
    sp_1, (v1, pol1, _) = min((timed(lambda: _scipy_vi_with_build(nxt, cost_np, p1, gamma,
                                                                  tol))
                               for _ in range(repeat)), key=lambda x: x[0])
    t0 = time.perf_counter()
    ref_b = [_scipy_vi_with_build(nxt, cost_np, p, gamma, tol) for p in pb]
    sp_b = time.perf_counter() - t0
    err_1 = float(np.max(np.abs(np.asarray(r1.values) - v1)))
    err_b = max(float(np.max(np.abs(np.asarray(rb.values[i]) - ref_b[i][0])))
                for i in range(len(pb)))
    return {
        "shape": list(nxt.shape), "operator_build_s": builds,
        "first_call_1_sigma_s": first_1, "first_call_12_sigma_s": first_b,
        "vi_1_sigma_s": ours_1, "scipy_1_sigma_with_build_s": sp_1,
        "speedup_1_sigma": sp_1 / ours_1,
        "vi_12_sigma_s": ours_b, "scipy_12_sigma_with_build_s": sp_b,
        "speedup_12_sigma": sp_b / ours_b,
        "vi_1_sigma_operator_rebuilt_s": rebuilt_1,
        "speedup_1_sigma_operator_rebuilt": sp_1 / rebuilt_1,
        "iterations_1_sigma": int(r1.iterations), "max_value_diff_vs_scipy_1": err_1,
        "max_value_diff_vs_scipy_12": err_b,
        "policy_diff_vs_scipy_1": int(np.sum(np.asarray(r1.policy) != pol1)),
    }


_FIRST_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[3])
from compassgait.compile_cache import enable_compile_cache
from compassgait.devices import use_all_cores
use_all_cores()
enable_compile_cache(sys.argv[2])
from compassgait.experiment import enable_x64
enable_x64()
import jax, numpy as np
from compassgait import terrain
from compassgait.mdp import load_table
from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.value_iteration import DEFAULT_TOL, GAMMA, value_iteration
from latency import SIGMA_M, _scipy_vi_with_build
table = load_table(sys.argv[1])
cost = robustness_cost(table)
p = np.asarray(terrain.gaussian(SIGMA_M, np.asarray(table.heights)))
t0 = time.perf_counter()
jax.block_until_ready(value_iteration(table, p, cost))
ours = time.perf_counter() - t0
t0 = time.perf_counter()
_scipy_vi_with_build(np.asarray(table.next_index), np.asarray(cost), p, float(GAMMA),
                     float(DEFAULT_TOL))
sp = time.perf_counter() - t0
print(json.dumps({"first_call_s": ours, "scipy_with_build_s": sp, "ratio": sp / ours}))
"""


def vi_first_section(table_path: str, cache: Path) -> dict:
    """A fresh process's first call with a warm compilation cache (the first child fills it,
    the second is the measurement)."""
    def child():
        r = subprocess.run([sys.executable, "-c", _FIRST_CHILD, table_path, str(cache),
                            str(Path(__file__).parent)], capture_output=True, text=True,
                           cwd=ROOT)
        if r.returncode:
            raise SystemExit(f"latency: vi_first child failed:\n{r.stderr[-2000:]}")
        return json.loads(r.stdout.strip().splitlines()[-1])

    cold = child()
    warm = child()
    return {"cold_cache": cold, "warm_cache": warm}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--table", default=None, help="the real table (.npz); default: none, "
                                                  "the solve and VI sections are skipped")
    ap.add_argument("--json", default=None, help="write the results here (default: none)")
    ap.add_argument("--repeat", type=int, default=5,
                    help="repeats of the short measurements, best taken (default %(default)s)")
    ap.add_argument("--skip-cli", action="store_true", help="skip the cli/step/solve sections")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).parent))
    res = {"cpu_count": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
           "python": sys.version.split()[0]}
    work = Path(tempfile.mkdtemp(prefix="compassgait-latency-"))
    try:
        if not args.skip_cli:
            res["cli"] = cli_section(args.repeat)
            res["step"] = cold_warm(["step"], work / "step-cache", warm_repeat=2)
            if args.table:
                res["solve"] = cold_warm(["solve", "--table", args.table], work / "solve-cache")
        if args.table:
            from compassgait.compile_cache import enable_compile_cache
            from compassgait.devices import use_all_cores

            use_all_cores()
            enable_compile_cache(str(work / "vi-cache"))
            from compassgait.experiment import enable_x64

            enable_x64()
            res["vi"] = vi_section(args.table, args.repeat)
            res["vi_first"] = vi_first_section(args.table, work / "vi-first-cache")
            if "solve" in res:
                res["solve"]["ratio_to_vi"] = res["solve"]["warm_s"] / res["vi"]["vi_1_sigma_s"]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    res["loadavg_end"] = list(os.getloadavg())
    _print(res)
    if args.json:
        from compassgait.io import write_json

        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_json(args.json, res)
        print(f"wrote {args.json}")
    return 0


def _print(res: dict) -> None:
    rows = []
    for k, v in res.get("cli", {}).items():
        rows.append((f"compassgait {k} (wall, CPU)", v["wall_s"], v["cpu_s"], None))
    for k in ("step", "solve"):
        if k in res:
            r = res[k]
            rows.append((f"compassgait {k}", r["cold_s"], r["warm_s"], r["cold_over_warm"]))
            rows.append((f"compassgait {k}, CPU", r["cold_cpu_s"], r["warm_cpu_s"],
                         r["cold_cpu_s"] / r["warm_cpu_s"]))
    if "solve" in res and "ratio_to_vi" in res["solve"]:
        rows.append(("solve warm / VI time", None, None, res["solve"]["ratio_to_vi"]))
    if "vi" in res:
        v = res["vi"]
        rows += [("operator build (1st, 2nd)", v["operator_build_s"][0],
                  v["operator_build_s"][1], None),
                 ("VI 1 sigma vs SciPy+build", v["scipy_1_sigma_with_build_s"],
                  v["vi_1_sigma_s"], v["speedup_1_sigma"]),
                 ("VI 12 sigma vs SciPy+build", v["scipy_12_sigma_with_build_s"],
                  v["vi_12_sigma_s"], v["speedup_12_sigma"]),
                 ("VI 1 sigma, op rebuilt", v["scipy_1_sigma_with_build_s"],
                  v["vi_1_sigma_operator_rebuilt_s"], v["speedup_1_sigma_operator_rebuilt"])]
    if "vi_first" in res:
        f = res["vi_first"]["warm_cache"]
        rows.append(("fresh process 1st VI (warm cache)", f["scipy_with_build_s"],
                     f["first_call_s"], f["ratio"]))
    print(f"{'measurement':<36}{'a [s]':>10}{'b [s]':>10}{'ratio':>8}")
    for name, a, b, r in rows:
        fmt = lambda x, w, p: f"{x:>{w}.{p}f}" if x is not None else f"{'-':>{w}}"
        print(f"{name:<36}{fmt(a, 10, 3)}{fmt(b, 10, 3)}{fmt(r, 8, 2)}")
    print("(cold | warm for commands, wall and CPU user + system; SciPy | ours for VI; "
          "ratio = a / b)")


if __name__ == "__main__":
    sys.exit(main())
