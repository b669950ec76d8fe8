"""The continuous-model pipeline's pieces against independent oracles: simplex VI against a
dense NumPy Bellman solve, the fixed-action closed loop against a hand loop of ``step``, the
off-box walker count against the recorded states, and the record entries' contract."""

import jax
import numpy as np
import pytest

from compassgait import step, terrain, thesis
from compassgait.closed_loop import closed_loop_walks, run_closed_loop
from compassgait.control.heuristic import heuristic_actions
from compassgait.evaluate import ClosedLoop, evaluate_policy
from compassgait.mdp.costs import cost_terms
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.successors import simulate_successors
from compassgait.model.params import ModelParams
from compassgait.pipeline import (
    closed_loop_entry,
    fit_to_walks,
    fixed_action_policy,
    solve_policies,
    solve_robustness_sweep,
)

PARAMS = ModelParams(max_step_time=1.5)
GRID = Grid.strided([6, 3, 4, 4])
ACTIONS = heuristic_actions(thesis.TABLE_6_2_BOUNDS, [0.0, 1.0], np.deg2rad([25.0, 30.0]))
HEIGHTS = np.asarray(thesis.TERRAIN_HEIGHTS_M)
PROBS = terrain.gaussian(0.01, HEIGHTS)
X0 = thesis.state_si(thesis.WALK_START_STATE)


@pytest.fixture(scope="module")
def succ():
    return simulate_successors(PARAMS, GRID, ACTIONS, HEIGHTS, chunk_size=512)


def _dense_vi(idx, w, cost_bar, probs, gamma, iters=2000):
    """Bellman iteration with a dense [S, A, S] transition tensor built in NumPy from the
    interpolation weights (V(fall) = 0)."""
    s, a = cost_bar.shape
    p = np.zeros((s, a, s))
    for k, pk in enumerate(probs):
        for v in range(idx.shape[-1]):
            np.add.at(p, (np.arange(s)[:, None], np.arange(a)[None, :], idx[:, :, k, v]),
                      pk * w[:, :, k, v])
    p[:, :, FALL_STATE] = 0.0
    p[FALL_STATE] = 0.0
    val = np.zeros(s)
    for _ in range(iters):
        q = cost_bar + gamma * p @ val
        val = q.min(axis=1)
        val[FALL_STATE] = 0.0
    return val, q


def test_simplex_vi_matches_a_dense_bellman_solve(succ):
    w3 = np.array([[1.0, 1.25, 0.0325], [0.2, 0.9, 0.5]])
    pols = solve_policies(succ, ACTIONS, PROBS, weights=w3, robustness=True, tol=1e-12)
    assert len(pols) == 3 and all(p.interpolation == "simplex" for p in pols)
    idx, w = (np.asarray(v) for v in succ.weights("simplex", "stop"))
    table = succ.table("stop")
    terms = np.stack([np.einsum("sak,k->sa", np.asarray(t), PROBS) for t in cost_terms(table)])
    ok = np.asarray(table.next_index) != FALL_STATE
    costs = [-np.einsum("i,isa->sa", t, terms) for t in w3]
    costs.append(np.einsum("sak,k->sa", np.where(ok, -1.0, 0.0), PROBS))
    for pol, c in zip(pols, costs, strict=True):
        val, q = _dense_vi(idx, w, c, PROBS, 0.9)
        # gamma^2000 ~ 1e-92: the dense iteration is converged to float64 round-off; the
        # operator's VI stops at a 1e-12 sup-norm change, so values agree to ~1e-10
        np.testing.assert_allclose(np.asarray(pol.values)[1:], val[1:], atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.asarray(pol.q)[1:], q[1:], atol=1e-9, rtol=0)


@pytest.mark.parametrize("rule", ["simplex", "nearest"])
def test_robustness_sweep_matches_dense_solves_per_terrain(succ, rule):
    """One batched VI over a roughness sweep (one terrain per problem, batch of 2 so the
    3 terrains take two calls) against the dense Bellman oracle at each sigma, and the same
    policy as solving that sigma alone."""
    sigmas = (0.004, 0.008, 0.0125)
    probs = np.stack([terrain.gaussian(s, HEIGHTS) for s in sigmas])
    sweep = solve_robustness_sweep(succ, ACTIONS, probs, rule=rule, tol=1e-12, batch_size=2)
    assert len(sweep) == len(sigmas)
    idx, w = (np.asarray(v) for v in succ.weights(rule, "stop"))
    ok = np.asarray(succ.table("stop").next_index) != FALL_STATE
    for pol, pk in zip(sweep, probs, strict=True):
        np.testing.assert_array_equal(np.asarray(pol.probs), pk)
        c = np.einsum("sak,k->sa", np.where(ok, -1.0, 0.0), pk)
        val, _ = _dense_vi(idx, w, c, pk, 0.9)
        # as above: the sweep stops at a 1e-12 sup-norm change, values agree to ~1e-10
        np.testing.assert_allclose(np.asarray(pol.values)[1:], val[1:], atol=1e-9, rtol=0)
        alone = solve_policies(succ, ACTIONS, pk, robustness=True, rule=rule, tol=1e-12)[0]
        np.testing.assert_array_equal(np.asarray(pol.policy), np.asarray(alone.policy))
        np.testing.assert_allclose(np.asarray(pol.values), np.asarray(alone.values),
                                   atol=1e-12, rtol=0)


def test_robustness_sweep_refuses_bad_probs(succ):
    with pytest.raises(ValueError, match=r"probs: expected \[B, K\]"):
        solve_robustness_sweep(succ, ACTIONS, PROBS)  # one terrain [K], not [B, K]
    with pytest.raises(ValueError, match="batch_size"):
        solve_robustness_sweep(succ, ACTIONS, PROBS[None], batch_size=0)


def test_fixed_action_closed_loop_equals_a_hand_loop_of_step():
    prof = np.array([0.0, 0.005, -0.005, 0.01, 0.0, -0.01, 0.0, 0.005])
    pol = fixed_action_policy(GRID, ACTIONS, 2, HEIGHTS, PROBS)
    st = closed_loop_walks(jax.random.PRNGKey(0), PARAMS, GRID, ACTIONS, pol, X0, None, 1,
                           profile=prof, off_grid="nearest", target_m=np.inf,
                           max_steps=prof.size)
    act = jax.tree_util.tree_map(lambda v: v[2], ACTIONS)
    x, dist, n = np.asarray(X0), 0.0, 0
    for h in prof:
        r = step(PARAMS, x, act, np.array([h]))
        if bool(np.asarray(r.fallen)[0]):
            break
        x = np.asarray(r.next_state)[0]
        dist += float(np.asarray(r.distance)[0])
        n += 1
    assert int(np.asarray(st.steps)[0]) == n
    # the same steps through the same integrator: equal to float64 round-off of the sums
    np.testing.assert_allclose(float(np.asarray(st.distance)[0]), dist, rtol=1e-9)


def test_off_box_count_matches_the_recorded_states(succ):
    pol = solve_policies(succ, ACTIONS, PROBS, weights=[[1.0, 1.25, 0.0325]])[0]
    key = jax.random.PRNGKey(3)
    ev = evaluate_policy(key, pol, [ClosedLoop(n_walkers=6, max_steps=40, off_grid="nearest",
                                               final_x=False, off_box=True, key=key)],
                         params=PARAMS, x0=X0, target_m=np.inf)["closed_loop"]
    res_cl = run_closed_loop(key, PARAMS, GRID, ACTIONS, pol, X0, PROBS, 6, heights=HEIGHTS,
                             target_m=np.inf, max_steps=40, off_grid="nearest", record=True)
    _, rec = None, res_cl.records
    x, act = np.asarray(rec.x), np.asarray(rec.active)
    lo = np.array([a[0] for a in GRID.axes])
    hi = np.array([a[-1] for a in GRID.axes])
    out = ((x < lo) | (x > hi)).any(-1) & act  # the simplex rule's closed box
    assert ev.extra["off_box"]["walkers"] == int(out.any(-1).sum())
    assert ev.extra["off_box"]["step_fraction"] == pytest.approx(out.sum() / act.sum())
    c = closed_loop_entry(ev)
    assert set(c) == {"walkers", "completed_1km", "falls", "grid_exits", "steps", "speed_mps",
                      "sct_3g", "mfpt_steps", "mfpt_ci95", "mfpt_method",
                      "off_box_step_fraction"}
    assert c["off_box_step_fraction"] == ev.extra["off_box"]["step_fraction"]
    # with the nearest-edge lookup nobody stops at the box: every end is a fall, and the grid
    # exits are the walkers that left it
    assert ev.grid_exits == 0 and c["grid_exits"] == ev.extra["off_box"]["walkers"]
    assert c["falls"] == int(np.sum(np.asarray(ev.stats.fell)))


def test_fitted_grid_covers_the_walked_states(succ):
    pols = solve_policies(succ, ACTIONS, PROBS, weights=[[1.0, 1.25, 0.0325]],
                          robustness=True)
    g, info = fit_to_walks(jax.random.PRNGKey(1), pols, PARAMS, X0, HEIGHTS, n_walkers=3,
                           max_steps=30, refine=[2, 1, 1], coverage=0.99)
    assert info["walkers"] == 6 and info["visited_states"] == info["steps"] > 0
    assert info["states"] == g.n_states == int(np.prod(g.shape)) + 1
    # every visited state and x0 lie inside the fitted box (fit_walk_axes widens each axis
    # out to every visited value)
    from compassgait.pipeline import walked_states

    x, _ = walked_states(jax.random.PRNGKey(1), pols, PARAMS, X0, n_walkers=3, max_steps=30)
    lo = np.array([a[0] for a in g.axes])
    hi = np.array([a[-1] for a in g.axes])
    assert np.all((x >= lo) & (x <= hi)) and np.all((X0 >= lo) & (X0 <= hi))


def test_bad_inputs_are_refused_before_work(succ):
    with pytest.raises(ValueError, match="weights"):
        solve_policies(succ, ACTIONS, PROBS, weights=[[1.0, -1.0, 0.0]])
    with pytest.raises(ValueError, match="robustness=True"):
        solve_policies(succ, ACTIONS, PROBS)
    with pytest.raises(ValueError, match="probs"):
        solve_policies(succ, ACTIONS, PROBS[:3], robustness=True)
    with pytest.raises(ValueError, match="action=9"):
        fixed_action_policy(GRID, ACTIONS, 9, HEIGHTS, PROBS)
    pol = fixed_action_policy(GRID, ACTIONS, 0, HEIGHTS, PROBS)
    with pytest.raises(ValueError, match="continuous_sigma"):
        evaluate_policy(jax.random.PRNGKey(0), pol, [ClosedLoop(continuous_sigma=-0.01)],
                        params=PARAMS, x0=X0)
