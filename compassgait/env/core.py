"""A pure-JAX environment of the step-to-step MDP (gymnax style).

One environment step is one walking step: the agent picks an action at the Poincaré section,
a terrain height is sampled from a :mod:`compassgait.terrain` distribution, and
:func:`compassgait.step.step_unchecked` simulates push-off, heel strike and the swing to the
next section. The API follows gymnax::

    obs, state = reset(key, params)
    obs, state, reward, done, info = step(key, state, action, params)

``step`` auto-resets (a done step returns the first observation of a fresh episode, as gymnax
does; ``info["next_state"]``/``info["state_index"]`` keep the terminal step's own outcome),
``step_env`` is the same step without the reset. Everything is pure and traceable: ``jax.jit``
it and ``jax.vmap`` it over keys, states, actions and (stacked, :func:`stack_env_params`)
params.

Randomness of one step: ``k_terrain, k_reset = jax.random.split(key)``; the height index is
``compassgait.terrain.sample_indices(k_terrain, params.terrain_probs)``; ``k_reset`` only feeds
the auto-reset.

Observation: the true Poincaré state x [4] (SI: m, m, rad/s, rad/s) before the step; on a
fall the state is frozen and the episode ends. ``info["state_index"]`` is the Table 5.1 bin of
the successor (:meth:`compassgait.mdp.Grid.bin`, 0 = fall), the state a tabular (VI) policy is
looked up at.

Actions (``EnvParams.action_mode``):

* ``"discrete"``: an int index ``a`` in [0, A) into the chapter-6 action set (default A = 54 =
  9 step sizes x 6 heuristic weights, ``a = i_step * 6 + i_weight``, the order of
  :func:`compassgait.control.heuristic.heuristic_actions`), built from the Table 6.2 bounds.
* ``"continuous"``: a float vector ``(alpha_des [rad], w)`` clipped to
  ``[alpha_low, alpha_high] x [0, 1]`` (default [15 deg, 40 deg] x [0, 1], the span of the
  discrete set), mapped through Eq. 4.1-4.3 with the same bounds.

Rewards (``EnvParams.reward``), the negated step costs of the MDP (rewards are maximised):

* ``"robustness"`` (Eq. 5.3): 1 for every successful step (successor on the grid), else 0;
  the undiscounted return is the number of steps before the fall, whose mean is the MFPT.
* ``"tradeoff"`` (Eq. 6.1): ``W_R D + W_E D/E + W_S D/t`` for a successful step (D [m], E [J],
  t [s] of the step), 0 on a fall; weights ``EnvParams.weights`` (default Eq. 6.1's
  (1, 1.25, 0.0325)).

An episode ends (``done``) when the step falls, when the successor leaves the grid
(``off_grid_terminates``, as in the table, where that successor is the fall state), when the
walked distance reaches ``max_distance`` [m], or after ``max_steps`` steps (truncation;
``info["truncated"]``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import terrain, thesis
from compassgait._validate import concrete
from compassgait.control.action import Action
from compassgait.control.base import Controller
from compassgait.control.heuristic import RAMPED_KD_SI, RAMPED_KP_SI, heuristic_action
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.model.params import ModelParams
from compassgait.step import step_unchecked

ACTION_MODES = ("discrete", "continuous")
REWARDS = ("robustness", "tradeoff")
ALPHA_LOW_RAD = float(thesis.STEP_SIZES_DEG[0] * thesis.DEG)
"""Default lower bound of the continuous step size alpha_des [rad] (15 deg)."""
ALPHA_HIGH_RAD = float(thesis.STEP_SIZES_DEG[-1] * thesis.DEG)
"""Default upper bound of the continuous step size alpha_des [rad] (40 deg)."""
DEFAULT_MAX_DISTANCE_M = 100.0
"""Default episode length [m]."""
DEFAULT_MAX_STEPS = 1000
"""Default step cap per episode (truncation)."""


class EnvParams(eqx.Module):
    """Environment parameters (a pytree; array leaves may carry a batch axis for vmap).

    model: :class:`ModelParams`; grid: the state grid the successor is binned on (Table 5.1
    by default); heights [K] [m] and terrain_probs [K] (default Gaussian sigma = 1 cm on the
    17 thesis heights); bounds [6] heuristic bounds (Table 6.2); action_alpha [A] [rad],
    action_w [A] (the discrete action set); alpha_low/alpha_high [rad] (continuous bounds);
    weights [3] (W_R, W_E, W_S of Eq. 6.1); x0 [4] start state (SI) and x0_spread [4] the
    half-widths of a uniform start box around it; max_distance [m].
    Static: action_mode, reward, max_steps, off_grid_terminates.
    """

    model: ModelParams
    grid: Grid
    heights: jnp.ndarray
    terrain_probs: jnp.ndarray
    bounds: jnp.ndarray
    action_alpha: jnp.ndarray
    action_w: jnp.ndarray
    alpha_low: jnp.ndarray
    alpha_high: jnp.ndarray
    weights: jnp.ndarray
    x0: jnp.ndarray
    x0_spread: jnp.ndarray
    max_distance: jnp.ndarray
    kp_base: jnp.ndarray
    kd_base: jnp.ndarray
    action_mode: str = eqx.field(static=True, default="discrete")
    reward: str = eqx.field(static=True, default="robustness")
    max_steps: int = eqx.field(static=True, default=DEFAULT_MAX_STEPS)
    off_grid_terminates: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"EnvParams.action_mode={self.action_mode!r}: must be one of "
                             f"{ACTION_MODES}")
        if self.reward not in REWARDS:
            raise ValueError(f"EnvParams.reward={self.reward!r}: must be one of {REWARDS}")
        if not (isinstance(self.max_steps, (int, np.integer)) and self.max_steps >= 1):
            raise ValueError(f"EnvParams.max_steps={self.max_steps!r}: must be an int >= 1")
        p, h = concrete(self.terrain_probs), concrete(self.heights)
        if p is not None and h is not None:
            if p.shape[-1:] != h.shape[-1:]:
                raise ValueError(f"EnvParams.terrain_probs: expected [K] = {h.shape[-1:]} "
                                 f"(one per height), got {p.shape}")
            if np.any(p < 0) or not np.allclose(p.sum(-1), 1.0, atol=terrain.SUM_TOL * 10):
                raise ValueError("EnvParams.terrain_probs: must be >= 0 and sum to 1")
        w = concrete(self.weights)
        if w is not None and (w.shape[-1:] != (3,) or np.any(~np.isfinite(w)) or np.any(w < 0)):
            raise ValueError(f"EnvParams.weights={w}: expected (W_R, W_E, W_S) >= 0")
        lo, hi = concrete(self.alpha_low), concrete(self.alpha_high)
        if lo is not None and hi is not None and not np.all((0 < lo) & (lo < hi) & (hi < np.pi)):
            raise ValueError(f"EnvParams.alpha_low={lo}, alpha_high={hi}: need "
                             "0 < alpha_low < alpha_high < pi rad")
        a = concrete(self.action_alpha)
        if a is not None and not np.all((a > 0) & (a < np.pi)):
            raise ValueError(f"EnvParams.action_alpha: must lie in (0, pi) rad, got {a}")
        aw = concrete(self.action_w)
        if aw is not None and a is not None and (aw.shape != a.shape
                                                 or np.any((aw < 0) | (aw > 1))):
            raise ValueError("EnvParams.action_w: expected [A] (like action_alpha) in [0, 1]")
        d = concrete(self.max_distance)
        if d is not None and not np.all(d > 0):
            raise ValueError(f"EnvParams.max_distance={d}: must be > 0 m")

    @property
    def n_actions(self) -> int:
        """A, the size of the discrete action set."""
        return int(np.shape(self.action_alpha)[-1])

    @property
    def max_steps_in_episode(self) -> int:
        """``max_steps`` under gymnax's name (read by gymnax-based trainers' evaluation)."""
        return self.max_steps

    @classmethod
    def default(cls, *, model: ModelParams | None = None, grid: Grid | None = None,
                sigma: float | None = thesis.WALK_SIGMA_M, terrain_probs=None,
                bounds=thesis.TABLE_6_2_BOUNDS, step_sizes_rad=None,
                heuristic_weights=thesis.HEURISTIC_WEIGHTS,
                weights=thesis.TRADEOFF_WEIGHTS, x0=None, x0_spread=(0.0, 0.0, 0.0, 0.0),
                max_distance: float = DEFAULT_MAX_DISTANCE_M,
                alpha_low: float = ALPHA_LOW_RAD, alpha_high: float = ALPHA_HIGH_RAD,
                profile=(RAMPED_KP_SI, RAMPED_KD_SI), **static) -> EnvParams:
        """The chapter-6 setting: Table 5.1 grid, 17 heights with Gaussian sigma = 1 cm,
        the 54 heuristic actions (Table 6.2 bounds), the chapter-6 start state.

        ``terrain_probs`` (a [17] distribution, e.g. :func:`compassgait.terrain.stairs`)
        overrides ``sigma``. ``static``: action_mode, reward, max_steps, off_grid_terminates.
        """
        model = ModelParams() if model is None else model
        grid = Grid.thesis() if grid is None else grid
        h = terrain.thesis_heights()
        if terrain_probs is None:
            if sigma is None:
                raise ValueError("sigma: give a roughness > 0 m or terrain_probs")
            probs = np.asarray(terrain.gaussian(sigma, h))
        else:
            probs = terrain.discrete(terrain_probs, h)
        sizes = thesis.step_sizes_rad() if step_sizes_rad is None else np.asarray(
            step_sizes_rad, np.float64)
        hw = np.asarray(heuristic_weights, np.float64)
        x0 = thesis.state_si(thesis.WALK_START_STATE) if x0 is None else np.asarray(x0)
        # the active default float (float64 where the entry point enabled x64, else float32):
        # the library never changes the global precision and asks for no unavailable dtype
        f = lambda v: jnp.asarray(v, jnp.result_type(float))
        return cls(model=model, grid=grid, heights=f(h), terrain_probs=f(probs),
                   bounds=f(bounds), action_alpha=f(np.repeat(sizes, hw.size)),
                   action_w=f(np.tile(hw, sizes.size)), alpha_low=f(alpha_low),
                   alpha_high=f(alpha_high), weights=f(weights), x0=f(x0),
                   x0_spread=f(x0_spread), max_distance=f(max_distance),
                   kp_base=f(profile[0]), kd_base=f(profile[1]), **static)


class EnvState(eqx.Module):
    """x [4]: current Poincaré state (SI); index: its grid bin (0 = off the grid);
    distance [m], energy [J], time [s]: accumulated over the episode; steps: steps taken."""

    x: jnp.ndarray
    index: jnp.ndarray
    distance: jnp.ndarray
    energy: jnp.ndarray
    time: jnp.ndarray
    steps: jnp.ndarray


def stack_env_params(items) -> EnvParams:
    """Stack EnvParams with equal static fields into one batched EnvParams [P] (vmap axis 0)."""
    items = list(items)
    if not items:
        raise ValueError("stack_env_params: empty sequence")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *items)


def to_action(action, params: EnvParams) -> Action:
    """Agent action -> :class:`Action`: a discrete index [] (clipped into [0, A)), or a
    continuous (alpha_des [rad], w) [2] clipped to the documented bounds."""
    if params.action_mode == "discrete":
        a = jnp.clip(jnp.asarray(action, jnp.int32), 0, params.action_alpha.shape[-1] - 1)
        alpha, w = params.action_alpha[a], params.action_w[a]
    else:
        act = jnp.asarray(action, params.bounds.dtype)
        alpha = jnp.clip(act[0], params.alpha_low, params.alpha_high)
        w = jnp.clip(act[1], 0.0, 1.0)
    return heuristic_action(params.bounds, w, alpha, params.kp_base, params.kd_base)


def reset(key, params: EnvParams):
    """Start an episode: x = x0 + U(-x0_spread, x0_spread). Returns (obs [4], EnvState)."""
    u = jax.random.uniform(key, (4,), params.x0.dtype, -1.0, 1.0)
    x = params.x0 + u * params.x0_spread
    z = jnp.zeros((), x.dtype)
    state = EnvState(x=x, index=params.grid.bin(x), distance=z, energy=z, time=z,
                     steps=jnp.zeros((), jnp.int32))
    return x, state


def step_reward(params: EnvParams, ok, distance, energy, duration):
    """Reward of one step (see module doc); 0 unless ``ok`` (successful, on the grid)."""
    if params.reward == "robustness":
        r = jnp.ones_like(distance)
    else:
        w_r, w_e, w_s = params.weights[0], params.weights[1], params.weights[2]
        d_e = jnp.where(energy > 0, distance / jnp.where(energy > 0, energy, 1.0), 0.0)
        d_t = jnp.where(duration > 0, distance / jnp.where(duration > 0, duration, 1.0), 0.0)
        r = w_r * distance + w_e * d_e + w_s * d_t
    return jnp.where(ok, r, 0.0)


def step_env(key, state: EnvState, action, params: EnvParams):
    """One walking step without auto-reset: (obs [4], EnvState, reward, done, info).

    info: height [m], height_index, next_state [4] (0 where fallen), state_index (grid bin of
    the successor, 0 = fall or off the grid), fell, left_grid, truncated, distance [m],
    energy [J], duration [s] of this step.
    """
    k_terrain, _ = jax.random.split(key)
    hi = terrain.sample_indices(k_terrain, params.terrain_probs)
    h = params.heights[hi]
    # a Controller passed as the action steps as given (e.g. compassgait.policy.Policy's
    # env_policy); otherwise the action mode's index / (alpha_des, w) maps to an Action
    act = action if isinstance(action, Controller) else to_action(action, params)
    out = step_unchecked(params.model, state.x, act, jnp.reshape(h, (1,)),
                         track_convergence=False)
    fell = out.fallen[0]
    x_next = out.next_state[0]
    idx = jnp.where(fell, FALL_STATE, params.grid.bin(x_next)).astype(jnp.int32)
    left = ~fell & (idx == FALL_STATE)
    ok = ~fell & ~left if params.off_grid_terminates else ~fell
    d = jnp.where(ok, out.distance[0], 0.0)
    e = jnp.where(ok, out.energy[0], 0.0)
    t = jnp.where(ok, out.duration[0], 0.0)
    reward = step_reward(params, ok, out.distance[0], out.energy[0], out.duration[0])
    new = EnvState(x=jnp.where(ok, x_next, state.x), index=jnp.where(ok, idx, state.index),
                   distance=state.distance + d, energy=state.energy + e,
                   time=state.time + t, steps=state.steps + 1)
    terminated = ~ok
    truncated = ok & ((new.distance >= params.max_distance) | (new.steps >= params.max_steps))
    done = terminated | truncated
    info = dict(height=h, height_index=hi, next_state=x_next, state_index=idx, fell=fell,
                left_grid=left, truncated=truncated, distance=out.distance[0],
                energy=out.energy[0], duration=out.duration[0])
    return new.x, new, reward, done, info


def step(key, state: EnvState, action, params: EnvParams):
    """:func:`step_env`, then (gymnax style) reset where ``done``, using the key's second
    half. Returns (obs [4], EnvState, reward, done, info)."""
    obs, new, reward, done, info = step_env(key, state, action, params)
    _, k_reset = jax.random.split(key)
    obs_r, state_r = reset(k_reset, params)
    state_out = jax.tree_util.tree_map(lambda r, s: jnp.where(done, r, s), state_r, new)
    return jnp.where(done, obs_r, obs), state_out, reward, done, info


def rollout(key, params: EnvParams, policy, n_steps: int, policy_params=None):
    """One episode of up to ``n_steps`` (a ``lax.scan``; steps after ``done`` are masked).

    ``policy(policy_params, key, obs [4], index) -> action`` (``index``: the grid bin of the
    current state, where a tabular policy is looked up; ``key``: this step's policy key).
    Returns a dict of episode totals:
    return, steps, distance [m], energy [J], time [s], fell (terminated by a fall or
    leaving the grid), truncated.
    """
    k0, key, k_pol = jax.random.split(key, 3)
    obs, state = reset(k0, params)

    def body(c, t):
        obs, state, alive, ret, fell, trunc = c
        act = policy(policy_params, jax.random.fold_in(k_pol, t), obs, state.index)
        obs2, st2, r, done, info = step_env(jax.random.fold_in(key, t), state, act, params)
        keep = lambda a, b: jnp.where(alive, a, b)
        st = jax.tree_util.tree_map(keep, st2, state)
        return (keep(obs2, obs), st, alive & ~done, ret + jnp.where(alive, r, 0.0),
                fell | (alive & done & ~info["truncated"]),
                trunc | (alive & info["truncated"])), None

    z = jnp.zeros((), obs.dtype)
    c0 = (obs, state, jnp.asarray(True), z, jnp.asarray(False), jnp.asarray(False))
    (obs, state, alive, ret, fell, trunc), _ = jax.lax.scan(body, c0, jnp.arange(n_steps))
    return dict(ret=ret, steps=state.steps, distance=state.distance, energy=state.energy,
                time=state.time, fell=fell, truncated=trunc | alive)


def episode_summary(totals: dict, params: EnvParams) -> dict:
    """Reduce :func:`rollout` totals over episodes [E] to plain floats: MFPT (mean steps per
    episode among episodes that fell, and the censored geometric MLE (steps + falls) / falls
    over all episodes), speed (total D / total t) [m/s], SCT = E / (M g D) with M the total
    mass, mean return, fall fraction."""
    steps = np.asarray(totals["steps"], np.float64).ravel()
    fell = np.asarray(totals["fell"]).ravel()
    d = float(np.sum(totals["distance"]))
    e = float(np.sum(totals["energy"]))
    t = float(np.sum(totals["time"]))
    m = float(np.asarray(params.model.total_mass)) * float(np.asarray(params.model.gravity))
    nf = int(fell.sum())
    # each fallen episode's step count includes its falling step; the others are censored
    return {
        "episodes": int(steps.size), "falls": nf, "fall_fraction": nf / steps.size,
        "mean_return": float(np.mean(totals["ret"])), "mean_steps": float(steps.mean()),
        "mfpt_censored_mle": float(steps.sum() / nf) if nf else float("inf"),
        "speed_mps": d / t if t > 0 else 0.0,
        "sct_total_mass": e / (m * d) if d > 0 else float("inf"),
        "distance_m": d,
    }


__all__ = [
    "ACTION_MODES", "ALPHA_HIGH_RAD", "ALPHA_LOW_RAD", "DEFAULT_MAX_DISTANCE_M",
    "DEFAULT_MAX_STEPS", "EnvParams", "EnvState", "REWARDS", "episode_summary", "reset", "rollout",
    "stack_env_params", "step", "step_env", "step_reward", "to_action",
]
