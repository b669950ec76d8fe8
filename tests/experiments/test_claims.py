"""experiments/claims: the gap/verdict rules on hand-computed values, the appendix tuner preset,
a switch that provably does nothing reproducing the text measurement bit for bit, TINY run."""

import json

import numpy as np

from compassgait import thesis
from compassgait.experiments import claims
from compassgait.model.appendix import AppendixMechanics
from compassgait.model.params import ModelParams
from compassgait.optimize import tuner


def test_gap_and_verdict_on_hand_values():
    # the thesis's own numbers are at distance 0
    for k, v in claims.THESIS.items():
        assert claims.gap(k, v) == 0.0
    # ratio and MFPT: orders of magnitude (40 / 4 = 10 -> 1 decade; 1e6 / 1e3 -> 3 decades)
    assert np.isclose(claims.gap("ramped_vs_flat_speed_range", 40.0), 1.0, rtol=1e-14)
    assert np.isclose(claims.gap("mfpt_sigma_0_01", 1e6), 3.0, rtol=1e-14)
    assert claims.gap("mfpt_sigma_0_01", np.inf) == np.inf  # a never-falling class: no match
    # the fit: a constant offset of 0.1 in the intercept moves every speed by 0.1
    t = np.asarray(claims.THESIS["fig3_3_quadratic"])
    assert np.isclose(claims.gap("fig3_3_quadratic", t + [0, 0, 0.1]), 0.1, rtol=1e-12)
    assert claims.gap("fig3_3_quadratic", [np.nan] * 3) == np.inf
    # verdict: settings closes 0.3 of a 0.4 gap (75 %) -> settings; nothing closes half -> none
    v = claims.verdict("flat_minus_ramped_min_sct",
                       {"text": 0.0, "mechanics": 0.1, "settings": 0.3, "both": 0.25})
    assert v["verdict"] == "settings" and np.isclose(v["fraction_of_gap_closed"], 0.75)
    v = claims.verdict("flat_minus_ramped_min_sct",
                       {"text": 0.0, "mechanics": 0.1, "settings": 0.15, "both": 0.05})
    assert v["verdict"] == "unexplained"


def test_switch_verdict_on_hand_values():
    # text 0.317 (gap 0.083 to the thesis's 0.4); switch a reaches 0.386 (gap 0.014: 83 %
    # closed), b moves away: a explains the row alone although no column might
    row = {"claim": "flat_minus_ramped_min_sct", "text": 0.317,
           "one_at_a_time": {"a": 0.386, "b": 0.2}}
    v = claims.switch_verdict(row)
    assert v["switch_verdict"] == "a alone"
    assert np.isclose(v["best_single_switch"]["fraction_of_gap_closed"], 0.069 / 0.083)
    row["one_at_a_time"] = {"b": 0.2, "c": 0.37}  # c: gap 0.03, closes 0.053 / 0.083 = 64 %
    assert claims.switch_verdict(row)["switch_verdict"] == "c alone"
    row["one_at_a_time"] = {"b": 0.2, "d": 0.33}  # 16 %
    assert claims.switch_verdict(row)["switch_verdict"] == "no single switch"
    assert claims.switch_verdict({"claim": "fig3_3_r2", "text": 0.9}) == {}


def test_appendix_descent_preset_runs_fixed_iterations():
    s = tuner.DescentSettings.appendix(max_iterations=3)
    assert s.start == (2.93, 5.6, 0.65, 2.3, 0.66, 1.4)
    assert s.deltas == (0.1, 0.1, 0.1, 0.1, 0.05, 0.05)
    assert tuner.DescentSettings.thesis().kwargs()["start"] == thesis.TABLE_4_2_START_BOUNDS
    tab = thesis.TABLE_4_1
    r = tuner.descend(ModelParams(max_step_time=1.5), thesis.state_si(tab["state"]),
                      tab["alpha_des_deg"] * thesis.DEG, 0.0, **s.kwargs())
    # no revisit stop: exactly max_iterations moves, history = start + one entry per move
    assert r.iterations == 3 and not r.converged and r.history_bounds.shape == (4, 6)
    # the first move is the best of the 64 probes start +- deltas (clamped at 0), cropped;
    # each uncropped pair entry is start +- delta
    assert np.all(np.asarray(r.history_bounds[0]) == np.asarray(s.start))


def test_impact_units_alone_reproduces_the_text_tuner_claims_bit_for_bit():
    # impact_units rescales the angular rates that multiply the impact's rotational
    # inertias; without impact_inertia those inertias are zero, so the switch alone must
    # leave every step, and so the whole descent, unchanged (exact equality, no tolerance)
    s = tuner.DescentSettings.thesis(max_iterations=1)
    text = claims.tuner_claims(ModelParams(max_step_time=1.5), s)
    alone = claims.tuner_claims(ModelParams(max_step_time=1.5,
                                            mechanics=AppendixMechanics.only("impact_units")),
                                s)
    for k in ("ramped_vs_flat_speed_range", "flat_minus_ramped_min_sct", "table_6_2_bounds",
              "tuned_lowest_sct"):
        assert np.array_equal(np.asarray(text[k]), np.asarray(alone[k])), k


def test_revive_inverts_the_json_floats():
    from compassgait.io import from_jsonable, to_jsonable

    v = {"a": [1.0, float("nan"), float("inf")], "b": -float("inf"), "c": "why", "d": 3}
    r = from_jsonable(to_jsonable(v))
    assert np.isnan(r["a"][1]) and r["a"][2] == np.inf and r["b"] == -np.inf
    assert r["a"][0] == 1.0 and r["c"] == "why" and r["d"] == 3


def test_tiny_run(tmp_path, capsys):
    s = claims.main(["--tiny", "--out", str(tmp_path)])
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert [r["claim"] for r in on_disk["rows"]] == [r["claim"] for r in s["rows"]]
    assert {r["claim"] for r in s["rows"]} == set(claims.THESIS)
    for r in s["rows"]:
        for col in claims.COLUMNS:
            v = np.asarray(r[col], np.float64)
            if r["claim"] == "mfpt_sigma_0_01":
                # MFPT = inf is a measurement (a never-falling closed class), NaN is not
                assert not np.any(np.isnan(v)) and np.all(v > 0), (r["claim"], col, v)
            elif col == "text":
                assert np.all(np.isfinite(v)), (r["claim"], col, v)
            else:
                # the appendix's GOA step can leave a tiny curve with no non-falling point:
                # then the row must say so for that column, not carry a silent NaN
                assert np.all(np.isfinite(v)) or r["not_measurable"].get(col), (
                    r["claim"], col, v)
        assert r["verdict"] in ("mechanics", "settings", "mechanics+settings", "unexplained")
    # the side-by-side figures are written and listed
    assert s["figures"] == ["claims_figures.png", "table6_2_bounds.png"]
    assert all((tmp_path / f).stat().st_size > 0 for f in s["figures"])
    # the tuner and GA rows say which appendix step they ran, and keep the dynamics-only column
    by = {r["claim"]: r for r in s["rows"]}
    assert by["table_6_2_bounds"]["appendix_mechanics"] == "AppendixMechanics.full('goa_ga')"
    assert claims.GA_VARIANT in by["fig3_3_quadratic"]["appendix_mechanics"]
    # TINY skips the dynamics-only column (the full and quick configs run it)
    assert by["table_6_2_bounds"]["dynamics_only_text_settings"] is None
    assert claims.CONFIG["dynamics_column"] and not claims.TINY["dynamics_column"]
    # every unit is cached under <out>/phases; a rerun reuses them all and reports the same
    # rows (resume after a crash), and a unit whose stored key differs is recomputed
    units = sorted(p.stem for p in (tmp_path / "phases").glob("*.json"))
    assert {"tuner_text", "ga_text", "mfpt_text", "mfpt_app"} <= set(units)
    f = tmp_path / "phases" / "tuner_text.json"
    stored = json.loads(f.read_text())
    stored["key"]["seed"] = -1
    f.write_text(json.dumps(stored))
    capsys.readouterr()
    s2 = claims.main(["--tiny", "--out", str(tmp_path)])
    log = capsys.readouterr().out
    assert "[claims tuner text] cache is stale" in log
    assert log.count("reused") == len(units) - 1
    strip = ("timing", "wall_s")
    a = json.dumps({k: v for k, v in on_disk.items() if k not in strip}, sort_keys=True)
    b = json.loads((tmp_path / "summary.json").read_text())
    assert a == json.dumps({k: v for k, v in b.items() if k not in strip}, sort_keys=True)
    assert [r["verdict"] for r in s2["rows"]] == [r["verdict"] for r in s["rows"]]
