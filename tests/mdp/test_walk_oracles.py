"""Walks against closed forms and direct replays (top-level ``compassgait`` names only).

- A synthetic chain with constant distance, energy and time per successful step and a
  constant per-step fall probability: speed, SCT, energy per step and the mean first-passage
  time have closed forms (d/t, e/(M g d), e, 1/p_fall).
- ``chain_walks`` with an infinite target is ``walk`` for the same keys (with falls).
- The closed loop's default ``off_grid="stop"`` rule against a Python loop of ``step`` calls
  with the grid binning re-implemented in NumPy: ``left_grid`` exactly where the reference bin
  is 0, with the same durations, distances and fall flags.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compassgait as cg

GRID = cg.Grid(*(np.arange(n, dtype=float) for n in (2, 2, 2, 3)))
S = GRID.n_states
D0, E0, T0 = 0.42, 3.7, 0.61  # m, J, s per successful step
P_FALL = 0.05
PROBS = np.array([0.3, 0.4, 0.25, P_FALL])  # the last height always falls


def _constant_table(seed=0):
    rng = np.random.default_rng(seed)
    nxt = rng.integers(1, S, size=(S, 2, 4)).astype(np.int32)
    nxt[:, :, 3] = 0
    nxt[0] = 0
    ok = nxt > 0
    return cg.TransitionTable(next_index=jnp.asarray(nxt),
                              distance=jnp.asarray(np.where(ok, D0, 0.0)),
                              duration=jnp.asarray(np.where(ok, T0, 0.0)),
                              energy=jnp.asarray(np.where(ok, E0, 0.0)),
                              fallen=jnp.asarray(~ok), heights=jnp.array([0.02, 0.0, -0.01, -0.02]),
                              grid=GRID)


def _policy():
    return jnp.asarray(np.random.default_rng(1).integers(0, 2, S), jnp.int32)


def test_constant_chain_closed_forms():
    t = _constant_table()
    n_walkers, max_steps = 2000, 60
    st = cg.chain_walks(jax.random.PRNGKey(11), t, PROBS, _policy(), 3, n_walkers,
                        target_m=np.inf, max_steps=max_steps)
    steps = np.asarray(st.steps)
    fell = np.asarray(st.fell)
    # per-walker sums are exact multiples of the constants (rounding of <= 60 additions)
    np.testing.assert_allclose(np.asarray(st.distance), steps * D0, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(st.energy), steps * E0, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(st.duration), steps * T0, rtol=1e-13)
    assert np.all(fell | (steps == max_steps)) and 0.8 * n_walkers < fell.sum() < n_walkers
    params = cg.ModelParams()
    summ = cg.walk_summary(st, params, target_m=np.inf)
    assert abs(summ["speed_mps"] - D0 / T0) < 1e-12
    assert abs(summ["speed_mps_walker_mean"] - D0 / T0) < 1e-12
    assert abs(summ["step_length_m"] - D0) < 1e-12
    assert abs(summ["sct_total_mass"] - E0 / (params.total_mass * params.gravity * D0)) < 1e-12
    assert abs(summ["sct_thesis_3g"] - E0 / (3.0 * params.gravity * D0)) < 1e-12
    assert abs(summ["energy_per_step_j"] - E0) < 1e-12
    falls = fell.sum()
    mle = (steps.sum() + falls) / falls
    assert abs(summ["mfpt_censored_mle"] - mle) < 1e-9 * mle
    assert abs(summ["falls_per_km"] - falls / (steps.sum() * D0 / 1000.0)) < 1e-9
    # The censored geometric MLE estimates 1 / p_fall = 20 steps; with ~1900 observed falls its
    # relative standard error is ~1/sqrt(1900) = 2.3 %, so 10 % is > 4 sigma.
    assert abs(mle - 1.0 / P_FALL) < 0.10 / P_FALL
    # ... and the exact MFPT of this chain is 1 / p_fall for every state.
    r = cg.mfpt(t, PROBS, _policy())
    np.testing.assert_allclose(float(r.mfpt), 1.0 / P_FALL, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(r.per_state)[1:], 1.0 / P_FALL, rtol=1e-10)


def test_chain_target_stops_after_the_step_that_passes_it():
    t = _constant_table()
    target = 2.0
    st = cg.chain_walks(jax.random.PRNGKey(2), t, PROBS, _policy(), 5, 300, target_m=target,
                        max_steps=100)
    done, fell, steps = (np.asarray(v) for v in (st.done, st.fell, st.steps))
    n_needed = int(np.ceil(target / D0))  # 5 steps of 0.42 m
    assert done.any() and fell.any() and not np.any(done & fell)
    assert np.all(steps[done] == n_needed)
    assert np.all(steps[fell] < n_needed)
    # P(done) = (1 - p_fall)^5 = 0.774: binomial sd on 300 walkers ~ 0.024; 5 sigma
    assert abs(done.mean() - (1 - P_FALL) ** n_needed) < 0.12


def test_chain_walks_with_infinite_target_equal_walk():
    t = _constant_table(3)
    key = jax.random.PRNGKey(5)
    st = cg.chain_walks(key, t, PROBS, _policy(), 7, 64, target_m=np.inf, max_steps=40)
    wr = cg.walk(key, t, PROBS, _policy(), 7, 64, max_steps=40)
    fell = np.asarray(st.fell)
    assert fell.any() and not fell.all()  # walkers do fall, and some are censored
    np.testing.assert_array_equal(np.asarray(wr.fell), fell)
    np.testing.assert_array_equal(np.asarray(wr.steps), np.asarray(st.steps) + fell)
    np.testing.assert_array_equal(np.asarray(wr.final_state), np.asarray(st.final_state))
    np.testing.assert_allclose(np.asarray(wr.distance), np.asarray(st.distance), rtol=0,
                               atol=1e-12)
    assert not np.any(np.asarray(st.done))


# --- the closed loop's "stop" rule ---------------------------------------------------------

def _bin(grid, x):
    """Reference binning (grid module docstring): nearest value per axis, midpoints to the
    upper bin; outside [first, last) on any axis -> 0 (off the grid)."""
    idx = []
    for axis, v in zip(grid.axes, x):
        a = np.asarray(axis)
        if not (a[0] <= v < a[-1]):
            return 0
        mids = 0.5 * (a[1:] + a[:-1])
        idx.append(int(np.searchsorted(mids, v, side="right")))
    return 1 + int(np.ravel_multi_index(tuple(idx), tuple(len(a) for a in grid.axes)))


@pytest.mark.parametrize("sigma", [None, 0.01])
def test_closed_loop_stop_rule_matches_a_python_loop_of_steps(sigma):
    """Discrete terrain from the heights, or continuous N(0, sigma^2) terrain (documented:
    height at step t = sigma * normal(fold_in(key_w, t)))."""
    params = cg.ModelParams(max_step_time=1.5)
    # A grid tight around the walk start: some walkers' states leave it within a few steps.
    grid = cg.Grid([-0.02, 0.0, 0.02], [0.40, 0.46, 0.52], np.deg2rad([-90.0, -70.0, -50.0]),
                   np.deg2rad([-10.0, 0.0, 10.0]))
    acts = cg.heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 30.0]))
    heights = np.array([0.02, 0.0, -0.02])
    probs = np.array([0.25, 0.5, 0.25])
    policy = np.random.default_rng(2).integers(0, 4, grid.n_states).astype(np.int32)
    x0 = cg.thesis.state_si(cg.thesis.WALK_START_STATE)
    key = jax.random.PRNGKey(9)
    n_walk, n_steps = 6, 5
    st = cg.closed_loop_walks(key, params, grid, acts, policy, x0, probs, n_walk,
                              heights=heights, target_m=np.inf, max_steps=n_steps,
                              continuous_sigma=sigma)
    logp = jnp.log(jnp.asarray(probs))
    left_any = False
    for w, kw in enumerate(jax.random.split(key, n_walk)):
        x = np.asarray(x0)
        dist = dur = 0.0
        steps, fell, left = 0, False, False
        for t in range(n_steps):
            s = _bin(grid, x)
            if s == 0:
                left = True
                break
            k_t = jax.random.fold_in(kw, t)
            if sigma is None:
                h = heights[int(jax.random.categorical(k_t, logp))]
            else:
                h = sigma * float(jax.random.normal(k_t, (), jnp.float64))
            act = jax.tree_util.tree_map(lambda v, a=int(policy[s]): v[a], acts)
            out = cg.step(params, x, act, np.array([h]), track_convergence=False)
            if bool(out.fallen[0]):
                fell = True
                break
            dist += float(out.distance[0])
            dur += float(out.duration[0])
            steps += 1
            x = np.asarray(out.next_state[0])
        left_any |= left
        assert bool(st.left_grid[w]) == left and bool(st.fell[w]) == fell, w
        assert int(st.steps[w]) == steps
        # same float64 step arithmetic, summed in the same order: rounding only
        np.testing.assert_allclose(float(st.distance[w]), dist, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(float(st.duration[w]), dur, rtol=1e-12, atol=1e-12)
        if left:
            assert int(st.final_state[w]) == 0
    assert left_any  # the rule under test actually fired
