"""The test suite's compile cost under XLA's two code-generation settings, cold and warm.

    python benchmarks/suite_codegen.py [--json PATH] [-- PYTEST_ARGS ...]

For each setting, a fresh empty compilation-cache folder, then ``python -m pytest -q -n 0
-p no:cacheprovider PYTEST_ARGS`` twice in fresh processes: *cold* (the folder empty) and
*warm* (the folder the cold run filled). The settings:

- ``optimised``: ``JAX_DISABLE_MOST_OPTIMIZATIONS=0``, the build a user's programs get;
- ``cheap_codegen``: ``JAX_DISABLE_MOST_OPTIMIZATIONS=1`` (LLVM at -O0, no expensive LLVM
  passes; the HLO pipeline unchanged), the suite's default (tests/conftest.py).

Wall and CPU time (user + system of the pytest process and the processes it starts) per run,
and the ratio optimised / cheap_codegen. The default selection is a file of many small
programs (``tests/mdp/test_operator.py``), the tiny end-to-end ``claims`` run (a few large
step programs, in-process) and the appendix variants (one step program per variant). A
failing selection raises. CPU time does not grow when other jobs share the cores; wall does.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from compassgait.io import write_json

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SELECTION = ["tests/mdp/test_operator.py", "tests/test_appendix.py",
                     "tests/experiments/test_claims.py::test_tiny_run"]
SETTINGS = {"optimised": "0", "cheap_codegen": "1"}
RUNS = ("cold", "warm")


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _pytest(selection, cache: Path, flag: str) -> dict:
    """One pytest process on ``selection``: wall and CPU seconds (raises if a test fails)."""
    env = {**os.environ, "COMPASSGAIT_JAX_CACHE": str(cache),
           "JAX_DISABLE_MOST_OPTIMIZATIONS": flag}
    argv = [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider",
            *selection]
    c0, t0 = _children_cpu(), time.perf_counter()
    out = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    last = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""
    if out.returncode != 0:
        raise SystemExit(f"pytest failed ({out.returncode}): {last}\n{out.stdout[-4000:]}")
    return {"wall_s": wall, "cpu_s": cpu, "pytest": last}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the record here")
    ap.add_argument("selection", nargs="*", default=DEFAULT_SELECTION,
                    help="pytest arguments (default: %(default)s)")
    args = ap.parse_args(argv)
    res = {"selection": args.selection, "settings": {}}
    for name, flag in SETTINGS.items():
        with tempfile.TemporaryDirectory(prefix="suite-codegen-") as d:
            res["settings"][name] = {run: _pytest(args.selection, Path(d), flag)
                                     for run in RUNS}
    opt, cheap = res["settings"]["optimised"], res["settings"]["cheap_codegen"]
    res["ratio_optimised_over_cheap"] = {
        run: {k: opt[run][k] / cheap[run][k] for k in ("wall_s", "cpu_s")} for run in RUNS}
    res["load_average_1m_end"] = os.getloadavg()[0]
    print(f"{'setting':<14} {'run':<5} {'wall s':>8} {'CPU s':>8}  pytest")
    for name, runs in res["settings"].items():
        for run, r in runs.items():
            print(f"{name:<14} {run:<5} {r['wall_s']:8.1f} {r['cpu_s']:8.1f}  {r['pytest']}")
    for run, r in res["ratio_optimised_over_cheap"].items():
        print(f"optimised / cheap_codegen, {run}: wall {r['wall_s']:.2f}x, CPU {r['cpu_s']:.2f}x")
    if args.json:
        write_json(args.json, res)  # atomic
    return res


if __name__ == "__main__":
    main()
