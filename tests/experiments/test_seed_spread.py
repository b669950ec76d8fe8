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


def _folder(root, name, cfg, summary):
    d = root / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps(cfg))
    (d / "summary.json").write_text(json.dumps(summary))
    return d / "summary.json"


def test_a_matching_earlier_run_is_reused_for_its_seed(tmp_path, monkeypatch):
    """reproduce hands its own ch3/ch4 to the spread: used for the seed whose config they
    record (the config that seed would run with, paths to other summaries aside), rerun
    otherwise."""
    from compassgait.costmodel import resolved_config

    calls = []
    monkeypatch.setattr(seed_spread.ch3_genetic, "main", _fake("ch3", calls))
    monkeypatch.setattr(seed_spread.ch4_heuristic, "main", _fake("ch4", calls))
    cfg3 = json.loads(json.dumps(resolved_config("ch3_genetic", True, True, ["seed=3"])))
    cfg4 = json.loads(json.dumps(resolved_config("ch4_heuristic", True, True, ["seed=3"])))
    cfg4["ga_summary"] = "somewhere/else/summary.json"  # ignored in the comparison
    s3 = {"min_point": {"speed": 100.0, "sct_thesis_3g": 1.0},
          "max_point": {"speed": 110.0, "sct_thesis_3g": 1.0},
          "quadratic_fit_thesis_3g": {"coefficients": [1.0, 0.0, 1.0], "r2": 0.9}}
    s4 = {"ramped_vs_flat": {"speed_range_ratio": 50.0, "flat_minus_ramped_min_sct": 0.25}}
    p3, p4 = _folder(tmp_path / "old", "ch3", cfg3, s3), _folder(tmp_path / "old", "ch4", cfg4, s4)
    s = seed_spread.main(["--tiny", "--out", str(tmp_path / "run"), "--set", "seeds=[3, 5]",
                          "--set", f"reuse.ch3_summary={p3}", "--set", f"reuse.ch4_summary={p4}"])
    assert [(c[0], c[1]) for c in calls] == [("ch3", 5), ("ch4", 5)]  # seed 3 reused
    assert s["reused_seeds"] == [3]
    assert s["quantities"]["ga_min_point_speed_mps"]["values"] == [100.0, 5.0]
    assert s["quantities"]["ramped_flat_speed_range_ratio"]["values"] == [50.0, 8.0]
    # a config that differs in one entry is not the same run: that seed is rerun
    cfg3["n_seeds"] = cfg3["n_seeds"] + 1
    (p3.parent / "config.json").write_text(json.dumps(cfg3))
    calls.clear()
    s = seed_spread.main(["--tiny", "--out", str(tmp_path / "run2"), "--set", "seeds=[3, 5]",
                          "--set", f"reuse.ch3_summary={p3}", "--set", f"reuse.ch4_summary={p4}"])
    assert [(c[0], c[1]) for c in calls] == [(n, k) for k in (3, 5) for n in ("ch3", "ch4")]
    assert s["reused_seeds"] == []
