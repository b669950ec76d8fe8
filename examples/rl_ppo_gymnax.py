"""PPO from an existing JAX RL library (rejax) on the gymnax environment
:class:`compassgait.env.gymnax.CompassGait`, scored beside the random and value-iteration
policies of ``experiments/env_baselines.py`` on the same evaluation episodes.

Needs the ``rl`` extra (``pip install -e '.[rl]'``). The setting is env_baselines' QUICK one
(strided Table 5.1 grid, the 54 chapter-6 actions, Gaussian terrain sigma = 2 cm, robustness
reward = +1 per successful step, episodes of at most ``eval_steps`` steps); rejax's ``PPO``
is created on the env object as it is (``PPO.create(env=CompassGait(...), ...)``) and trained
for a fixed number of environment steps. Each policy is scored by
:func:`compassgait.experiments.env_baselines.evaluate`: MFPT (censored MLE, steps / falls),
speed, SCT (E / (M g D), M = 6 kg), mean return; PPO twice: acting by a sample of its policy
(rejax's ``make_act``) and by its most probable action. Writes one JSON record.

How long: ``--tiny`` took 290 s of wall time in ``tests/test_examples.py`` on a shared
2-core machine (load average about 20); the default budget is not timed here.

    python examples/rl_ppo_gymnax.py [--timesteps N] [--evals K] [--tiny] [--no-baselines]
                                     [--out FILE.json]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

DEFAULT_OUT = "results/rl_ppo_gymnax.json"
DEFAULT_TABLE_CACHE = "results/env_baselines/table_quick.npz"
PPO_CONFIG = {"num_envs": 32, "num_steps": 64, "num_epochs": 4, "num_minibatches": 8,
              "learning_rate": 3e-4, "gamma": 0.99, "gae_lambda": 0.95, "clip_eps": 0.2,
              "ent_coef": 0.01, "vf_coef": 0.5, "max_grad_norm": 0.5,
              "agent_kwargs": {"hidden_layer_sizes": [64, 64], "activation": "tanh"}}
"""rejax PPO settings (its documented option names). No observation normalisation: rejax's
running statistics are float32 and its scan rejects the float64 update."""
TINY_PPO = {"num_envs": 4, "num_steps": 8, "num_epochs": 1, "num_minibatches": 2}
"""Seconds-long settings (``--tiny``, for tests; numbers meaningless)."""
DEFAULT_TIMESTEPS = 65_536
CURVE_EPISODES = 16
"""Episodes of each intermediate evaluation (the learning curve)."""


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=None,
                    help=f"environment steps of training (default {DEFAULT_TIMESTEPS}; "
                         "--tiny: 64)")
    ap.add_argument("--evals", type=int, default=4,
                    help="points of the learning curve (default 4; 0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tiny", action="store_true",
                    help="env_baselines' TINY setting and a 64-step PPO (seconds; tests)")
    ap.add_argument("--no-baselines", action="store_true",
                    help="skip the random and VI policies (tests)")
    ap.add_argument("--out", default=DEFAULT_OUT, help=f"JSON record (default {DEFAULT_OUT})")
    ap.add_argument("--table-cache", default=None,
                    help="where the VI table is kept between runs (default "
                         f"{DEFAULT_TABLE_CACHE}; --tiny: not kept)")
    args = ap.parse_args(argv)
    if args.timesteps is not None and args.timesteps < 1:
        ap.error(f"--timesteps={args.timesteps}: must be >= 1")
    if args.evals < 0:
        ap.error(f"--evals={args.evals}: must be >= 0")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)  # entry point: float64, the reference precision
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import gymnax
    import jax.numpy as jnp
    import numpy as np
    import rejax
    from rejax import PPO
    from rejax.evaluate import evaluate as rejax_evaluate

    from compassgait.env.gymnax import CompassGait
    from compassgait.experiments import env_baselines as eb
    from compassgait.io import write_json

    cfg = {**eb.CONFIG, **eb.QUICK, **(eb.TINY if args.tiny else {}), "seed": args.seed}
    ppo_cfg = {**PPO_CONFIG, **(TINY_PPO if args.tiny else {})}
    timesteps = args.timesteps or (64 if args.tiny else DEFAULT_TIMESTEPS)
    table_cache = None if args.tiny else (args.table_cache or DEFAULT_TABLE_CACHE)
    if table_cache:
        Path(table_cache).parent.mkdir(parents=True, exist_ok=True)
    T = int(cfg["eval_steps"])
    t_all = time.perf_counter()

    params, grid, model, table = eb.make_env(cfg)
    env = CompassGait(params)  # the gymnax Environment, as any gymnax trainer takes it
    keys = eb.eval_keys(cfg)

    results = {}
    if not args.no_baselines:
        results["random"] = eb.random_baseline(params, keys, T)
        results["vi"], _ = eb.vi_baseline(params, grid, model, table, keys, T, table_cache)

    # --- PPO, rejax's own implementation on the env object
    per_iter = ppo_cfg["num_envs"] * ppo_cfg["num_steps"]
    n_curve = max(args.evals, 1)
    eval_freq = max(per_iter, -(-timesteps // n_curve // per_iter) * per_iter)
    algo = PPO.create(env=env, env_params=params, total_timesteps=timesteps,
                      eval_freq=eval_freq, **ppo_cfg)

    def curve_callback(algo, ts, rng):
        # rejax's evaluation (its act: a sample of the policy), on CURVE_EPISODES episodes
        lengths, returns = rejax_evaluate(algo.make_act(ts), rng, algo.env, algo.env_params,
                                          CURVE_EPISODES, T)
        return jnp.mean(returns), ts.global_step

    algo = algo.replace(eval_callback=curve_callback if args.evals else
                        lambda algo, ts, rng: (jnp.zeros(()), ts.global_step))
    t0 = time.perf_counter()
    ts, (curve_ret, curve_step) = jax.jit(algo.train)(jax.random.PRNGKey(cfg["seed"] + 1))
    jax.block_until_ready(ts)
    t_train = time.perf_counter() - t0

    act = algo.make_act(ts)  # rejax's act: a sample of the policy
    ppo = eb.evaluate(params, lambda _, k, obs, idx: act(obs, k), None, keys, T)
    actions = jnp.arange(params.n_actions)

    def greedy(_, k, obs, idx):
        # the most probable action, from the actor's public log_prob_entropy of every action
        logp, _ = algo.actor.apply(ts.actor_ts.params, jnp.broadcast_to(obs, (actions.size, 4)),
                                   actions, method="log_prob_entropy")
        return jnp.argmax(logp).astype(jnp.int32)

    ppo_greedy = eb.evaluate(params, greedy, None, keys, T)
    ppo.update(train_wall_s=t_train, train_env_steps=int(ts.global_step),
               curve_env_steps=np.asarray(curve_step).tolist() if args.evals else [],
               curve_mean_return=np.asarray(curve_ret).tolist() if args.evals else [])

    results.update(ppo_rejax=ppo)
    results["ppo_rejax_greedy"] = ppo_greedy

    record = {
        "command": "python examples/rl_ppo_gymnax.py " + " ".join(argv if argv is not None
                                                                  else sys.argv[1:]),
        "tiny": args.tiny, "wall_s": time.perf_counter() - t_all,
        "cpu_s": time.process_time(),
        "setting": {k: cfg[k] for k in ("seed", "grid_stride", "sigma", "max_step_time_s",
                                        "x0_spread", "eval_episodes", "eval_steps")},
        "n_states": int(np.prod([len(a) for a in grid.axes])),
        "ppo_config": ppo_cfg, "timesteps": timesteps, "eval_freq": eval_freq,
        "versions": {"rejax": getattr(rejax, "__version__", _version("rejax")),
                     "gymnax": getattr(gymnax, "__version__", _version("gymnax")),
                     "jax": jax.__version__},
        "device": str(jax.devices()[0]),
        "policies": results,
    }
    write_json(args.out, record)
    print(f"[rl_ppo_gymnax] {timesteps} PPO steps in {t_train:.0f} s; "
          f"{cfg['eval_episodes']} episodes x {T} steps, sigma {cfg['sigma']} m")
    for name, r in results.items():
        print(f"  {name:16s} return {r['mean_return']:.4g}  MFPT {r['mfpt_censored_mle']:.4g} "
              f"steps  speed {r['speed_mps']:.3f} m/s  SCT {r['sct_total_mass']:.3f}  "
              f"falls {r['falls']}/{r['episodes']}")
    print(f"  -> {args.out}")
    return record


def _version(dist: str) -> str:
    from importlib.metadata import version

    return version(dist)


if __name__ == "__main__":
    main()
