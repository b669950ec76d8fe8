"""Beyond the thesis: gradient tuning of the heuristic bounds (optax Adam on a smoothed
metric, forward-mode derivatives through the swing's ``lax.while_loop``)."""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from compassgait import thesis
from compassgait.control.heuristic import (
    RAMPED_KD_SI,
    RAMPED_KP_SI,
    check_bounds,
)
from compassgait.metrics import sct_mass_kg
from compassgait.model.params import ModelParams
from compassgait.optimize.curves import heuristic_curves
from compassgait.optimize.metric import (
    NO_CURVE_SCT,
    SPEED_RANGE_COEFF,
    curve_weights,
    tradeoff_metric,
)

SOFT_SPEED_TEMPERATURE = 0.01
"""Temperature [m/s] of the log-sum-exp soft max/min speed in the smoothed metric."""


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
    exact, c = heuristic_curves(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base,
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


def gradient_tune(params: ModelParams, x, alpha_des, terrain, *,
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


__all__ = ["GradientResult", "SOFT_SPEED_TEMPERATURE", "gradient_tune", "smoothed_metric",
           "soft_max"]
