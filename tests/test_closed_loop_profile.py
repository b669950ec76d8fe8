"""Walking a given terrain profile (closed_loop_walks(..., profile=...)) against an independent
oracle: a Python loop of the public ``step`` over the same heights, with the policy looked up
at the bin of each true state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compassgait as cg
from compassgait import closed_loop, thesis
from compassgait.control.heuristic import heuristic_actions
from compassgait.mdp import Grid
from compassgait.mdp.grid import FALL_STATE

PARAMS = cg.ModelParams(max_step_time=1.5)
GRID = Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
            np.deg2rad([-140.0, -100.0, -60.0, -20.0]), np.deg2rad([-20.0, 0.0, 20.0]))
ACTS = heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 30.0]))
X0 = thesis.state_si(thesis.WALK_START_STATE)
# walker 0: flat ground (with the policy below its fourth step starts off the grid: it stops
# there with off_grid 'stop' and walks its whole profile with 'nearest'); 1: a 4 cm rise it
# cannot climb; 2: ups and downs it falls on
PROFILES = np.array([[0.0, 0.0, 0.0, 0.0],
                     [0.0, 0.04, 0.04, 0.0],
                     [0.01, -0.01, 0.005, 0.0]])
EXPECTED = {"stop": {"fell", "left_grid"}, "nearest": {"fell", "end_of_profile"}}
# pooled walks and the step loop evaluate the same float64 swing in differently compiled
# programs (last-bit differences, see tests/test_closed_loop.py): 1e-9 m over six steps
TOL = 1e-9


def _oracle(policy, profile, off_grid):
    """(steps completed, distance [m], reason) of one walker, one ``step`` call per height;
    off the grid it stops ('stop') or looks the policy up at the state clamped into the grid
    ('nearest')."""
    lo = np.array([a[0] for a in GRID.to_dict().values()])
    hi = np.array([np.nextafter(a[-1], -np.inf) for a in GRID.to_dict().values()])
    x, dist = np.asarray(X0), 0.0
    for t, h in enumerate(profile):
        s = int(GRID.bin(x if off_grid == "stop" else np.clip(x, lo, hi)))
        if s == FALL_STATE:
            return t, dist, "left_grid"
        a = cg.control.select(ACTS, int(policy[s]))
        out = cg.step(PARAMS, x, a, [h], track_convergence=False)
        if bool(out.fallen[0]):
            return t, dist, "fell"
        x = np.asarray(out.next_state[0])
        dist += float(out.distance[0])
    return len(profile), dist, "end_of_profile"


@pytest.mark.parametrize("pooled, off_grid", [(True, "stop"), (True, "nearest"),
                                              (False, "nearest")])
def test_profile_walks_match_a_loop_of_step(pooled, off_grid):
    policy = np.asarray(jnp.arange(GRID.n_states) % 2, np.int32)  # both actions in use
    st = cg.closed_loop_walks(jax.random.PRNGKey(0), PARAMS, GRID, ACTS, policy, X0, None, 3,
                              profile=PROFILES, pooled=pooled, max_steps=100,
                              off_grid=off_grid)
    reasons = closed_loop.stop_reasons(st, 100, PROFILES.shape[1])
    got = set()
    for w in range(3):
        n, d, why = _oracle(policy, PROFILES[w], off_grid)
        assert int(st.steps[w]) == n, w
        np.testing.assert_allclose(float(st.distance[w]), d, rtol=TOL, atol=TOL)
        assert closed_loop.STOP_REASONS[reasons[w]] == why, (w, why)
        got.add(why)
    assert got == EXPECTED[off_grid]  # the profiles exercise every way a walk ends


def test_one_profile_for_every_walker_and_record():
    policy = np.zeros(GRID.n_states, np.int32)
    res = cg.run_closed_loop(jax.random.PRNGKey(0), PARAMS, GRID, ACTS, policy, X0, None, 2,
                             profile=PROFILES[2], record=True, max_steps=4)
    st, rec = res.stats, res.records
    assert res.final_x is None  # not asked for
    # both walkers walk the same heights (the key is unused): identical walks
    np.testing.assert_array_equal(st.steps[0], st.steps[1])
    # walker 2's profile: it falls on its third step (as in the test above)
    assert closed_loop.STOP_REASONS[closed_loop.stop_reasons(st, 4, 4)[0]] == "fell"
    # the record holds the profile's heights in order
    n = int(st.steps[0]) + int(st.fell[0])
    np.testing.assert_array_equal(np.asarray(rec.height)[0, :n], PROFILES[2][:n])


def test_profile_checks():
    policy = np.zeros(GRID.n_states, np.int32)
    args = (jax.random.PRNGKey(0), PARAMS, GRID, ACTS, policy, X0, None, 2)
    with pytest.raises(ValueError, match=r"profile: expected heights \[T\] or \[W, T\]"):
        cg.closed_loop_walks(*args, profile=np.zeros((3, 4)))
    with pytest.raises(ValueError, match="NaN or inf"):
        cg.closed_loop_walks(*args, profile=[0.0, np.nan])
    with pytest.raises(ValueError, match="heights: required"):
        cg.closed_loop_walks(*args)
    with pytest.raises(ValueError, match=r"action indices must lie in \[0, 4\)"):
        cg.closed_loop_walks(jax.random.PRNGKey(0), PARAMS, GRID, ACTS, policy + 7, X0, None,
                             2, profile=[0.0])
