"""Slow part of the fault suite (issue 14): every user error as a real ``compassgait`` process.

tests/test_faults.py calls ``compassgait.cli.main`` in-process (fast). This script runs the same
kinds of faults the way a user meets them, one fresh process each (a JAX import each, so a few
seconds per case), and checks: exit code 2, exactly one stderr line (after argparse's usage
line for argument-syntax errors), no traceback, and no file created in the scratch folder.
It prints the time to the error, which shows the refusal comes before any table build,
value iteration or walk (those take minutes).

    python benchmarks/fault_suite_slow.py [--json out.json] [--only SUBSTRING]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = [
    ("walk --km -1", ["walk", "--km", "-1"], "--km"),
    ("walk --walkers 0", ["walk", "--walkers", "0"], "--walkers"),
    ("walk --weights nan 1 1", ["walk", "--weights", "nan", "1", "1"], "--weights"),
    ("walk --stride 2.7", ["walk", "--stride", "2.7"], "--stride"),
    ("step --impulse -5", ["step", "--impulse", "-5"], "--impulse"),
    ("step --impulse nan", ["step", "--impulse", "nan"], "--impulse"),
    ("solve tradeoff --weights nan 1 1",
     ["solve", "--table", "{tmp}/t.npz", "--cost", "tradeoff", "--weights", "nan", "1", "1"],
     "--weights"),
    ("solve missing table", ["solve", "--table", "{tmp}/missing.npz"], "missing.npz"),
    ("step --json under a file", ["step", "--json", "{tmp}/blocker/x.json"], "--json"),
    ("table --out under a file", ["table", "--out", "{tmp}/blocker/t.npz"], "--out"),
    ("sweep --figure in /proc", ["sweep-roughness", "--table", "{tmp}/t.npz", "--figure",
                                 "/proc/cg-none/f.png"], "--figure"),
    ("animate --out is a folder", ["animate", "--out", "{tmp}"], "--out"),
    ("reproduce --out is a file", ["reproduce", "--out", "{tmp}/blocker"], "--out"),
    ("reproduce --only bad", ["reproduce", "--only", "ch9"], "--only"),
]


def run_case(argv: list[str], needle: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "blocker").write_text("a file\n")
        (Path(tmp) / "t.npz").write_bytes(b"placeholder")
        before = sorted(p.name for p in Path(tmp).rglob("*"))
        cmd = [sys.executable, "-m", "compassgait.cli"] + [a.format(tmp=tmp) for a in argv]
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp,
                           env={**os.environ})
        wall = time.perf_counter() - t0
        lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
        err = lines[-1] if lines else ""
        usage = [ln for ln in lines[:-1] if not ln.startswith(("usage:", " "))]
        ok = (r.returncode == 2 and "Traceback" not in r.stderr and needle in err
              and not usage and sorted(p.name for p in Path(tmp).rglob("*")) == before
              and not (Path(tmp) / "results").exists())
        return {"rc": r.returncode, "seconds": wall, "ok": ok, "error": err}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the results to this file")
    ap.add_argument("--only", default=None, help="run only cases whose name contains this")
    args = ap.parse_args(argv)
    rows = {}
    print(f"{'case':<36}{'rc':>4}{'s':>7}  ok  error line")
    for name, cmd, needle in CASES:
        if args.only and args.only not in name:
            continue
        r = run_case(cmd, needle)
        rows[name] = r
        print(f"{name:<36}{r['rc']:>4}{r['seconds']:>7.1f}  {'yes' if r['ok'] else 'NO '} "
              f"{r['error'][:90]}")
    bad = [n for n, r in rows.items() if not r["ok"]]
    print(f"{len(rows) - len(bad)} passed, {len(bad)} failed")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
