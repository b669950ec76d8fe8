"""The discretisation study's orchestration on its TINY settings (numbers meaningless; the
physics and the interpolation are tested in tests/mdp). Checks the files, the summary's
structure, and identities the summary must satisfy whatever the numbers."""

import json

import numpy as np

from compassgait.experiments import discretisation
from compassgait.mdp import Grid


def test_tiny_run_writes_a_consistent_summary(tmp_path):
    out = tmp_path / "disc"
    s = discretisation.main(["--tiny", "--out", str(out), "--set", "fitted.enabled=False"])
    # the walk-fitted grid: fitted to the visited states of the base grid's simplex policy,
    # and evaluated like every other grid
    wf = s["walk_fitted_grid"]
    assert wf["n_grid"] == int(np.prod(wf["shape"])) and len(wf["shape"]) == 4
    lw = discretisation.TINY["walk_fit"]
    assert 0 < wf["visited_states"] <= lw["n_walkers"] * lw["max_steps"]
    assert wf["axes_thesis_units"]["x2_m"] == sorted(wf["axes_thesis_units"]["x2_m"])
    # TINY runs two iterations: walkfit1 fitted to the base grid's walks, walkfit to walkfit1's
    assert [h["grid"] for h in wf["history"]] == ["walkfit1", "walkfit"]
    assert wf["history"][1]["walked_grid"] == "walkfit1"
    for it, lab in enumerate(("walkfit1", "walkfit")):
        walk_cases = [c for c in s["cases"] if c["grid"] == lab]
        assert {(c["rule"], c["cost"]) for c in walk_cases} == {
            (r, c) for r in ("nearest", "simplex") for c in ("tradeoff", "robustness")}
        assert all(c["n_grid"] == wf["history"][it]["n_grid"] for c in walk_cases)
    assert wf["n_grid"] == wf["history"][-1]["n_grid"]
    # the mesh chains run on the walkfit grid's rows only (TINY's mesh_chain.grids), one per
    # radius, each with a mesh of reached states and its walks; a snap never exceeds the radius
    radii = discretisation.TINY["mesh_chain"]["radii"]
    for c in s["cases"]:
        mc = c["mesh_chain"]
        assert (mc is not None) == (c["grid"] == "walkfit")
        for m, r in zip(mc if mc is not None else radii[:0], radii if mc is not None else [],
                        strict=True):
            assert m["radius"] == r and m["match_action"] is True
            if "refused" in m:
                continue
            assert m["points"] >= 1 and m["mfpt_qsd"] >= 1.0 and m["mfpt_from_start"] >= 1.0
            assert 0.0 <= m["snap_max"] <= r
            assert m["walks"]["n_walkers"] == discretisation.TINY["chain_walk"]["n_walkers"]
            e = m["end_mass_per_step_qsd"]
            if e is not None and np.isfinite(m["mfpt_qsd"]):  # ends per step are 1 / MFPT
                assert sum(e.values()) >= (1.0 / m["mfpt_qsd"]) * (1 - 1e-9)
    mt = [t for name, t in s["targets_best_grid"].items() if name.endswith("_mesh_chain")]
    assert all(t["mesh_radius"] == min(radii) for t in mt)
    # the last iteration's divisors are final_refine, the earlier ones refine
    assert wf["history"][0]["refine"] == lw["refine"]
    assert wf["history"][-1]["refine"] == lw["final_refine"]
    assert wf["history"][0]["margin"] is None
    assert wf["history"][-1]["margin"] == lw["final_margin"]
    assert wf["history"][-1]["margin_spacing"] == lw["final_margin_spacing"]
    assert (out / "summary.json").is_file() and (out / "config.json").is_file()
    assert (out / s["figure"]).is_file()
    assert json.loads((out / "config.json").read_text())["quick"] is True
    cases = [c for c in s["cases"] if not c["grid"].startswith("walkfit")]
    # one grid x {nearest, simplex} x {tradeoff, robustness}
    assert {(c["rule"], c["cost"]) for c in cases} == {
        (r, c) for r in ("nearest", "simplex") for c in ("tradeoff", "robustness")}
    n_w = discretisation.TINY["closed_loop"]["n_walkers"]
    for c in cases:
        for side in ("chain", "closed_loop"):
            w = c[side]
            assert 0.0 <= w["completed_fraction"] <= 1.0
            assert w["speed_mps"] >= 0.0
        assert c["closed_loop"]["n_walkers"] == n_w
        # the chain never leaves the grid by itself (off-grid successors are falls there)
        assert c["chain"]["left_grid"] == 0
        assert c["mfpt_chain_qsd"] >= 1.0  # at least the step that falls
        assert np.isfinite(c["speed_gap_rel"]) or c["chain"]["speed_mps"] == 0.0
        if c["cost"] == "robustness":
            assert set(c["low_sigma_mfpt_robustness"]) == {"0.005"}
        # the successor-lookup chain: on the simplex rows only (with nearest weights it is
        # the vertex chain); its walks are as many as the chain's, its MFPT at least a step
        sc = c["successor_chain"]
        assert (sc is not None) == (c["rule"] == "simplex")
        if sc is not None:
            assert sc["pairs"] >= 1 and sc["mfpt_qsd"] >= 1.0
            assert sc["walks"]["n_walkers"] == discretisation.TINY["chain_walk"]["n_walkers"]
            assert 0.0 <= sc["vertex_disagreement_qsd"] <= 1.0 or np.isnan(
                sc["vertex_disagreement_qsd"])
            # under each chain's QSD, falls plus exits per step are 1 / MFPT (an exit beyond
            # two sides counts twice, hence >=); float64 sums: 1e-9
            for name, mfpt in (("successor_chain", sc["mfpt_qsd"]),
                               ("vertex_chain", c["mfpt_chain_qsd"])):
                e = sc["end_mass_per_step_qsd"][name]
                if e is not None and np.isfinite(mfpt):
                    assert sum(e.values()) >= (1.0 / mfpt) * (1 - 1e-9)
        # the long walks run exactly where the 1 km walks ended with no fall and no exit
        cl, long = c["closed_loop"], c["closed_loop_long"]
        assert (long is not None) == (cl["falls"] + cl["left_grid"] == 0)
        if long is not None:
            lw = discretisation.TINY["long_walk"]
            assert long["n_walkers"] == lw["n_walkers"]
            assert 0 < long["steps"] <= lw["n_walkers"] * lw["max_steps"]
            ended = long["falls"] + long["left_grid"]
            # the MLE is finite exactly when a walk ended; else only the 95 % bound is given
            assert np.isfinite(long["mfpt_censored_mle"]) == (ended > 0)
            assert (long["mfpt_lower_95"] is None) == (ended > 0)
            # (TINY's 1 km walks end, so this block does not run there; long_walk's exit
            # sides and end rate are tested directly below)

    # the simplex operator stores more entries than the nearest one on the same grid
    ent = {c["rule"]: c["operator_entries"] for c in cases if c["cost"] == "tradeoff"}
    assert ent["simplex"] > ent["nearest"]
    # targets for both chains of the simplex rule
    assert {"nearest", "simplex", "simplex_successor_lookup"} <= set(s["targets_best_grid"])
    # a rerun reuses the cached successors
    assert list((out / "successors").glob("*.npz"))


def test_config_errors_name_the_field(capsys):
    import pytest

    for arg, field in (("long_walk.grids=3", "long_walk.grids"),
                       ("walk_fit.final_margin=[1,2]", "walk_fit.final_margin"),
                       ("walk_fit.final_margin=[[0,0],[0,0],[0,-1]]", "walk_fit.final_margin"),
                       ("walk_fit.final_refine=[1,2]", "walk_fit.final_refine"),
                       ("walk_fit.final_margin_spacing=coarse",
                        "walk_fit.final_margin_spacing"),
                       ("long_walk.exit_sides=3", "long_walk.exit_sides"),
                       ("long_walk.end_rate=1", "long_walk.end_rate"),
                       ("mesh_chain.radii=0.5", "mesh_chain.radii"),
                       ("mesh_chain.radii=[0.5,-1]", "mesh_chain.radii"),
                       ("mesh_chain.grids=3", "mesh_chain.grids"),
                       ("mesh_chain.max_points=0", "mesh_chain.max_points"),
                       ("mesh_chain.match_action=1", "mesh_chain.match_action")):
        with pytest.raises(SystemExit):
            discretisation.main(["--tiny", "--set", arg, "--out", "/nonexistent/never"])
        assert field in capsys.readouterr().err


def test_exit_sides_per_step_by_hand():
    g = Grid([0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.0, 1.0])
    x = np.array([[-0.5, 0.5, 0.5, 0.5],   # X1 below
                  [0.5, 0.5, 1.0, 0.5],    # X3 at its last value: above (upper edge exclusive)
                  [0.5, 0.5, 0.5, 2.0],    # X4 above, and
                  [0.5, 0.5, 0.5, 0.5]])   # inside, but did not leave: not counted
    e = discretisation.exit_sides_per_step(g, x, [True, True, True, False], steps=100)
    assert e == {"x1_below": 0.01, "x1_above": 0.0, "x2_below": 0.0, "x2_above": 0.0,
                 "x3_below": 0.0, "x3_above": 0.01, "x4_below": 0.0, "x4_above": 0.01}


def test_long_ratio_bound_by_hand():
    # 2,000 chain steps against no fall in 30,000 closed-loop steps: MFPT >= 10,000 (95 %),
    # so chain / closed <= 0.2
    bound = discretisation.long_ratio_bound(2000.0, {"mfpt_lower_95": 30000 / 3.0})
    assert bound == 0.2
    assert np.isnan(discretisation.long_ratio_bound(2000.0, None))
    assert np.isnan(discretisation.long_ratio_bound(2000.0, {"mfpt_lower_95": None}))


def test_long_walk_records_exit_sides_and_end_rate():
    """long_walk with exit_sides and end_rate on walks that end (the TINY study's 1 km walks
    end, so its long walks never run): the counts, the sides and the end rate agree."""
    import jax

    from compassgait import terrain, thesis
    from compassgait.control.heuristic import heuristic_actions
    from compassgait.model.params import ModelParams

    g = Grid.strided([6, 3, 4, 4])
    params = ModelParams(max_step_time=1.5)
    actions = heuristic_actions(thesis.TABLE_6_2_BOUNDS, [0.0, 1.0], np.deg2rad([25.0, 30.0]))
    heights = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    probs = np.asarray(terrain.gaussian(0.01, heights))
    q = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), (g.n_states, 4)))
    cfg = {"long_walk": {"n_walkers": 16, "max_steps": 50, "exit_sides": True,
                         "end_rate": True}}
    long = discretisation.long_walk(cfg, jax.random.PRNGKey(3), params, g, actions, q,
                                    thesis.state_si(thesis.WALK_START_STATE), probs, heights,
                                    "simplex")
    ended = long["falls"] + long["left_grid"]
    assert long["left_grid"] > 0  # random-Q walks leave the coarse grid
    # every exit lies outside on at least one side
    assert sum(long["exits_per_step"].values()) * long["steps"] >= long["left_grid"] - 1e-9
    er = long["end_rate"]
    assert er["steps_on_grid"] == long["steps"] + long["falls"]
    assert er["ends_counted"] == ended and er["n_walkers"] == 16
    # the compensator: E[ends - sum h] = 0, variance <= E[sum h] (4 sigma)
    assert abs(ended - er["end_sum"]) <= 4.0 * np.sqrt(er["end_sum"])
    r = discretisation.end_rate_ratio(2.0 * er["mfpt"], long)
    assert r["ratio"] == 2.0
    assert r["ratio_95"][0] <= 2.0 <= r["ratio_95"][1]
    assert discretisation.end_rate_ratio(1.0, None) is None
