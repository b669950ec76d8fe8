"""The walking MDP as a Gymnasium environment: a random policy against a value-iteration one.

What it shows: ``compassgait.env.gymnasium`` registers ``compassgait/CompassGait-v0``; one
environment step is one walking step (push-off, heel strike, swing) on random terrain. The
same episodes are run with
1. a random policy (a uniform action each step), and
2. the value-iteration policy of the transition table on the environment's own grid and
   action set (robustness cost, Eq. 5.3), looked up at the grid bin of the observed state.
Both go through the standard ``reset``/``step`` loop, then through the batched JAX
``rollout`` (many episodes in one jitted call). Compare the VI policy's episodes with what its
own chain predicts (``cg.mfpt``): on the continuous model they are far shorter
(docs/findings.md).

Needs the ``gym`` extra (``pip install -e '.[gym]'``).

How long: ``--tiny`` took 48 s of CPU time on a 2-core machine, mostly JAX compilation
(1-3 min of wall time on a shared machine). The default settings
(2,001-state grid, the 54 chapter-6 actions) run longer and are not timed.

    python examples/gym_env_policies.py --tiny
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="seconds-long settings (for tests)")
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # float64 at the entry point
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import gymnasium as gym
    import jax.numpy as jnp
    import numpy as np

    import compassgait as cg
    import compassgait.env.gymnasium  # noqa: F401  (registers compassgait/CompassGait-v0)
    from compassgait.env import EnvParams, episode_summary, rollout

    # the environment's model, grid and action set; the table must use the same three
    model = cg.ModelParams(max_step_time=2.0 if args.tiny else 5.0)
    grid = cg.Grid.strided((6, 4, 6, 4) if args.tiny else 2)
    hw = (0.2, 0.8) if args.tiny else (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    steps = np.deg2rad((25.0, 30.0) if args.tiny else np.linspace(15.0, 40.0, 9))
    env_kw = {"model": model, "grid": grid, "heuristic_weights": hw, "step_sizes_rad": steps,
              "sigma": 0.01, "max_steps": 30 if args.tiny else 300}
    n_episodes = 3 if args.tiny else 20

    # value iteration on the table of that grid and action set (same action order as the env)
    env_params = EnvParams.default(**env_kw)
    actions = cg.heuristic_actions(cg.thesis.TABLE_6_2_BOUNDS, hw, steps)
    table = cg.build_table(model, grid, actions, np.asarray(env_params.heights), progress=False)
    vi = cg.value_iteration(table, env_params.terrain_probs, cg.robustness_cost(table))
    policy = np.asarray(vi.policy)

    env = gym.make("compassgait/CompassGait-v0", **env_kw)
    results = {}
    for name in ("random", "value iteration"):
        lengths = []
        for ep in range(n_episodes):
            obs, _ = env.reset(seed=ep)
            env.action_space.seed(ep)
            n, done = 0, False
            while not done:
                a = (env.action_space.sample() if name == "random"
                     else int(policy[int(grid.bin(obs))]))
                obs, reward, terminated, truncated, info = env.step(a)
                n += 1
                done = terminated or truncated
            lengths.append(n)
        results[name] = lengths
        print(f"{name:>15} (Gymnasium loop): steps per episode {lengths}")

    # the same two policies, batched: one jitted vmap of rollout over episode keys
    keys = jax.random.split(jax.random.PRNGKey(0), 8 if args.tiny else 256)
    n_a = env_params.n_actions
    pols = {"random": (lambda _, k, obs, idx: jax.random.randint(k, (), 0, n_a, jnp.int32), None),
            "value iteration": (lambda pol, k, obs, idx: pol[idx], jnp.asarray(policy))}
    for name, (pol, pp) in pols.items():
        run = jax.jit(jax.vmap(lambda k, pol=pol, pp=pp: rollout(k, env_params, pol,
                                                                  env_kw["max_steps"], pp)))
        s = episode_summary(run(keys), env_params)
        results[name + " batched"] = s
        print(f"{name:>15} (batched, {keys.shape[0]} episodes): "
              f"MFPT {s['mfpt_censored_mle']:.3g} steps")
    return results


if __name__ == "__main__":
    main()
