"""Pooled closed-loop walks (each walker takes its next step as soon as its previous one ends)
against the per-walker ``lax.scan`` reference core, for the same keys."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import closed_loop, terrain, thesis
from compassgait.control.heuristic import heuristic_actions
from compassgait.mdp import Grid
from compassgait.model.params import ModelParams

PARAMS = ModelParams(max_step_time=1.5)
HEIGHTS = np.array([0.01, 0.0, -0.01])
# The pool and the scan run the same float64 arithmetic, but XLA fuses (and contracts into
# FMAs) differently, so a state can differ in its last bits (see tests/test_step.py); over a
# few steps that stays far below 1e-10. Every discrete outcome (steps, falls, grid exits,
# bins, actions, heights) must agree exactly.
TOL = 1e-10


@pytest.fixture(scope="module")
def setup():
    grid = Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
                np.deg2rad([-140.0, -100.0, -60.0, -20.0]), np.deg2rad([-20.0, 0.0, 20.0]))
    acts = heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 30.0]))
    # action 0 everywhere: ~0.42 m steps, about half the walkers fall within 3 steps
    policy = jnp.zeros(grid.n_states, jnp.int32)
    probs = jnp.asarray(terrain.discrete([0.25, 0.5, 0.25], HEIGHTS))
    x0 = jnp.asarray(thesis.state_si(thesis.WALK_START_STATE))
    return grid, acts, policy, probs, x0


def _run(fn, setup, keys, off_grid, target_m, max_steps, **kw):
    grid, acts, policy, probs, x0 = setup
    return fn(PARAMS, grid, acts, policy, probs, jnp.asarray(HEIGHTS), keys, x0, target_m,
              max_steps, None, True, off_grid, "nearest", **kw)


def test_pooled_walks_equal_scan_walks(setup):
    keys = jax.random.split(jax.random.PRNGKey(11), 70)
    args = (setup, keys, "nearest", 1.26, 3)
    st_ref, rec_ref = _run(closed_loop._closed_jit, *args)
    # 64 lanes for 70 walkers: stopped walkers hand their lane to waiting ones, then the pool
    # drains through a second phase of 8 lanes; refill every 16 updates: steps end mid-block
    # and lanes idle on
    st, rec = _run(closed_loop._pooled_jit, *args, n_devices=1, pool=64, refill_every=16)
    for name in ("steps", "fell", "left_grid", "done", "final_state"):
        np.testing.assert_array_equal(getattr(st, name), getattr(st_ref, name), err_msg=name)
    for name in ("distance", "energy", "duration"):
        np.testing.assert_allclose(getattr(st, name), getattr(st_ref, name), rtol=TOL,
                                   atol=TOL, err_msg=name)
    np.testing.assert_array_equal(rec[3], rec_ref[3])  # active
    np.testing.assert_array_equal(rec[2], rec_ref[2])  # action
    np.testing.assert_array_equal(rec[1], rec_ref[1])  # height
    np.testing.assert_allclose(rec[0], rec_ref[0], rtol=TOL, atol=TOL)
    # the setup exercises every way a walk ends
    steps, fell, done = (np.asarray(getattr(st, n)) for n in ("steps", "fell", "done"))
    assert fell.any() and done.any() and ((steps == 3) & ~fell & ~done).any()


def test_public_walks_use_the_pool(setup):
    grid, acts, policy, probs, x0 = setup
    key = jax.random.PRNGKey(5)
    st = closed_loop.closed_loop_walks(key, PARAMS, grid, acts, policy, x0, probs, 5,
                                       heights=HEIGHTS, max_steps=4, off_grid="stop")
    st_ref, _ = closed_loop._closed_jit(PARAMS, grid, acts, policy, probs, jnp.asarray(HEIGHTS),
                                        jax.random.split(key, 5), x0, closed_loop.KM_M, 4,
                                        None, False, "stop", "nearest")
    np.testing.assert_array_equal(st.steps, st_ref.steps)
    np.testing.assert_allclose(st.distance, st_ref.distance, rtol=TOL, atol=TOL)
    with pytest.raises(ValueError, match="devices"):
        closed_loop.closed_loop_walks(key, PARAMS, grid, acts, policy, x0, probs, 2,
                                      heights=HEIGHTS, devices=len(jax.devices()) + 1)


def test_final_x_is_the_last_true_state(setup):
    # final_x adds each walker's last true state and changes nothing else; a walker that left
    # the grid stopped at a state that bins off it, every other one at its final bin
    grid, acts, policy, probs, x0 = setup
    key = jax.random.PRNGKey(3)
    for pooled in (True, False):
        kw = dict(heights=HEIGHTS, max_steps=6, off_grid="stop", pooled=pooled)
        st0 = closed_loop.closed_loop_walks(key, PARAMS, grid, acts, policy, x0, probs, 40,
                                            **kw)
        res = closed_loop.run_closed_loop(key, PARAMS, grid, acts, policy, x0, probs, 40,
                                          final_x=True, **kw)
        st, xf = res.stats, res.final_x
        assert res.records is None
        for name in ("steps", "fell", "left_grid", "done", "final_state"):
            np.testing.assert_array_equal(getattr(st, name), getattr(st0, name))
        np.testing.assert_array_equal(st.distance, st0.distance)
        left = np.asarray(st.left_grid)
        bins = np.asarray(grid.bin(xf))
        assert xf.shape == (40, 4) and left.any() and (~left).any()
        assert np.all(bins[left] == 0)
        np.testing.assert_array_equal(bins[~left & ~np.asarray(st.fell)],
                                      np.asarray(st.final_state)[~left & ~np.asarray(st.fell)])
        # the older tuple return of closed_loop_walks still works, with a warning
        with pytest.warns(DeprecationWarning, match="run_closed_loop"):
            st_r, rec, xf_r = closed_loop.closed_loop_walks(key, PARAMS, grid, acts, policy, x0,
                                                            probs, 40, record=True,
                                                            final_x=True, **kw)
        np.testing.assert_array_equal(st_r.steps, st.steps)
        np.testing.assert_allclose(xf_r, xf, rtol=TOL, atol=TOL)

