"""Tuning the six heuristic bounds (thesis §4 "Heuristic Parameter Tuning", digest §4).

Tradeoff curve: the heuristic (Eq. 4.1-4.3) at ``w = linspace(0, 1, 10)``, each tested for one
step from a single state/step size/terrain height (Tables 4.1, 4.3, 6.1).
Metric (Eq. 4.4, appendix ``GetHeuristicFitness.m``): over the longest run of consecutive
non-failing points (first one on ties),

    P = mean(SCT) - 2.0 (S_max - S_min),

and the bounds are cropped to that run (each pair becomes the pair's interpolants at the run's
first and last w). With no non-failing point, P = :data:`NO_CURVE_SCT` and the bounds are kept.

Two tuners:

* :func:`descend` -- the thesis's 64-probe "diagonal" descent: from the current bounds try all
  2^6 sign combinations of the Table 4.2 deltas, move to the best probe's cropped bounds, stop
  when that point was visited before (or after ``max_iterations``). One iteration = 64 probes
  x 10 weights = 640 steps in a single vmapped call.
* :func:`gradient_tune` -- beyond the thesis: optax Adam on a smoothed metric. The step's
  swing is a ``lax.while_loop``, which reverse-mode ``jax.grad`` cannot differentiate, so the
  gradient is taken in forward mode (``jax.jacfwd``: 6 tangents, one batched pass). The
  crossing time is made continuous by interpolating the terrain crossing within its sample,
  and max/min speed are replaced by a log-sum-exp soft max/min.

The SCT inside the metric uses the appendix's 3·g normalisation by default
(``normalization="thesis_3g"``), because the coefficient 2.0 was hand-tuned against it;
``"total_mass"`` (M = 6 kg) halves the energy term's weight.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from compassgait import thesis
from compassgait.batch import pooled_steps
from compassgait.control.heuristic import (
    NUM_BOUNDS,
    RAMPED_KD_SI,
    RAMPED_KP_SI,
    check_bounds,
    heuristic_action,
)
from compassgait.metrics import sct_mass_kg
from compassgait.model.kinematics import joint_state_unchecked, swing_foot_position
from compassgait.model.params import ModelParams
from compassgait.step import step_unchecked

NUM_CURVE_POINTS = 10
"""Weights per tradeoff curve (w = linspace(0, 1, 10))."""
SPEED_RANGE_COEFF = 2.0
"""The 2.0 of Eq. 4.4 [SCT per m/s]."""
NO_CURVE_SCT = 10.0
"""Metric of a curve with no non-failing point (the appendix's sct_mean = 10, range 0)."""
SOFT_SPEED_TEMPERATURE = 0.01
"""Temperature [m/s] of the log-sum-exp soft max/min speed in the smoothed metric."""
REVISIT_ATOL = 1e-9
"""Two bound sets closer than this in every entry count as the same point (revisit stop)."""


def curve_weights(n: int = NUM_CURVE_POINTS) -> np.ndarray:
    """w = linspace(0, 1, n)."""
    if n < 1:
        raise ValueError(f"n={n}: need at least one curve point")
    return np.linspace(0.0, 1.0, n)


def probe_signs(n: int = NUM_BOUNDS) -> np.ndarray:
    """All 2^n sign vectors [2^n, n]; probe s has sign +1 on entry j iff bit j of s is set
    (the appendix's ``dec2binvec(s - 1, 6) * 2 - 1``)."""
    s = np.arange(2**n)
    return ((s[:, None] >> np.arange(n)[None, :]) & 1) * 2.0 - 1.0


# ---------------------------------------------------------------------------------------------
# The metric and the crop rule


def longest_run(ok):
    """First longest run of True in ``ok`` [W]: (start, stop, length), stop inclusive;
    (0, W - 1, 0) when there is no True."""
    ok = jnp.asarray(ok, bool)
    w = ok.shape[0]

    def scan_fn(run, o):
        run = jnp.where(o, run + 1, 0)
        return run, run

    _, runs = jax.lax.scan(scan_fn, jnp.zeros((), jnp.int32), ok)
    length = jnp.max(runs)
    stop = jnp.argmax(runs)  # first index reaching the maximum = end of the first longest run
    start = stop - length + 1
    none = length == 0
    return (jnp.where(none, 0, start), jnp.where(none, w - 1, stop), length)


def crop_bounds(bounds, start, stop, weights):
    """Crop each bound pair to the interpolants at weights[start] and weights[stop]."""
    b = jnp.asarray(bounds)
    lo, hi = b[0::2], b[1::2]
    w0, w1 = jnp.asarray(weights)[start], jnp.asarray(weights)[stop]
    new_lo = lo + w0 * (hi - lo)
    new_hi = lo + w1 * (hi - lo)
    return jnp.stack([new_lo, new_hi], axis=-1).reshape(-1)


class Metric(eqx.Module):
    """value: P (Eq. 4.4); start/stop: the run (inclusive indices); length: its length;
    cropped: bounds cropped to it [6]."""

    value: jnp.ndarray
    start: jnp.ndarray
    stop: jnp.ndarray
    length: jnp.ndarray
    cropped: jnp.ndarray


def tradeoff_metric(bounds, speed, sct, fallen, weights,
                    speed_coeff: float = SPEED_RANGE_COEFF) -> Metric:
    """Eq. 4.4 with the crop rule, for one curve (speed, sct, fallen [W])."""
    ok = ~jnp.asarray(fallen, bool)
    start, stop, length = longest_run(ok)
    idx = jnp.arange(ok.shape[0])
    run = (idx >= start) & (idx <= stop) & (length > 0)
    n = jnp.maximum(length, 1)
    mean_sct = jnp.sum(jnp.where(run, sct, 0.0)) / n
    s_max = jnp.max(jnp.where(run, speed, -jnp.inf))
    s_min = jnp.min(jnp.where(run, speed, jnp.inf))
    rng = jnp.where(length > 0, s_max - s_min, 0.0)
    value = jnp.where(length > 0, mean_sct - speed_coeff * rng, NO_CURVE_SCT)
    cropped = jnp.where(length > 0, crop_bounds(bounds, start, stop, weights),
                        jnp.asarray(bounds))
    return Metric(value=value, start=start, stop=stop, length=length, cropped=cropped)


# ---------------------------------------------------------------------------------------------
# Tradeoff curves


class Curve(eqx.Module):
    """One tradeoff curve [W]: speed [m/s], sct (the requested normalisation), sct_total_mass,
    energy [J], fallen."""

    speed: jnp.ndarray
    sct: jnp.ndarray
    sct_total_mass: jnp.ndarray
    energy: jnp.ndarray
    fallen: jnp.ndarray


def _smooth_crossing(params, out, terrain):
    """Sub-sample crossing time and distance: the crossing sample's overshoot below the
    terrain divided by the foot's vertical speed. Returns (distance [m], duration [s])."""
    x = out.next_state[0]
    q, _ = joint_state_unchecked(params, x)
    foot, foot_vel = jax.jvp(
        lambda th: swing_foot_position(params, jnp.concatenate([th, q[2:]])), (q[:2],),
        (q[2:],))
    vy = jnp.minimum(foot_vel[1], -1e-6)  # descending at a crossing; guard the division
    overshoot_t = jnp.clip((foot[1] - terrain) / vy, 0.0, params.dt)
    fallen = out.fallen[0]
    dist = jnp.where(fallen, 0.0, foot[0] - foot_vel[0] * overshoot_t)
    dur = jnp.where(fallen, out.duration[0], out.duration[0] - overshoot_t)
    return dist, dur


def _curve_point(params, mass, out, dist, dur):
    """One curve point from one step on one height (``out`` fields [1])."""
    g = params.gravity
    ok = ~out.fallen[0] & (dist > 0) & (dur > 0)
    safe_d = jnp.where(ok, dist, 1.0)
    spd = jnp.where(ok, safe_d / jnp.where(ok, dur, 1.0), 0.0)
    e = out.energy[0]
    return Curve(speed=spd, sct=jnp.where(ok, e / (mass * g * safe_d), 0.0),
                 sct_total_mass=jnp.where(ok, e / (params.total_mass * g * safe_d), 0.0),
                 energy=e, fallen=~ok)


def curve_points(params: ModelParams, out, normalization: str = "thesis_3g") -> Curve:
    """Curve points [M] from step outcomes on one height (``out`` fields [M, 1], e.g. from
    :func:`compassgait.batch.step_batch`): the same arithmetic as
    :func:`tradeoff_curve_unchecked`'s exact curve, for callers that run the steps through
    the pool themselves."""
    mass = sct_mass_kg(params, normalization)
    return jax.vmap(lambda o: _curve_point(params, mass, o, o.distance[0], o.duration[0]))(out)


def _curves(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base, normalization,
            smooth: bool):
    """Run the W steps once; return (exact Curve, smoothed Curve or None)."""
    mass = sct_mass_kg(params, normalization)
    actions = heuristic_action(bounds, weights, alpha_des, kp_base, kd_base)
    heights = jnp.reshape(jnp.asarray(terrain, jnp.asarray(bounds).dtype), (1,))

    def make(out, dist, dur):
        return _curve_point(params, mass, out, dist, dur)

    def one(action):
        out = step_unchecked(params, x, action, heights, track_convergence=False)
        exact = make(out, out.distance[0], out.duration[0])
        if not smooth:
            return exact, None
        dist, dur = _smooth_crossing(params, out, heights[0])
        return exact, make(out, dist, dur)

    return jax.vmap(one)(actions)


def tradeoff_curve_unchecked(params: ModelParams, bounds, x, alpha_des, terrain, weights,
                             kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI,
                             normalization: str = "thesis_3g", smooth: bool = False) -> Curve:
    """The W heuristic points for one bound set [6] from state ``x`` [4] (one vmapped call).

    ``smooth=True`` returns the sub-sample-interpolated (differentiable) speeds and SCTs.
    """
    exact, smoothed = _curves(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base,
                              normalization, smooth)
    return smoothed if smooth else exact


def _probe_fn(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base,
              normalization, speed_coeff):
    curves = jax.vmap(lambda b: tradeoff_curve_unchecked(
        params, b, x, alpha_des, terrain, weights, kp_base, kd_base, normalization))(bounds)
    metrics = jax.vmap(lambda b, c: tradeoff_metric(b, c.speed, c.sct, c.fallen, weights,
                                                    speed_coeff))(bounds, curves)
    return curves, metrics


_probe_jit = jax.jit(_probe_fn, static_argnames=("normalization", "speed_coeff"))


def _probes_pooled_fn(params, bounds, xs, active, alpha_des, terrain, weights, kp_base,
                      kd_base, normalization, speed_coeff, n_devices):
    """:func:`_probe_fn` at N states at once, with the N x B x W steps through the lane pool
    (same arithmetic per step; each lane takes its next step as soon as its previous one
    ends): bounds [N, B, 6], xs [N, 4], active [N] (False: not stepped, outputs garbage) ->
    (curves [N, B, W], metrics [N, B])."""
    n, n_b, n_w = bounds.shape[0], bounds.shape[1], weights.shape[0]
    acts = jax.vmap(jax.vmap(
        lambda b: heuristic_action(b, weights, alpha_des, kp_base, kd_base)))(bounds)
    acts = jax.tree_util.tree_map(lambda a: a.reshape((n * n_b * n_w,) + a.shape[3:]), acts)
    x_all = jnp.broadcast_to(xs[:, None, None, :], (n, n_b, n_w, xs.shape[-1]))
    valid = jnp.broadcast_to(active[:, None, None], (n, n_b, n_w)).reshape(-1)
    heights = jnp.reshape(terrain.astype(bounds.dtype), (1,))
    out = pooled_steps(params, x_all.reshape(-1, xs.shape[-1]), acts, heights, valid,
                       n_devices=n_devices)
    curves = jax.tree_util.tree_map(lambda a: a.reshape((n, n_b, n_w) + a.shape[1:]),
                                    curve_points(params, out, normalization))
    metrics = jax.vmap(jax.vmap(lambda b, c: tradeoff_metric(b, c.speed, c.sct, c.fallen,
                                                             weights, speed_coeff)))(
        bounds, curves)
    return curves, metrics


_probes_pooled_jit = jax.jit(_probes_pooled_fn,
                             static_argnames=("normalization", "speed_coeff", "n_devices"))


def evaluate_bounds_at_states(params: ModelParams, bounds, states, alpha_des, terrain,
                              weights=None, active=None, kp_base=RAMPED_KP_SI,
                              kd_base=RAMPED_KD_SI, normalization: str = "thesis_3g",
                              speed_coeff: float = SPEED_RANGE_COEFF) -> tuple[Curve, Metric]:
    """Curves and metrics of B bound sets at each of N states, one pooled call of N x B x W
    steps over every local device (:func:`compassgait.batch.pooled_steps`).

    bounds [N, B, 6], states [N, 4] (SI), active [N] bool (default all; states with False
    are not stepped and their rows are unspecified: mask them). Returns (Curve [N, B, W],
    Metric [N, B]); ``evaluate_bounds(..., pooled=True)`` is the N = 1 case.
    """
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    bounds = jnp.asarray(bounds, jnp.float64)
    states = jnp.asarray(states, jnp.float64)
    if bounds.ndim != 3 or bounds.shape[2] != NUM_BOUNDS:
        raise ValueError(f"bounds: expected [N, B, 6], got shape {bounds.shape}")
    if states.shape != (bounds.shape[0], 4):
        raise ValueError(f"states: expected [N, 4] = [{bounds.shape[0]}, 4] (one per bounds "
                         f"row), got shape {states.shape}")
    n = bounds.shape[0]
    active = jnp.ones((n,), bool) if active is None else jnp.asarray(active, bool)
    if active.shape != (n,):
        raise ValueError(f"active: expected bool [N] = [{n}], got shape {active.shape}")
    sct_mass_kg(params, normalization)
    return _probes_pooled_jit(params, bounds, states, active, jnp.asarray(alpha_des),
                              jnp.asarray(terrain, jnp.float64), jnp.asarray(weights),
                              jnp.asarray(kp_base), jnp.asarray(kd_base), normalization,
                              float(speed_coeff), len(jax.devices()))


def evaluate_bounds(params: ModelParams, bounds, x, alpha_des, terrain, weights=None,
                    kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI,
                    normalization: str = "thesis_3g",
                    speed_coeff: float = SPEED_RANGE_COEFF,
                    pooled: bool = False) -> tuple[Curve, Metric]:
    """Curves and metrics of B bound sets [B, 6] in one call of B x W steps.

    ``pooled=False`` (default): one ``vmap`` of the step, which waits for its slowest step.
    ``pooled=True``: the steps go through the lane pool over every local device
    (:func:`compassgait.batch.pooled_steps`), several times faster when swing times differ;
    the same per-step arithmetic, fused differently by XLA (metrics agree to ~1e-15, tested).
    """
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    bounds = jnp.asarray(bounds, jnp.float64)
    if bounds.ndim != 2 or bounds.shape[1] != NUM_BOUNDS:
        raise ValueError(f"bounds: expected [B, 6], got shape {bounds.shape}")
    if pooled:
        out = evaluate_bounds_at_states(params, bounds[None], jnp.asarray(x)[None], alpha_des,
                                        terrain, weights, None, kp_base, kd_base,
                                        normalization, speed_coeff)
        return jax.tree_util.tree_map(lambda a: a[0], out)
    sct_mass_kg(params, normalization)
    args = (params, bounds, jnp.asarray(x, jnp.float64), jnp.asarray(alpha_des),
            jnp.asarray(terrain, jnp.float64), jnp.asarray(weights),
            jnp.asarray(kp_base), jnp.asarray(kd_base))
    return _probe_jit(*args, normalization, float(speed_coeff))


# ---------------------------------------------------------------------------------------------
# The thesis's 64-probe descent


class DescentResult(eqx.Module):
    """bounds: the final point [6]; metric: its probe's P; history_bounds [I + 1, 6] (start
    first), history_metric [I + 1] (the start's own P first, then each move's best probe P);
    iterations: moves made; converged: stopped on a revisit (False = iteration cap);
    steps: steps simulated; wall_s: wall time [s]."""

    bounds: np.ndarray
    metric: float
    history_bounds: np.ndarray
    history_metric: np.ndarray
    iterations: int
    converged: bool
    steps: int
    wall_s: float


APPENDIX_START_BOUNDS = (2.93, 5.6, 0.65, 2.3, 0.66, 1.4)
"""The appendix tuner's start (``GradientDescentHeuristic.m``; docs/fidelity.md)."""
APPENDIX_DELTAS = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05)
"""The appendix tuner's step sizes (instead of Table 4.2's 0.125 x 4, 0.05 x 2)."""
APPENDIX_ITERATIONS = 50
"""The appendix tuner runs a fixed 50 iterations (no revisit stop)."""


class DescentSettings(eqx.Module):
    """Keyword settings of :func:`descend`: ``descend(params, x, alpha, h, **s.kwargs())``.

    :meth:`thesis` is Table 4.2 with the text's revisit stop (capped at 50 iterations, the
    defaults of :func:`descend`); :meth:`appendix` the appendix code's deltas, start and fixed
    50 iterations. The SCT normalisation (3 g) is the same in both.
    """

    start: tuple = eqx.field(static=True, default=thesis.TABLE_4_2_START_BOUNDS)
    deltas: tuple = eqx.field(static=True, default=thesis.TABLE_4_2_DELTAS)
    max_iterations: int = eqx.field(static=True, default=50)
    stop_on_revisit: bool = eqx.field(static=True, default=True)

    @classmethod
    def thesis(cls, **overrides) -> DescentSettings:
        return cls(**overrides)

    @classmethod
    def appendix(cls, **overrides) -> DescentSettings:
        return cls(**{"start": APPENDIX_START_BOUNDS, "deltas": APPENDIX_DELTAS,
                      "max_iterations": APPENDIX_ITERATIONS, "stop_on_revisit": False,
                      **overrides})

    def kwargs(self) -> dict:
        return {"start": self.start, "deltas": self.deltas,
                "max_iterations": self.max_iterations, "stop_on_revisit": self.stop_on_revisit}


def descend(params: ModelParams, x, alpha_des, terrain,
            start=thesis.TABLE_4_2_START_BOUNDS, deltas=thesis.TABLE_4_2_DELTAS,
            kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI, weights=None,
            max_iterations: int = 50, normalization: str = "thesis_3g",
            speed_coeff: float = SPEED_RANGE_COEFF, progress=None,
            stop_on_revisit: bool = True, pooled: bool = False) -> DescentResult:
    """The 64-probe diagonal descent from ``start`` (Table 4.2), stopping on a revisit.

    Probes are clamped at 0 (negative impulse or gain scaling is not an action). ``progress``
    is an optional callable(iteration, metric) for progress display. ``stop_on_revisit=False``
    runs exactly ``max_iterations`` moves (the appendix; see :class:`DescentSettings`).
    ``pooled=True`` evaluates each iteration's probes through the lane pool
    (:func:`evaluate_bounds`).
    """
    check_bounds(start)
    d = np.asarray(deltas, np.float64)
    if d.shape != (NUM_BOUNDS,) or np.any(d <= 0):
        raise ValueError(f"deltas: expected 6 positive step sizes, got {d}")
    if max_iterations < 1:
        raise ValueError(f"max_iterations={max_iterations}: must be >= 1")
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    signs = probe_signs()
    t0 = time.perf_counter()
    current = np.asarray(start, np.float64)
    _, m0 = evaluate_bounds(params, current[None], x, alpha_des, terrain, weights, kp_base,
                            kd_base, normalization, speed_coeff, pooled)
    hist_b, hist_m = [current.copy()], [float(m0.value[0])]
    steps = weights.size
    converged = False
    for it in range(max_iterations):
        probes = np.maximum(current[None, :] + signs * d[None, :], 0.0)
        _, m = evaluate_bounds(params, probes, x, alpha_des, terrain, weights, kp_base,
                               kd_base, normalization, speed_coeff, pooled)
        steps += probes.shape[0] * weights.size
        values = np.asarray(m.value)
        best = int(np.argmin(values))
        new = np.asarray(m.cropped[best])
        hist_b.append(new.copy())
        hist_m.append(float(values[best]))
        if progress is not None:
            progress(it, float(values[best]))
        if stop_on_revisit and any(np.all(np.abs(new - v) <= REVISIT_ATOL)
                                   for v in hist_b[:-1]):
            converged = True
            current = new
            break
        current = new
    return DescentResult(bounds=current, metric=hist_m[-1], history_bounds=np.array(hist_b),
                         history_metric=np.array(hist_m), iterations=len(hist_b) - 1,
                         converged=converged, steps=int(steps),
                         wall_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# Beyond the thesis: gradient tuning of a smoothed metric


def soft_max(values, mask, temperature):
    """Log-sum-exp maximum of ``values`` over ``mask`` (temperature in the values' units)."""
    z = jnp.where(mask, values / temperature, -jnp.inf)
    return temperature * jax.nn.logsumexp(z, where=mask)


def smoothed_metric(params: ModelParams, bounds, x, alpha_des, terrain, weights,
                    kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI, normalization="thesis_3g",
                    speed_coeff=SPEED_RANGE_COEFF, temperature=SOFT_SPEED_TEMPERATURE):
    """Differentiable (forward-mode) surrogate of Eq. 4.4 for one bound set [6].

    Sub-sample crossing times, soft max/min speed over the longest non-failing run (the run
    itself, a discrete choice, is held fixed: no gradient through falls). Returns
    (smoothed P, (exact P, cropped bounds)).
    """
    exact, c = _curves(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base,
                       normalization, smooth=True)
    exact = jax.lax.stop_gradient(exact)
    m = tradeoff_metric(jax.lax.stop_gradient(bounds), exact.speed, exact.sct, exact.fallen,
                        weights, speed_coeff)
    idx = jnp.arange(c.speed.shape[0])
    run = (idx >= m.start) & (idx <= m.stop) & (m.length > 0) & ~c.fallen
    n = jnp.maximum(jnp.sum(run), 1)
    mean_sct = jnp.sum(jnp.where(run, c.sct, 0.0)) / n
    any_ok = jnp.any(run)
    safe_mask = jnp.where(any_ok, run, jnp.ones_like(run))
    rng = soft_max(c.speed, safe_mask, temperature) + soft_max(-c.speed, safe_mask, temperature)
    value = jnp.where(any_ok, mean_sct - speed_coeff * rng, NO_CURVE_SCT)
    return value, (value, m.value, m.cropped)


def _grad_fn(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base, normalization,
             speed_coeff, temperature):
    f = lambda b: smoothed_metric(params, b, x, alpha_des, terrain, weights, kp_base, kd_base,
                                  normalization, speed_coeff, temperature)
    grad, (value, exact, cropped) = jax.jacfwd(f, has_aux=True)(bounds)
    return value, grad, (exact, cropped)


_grad_jit = jax.jit(_grad_fn, static_argnames=("normalization", "speed_coeff", "temperature"))


class GradientResult(eqx.Module):
    """bounds: the best iterate by exact P [6]; metric: its exact P; history_bounds [I + 1, 6],
    history_metric [I + 1] (exact P), history_smoothed [I + 1]; steps: primal steps simulated
    (each also carries 6 forward-mode tangents); wall_s [s]."""

    bounds: np.ndarray
    metric: float
    history_bounds: np.ndarray
    history_metric: np.ndarray
    history_smoothed: np.ndarray
    iterations: int
    steps: int
    wall_s: float


def gradient_tune(params: ModelParams, x, alpha_des, terrain,
                  start=thesis.TABLE_4_2_START_BOUNDS, kp_base=RAMPED_KP_SI,
                  kd_base=RAMPED_KD_SI, weights=None, iterations: int = 40,
                  learning_rate: float = 0.05, normalization: str = "thesis_3g",
                  speed_coeff: float = SPEED_RANGE_COEFF,
                  temperature: float = SOFT_SPEED_TEMPERATURE, crop: bool = True,
                  progress=None) -> GradientResult:
    """Adam on the smoothed metric from ``start``; after each update the bounds are clamped at
    0 and (``crop=True``) cropped to the current longest non-failing run, as the descent does.
    """
    check_bounds(start)
    if iterations < 1:
        raise ValueError(f"iterations={iterations}: must be >= 1")
    if not learning_rate > 0:
        raise ValueError(f"learning_rate={learning_rate}: must be > 0")
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    sct_mass_kg(params, normalization)
    args = (jnp.asarray(x, jnp.float64), jnp.asarray(alpha_des), jnp.asarray(terrain,
            jnp.float64), jnp.asarray(weights), jnp.asarray(kp_base), jnp.asarray(kd_base))
    opt = optax.adam(learning_rate)
    b = jnp.asarray(start, jnp.float64)
    state = opt.init(b)
    t0 = time.perf_counter()
    hist_b, hist_m, hist_s = [], [], []
    for it in range(iterations + 1):
        value, grad, (exact, cropped) = _grad_jit(params, b, *args, normalization,
                                                  float(speed_coeff), float(temperature))
        hist_b.append(np.asarray(b))
        hist_m.append(float(exact))
        hist_s.append(float(value))
        if progress is not None:
            progress(it, float(exact))
        if it == iterations:
            break
        if crop:
            b = cropped
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
        updates, state = opt.update(grad, state, b)
        b = jnp.maximum(optax.apply_updates(b, updates), 0.0)
    hm = np.array(hist_m)
    best = int(np.argmin(hm))
    return GradientResult(bounds=hist_b[best], metric=float(hm[best]),
                          history_bounds=np.array(hist_b), history_metric=hm,
                          history_smoothed=np.array(hist_s), iterations=iterations,
                          steps=int((iterations + 1) * weights.size),
                          wall_s=time.perf_counter() - t0)


__all__ = [
    "APPENDIX_DELTAS", "APPENDIX_ITERATIONS", "APPENDIX_START_BOUNDS", "Curve", "DescentResult",
    "DescentSettings", "GradientResult", "Metric", "crop_bounds", "curve_points", "curve_weights",
    "descend", "evaluate_bounds", "evaluate_bounds_at_states", "gradient_tune", "longest_run",
    "probe_signs", "smoothed_metric", "tradeoff_curve_unchecked", "tradeoff_metric",
]
