"""The gymnax Environment (compassgait.env.gymnax) against compassgait.step, and existing RL
trainers end to end on the project's env at a tiny budget: rejax PPO on the gymnax env, sbx
PPO on the Gymnasium adapter. Skipped without the ``rl`` extra."""

import importlib.util
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compassgait as cg
from compassgait import terrain, thesis
from compassgait.control.heuristic import heuristic_actions
from compassgait.env import EnvParams

gymnax = pytest.importorskip("gymnax")
from compassgait.env.gymnax import CompassGait  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
X0 = np.asarray(thesis.state_si(thesis.WALK_START_STATE))
SPREAD = np.array([0.0, 0.01, 0.05, 0.05])


def _example(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _done(out):
    """gymnax 0.0.x: (obs, state, reward, done, info); >= 1.0: (..., terminated, truncated,
    info)."""
    return bool(out[3]) if len(out) == 5 else bool(out[3]) or bool(out[4])


def test_gymnax_env_is_an_environment_with_spaces_and_default_params():
    from gymnax.environments import environment, spaces

    env = CompassGait()
    assert isinstance(env, environment.Environment)
    p = env.default_params
    assert isinstance(p, EnvParams) and p.action_mode == "discrete"
    assert isinstance(env.action_space(p), spaces.Discrete) and env.action_space(p).n == 54
    assert env.observation_space(p).shape == (4,) and env.num_actions == 54
    c = CompassGait(action_mode="continuous")
    box = c.action_space(c.default_params)
    assert isinstance(box, spaces.Box) and box.shape == (2,)
    np.testing.assert_allclose(box.low, [15 * thesis.DEG, 0.0])
    np.testing.assert_allclose(box.high, [40 * thesis.DEG, 1.0])
    with pytest.raises(ValueError, match="either params or keyword"):
        CompassGait(p, sigma=0.02)


@pytest.mark.parametrize("seed,action", [(0, 24), (3, 50)])
def test_gymnax_step_is_compassgait_step_at_the_sampled_height_then_auto_reset(seed, action):
    # max_steps=1: every step ends the episode (a fall, or truncation), so gymnax's step
    # must return the first observation of a fresh episode, drawn with the reset half of key
    env = CompassGait(x0_spread=tuple(SPREAD), max_steps=1)
    p = env.default_params
    key = jax.random.PRNGKey(seed)
    obs0, st0 = env.reset(jax.random.PRNGKey(100 + seed), p)
    out = env.step(key, st0, jnp.int32(action), p)
    obs, reward, info = out[0], out[2], out[-1]
    # Oracle: gymnax splits key into (step, reset); the step half draws the height as
    # compassgait.env documents (first half of its split), then compassgait.step simulates it.
    k_step, k_reset = jax.random.split(key)
    hi = int(terrain.sample_indices(jax.random.split(k_step)[0], p.terrain_probs))
    act = jax.tree_util.tree_map(lambda v: v[action], heuristic_actions())
    ref = cg.step(p.model, np.asarray(st0.x), act, jnp.array([terrain.thesis_heights()[hi]]))
    assert int(info["height_index"]) == hi
    # same integrator, same inputs: equal to float64 rounding of the action construction
    np.testing.assert_allclose(info["next_state"], ref.next_state[0], rtol=0, atol=1e-12)
    on_grid = not bool(ref.fallen[0]) and int(p.grid.bin(ref.next_state[0])) != 0
    assert float(reward) == (1.0 if on_grid else 0.0)
    assert _done(out)
    # reset oracle: x0 + U(-1, 1) * spread with the reset key
    u = np.asarray(jax.random.uniform(k_reset, (4,), jnp.float64, -1.0, 1.0))
    np.testing.assert_allclose(obs, X0 + u * SPREAD, rtol=0, atol=1e-15)
    assert not np.allclose(np.asarray(obs0), np.asarray(obs))  # a fresh draw, not the old one


def _check_record(path, name, n_episodes, max_steps):
    rec = json.loads(Path(path).read_text())
    r = rec["policies"][name]
    assert r["episodes"] == n_episodes
    assert np.isfinite(r["mean_return"]) and 0 <= r["mean_return"] <= max_steps
    # robustness reward: +1 per successful step and 0 for the falling one, so the total
    # return is total steps minus falls (an identity of the episode bookkeeping, exact up to
    # the float sum of n_episodes small integers)
    assert r["mean_return"] * n_episodes == pytest.approx(
        r["mean_steps"] * n_episodes - r["falls"], abs=1e-9)
    assert r["train_env_steps"] >= rec["timesteps"] >= 1
    return rec, r


def test_rejax_ppo_trains_on_the_gymnax_env_end_to_end(tmp_path):
    pytest.importorskip("rejax")
    from compassgait.experiments import env_baselines as eb

    out = tmp_path / "ppo.json"
    _example("rl_ppo_gymnax").main(["--tiny", "--no-baselines", "--evals", "0",
                                    "--out", str(out)])
    rec, r = _check_record(out, "ppo_rejax", eb.TINY["eval_episodes"], eb.TINY["eval_steps"])
    assert rec["versions"]["rejax"] and r["train_wall_s"] > 0


def test_sbx_ppo_trains_on_the_gymnasium_env_end_to_end(tmp_path):
    pytest.importorskip("sbx")
    from compassgait.experiments import env_baselines as eb

    out = tmp_path / "sbx.json"
    _example("rl_sbx_gymnasium").main(["--tiny", "--out", str(out)])
    rec, r = _check_record(out, "ppo_sbx", 2, eb.TINY["eval_steps"])
    assert rec["env_id"] == "compassgait/CompassGait-v0"
