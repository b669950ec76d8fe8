"""Compare the summary.json files of two reproduce runs entry by entry (timings skipped).

    python benchmarks/cmp_summaries.py BASE_DIR NEW_DIR ch3_genetic ch4_heuristic ...

Prints every differing entry and, per experiment, the largest relative float difference and
every non-float difference (integers, flags, strings).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

TIME_KEYS = ("wall", "seconds", "time", "per_second", "rate", "compile")
"""Substrings of a key that holds a time or a rate; a key ending in ``_s`` is one too (but not
e.g. ``thesis_stop``, which only contains ``_s``)."""


def is_time(key: str) -> bool:
    """A time or rate entry (``s`` alone is one too: the discretisation study's stage times)."""
    return ((any(t in key for t in TIME_KEYS) or key.endswith("_s") or key == "s")
            and key != "max_step_time_s")


def diff(a, b, path: str, out: list) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if is_time(str(k)):
                continue
            if k not in a or k not in b:
                out.append((f"{path}/{k}", a.get(k, "<missing>"), b.get(k, "<missing>")))
                continue
            diff(a[k], b[k], f"{path}/{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append((path, f"len {len(a)}", f"len {len(b)}"))
            return
        for i, (x, y) in enumerate(zip(a, b)):
            diff(x, y, f"{path}[{i}]", out)
    elif a != b and not (isinstance(a, float) and isinstance(b, float)
                         and math.isnan(a) and math.isnan(b)):
        out.append((path, a, b))


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    base, new, names = Path(argv[0]), Path(argv[1]), argv[2:]
    for name in names:
        a = json.loads((base / name / "summary.json").read_text())
        b = json.loads((new / name / "summary.json").read_text())
        out: list = []
        diff(a, b, name, out)
        rel = sorted(((abs(x - y) / max(abs(x), abs(y), 1e-300), p) for p, x, y in out
                      if isinstance(x, float) and isinstance(y, float)), reverse=True)
        other = [o for o in out if not (isinstance(o[1], float) and isinstance(o[2], float))]
        print(f"== {name}: {len(out)} differences; largest relative float difference "
              f"{rel[0] if rel else None}; non-float differences: {other}")
        for o in out:
            print("  ", o)


if __name__ == "__main__":
    main()
