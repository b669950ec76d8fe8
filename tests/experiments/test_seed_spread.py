"""The seed-spread experiment: its statistics against NumPy/statistics written out here, and
its orchestration (each seed's chapter 3 feeds the same seed's chapter 4) with the chapters'
mains replaced by stubs that write known summaries (the chapters themselves are tested in
their own files)."""

import json
import statistics
from pathlib import Path

import pytest

from compassgait.experiments import seed_spread


def test_spread_is_mean_sample_sd_and_range():
    v = [0.5, 0.75, 1.5, 1.25]
    s = seed_spread.spread(v)
    assert s["mean"] == pytest.approx(statistics.fmean(v), rel=1e-15)
    assert s["sd"] == pytest.approx(statistics.stdev(v), rel=1e-14)  # ddof = 1
    assert (s["min"], s["max"], s["values"]) == (0.5, 1.5, v)
    assert seed_spread.spread([2.0])["sd"] is None


def _fake(name, calls):
    def main(argv):
        out = argv[argv.index("--out") + 1]
        seed = int(next(a for a in argv if a.startswith("seed=")).split("=")[1])
        calls.append((name, seed, [a for a in argv if a.startswith("ga_summary=")]))
        Path(out).mkdir(parents=True, exist_ok=True)
        s = ({"min_point": {"speed": seed, "sct_thesis_3g": 2 * seed},
              "max_point": {"speed": 10 + seed, "sct_thesis_3g": 1.0},
              "quadratic_fit_thesis_3g": {"coefficients": [seed, 0.0, 1.0], "r2": 0.9}}
             if name == "ch3" else
             {"ramped_vs_flat": {"speed_range_ratio": 3.0 + seed,
                                 "flat_minus_ramped_min_sct": 0.25}})
        (Path(out) / "summary.json").write_text(json.dumps(s))
        return 0
    return main


def test_each_seed_runs_both_chapters_and_ch4_reads_its_own_ch3(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(seed_spread.ch3_genetic, "main", _fake("ch3", calls))
    monkeypatch.setattr(seed_spread.ch4_heuristic, "main", _fake("ch4", calls))
    s = seed_spread.main(["--tiny", "--out", str(tmp_path), "--set", "seeds=[3, 5, 8]"])
    assert [(c[0], c[1]) for c in calls] == [(n, k) for k in (3, 5, 8) for n in ("ch3", "ch4")]
    for name, seed, ga in calls:
        if name == "ch4":
            ch3 = tmp_path / f"seed_{seed}" / "ch3_genetic" / "summary.json"
            assert ga == [f"ga_summary={ch3}"]
    q = s["quantities"]
    assert q["ga_min_point_speed_mps"]["values"] == [3.0, 5.0, 8.0]
    assert q["ga_min_point_sct_3g"]["mean"] == pytest.approx(32 / 3)
    assert q["ramped_flat_speed_range_ratio"]["values"] == [6.0, 8.0, 11.0]
    assert q["flat_minus_ramped_min_sct"]["sd"] == 0.0
    assert json.loads((tmp_path / "summary.json").read_text()) == s


def test_one_seed_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"seeds=\[1\]: expected at least 2 distinct seeds"):
        seed_spread.main(["--tiny", "--out", str(tmp_path), "--set", "seeds=[1]"])
