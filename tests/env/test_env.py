"""compassgait.env: the env step against compassgait.step + Grid.bin, rewards, episode ends,
jit/vmap over keys and params."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compassgait as cg
from compassgait import terrain, thesis
from compassgait.control.heuristic import heuristic_action, heuristic_actions
from compassgait.env import EnvParams, reset, rollout, stack_env_params, step, step_env
from compassgait.mdp.grid import Grid

X0 = thesis.state_si(thesis.WALK_START_STATE)
# One jitted wrapper each, shared by the tests (compiles once per static configuration).
STEP_ENV = jax.jit(step_env)
STEP = jax.jit(step)


def _nearest_bin(grid: Grid, x):
    """Independent oracle of the table's binning: nearest axis value per coordinate by argmin
    (ties never occur for these states), 0 if any coordinate is outside [first, last)."""
    idx = []
    for axis, v in zip(grid.axes, np.asarray(x), strict=True):
        a = np.asarray(axis)
        if not a[0] <= v < a[-1]:
            return 0
        idx.append(int(np.argmin(np.abs(a - v))))
    return int(grid.index_of(*idx))


@pytest.mark.parametrize("seed,action", [(0, 24), (1, 3), (2, 50)])
def test_step_equals_compassgait_step_then_bin(seed, action):
    params = EnvParams.default()
    key = jax.random.PRNGKey(seed)
    obs, state = reset(key, params)
    np.testing.assert_array_equal(obs, X0)
    _, st, reward, done, info = STEP_ENV(key, state, jnp.int32(action), params)
    # The documented key use: k_terrain = split(key)[0] draws the height index.
    k_terrain, _ = jax.random.split(key)
    hi = int(terrain.sample_indices(k_terrain, params.terrain_probs))
    h = terrain.thesis_heights()[hi]
    assert int(info["height_index"]) == hi and float(info["height"]) == h
    act = jax.tree_util.tree_map(lambda v: v[action], heuristic_actions())  # the 54-action set
    out = cg.step(params.model, X0, act, jnp.array([h]))
    # Same computation through the same integrator: equal to float64 rounding of the action
    # construction (scalar vs stacked broadcast of Eq. 4.1-4.3), far below any bin width.
    np.testing.assert_allclose(info["next_state"], out.next_state[0], rtol=0, atol=1e-12)
    assert bool(info["fell"]) == bool(out.fallen[0])
    expect = 0 if bool(out.fallen[0]) else int(params.grid.bin(out.next_state[0]))
    assert int(info["state_index"]) == expect
    if not bool(out.fallen[0]):
        assert expect == _nearest_bin(params.grid, out.next_state[0])
    ok = expect != 0
    assert float(reward) == (1.0 if ok else 0.0)
    assert bool(done) == (not ok)
    if ok:
        np.testing.assert_allclose(st.x, out.next_state[0], atol=1e-12)
        assert int(st.index) == expect


def test_continuous_action_is_clipped_heuristic():
    params = EnvParams.default(action_mode="continuous", reward="tradeoff",
                               terrain_probs=np.eye(17)[8])  # all mass on height 0
    key = jax.random.PRNGKey(3)
    _, state = reset(key, params)
    f = STEP_ENV
    alpha = 30.0 * thesis.DEG
    _, _, r, _, info = f(key, state, jnp.array([alpha, 0.5]), params)
    act = heuristic_action(np.asarray(thesis.TABLE_6_2_BOUNDS), 0.5, alpha)
    out = cg.step(params.model, X0, act, jnp.array([0.0]))
    np.testing.assert_allclose(info["next_state"], out.next_state[0], atol=1e-12)
    # Eq. 6.1 reward by hand from the step's D, E, t (weights 1, 1.25, 0.0325)
    d, e, t = float(out.distance[0]), float(out.energy[0]), float(out.duration[0])
    assert not bool(out.fallen[0])
    np.testing.assert_allclose(float(r), 1.0 * d + 1.25 * d / e + 0.0325 * d / t, rtol=1e-12)
    # out-of-range actions equal the clipped ones (alpha to [15, 40] deg, w to [0, 1])
    _, _, _, _, hi = f(key, state, jnp.array([1.5, 7.0]), params)
    _, _, _, _, ref = f(key, state, jnp.array([40.0 * thesis.DEG, 1.0]), params)
    np.testing.assert_array_equal(hi["next_state"], ref["next_state"])


def test_episode_ends_and_auto_reset():
    # a 0.1 m episode: the first successful step reaches it -> truncated, not terminated
    params = EnvParams.default(max_distance=0.1, terrain_probs=np.eye(17)[8])
    key = jax.random.PRNGKey(0)
    _, state = reset(key, params)
    obs, st, r, done, info = STEP(key, state, jnp.int32(24), params)
    assert bool(done) and bool(info["truncated"]) and not bool(info["fell"])
    assert float(r) == 1.0
    np.testing.assert_array_equal(obs, X0)  # auto-reset to the start state (no spread)
    assert int(st.steps) == 0 and float(st.distance) == 0.0
    # a fall: a step too short to swing through a 5 cm rise (alpha 15 deg, w 0) falls or
    # ends off the grid; either way the episode terminates with reward 0
    p2 = EnvParams.default(terrain_probs=np.eye(17)[0])
    _, s2 = reset(key, p2)
    _, st2, r2, d2, info2 = STEP_ENV(key, s2, jnp.int32(0), p2)
    assert bool(d2) and not bool(info2["truncated"]) and float(r2) == 0.0
    np.testing.assert_array_equal(st2.x, X0)  # state frozen at the last on-grid state


class EnvVmapVariantsTest(chex.TestCase):
    """The env step vmapped, jitted and not (chex variants), against single jitted steps."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_jit_vmap_over_keys_and_params(self):
        # one program vmapped over keys, states and stacked params (two terrains, two mass
        # sets)
        pa = EnvParams.default(sigma=0.005)
        pb = EnvParams.default(sigma=0.02, model=cg.ModelParams(leg_mass=1.0, hip_mass=4.0))
        both = stack_env_params([pa, pb])
        keys = jax.random.split(jax.random.PRNGKey(7), 2)
        vstep = self.variant(jax.vmap(step_env, in_axes=(0, 0, None, 0)))
        obs, states = jax.vmap(reset)(keys, both)
        out = vstep(keys, states, jnp.int32(30), both)
        chex.assert_shape(out[0], (2, 4))
        for i, p in enumerate((pa, pb)):
            o, s = reset(keys[i], p)
            single = STEP_ENV(keys[i], s, jnp.int32(30), p)
            np.testing.assert_allclose(out[0][i], single[0], atol=1e-12)
            assert float(out[2][i]) == float(single[2])
            assert int(out[4]["height_index"][i]) == int(single[4]["height_index"])


def test_rollout_counts_steps():
    params = EnvParams.default(max_steps=6, terrain_probs=np.eye(17)[8])
    tot = jax.jit(lambda k: rollout(k, params, lambda _, k, obs, idx: jnp.int32(24), 10))(
        jax.random.PRNGKey(0))
    # robustness return = successful steps; the episode stops at max_steps = 6
    assert int(tot["steps"]) == 6 and float(tot["ret"]) == 6.0 and bool(tot["truncated"])
    assert not bool(tot["fell"]) and float(tot["distance"]) > 0


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="action_mode"):
        EnvParams.default(action_mode="torque")
    with pytest.raises(ValueError, match="reward"):
        EnvParams.default(reward="speed")
    with pytest.raises(ValueError, match="max_distance"):
        EnvParams.default(max_distance=-1.0)
    with pytest.raises(ValueError, match="probs"):
        EnvParams.default(terrain_probs=np.ones(17))
