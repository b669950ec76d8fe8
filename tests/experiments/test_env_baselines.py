"""experiments/env_baselines on its TINY settings: random, VI-through-env and ES policies."""

import numpy as np

from compassgait.experiments import env_baselines


def test_tiny_run(tmp_path):
    s = env_baselines.main(["--tiny", "--out", str(tmp_path)])
    pol = s["policies"]
    assert set(pol) == {"random", "vi", "es_cma"}
    for r in pol.values():
        assert r["episodes"] == env_baselines.TINY["eval_episodes"]
        # each episode is capped at eval_steps (falling step included)
        assert r["mean_steps"] <= env_baselines.TINY["eval_steps"]
        assert np.isfinite(r["speed_mps"]) and r["speed_mps"] >= 0
    assert pol["vi"]["chain_mfpt_from_start"] >= 1.0  # at least the first step
