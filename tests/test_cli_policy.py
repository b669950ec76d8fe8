"""The command line with policies as files, terrain you bring and a given profile:
``solve --out`` -> ``walk --policy`` gives the same walk statistics as ``walk`` re-solving, on
a tiny table; mismatched policies and bad terrain files are refused with one line."""

import json

import numpy as np
import pytest

from compassgait.cli import main

# a tiny walking table: stride 8 on every axis (24 grid states x 54 actions x 17 heights)
# and a short swing limit; built once by the first walk and reused (same inputs) after
COMMON = ["--stride", "8", "--max-step-time", "1.5", "--walkers", "4", "--chain-walkers",
          "16", "--km", "0.02", "--max-steps", "12", "--seed", "3"]
WEIGHTS = ["1", "1.25", "0.0325"]


@pytest.fixture(scope="module")
def walked(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    table = d / "table.npz"
    assert main(["walk", "--table", str(table), *COMMON, "--weights", *WEIGHTS,
                 "--json", str(d / "resolve.json")]) == 0
    return d, table


def test_solve_out_then_walk_policy_equals_walk_resolving(walked, capsys):
    d, table = walked
    pol = d / "policy.npz"
    assert main(["solve", "--table", str(table), "--cost", "tradeoff", "--weights", *WEIGHTS,
                 "--out", str(pol)]) == 0
    assert pol.exists()
    assert main(["walk", "--table", str(table), *COMMON, "--weights", *WEIGHTS, "--policy",
                 str(pol), "--json", str(d / "loaded.json")]) == 0
    assert "without re-solving" in capsys.readouterr().out
    a = json.loads((d / "resolve.json").read_text())
    b = json.loads((d / "loaded.json").read_text())
    # the same policy and the same keys: identical walk statistics on the chain and closed loop
    assert a["chain"] == b["chain"]
    assert a["closed_loop"] == b["closed_loop"]


def test_mismatched_policy_is_refused(walked, tmp_path, capsys):
    d, table = walked
    pol = d / "policy_sigma.npz"
    assert main(["solve", "--table", str(table), "--cost", "tradeoff", "--weights", *WEIGHTS,
                 "--out", str(pol)]) == 0
    capsys.readouterr()
    # another grid (and so another table): refused before any walking, one line
    rc = main(["walk", "--table", str(tmp_path / "other.npz"), "--stride", "8", "8", "8", "4",
               "--max-step-time", "1.5", "--walkers", "2", "--policy", str(pol)])
    err = capsys.readouterr().err
    assert rc == 2 and "--policy" in err and "does not belong here" in err
    assert len(err.strip().splitlines()) == 1
    assert main(["walk", "--table", str(table), *COMMON, "--policy",
                 str(tmp_path / "missing.npz")]) == 2
    assert "not found" in capsys.readouterr().err


def test_terrain_samples_and_profile(walked, tmp_path, capsys):
    d, table = walked
    samples = tmp_path / "heights.txt"
    x = np.random.default_rng(0).normal(0.0, 0.01, 2000)
    samples.write_text("\n".join(f"{v:.6f}" for v in np.clip(x, -0.054, 0.054)) + "\n")
    assert main(["solve", "--table", str(table), "--terrain-samples", str(samples),
                 "--json", str(tmp_path / "s.json")]) == 0
    assert json.loads((tmp_path / "s.json").read_text())["terrain_samples"] == str(samples)
    assert main(["sweep-roughness", "--table", str(table), "--terrain-samples",
                 str(samples), str(samples)]) == 0
    capsys.readouterr()
    # a sample beyond the heights' outer edges: one line saying how many and where
    bad = tmp_path / "bad.txt"
    bad.write_text("0.0\n0.2\n")
    assert main(["solve", "--table", str(table), "--terrain-samples", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "1 of 2 samples lie outside" in err and "0.055" in err
    bad.write_text("0.0\nzero\n")
    assert main(["solve", "--table", str(table), "--terrain-samples", str(bad)]) == 2
    assert "line 2" in capsys.readouterr().err
    # a given profile: the closed-loop walker steps onto these heights in order
    prof = tmp_path / "profile.txt"
    prof.write_text("0.0\n0.0\n0.005\n0.0\n")
    assert main(["walk", "--table", str(table), *COMMON, "--weights", *WEIGHTS, "--profile",
                 str(prof), "--json", str(tmp_path / "p.json")]) == 0
    pw = json.loads((tmp_path / "p.json").read_text())["profile_walk"]
    assert 0 <= pw["steps"] <= 4 and pw["stopped"] in ("fell", "left_grid", "end_of_profile",
                                                      "target")
    assert pw["profile_steps"] == 4
