"""The RL environment at work: a random policy, the VI policy looked up through the env, and an
evolution-strategies baseline trained with evosax, side by side.

Setting: :class:`compassgait.env.EnvParams` on a strided Table 5.1 grid (``grid_stride``) with
the chapter-6 54-action set, Gaussian terrain of roughness ``sigma``, robustness reward
(Eq. 5.3: +1 per successful step), episodes from the chapter-6 start state (plus a uniform
spread) of at most ``eval_steps`` steps.

* random: a uniform action index each step;
* VI: the transition table of the same grid and actions (:func:`compassgait.mdp.build_table`,
  or a saved table given by ``table_path``, whose grid and swing time limit are then used),
  value iteration on the robustness cost (the MFPT-optimal policy of chapter 5), looked up in
  the env at the grid bin of the true state (``state.index``); the chain's own MFPT
  prediction from the start state is reported beside it;
* ES: a linear policy on the normalised state -> continuous action (alpha_des, w) through a
  sigmoid into the documented bounds, trained with evosax CMA-ES on the mean return of
  ``train_episodes`` episodes of ``train_steps`` steps (the env in continuous mode).

Each policy is evaluated on ``eval_episodes`` episodes (one ``vmap`` of
:func:`compassgait.env.rollout`): MFPT (censored geometric MLE: steps / falls), speed, SCT
(E / (M g D), M = 6 kg), mean return. Writes ``summary.json``, ``es_training.png``.

The pieces are public so that other trainers are scored on the same episodes
(``examples/rl_ppo_gymnax.py``): :func:`make_env` (the setting), :func:`eval_keys`,
:func:`evaluate`, :func:`random_baseline`, :func:`vi_baseline`. ``table_cache``: an ``.npz``
path where the VI table is kept between runs (keyed by its spec hash; None: not kept).

    python experiments/env_baselines.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import numpy as np

from compassgait import thesis
from compassgait.control.heuristic import heuristic_actions
from compassgait.env import EnvParams, episode_summary, rollout
from compassgait.evaluate import Chain, evaluate_policy
from compassgait.experiments._beyond import parse
from compassgait.io import write_json
from compassgait.mdp import Grid, build_table, load_table, read_metadata
from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.value_iteration import value_iteration
from compassgait.model.params import ModelParams
from compassgait.policy import policy_from_result

CONFIG = {
    "seed": 0,
    "grid_stride": [2, 2, 2, 2],
    "sigma": 0.02,
    "max_step_time_s": 2.0,
    "x0_spread": [0.0, 0.01, 0.05, 0.05],
    "eval_episodes": 128,
    "eval_steps": 300,
    "train_generations": 40,
    "train_population": 16,
    "train_episodes": 8,
    "train_steps": 100,
    "table_path": None,
    "table_cache": None,
}
QUICK = {"grid_stride": [3, 3, 3, 2], "eval_episodes": 64, "eval_steps": 200,
         "train_generations": 15, "train_episodes": 4, "train_steps": 60}
TINY = {"grid_stride": [9, 9, 7, 8], "eval_episodes": 2, "eval_steps": 3,
        "train_generations": 1, "train_population": 4, "train_episodes": 1, "train_steps": 2,
        "max_step_time_s": 1.5}
"""Seconds-long settings on top of QUICK (``--tiny``: tests; numbers meaningless)."""

STATE_SCALE = np.array([0.05, 0.1, 0.5, 0.3])
"""Normalisation of the ES policy's input (x - x0) / scale (m, m, rad/s, rad/s)."""


def linear_policy(theta, key, obs, index, params):
    """theta [10] = W [2, 4] (row-major) + b [2] -> (alpha_des, w) inside the env's bounds."""
    import jax
    import jax.numpy as jnp

    z = (obs - params.x0) / jnp.asarray(STATE_SCALE)
    u = jax.nn.sigmoid(theta[:8].reshape(2, 4) @ z + theta[8:])
    alpha = params.alpha_low + (params.alpha_high - params.alpha_low) * u[0]
    return jnp.stack([alpha, u[1]])


def make_env(cfg: dict):
    """The setting of ``cfg`` (CONFIG keys): (env EnvParams [discrete, robustness reward],
    grid, model, table or None). With ``table_path`` the saved table's grid and swing limit
    are used (and the table is returned); otherwise the Table 5.1 grid strided by
    ``grid_stride``."""

    table = None
    max_step_time = cfg["max_step_time_s"]
    if cfg.get("table_path"):

        table = load_table(cfg["table_path"])
        meta = read_metadata(cfg["table_path"])
        spec = meta.get("spec", meta)
        max_step_time = float(spec["params"]["max_step_time"])
        grid = table.grid
        if not np.allclose(np.asarray(table.heights), np.asarray(thesis.TERRAIN_HEIGHTS_M)):
            raise ValueError(f"table_path={cfg['table_path']}: heights differ from Table 5.1's")
        if not np.allclose(np.asarray(spec["actions"]["impulse"]),
                           np.asarray(heuristic_actions().impulse)):
            raise ValueError(f"table_path={cfg['table_path']}: its actions are not the 54 "
                             "chapter-6 actions (Table 6.2 bounds)")
    else:
        stride = np.broadcast_to(np.asarray(cfg["grid_stride"], int), (4,))
        grid = Grid(*(np.asarray(a)[::int(k)] for a, k in zip(Grid.thesis().axes, stride,
                                                              strict=True)))
    model = ModelParams(max_step_time=max_step_time)
    env = EnvParams.default(model=model, grid=grid, sigma=cfg["sigma"],
                            x0_spread=cfg["x0_spread"], max_steps=int(cfg["eval_steps"]),
                            max_distance=1e6)
    return env, grid, model, table


def eval_keys(cfg: dict):
    """The ``eval_episodes`` episode keys [E] every policy is scored on (from ``seed``)."""
    import jax

    k_eval, _ = jax.random.split(jax.random.PRNGKey(cfg["seed"]))
    return jax.random.split(k_eval, int(cfg["eval_episodes"]))


def evaluate(params, policy, policy_params, keys, n_steps: int) -> dict:
    """Episodes [E] of ``policy(policy_params, key, obs [4], index) -> action`` (one jitted
    ``vmap`` of :func:`compassgait.env.rollout` over ``keys``), reduced by
    :func:`compassgait.env.episode_summary`, plus ``wall_s``."""
    import jax

    run = jax.jit(jax.vmap(lambda k: rollout(k, params, policy, n_steps, policy_params)))
    t0 = time.perf_counter()
    tot = run(keys)
    jax.block_until_ready(tot)
    return dict(episode_summary(tot, params), wall_s=time.perf_counter() - t0)


def random_baseline(env, keys, n_steps: int) -> dict:
    """A uniform action index each step, scored by :func:`evaluate`."""
    import jax
    import jax.numpy as jnp

    n_a = env.n_actions
    return evaluate(env, lambda _, k, obs, idx: jax.random.randint(k, (), 0, n_a, jnp.int32),
                    None, keys, n_steps)


def vi_baseline(env, grid, model, table, keys, n_steps: int, table_cache=None):
    """Value iteration on the robustness cost of the table of the same grid and actions
    (built unless given; kept at ``table_cache`` if set, rebuilt there when its inputs or the
    step code changed), looked up in the env at the grid
    bin of the true state, scored by :func:`evaluate`; the chain's own MFPT prediction beside
    it (:func:`compassgait.evaluate_policy`'s tensor chain). Returns (result dict, policy
    [S])."""
    import jax
    import jax.numpy as jnp

    t0 = time.perf_counter()
    if table is None:
        # a cache: a table of other inputs (grid, model, the step layer's code) is rebuilt
        table = build_table(model, grid, heuristic_actions(), np.asarray(env.heights),
                            path=table_cache, overwrite=True, progress=False)
    vi = value_iteration(table, env.terrain_probs, robustness_cost(table))
    policy = np.asarray(vi.policy)
    t_vi = time.perf_counter() - t0
    # the chain's prediction through the one policy evaluation (its MFPT is exact: one
    # one-step walk is all the walks it needs)
    pol = policy_from_result(vi, table, heuristic_actions(), env.terrain_probs)
    chain = evaluate_policy(jax.random.PRNGKey(0), pol,
                            [Chain(kind="tensor", n_walkers=1, max_steps=1)], params=model,
                            x0=env.x0, table=table, probs=env.terrain_probs)["tensor"]
    res = evaluate(env, lambda pol, k, obs, idx: pol[idx], jnp.asarray(policy), keys, n_steps)
    res.update(table_and_vi_wall_s=t_vi, n_states=int(table.n_states),
               chain_mfpt_from_start=chain.mfpt_from_start, chain_mfpt=chain.mfpt_steps)
    return res, policy


def _train_cma(cfg, env_c, k_train):
    """evosax CMA-ES on a linear continuous policy, trained on ``train_steps``-step episodes
    -> (the mean parameters [10], (mean, best) return per generation, train wall time [s])."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from evosax.algorithms import CMA_ES

    Tt, E = int(cfg["train_steps"]), int(cfg["train_episodes"])
    env_t = dataclasses.replace(env_c, max_steps=Tt)
    pol = lambda th, k, obs, idx: linear_policy(th, k, obs, idx, env_t)

    def fitness(k, thetas):
        ks = jax.random.split(k, E)
        ret = jax.vmap(lambda th: jnp.mean(jax.vmap(
            lambda kk: rollout(kk, env_t, pol, Tt, th)["ret"])(ks)))(thetas)
        return -ret  # evosax minimises

    es = CMA_ES(population_size=int(cfg["train_population"]), solution=jnp.zeros(10))
    esp = es.default_params.replace(std_init=jnp.asarray(1.0))

    @jax.jit
    def train(k):
        k_init, k_run = jax.random.split(k)
        st = es.init(k_init, jnp.zeros(10), esp)

        def gen(st, g):
            ka, kf, kt = jax.random.split(jax.random.fold_in(k_run, g), 3)
            pop, st = es.ask(ka, st, esp)
            f = fitness(kf, pop)
            st, _ = es.tell(kt, pop, f, st, esp)
            return st, (-jnp.mean(f), -jnp.min(f))

        st, curve = jax.lax.scan(gen, st, jnp.arange(int(cfg["train_generations"])))
        return st, curve

    t0 = time.perf_counter()
    st, (mean_ret, best_ret) = train(k_train)
    jax.block_until_ready(st.mean)
    t_train = time.perf_counter() - t0
    return st.mean, (mean_ret, best_ret), t_train


def _training_figure(path, plt, mean_ret, best_ret, Tt: int) -> None:
    """CMA-ES training: the population's mean and best return per generation."""
    fig, ax = plt.subplots(figsize=(5, 3.2))
    g = np.arange(1, len(mean_ret) + 1)
    ax.plot(g, np.asarray(mean_ret), label="population mean")
    ax.plot(g, np.asarray(best_ret), label="best")
    ax.set_xlabel("CMA-ES generation")
    ax.set_ylabel(f"mean return ({Tt}-step episodes)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    """Run the baselines (``--tiny``: the TINY settings, for tests)."""
    cfg, out_dir = parse("env_baselines", __doc__, CONFIG, QUICK, TINY, argv)
    import dataclasses

    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_all = time.perf_counter()
    env, grid, model, table = make_env(cfg)
    env_c = dataclasses.replace(env, action_mode="continuous")
    key = jax.random.PRNGKey(cfg["seed"])
    _, k_train = jax.random.split(key)
    keys = eval_keys(cfg)
    T = int(cfg["eval_steps"])

    results = {}
    results["random"] = random_baseline(env, keys, T)
    results["vi"], _ = vi_baseline(env, grid, model, table, keys, T, cfg["table_cache"])

    # --- evosax CMA-ES on a linear continuous policy
    theta, (mean_ret, best_ret), t_train = _train_cma(cfg, env_c, k_train)
    pol_eval = lambda th, k, obs, idx: linear_policy(th, k, obs, idx, env_c)
    results["es_cma"] = evaluate(env_c, pol_eval, theta, keys, T)
    results["es_cma"].update(train_wall_s=t_train,
                             train_env_steps=int(cfg["train_generations"])
                             * int(cfg["train_population"]) * int(cfg["train_episodes"])
                             * int(cfg["train_steps"]),
                             theta=np.asarray(theta).tolist())

    _training_figure(out_dir / "es_training.png", plt, mean_ret, best_ret,
                     int(cfg["train_steps"]))

    summary = {"quick": cfg["quick"], "wall_s": time.perf_counter() - t_all,
               "sigma_m": cfg["sigma"], "eval_steps": T,
               "eval_episodes": int(cfg["eval_episodes"]),
               "start_state_thesis_units": list(thesis.WALK_START_STATE),
               "policies": results}
    write_json(out_dir / "summary.json", summary)
    print(f"[env_baselines] sigma {cfg['sigma']} m, {cfg['eval_episodes']} episodes x {T} steps")
    for name, r in results.items():
        print(f"  {name:7s} MFPT {r['mfpt_censored_mle']:.4g} steps, speed "
              f"{r['speed_mps']:.3f} m/s, SCT {r['sct_total_mass']:.3f}, "
              f"falls {r['falls']}/{r['episodes']}")
    return summary


__all__ = ["CONFIG", "QUICK", "TINY", "eval_keys", "evaluate", "linear_policy", "main",
           "make_env", "random_baseline", "vi_baseline"]
