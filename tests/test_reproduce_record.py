"""`reproduce`'s record.json (issue 10) on a reduced size: the same orchestration, small mains.

Only fake mains here (a real TINY ch5 took 199 s wall / 34 s CPU on the shared 2-core
machine; tests/test_reproduce.py runs the real TINY ch6 through the same orchestration).
Checks: the record's keys are exactly the issue's; every reported number has a thesis
counterpart or is marked new; record.json and summary.md say the same numbers (parsed back
from the Markdown, not re-formatted); per-phase peak RSS sees a 256 MiB allocation in its own
phase only; a rerun keeps the measured times; the docs sections summary.md links exist; the
budget picks the largest level predicted to fit.
"""

import json
import math
import re
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from compassgait import costmodel
from compassgait import reproduce as rp
from compassgait.experiments import ch3_genetic, ch4_heuristic, ch6_walking
from compassgait.io import write_json

_C = {"walkers": 8, "completed_1km": 1.0, "falls": 0, "grid_exits": 1, "steps": 11800,
      "speed_mps": 1.05, "sct_3g": 0.91, "mfpt_steps": 3199.0, "mfpt_ci95": [3199.0, None],
      "mfpt_method": "censored_bound"}
# summary.json contents shaped like the real experiments' (the keys _rows reads)
FAKE = {
    "ch3_genetic": {
        "quick": True, "thesis": ch3_genetic.THESIS, "n_points": 3, "n_validated": 2,
        "wall_s": 12.0, "min_point": {"speed": 0.41, "sct_thesis_3g": 0.226},
        "max_point": {"speed": 1.18, "sct_thesis_3g": 1.159},
        "quadratic_fit_thesis_3g": {"coefficients": [0.74, 0.162, 0.023], "r2": 0.9873}},
    "ch4_heuristic": {
        "quick": True, "thesis": ch4_heuristic.THESIS,
        "ramped_vs_flat": {"speed_range_ratio": 1.1, "flat_minus_ramped_min_sct": 0.32},
        "descent": {"table_6_1": {"bounds": [6.38, 7.4, 1.2, 2.15, 0.96, 1.3]}},
        "selection_pressure": {"impulse_post_convergence_max_excursion": 0.25,
                               "all_walks_left_window_at": 12}},
    "ch5_robustness": {
        "quick": True, "sigmas_m": [0.00773, 0.01011, 0.0125],
        "mfpt_steps": [1e308, 1e308, 1.0e4],  # inf, as summary.json stores it
        "walk": {"mfpt_monte_carlo_censored_mle": 9619.0, "mfpt": 10316.0},
        "thesis_stop": {"enabled": True, "check_every": 10000, "mfpt_steps": [400.0, 650.0, 806.0],
                        "stop_step": [30000, 30000, 40000]}},
    "ch6_walking": {
        "quick": True, "thesis": ch6_walking.THESIS,
        "n_operating_points": {"printed": 5, "fine": 3}, "variants": {"fine": {"n_actions": 99}},
        "thesis_triple": {
            "chain_a": {"completed_fraction": 0.98, "speed_mps": 1.081, "sct_thesis_3g": 0.973,
                        "sct_total_mass": 0.486, "falls_per_km": 0.02, "energy_per_step_j": 19.3},
            "closed_loop_b_stop": {"completed_fraction": 0.0, "speed_mps": 1.101,
                                   "sct_thesis_3g": 0.968, "sct_total_mass": 0.484,
                                   "falls_per_km": 10.1, "energy_per_step_j": 19.2},
            "closed_loop_b_nearest": {"completed_fraction": 1.0, "speed_mps": 1.097,
                                      "sct_thesis_3g": 0.963, "sct_total_mass": 0.4815,
                                      "falls_per_km": 0.0, "energy_per_step_j": 19.1},
            "chain_mfpt": 5.2e4, "closed_loop_mfpt_censored_mle_stop": 148.0},
        "learn": {"converged": True, "steps": 14872, "falls": 2},
        "tune": {"tuned_bounds": [3.21, 4.15, 0.735, 1.15, 0.916, 1.1],
                 "tuned_source": "ch4"}},
    "continuous": {
        "quick": True, "operating_points": {"n": 2},
        "targets": {"walking_fraction": 0.5, "chain_within_2pct": 1, "walking_triples": [0]},
        "record": {
            "grid": {"states": 5201, "recipe": "fit_walk_axes"},
            "triples": [{"weights": [1.0, 1.25, 0.0325], "closed_loop": _C,
                         "chain": {"kind": "successor_lookup", "speed_mps": 1.04,
                                   "sct_3g": 0.92, "mfpt_steps": 5.1e4, "completed_1km": 1.0},
                         "thesis_pipeline": {"chain_completed_1km": 0.96,
                                             "closed_loop_completed_1km": 0.0}}],
            "controllers": {"hierarchical": _C, "robustness": _C, "best_fixed_action": _C},
            "fig5_6": {"sigma_m": [0.005, 0.01], "nearest_chain": [None, 40.0],
                       "simplex_chain": [None, 900.0], "best_chain": [None, 1e3],
                       "closed_loop_binned": [2e4, 800.0],
                       "closed_loop_continuous": [2e4, 700.0]},
            "spread": {"thesis_triple.speed_mps": {"mean": 1.05, "sd": 0.01, "n_seeds": 5}}}},
    "seed_spread": {
        "seeds": [0, 1, 2, 3, 4], "quick": True, "reused_seeds": [0],
        "quantities": {"ramped_flat_speed_range_ratio": {
            "values": [0.845] * 5, "mean": 0.845, "sd": 0.0, "min": 0.845, "max": 0.845}}},
}
BIG = "ch4_heuristic"
"""The phase whose fake main allocates (and frees) 256 MiB."""


def _fake_main(name, calls):
    def main(argv):
        d = Path(argv[argv.index("--out") + 1])
        calls.append(name)
        d.mkdir(parents=True, exist_ok=True)
        for f in rp.EXPECTED_FILES[name]:
            (d / f).write_bytes(b"x")
        write_json(d / "config.json", {"quick": True, "argv": argv})
        write_json(d / "summary.json", FAKE[name])
        if name == BIG:
            a = np.ones(2**28 // 8)  # 256 MiB, touched
            assert a.sum() > 0
            del a
    return main


def _leaves(v):
    """Numbers (bools as 0/1) of a JSON value, in order."""
    if isinstance(v, dict):
        return [x for k in v for x in _leaves(v[k])]
    if isinstance(v, (list, tuple)):
        return [x for e in v for x in _leaves(e)]
    if isinstance(v, bool):
        return [float(v)]
    if isinstance(v, (int, float)):
        return [float(v)]
    return []


NUM = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*(?:e[-+]?\d+)?|True|False)(?![\w.])")


def _cell_numbers(cell: str):
    out = []
    for m in NUM.findall(cell):
        out.append(1.0 if m == "True" else 0.0 if m == "False" else float(m))
    return out


def _md_rows(md: str) -> dict:
    """experiment -> list of table rows (cells) of summary.md."""
    rows, cur = {}, None
    for line in md.splitlines():
        if line.startswith("## "):
            cur = line[3:].strip()
            rows[cur] = []
        elif cur and line.startswith("| ") and not line.startswith("| quantity") \
                and not line.startswith("|---"):  # (the phase table precedes every "## ")
            rows[cur].append([c.strip() for c in line.strip("|").split(" | ")])
    return rows


def _check_record_matches_summary(out: Path, record: dict):
    assert set(record) == {"commit", "settings", "phases", "total_wall_s", "numbers",
                           "continuous"}
    assert record["continuous"] == FAKE["continuous"]["record"]
    md = _md_rows((out / "summary.md").read_text())
    by_exp = {}
    for r in record["numbers"]:
        # every number: a thesis counterpart, or marked new
        assert (r["thesis"] is not None) != r["new"], r
        assert r["thesis"] is not None or r["new"] is True, r
        by_exp.setdefault(r["experiment"], []).append(r)
    assert set(by_exp) == {k for k, v in md.items() if v}
    for exp, recs in by_exp.items():
        assert len(recs) == len(md[exp]), exp
        for r, cells in zip(recs, md[exp]):
            quantity, thesis, project = cells[0], cells[1], cells[2]
            assert quantity == r["quantity"].replace("|", "/")
            got, want = _cell_numbers(project), _leaves(r["value"])
            assert len(got) == len(want), (r["quantity"], project)
            for g, w in zip(got, want):
                # the table prints 4 significant digits (%.4g): half a unit in the 4th place
                assert math.isclose(g, w, rel_tol=5e-4, abs_tol=1e-12), (r["quantity"], g, w)
            if r["new"]:
                assert r["thesis_text"] is not None or thesis == "n/a"
            elif isinstance(r["thesis"], str):  # a statement, printed as it is
                assert thesis == (r["thesis_text"] or r["thesis"])
            elif r["thesis_text"] is None:
                tw = _leaves(r["thesis"])
                tg = _cell_numbers(thesis)
                assert len(tg) == len(tw) and all(
                    math.isclose(a, b, rel_tol=5e-4) for a, b in zip(tg, tw)), r["quantity"]


def test_record_on_the_reduced_orchestration(tmp_path):
    calls = []
    mains = {n: _fake_main(n, calls) for n in rp.EXPERIMENTS}
    copy = tmp_path / "docs" / "results" / "full.json"
    out = tmp_path / "run"
    st = rp.reproduce(out, tiny=True, mains=mains, progress=False, record=copy,
                      publish_figures=tmp_path / "img")
    assert calls == list(rp.EXPERIMENTS)
    rec = json.loads((out / rp.RECORD).read_text())
    assert json.loads(copy.read_text()) == rec
    # the published figures, named by mode (a tiny run can never pass for the full one)
    assert sorted(p.name for p in (tmp_path / "img").iterdir()) == sorted(
        f"{Path(f).stem}_tiny.png" for f in rp.PUBLISHED_FIGURES
        if (out / f).exists())
    _check_record_matches_summary(out, rec)
    # commit: a 40-hex git hash, or None outside a checkout
    assert rec["commit"] is None or re.fullmatch(r"[0-9a-f]{40}", rec["commit"])
    assert rec["settings"]["mode"] == "tiny"
    assert set(rec["settings"]["experiments"]) == set(rp.EXPERIMENTS)
    assert rec["settings"]["experiments"]["ch3_genetic"]["quick"] is True
    # each phase's JAX device count, as the process saw it (closed loops depend on it)
    assert rec["settings"]["devices"] == {n: len(jax.devices()) for n in rp.EXPERIMENTS}
    assert set(rec["phases"]) == set(rp.EXPERIMENTS)
    for p in rec["phases"].values():
        assert set(p) == {"wall_s", "peak_rss_gib"} and p["wall_s"] >= 0
        assert 0 < p["peak_rss_gib"] < 8  # the memory bound, trivially here
    assert rec["total_wall_s"] == pytest.approx(sum(p["wall_s"] for p in rec["phases"].values()))
    # numbers marked new: those the thesis does not report (here, e.g., the MC MFPT)
    new = {r["quantity"] for r in rec["numbers"] if r["new"]}
    assert "Monte Carlo MFPT (chain walk) [steps]" in new and "GA points" not in new
    if sys.platform == "linux":  # the kernel's per-phase high-water mark (VmHWM reset)
        assert set(rec["settings"]["rss_method"].values()) == {"VmHWM"}
        # 256 MiB allocated and freed inside ch4's phase: its peak only (freed memory
        # goes back to the OS for a large NumPy buffer, so ch5's peak is lower)
        ph = rec["phases"]
        assert ph[BIG]["peak_rss_gib"] - ph["ch5_robustness"]["peak_rss_gib"] > 0.2
        assert ph[BIG]["peak_rss_gib"] - ph["ch3_genetic"]["peak_rss_gib"] > 0.2
    # a rerun reuses every phase and keeps the measured times and peaks
    calls.clear()
    rp.reproduce(out, tiny=True, mains=mains, progress=False)
    assert calls == []
    rec2 = json.loads((out / rp.RECORD).read_text())
    assert rec2["phases"] == rec["phases"]
    assert rec2["numbers"] == rec["numbers"]
    md = (out / "summary.md").read_text()
    assert f"reused (measured when it ran: {st['ch3_genetic']['seconds']:.0f} s" in md
    assert f"| ch3_genetic | reused | {st['ch3_genetic']['seconds']:.0f} |" in md


def test_large_gaps_link_existing_doc_sections(tmp_path):
    """Every docs section a row cites exists (its heading is in the file), and every large
    gap in summary.md carries a link."""
    for file, heading in rp.DOCS.values():
        text = (rp.REPO_ROOT / file).read_text()
        assert f"## {heading}\n" in text, (file, heading)
    assert rp.slug("Chapters 3–4: GA sweep, selection pressure, tuned heuristic") == \
        "chapters-34-ga-sweep-selection-pressure-tuned-heuristic"  # GitHub's anchor rule
    for name, s in FAKE.items():
        d = tmp_path / name
        d.mkdir()
        write_json(d / "summary.json", s)
    rp.write_summary_md(tmp_path, quick=True)
    rows = _md_rows((tmp_path / "summary.md").read_text())
    by_q = {r["quantity"]: r for r in rp.numbers(tmp_path)}
    n_large = 0
    for cells_list in rows.values():
        for cells in cells_list:
            r = by_q[cells[0]]
            large = not r["new"] and (r["gap"] is None or r["gap"] > rp.LARGE_GAP)
            if large and r["explained_in"]:
                n_large += 1
                assert "why: [" in cells[4] and "docs/" in cells[4], cells
    assert n_large >= 5
    # ramped/flat speed-range ratio 1.1 vs the thesis's 4: |1.1 - 4| / 4
    assert by_q["ramped/flat speed-range ratio"]["gap"] == pytest.approx(0.725)
    # an infinite MFPT (1e308 in summary.json) is "inf", never 1e308, and its gap is x inf
    r = by_q["MFPT near sigma = 0.01 m [steps]"]
    assert r["value"] == "inf"
    cells = next(c for c in rows["ch5_robustness"] if c[0] == r["quantity"])
    assert cells[2] == "inf" and cells[4].startswith("×∞; why: [")
    assert "1e+308" not in (tmp_path / "summary.md").read_text()
    # the thesis's stop rule: the sigma nearest 0.01 m (0.01011) is the second entry
    r = by_q["MFPT near sigma = 0.01 m, learnt under the thesis's stop rule [steps]"]
    assert r["value"] == 650.0 and r["gap"] == pytest.approx(0.35)
    assert "stopped at step 30000" in r["note"]
    # the seed spread: a new number (no thesis counterpart), with its mean, sd and range
    r = by_q["spread over 5 GA seeds: ramped/flat speed-range ratio"]
    assert r["new"] and r["value"] == {"mean": 0.845, "sd": 0.0, "min": 0.845, "max": 0.845}


def test_budget_picks_the_largest_level_that_fits():
    names = rp.EXPERIMENTS
    totals = [sum(s["predicted_s"].values())
              for s in costmodel.choose(1e9, names)["ladder"]]
    assert all(a > b for a, b in zip(totals, totals[1:]))  # the ladder shrinks
    assert costmodel.choose(1e9, names)["level"] == 0
    for i in range(len(totals)):
        budget = totals[i] * 1.001
        c = costmodel.choose(budget, names)
        assert c["fits"] and c["level"] == i  # level i fits, level i - 1 did not
    c = costmodel.choose(totals[-1] * 0.5, names)
    assert not c["fits"] and c["quick"]
    text = costmodel.explain(costmodel.choose(totals[1] * 1.001, names))
    assert "-> level 1" in text and "chose level 1" in text
    with pytest.raises(ValueError, match="--budget-minutes"):
        costmodel.choose(-60.0, names)
    # the model's units: the full ch6 grid is the 25,651-state Table 5.1 grid
    assert costmodel.n_states([1, 1, 1, 1]) == 19 * 10 * 15 * 9 + 1


def test_every_experiment_has_a_row_builder_in_run_order():
    """reproduce runs EXPERIMENTS; report writes their rows from ROW_BUILDERS: one list."""
    from compassgait import report

    assert tuple(report.ROW_BUILDERS) == rp.EXPERIMENTS
    with pytest.raises(ValueError, match="no row builder"):
        report.experiment_rows("ch7", {})


def test_record_names_the_commit_that_started_the_run(tmp_path, monkeypatch, capsys):
    """A checkout that moves while the phases run: the record keeps the start's commit (the
    code the phases imported) and the run says that the checkout changed."""
    seen = iter([("a" * 40, False), ("b" * 40, False), ("b" * 40, False)])
    monkeypatch.setattr(rp, "git_commit", lambda root=None: next(seen))
    mains = {n: _fake_main(n, []) for n in ("ch3_genetic",)}
    rp.reproduce(tmp_path / "run", tiny=True, only=["ch3_genetic"], mains=mains,
                 progress=False)
    rec = json.loads((tmp_path / "run" / rp.RECORD).read_text())
    assert rec["commit"] == "a" * 40
    assert "the checkout changed during the run" in capsys.readouterr().out
