"""The single-step genetic algorithm of thesis chapter 3 (digest §4), as pure functions.

A run is ``run_ga(key, params, config) -> GAResult``: a loop over generations with one parent
and ``n_offspring`` Gaussian-mutated, clipped children per generation, each child tested on
``n_test_states`` states drawn uniformly from the Table 3.2 box, the cost of Eq. 3.3-3.11, and
the convergence rule of §"Convergence" (best cost within ``tolerance`` of each of the previous
``window`` generations' best costs, capped at ``max_generations``). The winner (the last
generation's best child) is validated on ``n_validation`` fresh states.

Genome layout [21]: ``(P [N·s], KP[10] [N·m/rad], KD[10] [N·m·s/rad])`` (SI; the thesis's
per-degree Table 3.1 values are converted once in :meth:`GAConfig.thesis`).

Evaluation: :func:`run_ga`, :func:`run_many` and :func:`sweep` advance all their runs together,
one generation per iteration, and send every unfinished run's children x test states through
one pooled evaluation (:func:`compassgait.batch.pooled_steps`: each lane takes its next step as
soon as its previous one ends, split over the local devices), so a generation does not wait for
its slowest swing per lane. :func:`run_ga_unchecked` is the same algorithm for one run written
with a ``vmap`` of :func:`~compassgait.step.step_unchecked` (the per-example core to ``vmap``
yourself, e.g. over per-run terrain); both give bit-identical results (tested).

Randomness: generation ``g`` uses ``fold_in(key, g)`` and validation ``fold_in(key,
VALIDATION_STREAM)``, so a batch of runs equals separate runs with the same keys, and a run's
history does not depend on how long other runs in its batch take. Finished runs are frozen
while the others continue (their history is padded; see ``GAResult.generation_valid``).
"""
from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait._validate import concrete
from compassgait.batch import DEFAULT_POOL, DEFAULT_REFILL_EVERY, pooled_steps
from compassgait.control.action import Action
from compassgait.metrics import sct as sct_fn
from compassgait.metrics import speed as speed_fn
from compassgait.model.params import ModelParams
from compassgait.step import StepOutcome, step_unchecked

NUM_SECTORS = len(thesis.SECTOR_BOUNDS) + 1
GENOME_SIZE = 1 + 2 * NUM_SECTORS
"""(P, KP[10], KD[10])."""
IMPULSE_INDEX = 0
KP_SLICE = slice(1, 1 + NUM_SECTORS)
KD_SLICE = slice(1 + NUM_SECTORS, GENOME_SIZE)
GENOME_NAMES = (["impulse"] + [f"kp{i}" for i in range(NUM_SECTORS)]
                + [f"kd{i}" for i in range(NUM_SECTORS)])
"""Names of the 21 genome entries, in order."""

WEIGHT_SUM = 10.0
"""w_E + w_S (Eq. 3.11)."""
FALL_PENALTY = 500.0
"""C_fall (Eq. 3.8, text; the appendix used 150)."""
APPENDIX_FALL_PENALTY, APPENDIX_WEIGHT_SUM, APPENDIX_INITIAL_IMPULSE = 150.0, 11.0, 1.0
"""The appendix GA code's C_fall, w_E + w_S and initial impulse [N·s] (GAConfig.appendix)."""
TRIP_COEFF, TRIP_RATE_PER_M = 5.0, 25.0
"""C_tf = 5 exp(-25 (h_c - delta)) (Eq. 3.6)."""
BACK_COEFF, BACK_RATE_PER_DEGPS = 10.0, 0.25
"""C_fb = 10 exp(0.25 v_back[deg/s]) (Eq. 3.7)."""
COST_EXPONENT_CAP = 200.0
"""Exponents of C_tf and C_fb are capped here (e^200 ~ 7e86) so costs stay finite in float64;
no selection decision changes, since a capped child already costs ~1e86 more than any child
that takes a step."""
VALIDATION_STREAM = 2**31 - 1
"""fold_in tag of the validation states' key (no generation reaches it)."""


class GAConfig(eqx.Module):
    """Settings of one GA run (SI). Array leaves may carry a batch axis (vmap); the rest static.

    Leaves: w_energy [1/J], w_speed [m/s] (cost weights, Eq. 3.10), alpha_des [rad],
    terrain [m] (delta), state_low/state_high [4] (uniform test-state box, SI),
    mutation_std/lower/upper/initial [21] (per genome entry, SI).
    Static: n_offspring, n_test_states (per generation), max_generations, window, tolerance
    (convergence rule), n_validation, fall_penalty.
    """

    w_energy: jnp.ndarray
    w_speed: jnp.ndarray
    alpha_des: jnp.ndarray
    terrain: jnp.ndarray
    state_low: jnp.ndarray
    state_high: jnp.ndarray
    mutation_std: jnp.ndarray
    lower: jnp.ndarray
    upper: jnp.ndarray
    initial: jnp.ndarray
    n_offspring: int = eqx.field(static=True, default=thesis.GA_OFFSPRING)
    n_test_states: int = eqx.field(static=True, default=3)
    max_generations: int = eqx.field(static=True, default=100)
    window: int = eqx.field(static=True, default=10)
    tolerance: float = eqx.field(static=True, default=1.0)
    n_validation: int = eqx.field(static=True, default=500)
    fall_penalty: float = eqx.field(static=True, default=FALL_PENALTY)

    def __check_init__(self):
        for name in ("n_offspring", "n_test_states", "max_generations", "window",
                     "n_validation"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and v >= 1):
                raise ValueError(f"GAConfig.{name}={v!r}: must be an integer >= 1")
        if not (np.isfinite(self.tolerance) and self.tolerance >= 0):
            raise ValueError(f"GAConfig.tolerance={self.tolerance}: must be finite and >= 0")
        for name in ("w_energy", "w_speed"):
            v = concrete(getattr(self, name))
            if v is not None and not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(f"GAConfig.{name}={v}: cost weight must be finite and >= 0")
        a = concrete(self.alpha_des)
        if a is not None and not np.all((a > 0) & (a < np.pi)):
            raise ValueError(f"GAConfig.alpha_des={a}: must lie in (0, pi) rad")
        lo, hi = concrete(self.state_low), concrete(self.state_high)
        if lo is not None and hi is not None:
            if lo.shape[-1:] != (4,) or hi.shape[-1:] != (4,):
                raise ValueError(f"GAConfig.state_low/state_high: expected [4], got "
                                 f"{lo.shape} and {hi.shape}")
            if np.any(hi < lo):
                raise ValueError(f"GAConfig.state_high={hi} must be >= state_low={lo}")
        for name in ("mutation_std", "lower", "upper", "initial"):
            v = concrete(getattr(self, name))
            if v is not None and v.shape[-1:] != (GENOME_SIZE,):
                raise ValueError(f"GAConfig.{name}: expected [{GENOME_SIZE}] "
                                 f"(P, KP[10], KD[10]), got shape {v.shape}")
        s = concrete(self.mutation_std)
        if s is not None and np.any(s < 0):
            raise ValueError(f"GAConfig.mutation_std={s}: must be >= 0")
        lo, hi = concrete(self.lower), concrete(self.upper)
        if lo is not None and hi is not None and np.any(hi < lo):
            raise ValueError("GAConfig.upper must be >= GAConfig.lower in every entry")

    @classmethod
    def thesis(cls, w_energy: float = 5.0, w_speed: float | None = None, **static) -> GAConfig:
        """Table 3.1 rates/bounds/initial values and the Table 3.2 box, converted to SI.

        ``w_speed`` defaults to ``WEIGHT_SUM - w_energy`` (Eq. 3.11). ``static`` overrides the
        static fields (n_offspring, n_test_states, max_generations, ...).
        """
        if w_speed is None:
            w_speed = WEIGHT_SUM - w_energy
        box = thesis.GA_STATE_BOX_THESIS_UNITS
        low = thesis.state_si([box["x1_m"][0], box["x2_m"][0], box["x3_degps"][0],
                               box["x4_degps"][0]])
        high = thesis.state_si([box["x1_m"][1], box["x2_m"][1], box["x3_degps"][1],
                                box["x4_degps"][1]])

        def genome(group: dict, gain_si: bool) -> np.ndarray:
            f = thesis.PER_DEG_TO_SI if gain_si else 1.0
            return np.concatenate([[group["impulse"]], [group["kp"] * f] * NUM_SECTORS,
                                   [group["kd"] * f] * NUM_SECTORS]).astype(np.float64)

        lower = {k: v[0] for k, v in thesis.GA_BOUNDS.items()}
        upper = {k: v[1] for k, v in thesis.GA_BOUNDS.items()}
        return cls(w_energy=jnp.asarray(w_energy, jnp.float64),
                   w_speed=jnp.asarray(w_speed, jnp.float64),
                   alpha_des=jnp.asarray(box["alpha_des_deg"] * thesis.DEG),
                   terrain=jnp.asarray(box["terrain_m"], jnp.float64),
                   state_low=jnp.asarray(low), state_high=jnp.asarray(high),
                   mutation_std=jnp.asarray(genome(thesis.GA_MUTATION_STD, True)),
                   lower=jnp.asarray(genome(lower, True)),
                   upper=jnp.asarray(genome(upper, True)),
                   initial=jnp.asarray(genome(thesis.GA_INITIAL, True)), **static)

    @classmethod
    def appendix(cls, w_energy: float = 5.0, w_speed: float | None = None,
                 **static) -> GAConfig:
        """The appendix GA code's settings (digest §6): fall penalty 150, w_E + w_S = 11, one
        test state per generation and an initial impulse of 1 N·s; the rest as :meth:`thesis`.
        Pair with ``ModelParams(mechanics="appendix")`` for the appendix's mechanics."""
        if w_speed is None:
            w_speed = APPENDIX_WEIGHT_SUM - w_energy
        static = {"fall_penalty": APPENDIX_FALL_PENALTY, "n_test_states": 1, **static}
        base = cls.thesis(w_energy, w_speed, **static)
        return eqx.tree_at(lambda c: c.initial, base,
                           base.initial.at[IMPULSE_INDEX].set(APPENDIX_INITIAL_IMPULSE))


class ValidationStats(eqx.Module):
    """The winner on ``n_validation`` states from the box. Statistics are over the steps that
    did not fail (0 where all failed); ``validated`` is True only if none failed.

    speed [m/s], energy [J], sct (M = total mass) and sct_thesis_3g (the appendix's 3·g):
    each as mean, median, std (``*_mean``, ``*_median``, ``*_std``).
    """

    n_failed: jnp.ndarray
    validated: jnp.ndarray
    speed_mean: jnp.ndarray
    speed_median: jnp.ndarray
    speed_std: jnp.ndarray
    energy_mean: jnp.ndarray
    energy_median: jnp.ndarray
    energy_std: jnp.ndarray
    sct_mean: jnp.ndarray
    sct_median: jnp.ndarray
    sct_std: jnp.ndarray
    sct_thesis_3g_mean: jnp.ndarray
    sct_thesis_3g_median: jnp.ndarray
    sct_thesis_3g_std: jnp.ndarray


class GAResult(eqx.Module):
    """One run. G = config.max_generations.

    best_cost [G]: the generation's best (lowest) mean cost; best_genome [G, 21]: that child
    (the next parent); best_speed/best_energy/best_failed_fraction [G]: its mean speed [m/s],
    energy [J] and fraction of failed test steps; generation_valid [G]: generations actually
    run (entries after the stop repeat the last valid one). n_generations: generations run;
    converged: whether the rule fired (False = hit the cap); genome [21]: the winner;
    validation: :class:`ValidationStats`; updates: integration updates the run's steps
    needed, validation included (throughput accounting).
    """

    best_cost: jnp.ndarray
    best_genome: jnp.ndarray
    best_speed: jnp.ndarray
    best_energy: jnp.ndarray
    best_failed_fraction: jnp.ndarray
    generation_valid: jnp.ndarray
    n_generations: jnp.ndarray
    converged: jnp.ndarray
    genome: jnp.ndarray
    validation: ValidationStats
    updates: jnp.ndarray


# ---------------------------------------------------------------------------------------------
# Pieces (each for one example; vmapped at the call sites)


def genome_to_action(genome, alpha_des, sector_bounds=thesis.SECTOR_BOUNDS) -> Action:
    """Genome [..., 21] (SI) -> Action with the same batch shape."""
    genome = jnp.asarray(genome)
    batch = genome.shape[:-1]
    sb = jnp.asarray(sector_bounds, dtype=genome.dtype)
    return Action(alpha_des=jnp.broadcast_to(jnp.asarray(alpha_des, genome.dtype), batch),
                  impulse=genome[..., IMPULSE_INDEX], kp=genome[..., KP_SLICE],
                  kd=genome[..., KD_SLICE], sector_bounds=jnp.broadcast_to(sb, batch + sb.shape))


def mutate(key, parent, mutation_std, lower, upper, n_offspring: int):
    """``n_offspring`` children [n, 21] = clip(parent + std * N(0, 1), lower, upper)."""
    noise = jax.random.normal(key, (n_offspring, parent.shape[-1]), dtype=parent.dtype)
    return jnp.clip(parent + noise * mutation_std, lower, upper)


def sample_states(key, low, high, n: int):
    """``n`` states [n, 4] uniform in the box [low, high] (SI)."""
    return jax.random.uniform(key, (n, low.shape[-1]), dtype=low.dtype, minval=low, maxval=high)


def step_failed(fallen, convergence_height, terrain):
    """A GA step fails if it fell or the controller converged below the terrain (§3)."""
    return fallen | (convergence_height < terrain)


def ga_cost(fallen, convergence_height, max_backward_rate, energy, speed, terrain,
            w_energy, w_speed, fall_penalty=FALL_PENALTY):
    """Eq. 3.3-3.11 for one step (elementwise; all SI inputs).

    C = 5 exp(-25 (h_c - delta)) + 10 exp(0.25 v_back) + (fall_penalty if failed else
    w_E E + w_S / S), with v_back = max backward stance rate in deg/s, E in J, S in m/s.
    A failed step (fallen, or h_c < delta) pays the penalty in place of the energy and speed
    terms (which are undefined for a fall: S = 0), as the appendix does.
    """
    failed = step_failed(fallen, convergence_height, terrain)
    v_back_degps = max_backward_rate / thesis.DEG
    c_tf = TRIP_COEFF * jnp.exp(jnp.minimum(-TRIP_RATE_PER_M * (convergence_height - terrain),
                                            COST_EXPONENT_CAP))
    c_fb = BACK_COEFF * jnp.exp(jnp.minimum(BACK_RATE_PER_DEGPS * v_back_degps,
                                            COST_EXPONENT_CAP))
    safe_speed = jnp.where(failed | (speed <= 0), 1.0, speed)
    c_es = w_energy * energy + w_speed / safe_speed
    return c_tf + c_fb + jnp.where(failed, fall_penalty, c_es)


def is_converged(costs, g, window: int, tolerance: float):
    """Convergence rule at generation ``g`` (0-based) of the best-cost history ``costs`` [G]:
    |costs[g] - costs[g - j]| <= tolerance for every j = 1..window (needs g >= window)."""
    j = jnp.arange(1, window + 1)
    idx = g - j
    prev = costs[jnp.clip(idx, 0, costs.shape[0] - 1)]
    ok = (idx >= 0) & (jnp.abs(costs[g] - prev) <= tolerance)
    return jnp.all(ok)


def first_convergence(costs, window: int = 10, tolerance: float = 1.0) -> int:
    """First generation (0-based) at which the rule fires on a cost sequence [G]; -1 if never."""
    costs = jnp.asarray(costs)
    flags = jax.vmap(lambda g: is_converged(costs, g, window, tolerance))(
        jnp.arange(costs.shape[0]))
    flags = np.asarray(flags)
    return int(np.argmax(flags)) if flags.any() else -1


class _Carry(eqx.Module):
    """One run's generation-loop state (leading [R] axis when batched). G = max_generations.

    g: generations run so far; parent [21]: current parent genome (SI); done / converged: the
    rule fired; cost/genome/speed/energy/failed [G] (+[21]): per-generation records of the
    best child (best mean cost, its genome, mean speed [m/s], mean energy [J], failed
    fraction); valid [G]: generations actually run; updates: integration updates simulated.
    """

    g: jnp.ndarray
    parent: jnp.ndarray
    done: jnp.ndarray
    converged: jnp.ndarray
    cost: jnp.ndarray
    genome: jnp.ndarray
    speed: jnp.ndarray
    energy: jnp.ndarray
    failed: jnp.ndarray
    valid: jnp.ndarray
    updates: jnp.ndarray


def _init_carry(config: GAConfig) -> _Carry:
    G, dtype = config.max_generations, config.initial.dtype
    parent0 = jnp.clip(config.initial, config.lower, config.upper)
    return _Carry(g=jnp.zeros((), jnp.int32), parent=parent0, done=jnp.zeros((), bool),
                  converged=jnp.zeros((), bool), cost=jnp.full((G,), jnp.inf, dtype),
                  genome=jnp.broadcast_to(parent0, (G, GENOME_SIZE)),
                  speed=jnp.zeros((G,), dtype), energy=jnp.zeros((G,), dtype),
                  failed=jnp.zeros((G,), dtype), valid=jnp.zeros((G,), bool),
                  updates=jnp.zeros((), jnp.int64 if dtype == jnp.float64 else jnp.int32))


def _generation_inputs(key, c: _Carry, config: GAConfig):
    """Generation ``c.g``'s children [O, 21] and test states [N, 4] (fold_in(key, g))."""
    k_mut, k_state = jax.random.split(jax.random.fold_in(key, c.g))
    children = mutate(k_mut, c.parent, config.mutation_std, config.lower, config.upper,
                      config.n_offspring)
    states = sample_states(k_state, config.state_low, config.state_high, config.n_test_states)
    return children, states


def _scores(out: StepOutcome, config: GAConfig):
    """(cost, failed, speed, energy, distance) of step outcomes with one height (any batch
    shape of ``out``'s leading axes; ``config`` leaves broadcast against it)."""
    dist, dur = out.distance[..., 0], out.duration[..., 0]
    spd = speed_fn(dist, dur)
    h_c = out.convergence_height
    if h_c.ndim == out.fallen.ndim:  # per height (the appendix's GOA variants): one height
        h_c = h_c[..., 0]
    cost = ga_cost(out.fallen[..., 0], h_c, out.max_backward_rate[..., 0],
                   out.energy[..., 0], spd, config.terrain, config.w_energy, config.w_speed,
                   config.fall_penalty)
    failed = step_failed(out.fallen[..., 0], h_c, config.terrain)
    return cost, failed, spd, out.energy[..., 0], dist


def _next_generation(c: _Carry, children, cost, failed, spd, energy, updates,
                     config: GAConfig) -> _Carry:
    """Select the best child of [O] (scores [O, N]) and record generation ``c.g``."""
    g, dtype = c.g, c.cost.dtype
    mean_cost = jnp.mean(cost, axis=1)
    best = jnp.argmin(mean_cost)
    costs = c.cost.at[g].set(mean_cost[best])
    conv = is_converged(costs, g, config.window, config.tolerance)
    return _Carry(g=g + 1, parent=children[best], done=conv, converged=conv, cost=costs,
                  genome=c.genome.at[g].set(children[best]),
                  speed=c.speed.at[g].set(jnp.mean(spd[best])),
                  energy=c.energy.at[g].set(jnp.mean(energy[best])),
                  failed=c.failed.at[g].set(jnp.mean(failed[best].astype(dtype))),
                  valid=c.valid.at[g].set(True), updates=c.updates + updates)


def _validation_stats(params, failed, spd, energy, dist) -> ValidationStats:
    """Statistics of the winner's validation steps (each [V])."""
    keep = ~failed
    s_tot = sct_fn(energy, jnp.where(keep, dist, 1.0), params, "total_mass")
    s_3g = sct_fn(energy, jnp.where(keep, dist, 1.0), params, "thesis_3g")
    sm, smed, ss = _masked_stats(spd, keep)
    em, emed, es = _masked_stats(energy, keep)
    cm, cmed, cs = _masked_stats(s_tot, keep)
    tm, tmed, ts = _masked_stats(s_3g, keep)
    n_failed = jnp.sum(failed)
    return ValidationStats(n_failed=n_failed, validated=n_failed == 0,
                           speed_mean=sm, speed_median=smed, speed_std=ss,
                           energy_mean=em, energy_median=emed, energy_std=es,
                           sct_mean=cm, sct_median=cmed, sct_std=cs,
                           sct_thesis_3g_mean=tm, sct_thesis_3g_median=tmed,
                           sct_thesis_3g_std=ts)


def _result(c: _Carry, stats: ValidationStats, val_updates) -> GAResult:
    """GAResult of one finished run (history padded with the last valid generation)."""
    G = c.cost.shape[0]
    n = c.g
    last = jnp.maximum(n - 1, 0)
    gens = jnp.arange(G)

    def pad(arr):
        mask = (gens < n).reshape((G,) + (1,) * (arr.ndim - 1))
        return jnp.where(mask, arr, arr[last])

    return GAResult(best_cost=pad(c.cost), best_genome=pad(c.genome),
                    best_speed=pad(c.speed), best_energy=pad(c.energy),
                    best_failed_fraction=pad(c.failed), generation_valid=c.valid,
                    n_generations=n, converged=c.converged, genome=c.parent,
                    validation=stats, updates=c.updates + val_updates)


def _masked_stats(values, keep):
    """(mean, median, std) of ``values`` [n] over ``keep``; 0 where nothing is kept."""
    v = jnp.where(keep, values, jnp.nan)
    any_kept = jnp.any(keep)
    safe = jnp.where(any_kept, v, 0.0)
    stats = (jnp.nanmean(safe), jnp.nanmedian(safe), jnp.nanstd(safe))
    return tuple(jnp.where(any_kept, s, 0.0) for s in stats)


# ---------------------------------------------------------------------------------------------
# The per-example core (vmap it): every step through a vmapped step_unchecked


def _outcomes(params, genomes, states, config: GAConfig):
    """All children [O] x states [N] in one vmapped step: -> (cost, failed, speed, energy,
    distance, updates) each [O, N]."""
    actions = genome_to_action(genomes, config.alpha_des)
    heights = jnp.reshape(config.terrain, (1,)).astype(genomes.dtype)

    def one(action, x):
        out = step_unchecked(params, x, action, heights, track_convergence=True)
        return _scores(out, config) + (out.updates,)

    per_state = jax.vmap(one, in_axes=(None, 0))
    return jax.vmap(per_state, in_axes=(0, None))(actions, states)


def validate(key, params: ModelParams, genome, config: GAConfig) -> ValidationStats:
    """The genome on ``config.n_validation`` states drawn uniformly from the box."""
    states = sample_states(key, config.state_low, config.state_high, config.n_validation)
    _, failed, spd, energy, dist, _ = _outcomes(params, genome[None, :], states, config)
    return _validation_stats(params, failed[0], spd[0], energy[0], dist[0])


def run_ga_unchecked(key, params: ModelParams, config: GAConfig) -> GAResult:
    """Per-example traced core (vmap it over keys and/or config leaves, terrain included).

    Every generation is one ``vmap`` of :func:`~compassgait.step.step_unchecked` over
    children x states, which waits for its slowest step; :func:`run_ga` / :func:`run_many` /
    :func:`sweep` run the same algorithm through the pooled evaluator instead (identical
    results, tested) and are much faster.
    """
    def body(c):
        children, states = _generation_inputs(key, c, config)
        cost, failed, spd, energy, _, upd = _outcomes(params, children, states, config)
        return _next_generation(c, children, cost, failed, spd, energy,
                                jnp.sum(upd, dtype=c.updates.dtype), config)

    c = jax.lax.while_loop(lambda c: (c.g < config.max_generations) & ~c.done, body,
                           _init_carry(config))
    states = sample_states(jax.random.fold_in(key, VALIDATION_STREAM), config.state_low,
                           config.state_high, config.n_validation)
    _, failed, spd, energy, dist, upd = _outcomes(params, c.parent[None, :], states, config)
    stats = _validation_stats(params, failed[0], spd[0], energy[0], dist[0])
    return _result(c, stats, jnp.sum(upd, dtype=c.updates.dtype))


# ---------------------------------------------------------------------------------------------
# The pooled driver: R runs, each generation's steps through compassgait.batch's lane pool


def _pooled_outcomes(params, genomes, states, valid, configs: GAConfig, *, n_devices: int,
                     pool: int, refill_every: int):
    """Runs [R] x children [C] x states [N] through the lane pool; runs with ``valid[r]``
    False are skipped (their outputs are garbage). genomes [R, C, 21], states [R, N, 4];
    configs leaves carry the [R] axis. Returns (cost, failed, speed, energy, distance,
    updates), each [R, C, N]."""
    R, C = genomes.shape[:2]
    N = states.shape[1]
    actions = genome_to_action(genomes, configs.alpha_des[:, None])
    actions = jax.tree_util.tree_map(
        lambda a: jnp.broadcast_to(a[:, :, None], (R, C, N) + a.shape[2:]).reshape(
            (R * C * N,) + a.shape[2:]), actions)
    xs = jnp.broadcast_to(states[:, None], (R, C, N, states.shape[-1])).reshape(R * C * N, -1)
    item_valid = jnp.broadcast_to(valid[:, None], (R, C * N)).reshape(-1)
    heights = jnp.reshape(configs.terrain[0], (1,)).astype(genomes.dtype)
    out = pooled_steps(params, xs, actions, heights, item_valid, n_devices=n_devices,
                       pool=pool, refill_every=refill_every, track_convergence=True)
    out = jax.tree_util.tree_map(lambda a: a.reshape((R, C, N) + a.shape[1:]), out)
    per_run = jax.tree_util.tree_map(lambda a: a.reshape(a.shape + (1, 1)), configs)
    return _scores(out, per_run) + (out.updates,)


def run_many_unchecked(keys, params: ModelParams, configs: GAConfig, *,
                       n_devices: int = 1, pool: int = DEFAULT_POOL,
                       refill_every: int = DEFAULT_REFILL_EVERY) -> GAResult:
    """Traced pooled core: R runs (``keys`` [R], ``configs`` leaves with a leading [R] axis,
    one terrain height shared by all runs) in one generation loop.

    Each iteration advances every unfinished run by one generation; all their children x
    test states go through one pooled evaluation (:func:`compassgait.batch.pooled_steps`),
    in which every lane takes the next step as soon as its previous one ends, split over
    ``n_devices`` devices. Finished runs are frozen (as ``vmap`` of :func:`run_ga_unchecked`
    does) and cost nothing. Bit-identical to ``vmap(run_ga_unchecked)`` for the same keys.
    """
    R = keys.shape[0]
    G = configs.max_generations
    kw = dict(n_devices=n_devices, pool=pool, refill_every=refill_every)
    c0 = jax.vmap(_init_carry)(configs)

    def body(c):
        active = (c.g < G) & ~c.done
        children, states = jax.vmap(_generation_inputs)(keys, c, configs)
        cost, failed, spd, energy, _, upd = _pooled_outcomes(
            params, children, states, active, configs, **kw)
        new = jax.vmap(lambda cc, ch, a, b, s, e, u, cf: _next_generation(
            cc, ch, a, b, s, e, jnp.sum(u, dtype=cc.updates.dtype), cf))(
            c, children, cost, failed, spd, energy, upd, configs)
        return jax.tree_util.tree_map(
            lambda n, o: jnp.where(active.reshape((R,) + (1,) * (n.ndim - 1)), n, o), new, c)

    c = jax.lax.while_loop(lambda c: jnp.any((c.g < G) & ~c.done), body, c0)
    states = jax.vmap(lambda k, cf: sample_states(
        jax.random.fold_in(k, VALIDATION_STREAM), cf.state_low, cf.state_high,
        cf.n_validation))(keys, configs)
    _, failed, spd, energy, dist, upd = _pooled_outcomes(
        params, c.parent[:, None, :], states, jnp.ones((R,), bool), configs, **kw)
    stats = jax.vmap(lambda f, s, e, d: _validation_stats(params, f, s, e, d))(
        failed[:, 0], spd[:, 0], energy[:, 0], dist[:, 0])
    val_updates = jnp.sum(upd[:, 0], axis=-1, dtype=c.updates.dtype)
    return jax.vmap(_result)(c, stats, val_updates)


@functools.partial(jax.jit, static_argnames=("n_devices", "pool", "refill_every"))
def _run_many_jit(keys, params, configs, n_devices, pool, refill_every):
    return run_many_unchecked(keys, params, configs, n_devices=n_devices, pool=pool,
                              refill_every=refill_every)


def _n_devices(devices: int | None) -> int:
    n_all = len(jax.devices())
    n = n_all if devices is None else int(devices)
    if not 1 <= n <= n_all:
        raise ValueError(f"devices={devices}: must lie in [1, {n_all}]")
    return n


def run_ga(key, params: ModelParams, config: GAConfig, *, devices: int | None = None
           ) -> GAResult:
    """One GA run to convergence (or ``max_generations``) plus validation. Pure and jitted.

    Each generation's children x test states go through the pooled evaluator, split over
    ``devices`` local devices (default: all). Same result as :func:`run_ga_unchecked`.
    """
    out = _run_many_jit(jnp.asarray(key)[None], params,
                        jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], config),
                        _n_devices(devices), DEFAULT_POOL, DEFAULT_REFILL_EVERY)
    return jax.tree_util.tree_map(lambda x: x[0], out)


def stack_configs(config: GAConfig, w_energy, w_speed) -> GAConfig:
    """``config`` with a leading batch axis [R] on every leaf, weights set per run."""
    w_energy = jnp.asarray(w_energy, jnp.float64).reshape(-1)
    w_speed = jnp.asarray(w_speed, jnp.float64).reshape(-1)
    if w_energy.shape != w_speed.shape:
        raise ValueError(f"w_energy {w_energy.shape} and w_speed {w_speed.shape} must match")
    r = w_energy.shape[0]
    stacked = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (r,) + jnp.shape(x)), config)
    return eqx.tree_at(lambda c: (c.w_energy, c.w_speed), stacked, (w_energy, w_speed))


def run_many(keys, params: ModelParams, w_energy, w_speed, config: GAConfig, *,
             devices: int | None = None) -> GAResult:
    """R runs in one pooled call: run r uses ``keys[r]``, ``w_energy[r]``, ``w_speed[r]``.

    Every field of the result gains a leading axis [R]. Each run's history equals
    :func:`run_ga` with the same key and weights (runs do not interact).
    """
    keys = jnp.asarray(keys)
    configs = stack_configs(config, w_energy, w_speed)
    if keys.ndim < 1 or keys.shape[0] != configs.w_energy.shape[0]:
        raise ValueError(f"keys: expected {configs.w_energy.shape[0]} keys (one per run), "
                         f"got shape {keys.shape}")
    return _run_many_jit(keys, params, configs, _n_devices(devices), DEFAULT_POOL,
                         DEFAULT_REFILL_EVERY)


@functools.partial(jax.jit, static_argnames=("n_devices", "pool", "refill_every"))
def _run_models_jit(keys, params, configs, n_devices, pool, refill_every):
    def one_model(p):
        return run_many_unchecked(keys, p, configs, n_devices=n_devices, pool=pool,
                                  refill_every=refill_every)

    return jax.lax.map(one_model, params)


def run_models(keys, params: ModelParams, w_energy, w_speed, config: GAConfig, *,
               devices: int | None = None) -> GAResult:
    """The same R runs for each of P models, in one jitted call through the pool.

    ``params`` is a stacked ModelParams [P] (:func:`~compassgait.model.params.stack_params`);
    ``keys`` [R], ``w_energy`` [R], ``w_speed`` [R] as in :func:`run_many`. The models go one
    after another (``lax.map``), and each model's R runs fill the pool together, so the call
    costs about the sum of P :func:`run_many` calls without P compiles or P host round trips
    (a ``vmap`` over models would make every generation wait for the slowest model).
    Every field of the result gains leading axes [P, R]; model p's runs equal
    :func:`run_many` with ``params[p]``.
    """
    keys = jnp.asarray(keys)
    configs = stack_configs(config, w_energy, w_speed)
    if keys.ndim < 1 or keys.shape[0] != configs.w_energy.shape[0]:
        raise ValueError(f"keys: expected {configs.w_energy.shape[0]} keys (one per run), "
                         f"got shape {keys.shape}")
    leaves = jax.tree_util.tree_leaves(params)
    if not leaves or any(jnp.ndim(x) < 1 for x in leaves) or len(
            {jnp.shape(x)[0] for x in leaves}) != 1:
        raise ValueError("params: expected a stacked ModelParams [P] (stack_params), with one "
                         "leading model axis on every array field")
    return _run_models_jit(keys, params, configs, _n_devices(devices), DEFAULT_POOL,
                           DEFAULT_REFILL_EVERY)


def sweep_weights(ratio_max: float = 10.0, ratio_min: float = 1.0 / 43.0, n_ratios: int = 11,
                  weight_sum: float = WEIGHT_SUM) -> tuple[np.ndarray, np.ndarray]:
    """Energy:speed weight ratios log-spaced from ``ratio_max`` to ``ratio_min`` (§3: 10:1 to
    1:43), returned as (w_energy [n], w_speed [n]) with w_E + w_S = ``weight_sum``."""
    if not (ratio_max > 0 and ratio_min > 0):
        raise ValueError(f"ratio_max={ratio_max}, ratio_min={ratio_min}: must be > 0")
    if n_ratios < 1:
        raise ValueError(f"n_ratios={n_ratios}: must be >= 1")
    r = np.geomspace(ratio_max, ratio_min, n_ratios)
    return weight_sum * r / (1 + r), weight_sum / (1 + r)


def sweep(key, params: ModelParams, config: GAConfig, w_energy, w_speed, n_seeds: int, *,
          devices: int | None = None) -> tuple[GAResult, np.ndarray, np.ndarray]:
    """The §3 data-collection sweep in one call: every weight pair x ``n_seeds`` seeds.

    Returns (results with leading axis [R = n_weights * n_seeds] (weight major, seed minor),
    w_energy [R], w_speed [R]).
    """
    w_energy = np.asarray(w_energy, np.float64).reshape(-1)
    w_speed = np.asarray(w_speed, np.float64).reshape(-1)
    if n_seeds < 1:
        raise ValueError(f"n_seeds={n_seeds}: must be >= 1")
    we = np.repeat(w_energy, n_seeds)
    ws = np.repeat(w_speed, n_seeds)
    keys = jax.random.split(key, we.shape[0])
    return run_many(keys, params, we, ws, config, devices=devices), we, ws


def genome_thesis_units(genome) -> dict:
    """Genome [..., 21] SI -> {'impulse' N·s, 'kp' N·m/deg, 'kd' N·m·s/deg} (for reports)."""
    g = np.asarray(genome)
    return {"impulse": g[..., IMPULSE_INDEX], "kp": g[..., KP_SLICE] / thesis.PER_DEG_TO_SI,
            "kd": g[..., KD_SLICE] / thesis.PER_DEG_TO_SI}


__all__ = [
    "APPENDIX_FALL_PENALTY", "APPENDIX_INITIAL_IMPULSE", "APPENDIX_WEIGHT_SUM", "BACK_COEFF",
    "BACK_RATE_PER_DEGPS", "COST_EXPONENT_CAP", "FALL_PENALTY", "GAConfig", "GAResult",
    "GENOME_NAMES", "GENOME_SIZE", "IMPULSE_INDEX", "KD_SLICE", "KP_SLICE", "NUM_SECTORS",
    "TRIP_COEFF", "TRIP_RATE_PER_M", "VALIDATION_STREAM", "ValidationStats", "WEIGHT_SUM",
    "first_convergence", "ga_cost", "genome_thesis_units", "genome_to_action", "is_converged",
    "mutate", "run_ga", "run_ga_unchecked", "run_many", "run_many_unchecked", "run_models",
    "sample_states", "stack_configs", "step_failed", "sweep", "sweep_weights", "validate",
]
