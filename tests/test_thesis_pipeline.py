"""The thesis's chapter-6 pipeline (``compassgait.thesis_pipeline``) on a tiny table, against
independent oracles: the thesis triple's chain MFPT against a dense eigen-solve of its
policy's chain, its policy against a value iteration of that triple alone, the operating
points against the clustering of the recorded chain walks, and the gaps against the walk
summaries they subtract."""

import numpy as np
import pytest

from compassgait import terrain, thesis
from compassgait.analysis.walks import operating_points
from compassgait.control.heuristic import heuristic_actions
from compassgait.mdp import Grid, build_table
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.value_iteration import value_iteration
from compassgait.model.params import ModelParams
from compassgait.thesis_pipeline import ab_gap, sweep_action_set

PARAMS = ModelParams(max_step_time=1.5)
GRID = Grid.strided([6, 3, 4, 4])
ACTIONS = heuristic_actions(thesis.TABLE_6_2_BOUNDS, [0.0, 1.0], np.deg2rad([25.0, 30.0]))
PROBS = terrain.gaussian(0.01)
X0 = thesis.state_si(thesis.WALK_START_STATE)
TRIPLES = np.array([thesis.TRADEOFF_WEIGHTS, [0.2, 0.9, 0.5]])


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    table = build_table(PARAMS, GRID, ACTIONS, chunk_size=512)
    path = tmp_path_factory.mktemp("ch6") / "policy.npy"
    res = sweep_action_set(
        table, ACTIONS, TRIPLES, PROBS, params=PARAMS, x0=X0, start_index=int(GRID.bin(X0)),
        km=20.0, chain_walk={"n_walkers": 8, "max_steps": 100},
        closed_loop={"n_walkers": 2, "max_steps": 60, "sweep_walkers": 1, "op_walkers": 1},
        batch_size=2, closed_loop_sweep=True, seed=0, policy_path=path,
        info={"bounds": np.asarray(thesis.TABLE_6_2_BOUNDS)})
    return table, res, np.load(path)


def test_thesis_triple_policy_and_chain_mfpt_match_independent_solves(swept):
    table, res, pol = swept
    alone = value_iteration(table, PROBS, tradeoff_weights=TRIPLES[0])
    np.testing.assert_array_equal(pol, np.asarray(alone.policy))
    # dense oracle: Q[i, j] = sum_k p_k [next(i, pi(i), k) = j] over the finite states; its
    # Perron root lambda2 by LAPACK; MFPT = 1 / (1 - lambda2)
    nxt = np.asarray(table.next_index)[np.arange(table.n_states), pol][1:]
    n = nxt.shape[0]
    q = np.zeros((n, n))
    for k, pk in enumerate(np.asarray(PROBS)):
        ok = nxt[:, k] != FALL_STATE
        np.add.at(q, (np.flatnonzero(ok), nxt[ok, k] - 1), pk)
    lam = np.max(np.abs(np.linalg.eigvals(q)))
    m = res["chain_mfpt_thesis_triple"]
    if lam < 1 - 1e-9:
        # the dense eigenvalue carries ~1e-15 absolute error, so 1 / (1 - lambda2) to
        # ~1e-15 / (1 - lambda2)^2 relative: well inside 1e-6 for lambda2 < 1 - 1e-9
        assert m == pytest.approx(1.0 / (1.0 - lam), rel=1e-6)
    else:
        assert m > 1e8
    assert res["n_actions"] == ACTIONS.alpha_des.shape[0]
    assert list(res)[:3] == ["n_actions", "table_shape", "bounds"]


def test_operating_points_and_gaps_follow_the_walks(swept):
    _, res, _ = swept
    chain = res["chain"]
    assert len(chain) == TRIPLES.shape[0] and len(res["closed_loop_sweep_nearest"]) == 2
    sp = np.array([c["speed_mps"] for c in chain])
    sc = np.array([c["sct_thesis_3g"] for c in chain])
    ok = np.array([c["completed_fraction"] > 0 for c in chain])
    _, cen = operating_points(np.where(ok, sp, np.nan), np.where(ok, sc, np.nan))
    assert res["operating_points"]["n"] == cen.shape[0]
    gd = res["grid_decides"]["thesis_triple"]["gap"]
    for mode, g in gd.items():
        cl = res[f"closed_loop_{mode}"]
        assert g["speed_mps"] == pytest.approx(cl["speed_mps"] - chain[0]["speed_mps"])
        assert g["closed_loop"]["speed_mps"] == cl["speed_mps"]


def test_ab_gap_is_the_difference():
    a = {"speed_mps": 1.0, "sct_thesis_3g": 0.5}
    b = {"speed_mps": 1.25, "sct_thesis_3g": 0.25, "mfpt_censored_mle": 40.0}
    g = ab_gap(a, b, 100.0, "stop")
    assert (g["speed_mps"], g["sct_thesis_3g"], g["mfpt_steps"]) == (0.25, -0.25, -60.0)
    assert g["off_grid"] == "stop" and g["chain"]["mfpt_steps"] == 100.0
