"""`reproduce` on a tiny config: every expected file, skip-on-rerun, summary.md."""

import json

import pytest

from compassgait import reproduce as rp
from compassgait.io import write_json


def _fake_main(name, calls):
    def main(argv, **_):
        out = argv[argv.index("--out") + 1]
        calls.append(name)
        from pathlib import Path

        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        for f in rp.EXPECTED_FILES[name]:
            (d / f).write_bytes(b"x")
        write_json(d / "summary.json", {"quick": True, "thesis": {"n_points": 55},
                                        "n_points": 3})
    return main


def test_reproduce_skips_complete_phases_and_reruns_incomplete(tmp_path):
    calls = []
    mains = {n: _fake_main(n, calls) for n in rp.EXPERIMENTS}
    st = rp.reproduce(tmp_path, quick=True, mains=mains, progress=False)
    assert calls == list(rp.EXPERIMENTS) and all(v["status"] == "ran" for v in st.values())
    # an interrupted phase (a file missing) is rerun; complete ones are skipped
    (tmp_path / "ch5_robustness" / "learning_curve.png").unlink()
    calls.clear()
    st = rp.reproduce(tmp_path, quick=True, mains=mains, progress=False)
    assert calls == ["ch5_robustness"]
    assert st["ch3_genetic"]["status"] == "reused"
    assert st["ch3_genetic"]["seconds"] >= 0.0  # the time measured when it ran, kept
    # a full run never reuses (or overwrites) a quick folder: refused, nothing rerun
    calls.clear()
    with pytest.raises(ValueError, match="holds quick results"):
        rp.reproduce(tmp_path, quick=False, only=["ch3_genetic"], mains=mains, progress=False)
    assert calls == []
    # a changed key (here the code version) makes a phase stale: it reruns
    marker = tmp_path / "ch3_genetic" / rp.MARKER
    rec = json.loads(marker.read_text())
    rec["key"]["code"] = "0" * 16
    write_json(marker, rec)
    rp.reproduce(tmp_path, quick=True, only=["ch3_genetic"], mains=mains, progress=False)
    assert calls == ["ch3_genetic"]
    md = (tmp_path / "summary.md").read_text()
    assert "| GA points | 55 | 3 |" in md
    with pytest.raises(ValueError, match="unknown experiments"):
        rp.reproduce(tmp_path, only=["ch9"], mains=mains, progress=False)


def test_reproduce_tiny_ch6_real(tmp_path):
    """The real chapter-6 experiment on the TINY config writes every expected file."""
    st = rp.reproduce(tmp_path, tiny=True, only=["ch6_walking"], progress=False)
    assert st["ch6_walking"]["status"] == "ran"
    d = tmp_path / "ch6_walking"
    for f in rp.EXPECTED_FILES["ch6_walking"]:
        assert (d / f).stat().st_size > 0, f
    s = json.loads((d / "summary.json").read_text())
    assert s["quick"] is True
    for k in ("chain_a", "closed_loop_b_stop", "gap_b_minus_a_stop", "chain_mfpt"):
        assert k in s["thesis_triple"]
    md = (tmp_path / "summary.md").read_text()
    assert "QUICK RUN" in md and "distinct operating points" in md
    st = rp.reproduce(tmp_path, tiny=True, only=["ch6_walking"], progress=False)
    assert st["ch6_walking"]["status"] == "reused"


def test_reproduce_force_reruns_complete_phases(tmp_path):
    calls = []
    mains = {n: _fake_main(n, calls) for n in rp.EXPERIMENTS}
    rp.reproduce(tmp_path, quick=True, mains=mains, progress=False)
    calls.clear()
    st = rp.reproduce(tmp_path, quick=True, mains=mains, progress=False,
                      only=["ch3_genetic", "ch5_robustness"], force=True)
    assert calls == ["ch3_genetic", "ch5_robustness"]  # in run order, nothing else
    assert all(v["status"] == "ran" for v in st.values())
