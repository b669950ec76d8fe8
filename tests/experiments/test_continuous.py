"""The continuous-model headline on its TINY settings (numbers meaningless; the pieces are
tested against oracles in tests/test_pipeline.py): the record's contract keys, and identities
the summary must satisfy whatever the numbers."""

import json

import numpy as np
import pytest

from compassgait.experiments import continuous

C_KEYS = {"walkers", "completed_1km", "falls", "grid_exits", "steps", "speed_mps", "sct_3g",
          "mfpt_steps", "mfpt_ci95", "mfpt_method"}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("continuous")
    return out, continuous.main(["--tiny", "--out", str(out)])


def test_record_has_the_contract_keys(run):
    out, s = run
    rec = s["record"]
    assert set(rec) == {"grid", "triples", "controllers", "fig5_6", "spread"}
    assert set(rec["grid"]) == {"states", "recipe"} and rec["grid"]["states"] > 1
    n = 1 + continuous.TINY["n_random"]  # no ch6 summary: the thesis triple + n_random
    assert len(rec["triples"]) == n
    assert rec["triples"][0]["weights"] == pytest.approx(list(continuous.CONFIG["weights"]))
    for t in rec["triples"]:
        assert C_KEYS <= set(t["closed_loop"])
        assert {"kind", "speed_mps", "sct_3g", "mfpt_steps"} <= set(t["chain"])
        assert t["chain"]["kind"] == "successor_lookup"
        assert "thesis_pipeline" in t
    assert set(rec["controllers"]) == {"hierarchical", "robustness", "best_fixed_action"}
    for c in rec["controllers"].values():
        assert C_KEYS <= set(c)
    f = rec["fig5_6"]
    k = continuous.TINY["fig5_6"]["num"]
    for name in ("sigma_m", "nearest_chain", "simplex_chain", "best_chain",
                 "closed_loop_binned", "closed_loop_continuous"):
        assert len(f[name]) == k, name
    for v in rec["spread"].values():
        assert set(v) == {"mean", "sd", "n_seeds"}
        assert v["n_seeds"] == continuous.TINY["spread"]["n_seeds"]
    for name in ("fig6_1_continuous.png", "fig5_6_continuous.png", "summary.json"):
        assert (out / name).stat().st_size > 0


def test_summary_identities(run):
    _, s = run
    rec = s["record"]
    # the hierarchical controller is the thesis triple's closed loop (same walks)
    assert rec["controllers"]["hierarchical"] == rec["triples"][0]["closed_loop"]
    for t in rec["triples"] + list(rec["controllers"].values()):
        c = t.get("closed_loop", t)
        assert 0.0 <= c["completed_1km"] <= 1.0
        assert c["falls"] + round(c["completed_1km"] * c["walkers"]) <= c["walkers"]
        assert 0 <= c["grid_exits"] <= c["walkers"]
        lo, hi = c["mfpt_ci95"]
        if c["falls"] == 0:  # no end seen: the reported MFPT is the 95 % lower bound
            assert c["mfpt_method"] == "censored_bound" and hi is None
            assert c["mfpt_steps"] == pytest.approx(lo)
        else:  # counted falls: MFPT = steps / falls, inside its interval
            assert c["mfpt_method"] == "censored_mle"
            assert c["mfpt_steps"] == pytest.approx(c["steps"] / c["falls"])
            assert lo <= c["mfpt_steps"] <= hi
    tg = s["targets"]
    walking = [i for i, t in enumerate(rec["triples"])
               if t["closed_loop"]["completed_1km"] >= continuous.COMPLETE]
    assert tg["walking_triples"] == walking
    assert tg["walking_fraction"] == pytest.approx(len(walking) / len(rec["triples"]))
    fa = s["fixed_action"]
    assert 0 <= fa["action"] < len(fa["screen"])
    # the chosen action is the screen's best (most completed, then fewest falls)
    best = max(fa["screen"], key=lambda r: (r["completed_1km"], -r["falls"]))
    assert (best["completed_1km"], best["falls"]) == (
        fa["screen"][fa["action"]]["completed_1km"], fa["screen"][fa["action"]]["falls"])
    assert np.all(np.diff(rec["fig5_6"]["sigma_m"]) > 0)
    json.dumps(s)  # plain JSON (no inf: infinite MFPTs are null)


def test_bad_config_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        continuous.main(["--tiny", "--out", str(tmp_path), "--set", "closed_loop.n_walkers=0"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "closed_loop.n_walkers" in err and ">= 1" in err


def test_a_rerun_reuses_every_triple_and_repeats_the_record(run, capsys):
    """Each triple's evaluation is stored under phases/ by content; a rerun in the same folder
    (a stopped run resumed) reuses them and gives the same record."""
    out, s = run
    n = len(s["record"]["triples"])
    assert all((out / "phases" / f"triple_{b:03d}.json").is_file() for b in range(n))
    capsys.readouterr()
    again = continuous.main(["--tiny", "--out", str(out)])
    log = capsys.readouterr().out
    assert all(f"[continuous triple {b}] reused" in log for b in range(n))
    # and so is every later piece: the controllers, each sigma of Fig. 5.6, each spread seed
    n_sigma = len(s["record"]["fig5_6"]["sigma_m"])
    assert "[continuous controllers] reused" in log
    assert all(f"[continuous fig 5.6 sigma {i}] reused" in log for i in range(n_sigma))
    assert "[continuous spread seed 0] reused" in log
    assert again["record"]["triples"] == s["record"]["triples"]
    assert again["record"]["controllers"] == s["record"]["controllers"]
    assert again["record"]["fig5_6"] == s["record"]["fig5_6"]
    assert again["record"]["spread"] == s["record"]["spread"]
    assert again["fixed_action"] == s["fixed_action"]
