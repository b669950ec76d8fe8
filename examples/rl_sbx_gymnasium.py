"""PPO from sbx (stable-baselines3's JAX port) on the Gymnasium adapter
``gym.make("compassgait/CompassGait-v0")``, at smoke-test size.

Needs the ``rl`` extra (``pip install -e '.[rl]'``; sbx imports stable-baselines3, which
imports torch: install the CPU build of torch first on a machine without a GPU). The env is
made through Gymnasium's registry with the params of env_baselines' QUICK setting (``--tiny``:
its TINY setting), so sbx sees it as any Gymnasium env (its wrappers, its vectorised env,
its own ``PPO("MlpPolicy", env).learn``). The learned policy (sbx's ``predict``,
deterministic) then walks ``--episodes`` episodes through the same env; their steps,
distance, energy and time are reduced by :func:`compassgait.env.episode_summary` (MFPT,
speed, SCT, mean return). Writes one JSON record.

How long: ``--tiny`` took 71 s of wall time in ``tests/test_examples.py`` on a shared
2-core machine (load average about 20); the default budget is not timed here.

    python examples/rl_sbx_gymnasium.py [--timesteps N] [--tiny] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import sys
import time

DEFAULT_OUT = "results/rl_sbx_gymnasium.json"
DEFAULT_TIMESTEPS = 2_048
SBX_CONFIG = {"n_steps": 256, "batch_size": 64, "n_epochs": 4, "learning_rate": 3e-4,
              "gamma": 0.99}
"""sbx PPO settings (stable-baselines3's option names)."""
TINY_SBX = {"n_steps": 16, "batch_size": 8, "n_epochs": 1}


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=None,
                    help=f"environment steps of training (default {DEFAULT_TIMESTEPS}; "
                         "--tiny: 16)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="evaluation episodes of the learned policy (default 8; --tiny: 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tiny", action="store_true", help="seconds-long settings (tests)")
    ap.add_argument("--out", default=DEFAULT_OUT, help=f"JSON record (default {DEFAULT_OUT})")
    args = ap.parse_args(argv)
    for name in ("timesteps", "episodes"):
        v = getattr(args, name)
        if v is not None and v < 1:
            ap.error(f"--{name}={v}: must be >= 1")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)  # entry point: float64, the reference precision
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import gymnasium as gym
    import numpy as np
    import sbx

    import compassgait.env.gymnasium  # noqa: F401  (registers the id)
    from compassgait.env import ENV_ID, episode_summary
    from compassgait.experiments import env_baselines as eb
    from compassgait.io import write_json

    cfg = {**eb.CONFIG, **eb.QUICK, **(eb.TINY if args.tiny else {}), "seed": args.seed}
    sbx_cfg = {**SBX_CONFIG, **(TINY_SBX if args.tiny else {})}
    timesteps = args.timesteps or (16 if args.tiny else DEFAULT_TIMESTEPS)
    episodes = args.episodes or (2 if args.tiny else 8)
    T = int(cfg["eval_steps"])
    params, _, _, _ = eb.make_env(cfg)
    env = gym.make(ENV_ID, params=params)

    t0 = time.perf_counter()
    model = sbx.PPO("MlpPolicy", env, seed=args.seed, verbose=0, **sbx_cfg)
    model.learn(total_timesteps=timesteps)
    t_train = time.perf_counter() - t0

    # the learned policy through the same Gymnasium env: per-episode totals as rollout's
    tot = {k: [] for k in ("ret", "steps", "distance", "energy", "time", "fell")}
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + args.seed * 1_000 + ep)
        ret, d, e, t, n, fell = 0.0, 0.0, 0.0, 0.0, 0, False
        for _ in range(T):
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, info = env.step(action)
            ret, n = ret + r, n + 1
            if not term:  # a successful step: its distance, energy and time count
                d, e, t = d + info["distance"], e + info["energy"], t + info["duration"]
            if term or trunc:
                fell = bool(term)
                break
        for k, v in zip(tot, (ret, n, d, e, t, fell), strict=True):
            tot[k].append(v)
    summary = episode_summary({k: np.asarray(v) for k, v in tot.items()}, params)
    summary.update(train_wall_s=t_train, train_env_steps=int(model.num_timesteps))

    record = {
        "command": "python examples/rl_sbx_gymnasium.py " + " ".join(argv if argv is not None
                                                                     else sys.argv[1:]),
        "tiny": args.tiny, "env_id": ENV_ID, "timesteps": timesteps, "sbx_config": sbx_cfg,
        "setting": {k: cfg[k] for k in ("seed", "grid_stride", "sigma", "max_step_time_s",
                                        "x0_spread", "eval_steps")},
        "versions": {"sbx": sbx.__version__, "gymnasium": gym.__version__,
                     "jax": jax.__version__},
        "policies": {"ppo_sbx": summary},
    }
    write_json(args.out, record)
    print(f"[rl_sbx_gymnasium] {timesteps} PPO steps in {t_train:.0f} s; return "
          f"{summary['mean_return']:.4g}, MFPT {summary['mfpt_censored_mle']:.4g} steps, "
          f"speed {summary['speed_mps']:.3f} m/s over {episodes} episodes -> {args.out}")
    return record


if __name__ == "__main__":
    main()
