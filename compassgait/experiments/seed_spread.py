"""Run-to-run spread of the headline numbers of chapters 3 and 4 over GA seeds.

Chapters 3 and 4 run once per seed (``--set seed=S`` of each; chapter 4 reads its own seed's
chapter-3 summary), each in ``<out>/seed_S/<experiment>``, so a stopped run resumes where the
experiments' own phase caches allow. ``reuse.ch3_summary`` / ``reuse.ch4_summary`` name an
existing run of both (``compassgait reproduce`` passes its own): its seed is read from there
instead of rerun, when its recorded config is the one that seed would run with. Reported, per
quantity: the value of every seed, its mean, sample standard deviation (ddof = 1) and range:

* chapter 3: the GA frontier's slow and fast ends (speed m/s, SCT 3g) and the Fig. 3.3
  quadratic fit's coefficients and R² (3g);
* chapter 4: the ramped/flat speed-range ratio and flat minus ramped minimum SCT.

Writes ``summary.json`` and ``config.json``.

    python experiments/seed_spread.py [--quick] [--set seeds=[0,1,2,3,4]] [--out DIR]
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from compassgait.costmodel import resolved_config
from compassgait.experiments import ch3_genetic, ch4_heuristic
from compassgait.experiments._beyond import parse
from compassgait.io import to_jsonable, write_json
from compassgait.rows import Rows

CONFIG = {"seeds": [0, 1, 2, 3, 4], "reuse": {"ch3_summary": None, "ch4_summary": None}}
QUICK: dict = {}
TINY = {"seeds": [0, 1]}

QUANTITIES = {
    "ga_min_point_speed_mps": ("ch3_genetic", ("min_point", "speed")),
    "ga_min_point_sct_3g": ("ch3_genetic", ("min_point", "sct_thesis_3g")),
    "ga_max_point_speed_mps": ("ch3_genetic", ("max_point", "speed")),
    "ga_max_point_sct_3g": ("ch3_genetic", ("max_point", "sct_thesis_3g")),
    "fig3_3_fit_c0_3g": ("ch3_genetic", ("quadratic_fit_thesis_3g", "coefficients", 0)),
    "fig3_3_fit_c1_3g": ("ch3_genetic", ("quadratic_fit_thesis_3g", "coefficients", 1)),
    "fig3_3_fit_c2_3g": ("ch3_genetic", ("quadratic_fit_thesis_3g", "coefficients", 2)),
    "fig3_3_fit_r2_3g": ("ch3_genetic", ("quadratic_fit_thesis_3g", "r2")),
    "ramped_flat_speed_range_ratio": ("ch4_heuristic", ("ramped_vs_flat", "speed_range_ratio")),
    "flat_minus_ramped_min_sct": ("ch4_heuristic",
                                  ("ramped_vs_flat", "flat_minus_ramped_min_sct")),
}
"""Reported quantity -> (experiment, path into its summary.json)."""


def _at(summary: dict, path: tuple):
    for k in path:
        summary = summary[k]
    return float(summary)


def spread(values) -> dict:
    """Per-seed values [n] -> {values, mean, sd (ddof 1; None for one seed), min, max}."""
    v = np.asarray(values, float)
    return {"values": v.tolist(), "mean": float(v.mean()),
            "sd": float(v.std(ddof=1)) if v.size > 1 else None,
            "min": float(v.min()), "max": float(v.max())}


def reusable(path, name: str, seed: int, mode: list[str]) -> dict | None:
    """The summary at ``path`` if its folder's ``config.json`` is the config ``name`` runs
    with at ``seed`` in ``mode`` (paths to other summaries aside), else None."""
    if not path or not Path(path).is_file() or not (Path(path).parent / "config.json").is_file():
        return None
    want = to_jsonable(resolved_config(name, quick=bool(mode), tiny="--tiny" in mode,
                                       overrides=[f"seed={seed}"]))
    want = json.loads(json.dumps(want))
    have = json.loads((Path(path).parent / "config.json").read_text())
    if any(have.get(k) != v for k, v in want.items() if k != "ga_summary"):
        return None
    return json.loads(Path(path).read_text())


def run_seed(seed: int, out: Path, mode: list[str]) -> dict:
    """Chapters 3 and 4 at one seed; returns {experiment: summary}."""
    d3, d4 = out / f"seed_{seed}" / "ch3_genetic", out / f"seed_{seed}" / "ch4_heuristic"
    ch3_genetic.main(mode + ["--out", str(d3), "--set", f"seed={seed}"])
    ch4_heuristic.main(mode + ["--out", str(d4), "--set", f"seed={seed}",
                               "--set", f"ga_summary={d3 / 'summary.json'}"])
    return {"ch3_genetic": json.loads((d3 / "summary.json").read_text()),
            "ch4_heuristic": json.loads((d4 / "summary.json").read_text())}


def main(argv=None) -> dict:
    """Run every seed, then report the spread (``--tiny``: 2 seeds at TINY settings)."""
    cfg, out = parse("seed_spread", __doc__, CONFIG, QUICK, TINY, argv)
    seeds = [int(s) for s in cfg["seeds"]]
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--set seeds={seeds}: expected at least 2 distinct seeds")
    mode = ["--tiny"] if argv is not None and "--tiny" in argv else (
        ["--quick"] if cfg["quick"] else [])
    runs = {}
    reused = []
    for s in seeds:
        old = {n: reusable(cfg["reuse"][f"{n[:3]}_summary"], n, s, mode)
               for n in ("ch3_genetic", "ch4_heuristic")}
        if all(v is not None for v in old.values()):
            runs[s] = old
            reused.append(s)
            print(f"[seed_spread] seed {s}: reused {cfg['reuse']['ch3_summary']} and "
                  f"{cfg['reuse']['ch4_summary']}", flush=True)
            continue
        runs[s] = run_seed(s, out, mode)
        print(f"[seed_spread] seed {s} done", flush=True)
    summary = {"seeds": seeds, "quick": bool(cfg["quick"]), "reused_seeds": reused,
               "quantities": {name: spread([_at(runs[s][exp], path) for s in seeds])
                              for name, (exp, path) in QUANTITIES.items()}}
    write_json(out / "summary.json", summary)
    for name, q in summary["quantities"].items():
        print(f"  {name:32s} {q['mean']:.4g} ± {q['sd']:.2g}  [{q['min']:.4g}, {q['max']:.4g}]")
    return summary


LABELS = {
    "ga_min_point_speed_mps": "GA slow end speed [m/s]",
    "ga_min_point_sct_3g": "GA slow end SCT (3g)",
    "ga_max_point_speed_mps": "GA fast end speed [m/s]",
    "ga_max_point_sct_3g": "GA fast end SCT (3g)",
    "fig3_3_fit_c0_3g": "Fig. 3.3 fit c0 (3g)",
    "fig3_3_fit_c1_3g": "Fig. 3.3 fit c1 (3g)",
    "fig3_3_fit_c2_3g": "Fig. 3.3 fit c2 (3g)",
    "fig3_3_fit_r2_3g": "Fig. 3.3 fit R² (3g)",
    "ramped_flat_speed_range_ratio": "ramped/flat speed-range ratio",
    "flat_minus_ramped_min_sct": "flat minus ramped min SCT (3g)",
}
"""Row label of each quantity in summary.md."""


def report_rows(s: dict) -> list[dict]:
    """One row per quantity: mean, sd and range over the seeds (new numbers: the thesis ran
    each once)."""
    rows = Rows("seed_spread")
    n = len(s.get("seeds") or [])
    for name, q in (s.get("quantities") or {}).items():
        rows.row(f"spread over {n} GA seeds: {LABELS.get(name, name)}",
                 {"mean": q["mean"], "sd": q["sd"], "min": q["min"], "max": q["max"]},
                 note="mean, sample sd, range", explained_in=("results_spread",))
    return rows.rows


__all__ = ["CONFIG", "LABELS", "QUANTITIES", "QUICK", "TINY", "main", "report_rows", "reusable",
           "run_seed", "spread"]
