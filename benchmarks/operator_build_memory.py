"""Peak memory of building an interpolated transition operator from a real run's saved
successors, with this checkout's code and with another checkout's (the baseline).

The successors are read from a :func:`compassgait.mdp.successors.save_successors` file (the
continuous-model phase keeps them under ``<out>/continuous/successors/``). Each build runs
``TransitionOperator.from_successors`` in a fresh process of its own, importing
``compassgait`` from this checkout or from ``--baseline-src`` (e.g. a ``git worktree`` of an
earlier commit): in one process the second build would reuse the pages the allocator kept
from the first, and its peak would read low. The kernel's high-water mark is reset after the
successors' weights are computed, just before the build (Linux ``clear_refs``). Both
operators' arrays are hashed: they must be equal.

    python benchmarks/operator_build_memory.py SUCCESSORS.npz --baseline-src DIR [--json PATH]

Prints a table; ``--json`` writes, per build: build_s, rss_before_gib, peak_rss_gib (VmHWM
during the build), transient_gib (peak minus before), entries and the operator's digest.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def _rss_now_gib() -> float:
    """This process's resident memory now (``VmRSS``) [GiB]."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 2**20
    raise RuntimeError("VmRSS not in /proc/self/status (Linux only)")


def _build_once(path: str, rule: str) -> dict:
    """One build in this process: load, weights, reset the high-water mark, build."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import compassgait
    from compassgait import telemetry
    from compassgait.mdp.operator import TransitionOperator
    from compassgait.mdp.successors import load_successors

    succ = load_successors(path)
    if succ is None:
        raise SystemExit(f"{path}: not a successors file")
    idx, w = succ.weights(rule, "stop")
    idx, w = np.asarray(idx), np.asarray(w)
    del succ
    gc.collect()
    before = _rss_now_gib()
    if not telemetry.reset_peak_rss():
        raise SystemExit("cannot reset the RSS high-water mark (needs Linux clear_refs)")
    t0 = time.perf_counter()
    op = TransitionOperator.from_successors(idx, w)
    jax.block_until_ready(op)
    dt = time.perf_counter() - t0
    peak = telemetry.peak_rss_gib(exact=True)  # VmHWM since the reset
    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(op):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return {"package": str(Path(compassgait.__file__).parent), "build_s": dt,
            "rss_before_gib": before, "peak_rss_gib": peak, "transient_gib": peak - before,
            "digest": h.hexdigest()[:16], "entries": int(op.n_entries),
            "index_shape": list(idx.shape)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("successors", help="a save_successors .npz file")
    ap.add_argument("--baseline-src", required=True, metavar="DIR",
                    help="another checkout whose compassgait/ is the baseline")
    ap.add_argument("--rule", default="simplex", help="interpolation rule (default simplex)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:  # one build; its row as JSON on stdout
        print(json.dumps(_build_once(args.successors, args.rule)))
        return {}
    base = Path(args.baseline_src).resolve()
    if not (base / "compassgait" / "__init__.py").is_file():
        raise SystemExit(f"--baseline-src {base}: no compassgait/ package there")
    rows = {}
    for name, src in (("baseline", base), ("this_checkout", HERE)):
        env = {**os.environ, "PYTHONPATH": str(src)}
        r = subprocess.run([sys.executable, __file__, args.successors, "--baseline-src",
                            str(base), "--rule", args.rule, "--child"], capture_output=True,
                           text=True, check=True, env=env, cwd=str(src))
        rows[name] = json.loads(r.stdout.strip().splitlines()[-1])
    same = rows["baseline"]["digest"] == rows["this_checkout"]["digest"]
    print(f"operator of {args.successors} ({args.rule}, index "
          f"{rows['this_checkout']['index_shape']}):")
    print(f"{'code':<14} {'build s':>8} {'before GiB':>11} {'peak GiB':>9} {'transient':>10}")
    for name, r in rows.items():
        print(f"{name:<14} {r['build_s']:>8.1f} {r['rss_before_gib']:>11.2f} "
              f"{r['peak_rss_gib']:>9.2f} {r['transient_gib']:>10.2f}")
    print(f"same operator: {same}; transient baseline / this checkout "
          f"{rows['baseline']['transient_gib'] / rows['this_checkout']['transient_gib']:.2f}")
    out = {"successors": str(args.successors), "rule": args.rule, "builds": rows,
           "same_operator": same}
    if args.json:
        sys.path.insert(0, str(HERE))
        from compassgait.io import write_json

        write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
