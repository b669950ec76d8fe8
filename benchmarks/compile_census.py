"""Where a test selection's compile time goes: every XLA backend compilation, by call site.

    python benchmarks/compile_census.py [--json PATH] [--top N] PYTEST_ARGS ...

Runs pytest in this process (``-n 0 -p no:cacheprovider``, the compilation cache off, so every
program is compiled, as on a cold machine with nothing shared) with a listener on JAX's public
``jax.monitoring`` event ``/jax/core/compile/backend_compile_duration``. The listener runs in
the compiling thread, so the stack at the event names the code that asked for the program:
the innermost frames in ``compassgait/`` and ``tests/`` are its site. Prints the largest
sites and test files by compile seconds; the JSON has every (test file, site) with its count
and seconds, the totals, and how many programs took >= 1 s. Only compilations in the pytest
process are seen (the processes tests start compile on their own).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
import traceback
from pathlib import Path

from compassgait.io import write_json

ROOT = Path(__file__).resolve().parents[1]
EVENT = "/jax/core/compile/backend_compile_duration"
SITE_FRAMES = 2
LARGE_S = 1.0


class Census:
    """pytest plugin object: (test file, site) -> [count, seconds]."""

    def __init__(self):
        self.rows = collections.defaultdict(lambda: [0, 0.0])
        self.durations = []

    def listen(self, event: str, duration: float, **_):
        if event != EVENT:
            return
        frames = [f for f in traceback.extract_stack()
                  if f.filename.startswith(str(ROOT / "compassgait"))
                  or f.filename.startswith(str(ROOT / "tests"))]
        site = " <- ".join(f"{Path(f.filename).relative_to(ROOT)}:{f.lineno}"
                           for f in frames[::-1][:SITE_FRAMES])
        test = os.environ.get("PYTEST_CURRENT_TEST", "?").split("::")[0]
        row = self.rows[(test, site or "?")]
        row[0] += 1
        row[1] += duration
        self.durations.append(duration)


def _top(rows, key, n):
    agg = collections.defaultdict(lambda: [0, 0.0])
    for k, (c, s) in rows.items():
        agg[key(k)][0] += c
        agg[key(k)][1] += s
    return sorted(agg.items(), key=lambda kv: -kv[1][1])[:n]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=None, help="write the record here")
    ap.add_argument("--top", type=int, default=15, help="rows printed per table")
    ap.add_argument("pytest_args", nargs="+", help="test files or node ids")
    args = ap.parse_args(argv)
    os.environ["COMPASSGAIT_JAX_CACHE"] = "off"
    import jax.monitoring
    import pytest

    census = Census()
    jax.monitoring.register_event_duration_secs_listener(census.listen)
    t0 = time.perf_counter()
    code = pytest.main(["-q", "-n", "0", "-p", "no:cacheprovider", *args.pytest_args])
    wall = time.perf_counter() - t0
    d = census.durations
    res = {"pytest_args": args.pytest_args, "pytest_exit_code": int(code), "wall_s": wall,
           "compilations": len(d), "compile_s": sum(d),
           "large": {"threshold_s": LARGE_S, "count": sum(x >= LARGE_S for x in d),
                     "seconds": sum(x for x in d if x >= LARGE_S)},
           "rows": [{"test_file": t, "site": s, "count": c, "seconds": sec}
                    for (t, s), (c, sec) in sorted(census.rows.items(),
                                                   key=lambda kv: -kv[1][1])]}
    print(f"\n{len(d)} compilations, {sum(d):.1f} s of {wall:.1f} s wall; "
          f"{res['large']['count']} of them >= {LARGE_S:g} s took {res['large']['seconds']:.1f} s")
    for title, key in (("site", lambda k: k[1]), ("test file", lambda k: k[0])):
        print(f"\n{'seconds':>8} {'count':>6}  {title}")
        for k, (c, s) in _top(census.rows, key, args.top):
            print(f"{s:8.1f} {c:6d}  {k}")
    if args.json:
        write_json(args.json, res)  # atomic
    return res


if __name__ == "__main__":
    sys.exit(0 if main()["pytest_exit_code"] == 0 else 1)
