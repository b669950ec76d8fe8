"""The reported numbers of a run: one row per quantity, for ``summary.md`` and ``record.json``.

A row (:func:`make_row`) holds an experiment's value, the thesis's counterpart (a number,
list, dict, or its statement as text; None = new), the relative gap and the docs sections that
explain it. Each experiment declares its rows (``report_rows(summary) -> list[dict]`` in
:mod:`compassgait.experiments.<name>`); :mod:`compassgait.report` writes them. Plain Python,
no array libraries: the command line reads it while parsing.
"""

from __future__ import annotations

import math
import re

DOCS = {
    "results_ch34": ("docs/results.md", "Chapters 3–4: GA sweep, selection pressure, tuned "
                                        "heuristic"),
    "results_ch5": ("docs/results.md", "Chapter 5: robustness value iteration and MFPT vs "
                                       "roughness"),
    "results_ch6": ("docs/results.md", "Chapter 6: the hierarchical walking experiment"),
    "fidelity_ch34": ("docs/fidelity.md", "Chapters 3–4: GA and heuristic tuner vs the appendix "
                                          "code (`genopt3m1.m`, `GetFitnessTestSchedule.m`, "
                                          "`GradientDescentHeuristic.m`, `GetHeuristicFitness.m`)"),
    "fidelity_ch5": ("docs/fidelity.md", "Chapter 5 MDP (terrain, table, VI, MFPT)"),
    "fidelity_ch6": ("docs/fidelity.md", "Chapter 6 walking: choices where the thesis is silent"),
    "results_grid": ("docs/results.md", "Chapter 6: where the grid decides the answer"),
    "results_continuous": ("docs/results.md", "Chapter 6 on the continuous model"),
    "results_spread": ("docs/results.md", "Spread over GA seeds (chapters 3 and 4)"),
    "performance_ch34": ("docs/performance.md", "Chapters 3–4: GA sweep and tuners (CPU, 2 "
                                                "cores, float64, no GPU)"),
}
"""Doc sections that explain the gaps (file, heading); the test checks every heading exists."""
LARGE_GAP = 0.25
"""A gap is *large* (summary.md links its explanation) above 25 % of the thesis's value."""


def slug(heading: str) -> str:
    """GitHub's anchor for a Markdown heading."""
    s = heading.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def get_path(d, path: str, default=None):
    """``d[a][b]...`` for ``path`` 'a.b...' (``default`` where a key is missing)."""
    for p in path.split("."):
        if not isinstance(d, dict) or p not in d:
            return default
        d = d[p]
    return d


def fmt_value(v) -> str:
    """A value as summary.md prints it (4 significant digits, n/a for None)."""
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(fmt_value(x) for x in v) + ")"
    if isinstance(v, dict):
        return ", ".join(f"{k} {fmt_value(x)}" for k, x in v.items())
    return str(v)


def is_number(v) -> bool:
    """An int or float, not a bool."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def gap(thesis, value) -> float | None:
    """Relative gap max|value - thesis| / max|thesis| over matching numbers (scalars, equal
    length lists, dicts by key; a scalar thesis against a dict of values: each value), or
    None where there is nothing numeric to compare."""
    pairs = []
    if is_number(thesis) and is_number(value):
        pairs = [(thesis, value)]
    elif isinstance(thesis, (list, tuple)) and isinstance(value, (list, tuple)) \
            and len(thesis) == len(value):
        pairs = [(t, v) for t, v in zip(thesis, value) if is_number(t) and is_number(v)]
    elif isinstance(thesis, dict) and isinstance(value, dict):
        pairs = [(thesis[k], value[k]) for k in thesis if k in value
                 and is_number(thesis[k]) and is_number(value[k])]
    elif is_number(thesis) and isinstance(value, dict):
        pairs = [(thesis, v) for v in value.values() if is_number(v)]
    if not pairs:
        return None
    scale = max(abs(t) for t, _ in pairs)
    if scale == 0:
        return None
    g = max(abs(v - t) for t, v in pairs) / scale
    return g if math.isfinite(g) else None


def inf_text(v):
    """Infinite numbers (stored in summary.json as +-1e308, :func:`compassgait.io.to_jsonable`)
    as the strings "inf" / "-inf", so neither the record nor summary.md shows 1e308."""
    if isinstance(v, dict):
        return {k: inf_text(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [inf_text(x) for x in v]
    if is_number(v) and abs(v) >= 1e300:
        return "inf" if v > 0 else "-inf"
    return v


def make_row(experiment: str, quantity: str, value, *, thesis=None, thesis_text=None, note="",
         explained_in=()) -> dict:
    """One reported number. ``thesis``: its counterpart (a number, list, dict, or the thesis's
    statement as text), None = new (the thesis reports nothing to compare). An infinite
    value is the string "inf"."""
    value = inf_text(value)
    return {"experiment": experiment, "quantity": quantity, "value": value,
            "thesis": thesis, "thesis_text": thesis_text, "new": thesis is None,
            "note": note, "gap": gap(thesis, value),
            "explained_in": [f"{DOCS[k][0]}#{slug(DOCS[k][1])}" for k in explained_in]}




class Rows:
    """Collects one experiment's rows: ``rows = Rows(name); rows.row(quantity, value, ...)``
    (the keywords of :func:`make_row`); ``rows.rows`` is the list."""

    def __init__(self, experiment: str):
        self.experiment = experiment
        self.rows: list[dict] = []

    def row(self, quantity: str, value, **kw) -> None:
        self.rows.append(make_row(self.experiment, quantity, value, **kw))


__all__ = ["DOCS", "LARGE_GAP", "Rows", "fmt_value", "gap", "get_path", "inf_text", "is_number",
           "make_row", "slug"]
