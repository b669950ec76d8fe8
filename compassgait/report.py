"""``summary.md`` and ``record.json`` of a ``compassgait reproduce`` run, from one list of rows.

Every experiment declares its reported numbers (``report_rows`` in
:mod:`compassgait.experiments.<name>`, rows of :mod:`compassgait.rows`); :func:`numbers`
collects them, and both files are written from that one list, so they cannot disagree. The
runner is :mod:`compassgait.reproduce`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from compassgait.cache import code_version
from compassgait.experiments import (
    ch3_genetic,
    ch4_heuristic,
    ch5_robustness,
    ch6_walking,
    continuous,
    seed_spread,
)
from compassgait.io import atomic_write_bytes, to_jsonable, write_json
from compassgait.rows import DOCS, LARGE_GAP, fmt_value, is_number, slug

ROW_BUILDERS = {"ch3_genetic": ch3_genetic.report_rows, "ch4_heuristic": ch4_heuristic.report_rows,
                "ch5_robustness": ch5_robustness.report_rows,
                "ch6_walking": ch6_walking.report_rows, "continuous": continuous.report_rows,
                "seed_spread": seed_spread.report_rows}
"""Experiment name -> its row builder (summary dict -> rows), in the report's order."""
REPO_ROOT = Path(__file__).resolve().parent.parent


def experiment_rows(name: str, s: dict) -> list[dict]:
    """The rows of experiment ``name`` from its summary dict ``s``."""
    if name not in ROW_BUILDERS:
        raise ValueError(f"experiment {name!r}: no row builder; known: {tuple(ROW_BUILDERS)}")
    return ROW_BUILDERS[name](s)


def load_summary(out: Path, name: str):
    """(``<out>/<name>/summary.json`` as a dict or None, why it is missing or None)."""
    p = out / name / "summary.json"
    if not p.exists():
        return None, "(not run)"
    try:
        return json.loads(p.read_text()), None
    except (OSError, json.JSONDecodeError) as exc:
        return None, f"(summary.json unreadable: {exc})"


def numbers(out, experiments=tuple(ROW_BUILDERS)) -> list[dict]:
    """Every reported number of the run in ``out`` (the rows of ``summary.md``), experiment
    by experiment in the order of ``experiments``."""
    rows = []
    for name in experiments:
        s, _ = load_summary(Path(out), name)
        if s is not None:
            rows += experiment_rows(name, s)
    return rows


def link(target: str, out: Path) -> str:
    """A Markdown link from ``out/summary.md`` to ``docs/...#anchor`` (relative when the
    docs of this checkout exist, else the repository path as text)."""
    file, _, anchor = target.partition("#")
    heading = next((h for f, h in DOCS.values() if f == file and slug(h) == anchor), anchor)
    label = f"{Path(file).name} § {heading.split(':')[0].split(' (')[0]}"
    doc = REPO_ROOT / file
    if doc.exists():
        rel = os.path.relpath(doc, Path(out).resolve())
        return f"[{label}]({rel}#{anchor})"
    return f"{label} (`{target}`)"


def flat_numbers(v) -> list:
    if isinstance(v, dict):
        return [x for e in v.values() for x in flat_numbers(e)]
    if isinstance(v, (list, tuple)):
        return [x for e in v for x in flat_numbers(e)]
    return [v]


def gap_cell(r: dict, out: Path) -> str:
    g = r["gap"]
    large = g is None or g > LARGE_GAP
    if r["new"]:
        text = "new"
    elif any(x in ("inf", "-inf") for x in flat_numbers(r["value"])):
        text = "×∞"
    elif g is None:
        text = "statement"
    else:
        t, v = r["thesis"], r["value"]
        if is_number(t) and is_number(v) and t and v / t >= 10:
            text = f"×{v / t:.3g}"
        else:
            text = f"{100 * g:.0f} %"
    if large and not r["new"] and r["explained_in"]:
        text += "; why: " + ", ".join(link(e, out) for e in r["explained_in"])
    return text


def write_summary_md(out, *, quick: bool, status: dict | None = None,
                     budget: dict | None = None,
                     experiments=tuple(ROW_BUILDERS)) -> Path:
    """``<out>/summary.md``: per experiment, the thesis's values beside the project's."""
    out = Path(out)
    lines = ["# compassgait reproduce: thesis values beside this project's", ""]
    if quick:
        lines += ["**QUICK RUN: coarse grids, few GA runs and walkers — not the thesis's "
                  "resolution.** Rerun without `--quick` for full settings.", ""]
    if budget and budget.get("level"):
        lines += [f"**BUDGET-REDUCED RUN** (`--budget-minutes {budget['budget_s'] / 60:g}`): "
                  f"level {budget['level']}, {budget['label']} — not the thesis's settings "
                  "everywhere; `record.json` lists the overrides.", ""]
    lines += ["SCT columns say their normalisation: `3g` = E/(3 g D) (the thesis's figures), "
              "`6 kg` = E/(M g D) with the total mass. `gap` = max |this − thesis| / "
              f"max |thesis|; a gap over {100 * LARGE_GAP:.0f} % (or a statement) links the docs "
              "section that explains it; `new` = the thesis reports no such number.", ""]
    if status:
        lines += ["| phase | status | wall [s] | peak RSS [GiB] |", "|---|---|---|---|"]
        for name, st in status.items():
            rss = st.get("peak_rss_gib")
            lines.append(f"| {name} | {st['status']} | {st['seconds']:.0f} | "
                         + (f"{rss:.2f}" if rss is not None else "n/a") + " |")
        total = sum(st["seconds"] for st in status.values())
        peak = max((st.get("peak_rss_gib") or 0.0 for st in status.values()), default=0.0)
        lines += [f"| total | | {total:.0f} | {peak:.2f} (max) |", "",
                  "Times and peaks as measured when each phase ran (also in `record.json`).",
                  ""]
    for name in experiments:
        s, err = load_summary(out, name)
        lines += [f"## {name}", ""]
        if s is None:
            lines += [err, ""]
            continue
        st = (status or {}).get(name)
        if st:
            quick_flag = s.get("quick")
            cfg_path = out / name / "config.json"
            if quick_flag is None and cfg_path.exists():  # experiments record it in config.json
                quick_flag = json.loads(cfg_path.read_text()).get("quick")
            how = "in" if st["status"] == "ran" else "measured when it ran:"
            rss = st.get("peak_rss_gib")
            lines += [f"{st['status']} ({how} {st['seconds']:.0f} s"
                      + (f", peak RSS {rss:.2f} GiB" if rss is not None else "")
                      + f"); quick = {quick_flag}", ""]
        lines += ["| quantity | thesis | this project | note | gap |", "|---|---|---|---|---|"]
        for r in experiment_rows(name, s):
            thesis = r["thesis_text"] or (fmt_value(r["thesis"]) if r["thesis"] is not None
                                          else "n/a")
            cells = (r["quantity"], thesis, fmt_value(r["value"]), r["note"], gap_cell(r, out))
            lines.append("| " + " | ".join(str(c).replace("|", "/") for c in cells) + " |")
        figs = sorted(f.name for f in (out / name).glob("*.png")) + sorted(
            f.name for f in (out / name).glob("*.gif"))
        lines += ["", "Figures: " + ", ".join(f"`{name}/{f}`" for f in figs), ""]
    path = out / "summary.md"
    atomic_write_bytes(path, "\n".join(lines).encode())
    return path


# --- record.json -----------------------------------------------------------------------------

def write_record(out, *, mode: str, status: dict, overrides: dict | None = None,
                 budget: dict | None = None, commit: tuple[str | None, bool | None] = (None, None),
                 marker: str, record_name: str, experiments=tuple(ROW_BUILDERS)) -> Path:
    """``<out>/<record_name>`` with exactly the keys ``commit``, ``settings``, ``phases``,
    ``total_wall_s``, ``numbers`` and ``continuous`` (the continuous experiment's
    ``record``: grid, triples, controllers, fig5_6, spread; None when it did not run).

    ``phases``: the phases of this invocation's status (wall time and peak RSS as measured
    when each ran); ``total_wall_s``: their sum (a run resumed after an interruption loses the
    interrupted part's time); ``settings``: the mode, each experiment's resolved config (its
    ``config.json``), the ``--set`` overrides, the budget choice, the code version, whether the
    tree was dirty, how RSS was measured and on how many JAX devices each phase ran
    (``devices``: closed-loop walks, and a grid fitted to them, depend on the device count;
    both read from each phase's ``marker`` file, None for a phase run before they were kept).
    ``commit``: (hash, dirty) of the checkout that ran it.
    """
    out = Path(out)
    commit, dirty = commit
    configs = {}
    methods, devices = {}, {}
    for name in status:
        try:
            configs[name] = json.loads((out / name / "config.json").read_text())
        except (OSError, json.JSONDecodeError):
            configs[name] = None
        try:
            mark = json.loads((out / name / marker).read_text())
        except (OSError, json.JSONDecodeError):
            mark = {}
        methods[name], devices[name] = mark.get("rss_method"), mark.get("devices")
    phases = {n: {"wall_s": st["seconds"], "peak_rss_gib": st.get("peak_rss_gib")}
              for n, st in status.items()}
    if budget is not None:
        budget = {k: v for k, v in budget.items() if k != "ladder"} | {
            "ladder": [{"level": s["level"], "label": s["label"],
                        "predicted_total_s": sum(s["predicted_s"].values())}
                       for s in budget.get("ladder", [])]}
    rec = {
        "commit": commit,
        "settings": {"mode": mode, "experiments": configs, "overrides": overrides or {},
                     "budget": budget, "code_version": code_version(), "git_dirty": dirty,
                     "rss_method": methods, "devices": devices},
        "phases": phases,
        "total_wall_s": sum(p["wall_s"] for p in phases.values()),
        "numbers": numbers(out, experiments),
        # the continuous-model headline (the continuous experiment's record section)
        "continuous": (load_summary(out, "continuous")[0] or {}).get("record"),
    }
    path = out / record_name
    write_json(path, to_jsonable(rec))
    return path


__all__ = ["ROW_BUILDERS", "experiment_rows", "flat_numbers",
           "gap_cell", "link", "load_summary", "numbers", "write_record", "write_summary_md"]
