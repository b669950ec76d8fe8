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


def test_constructing_the_envs_leaves_the_global_x64_flag_unchanged():
    # A fresh interpreter with x64 off (the conftest of this process has turned it on, so
    # only a new process can see a flip): constructing and resetting the Gymnasium adapter
    # (and the gymnax env where installed) must leave it off and run in float32.
    import os
    import subprocess
    import sys

    code = (
        "import importlib.util, jax\n"
        "assert not jax.config.jax_enable_x64\n"
        "from compassgait.env.gymnasium import CompassGaitEnv\n"
        "env = CompassGaitEnv(max_steps=5)\n"
        "obs, _ = env.reset(seed=0)\n"
        "assert not jax.config.jax_enable_x64, 'CompassGaitEnv flipped jax_enable_x64'\n"
        "assert env.params.x0.dtype == 'float32', env.params.x0.dtype\n"
        "if importlib.util.find_spec('gymnax') is not None:\n"
        "    from compassgait.env.gymnax import CompassGait\n"
        "    g = CompassGait(max_steps=5)\n"
        "    assert g.default_params.x0.dtype == 'float32'\n"
        "assert not jax.config.jax_enable_x64, 'the gymnax env flipped jax_enable_x64'\n"
        "print('ok')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-2000:]
