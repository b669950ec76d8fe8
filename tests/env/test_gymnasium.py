"""The Gymnasium adapter passes Gymnasium's own checker and is registered."""

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env

from compassgait.env import ENV_ID
from compassgait.env.gymnasium import CompassGaitEnv


def test_default_env_passes_check_env_and_is_registered():
    env = gym.make(ENV_ID, max_steps=20)
    check_env(env.unwrapped, skip_render_check=True)
    assert isinstance(env.unwrapped, CompassGaitEnv)
    assert env.action_space.n == 54
    # no-argument construction works too
    assert CompassGaitEnv().action_space.n == 54


def test_continuous_tradeoff_env_passes_check_env_and_is_reproducible():
    env = CompassGaitEnv(action_mode="continuous", reward="tradeoff", max_steps=20)
    check_env(env, skip_render_check=True)
    a = np.array([27.5 * np.pi / 180, 0.5])
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        rows = [obs]
        for _ in range(3):
            obs, r, term, trunc, info = env.step(a)
            rows.append(np.r_[obs, r, term, trunc, info["height"]])
            if term or trunc:
                break
        runs.append(np.concatenate(rows))
    np.testing.assert_array_equal(runs[0], runs[1])
