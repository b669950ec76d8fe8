"""The heuristic tuners' metric (Eq. 4.4, appendix ``GetHeuristicFitness.m``) and its crop
rule: over the longest run of consecutive non-failing points of a tradeoff curve,
``P = mean(SCT) - 2.0 (S_max - S_min)``, with the bounds cropped to that run."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

NUM_CURVE_POINTS = 10
"""Weights per tradeoff curve (w = linspace(0, 1, 10))."""
SPEED_RANGE_COEFF = 2.0
"""The 2.0 of Eq. 4.4 [SCT per m/s]."""
NO_CURVE_SCT = 10.0
"""Metric of a curve with no non-failing point (the appendix's sct_mean = 10, range 0)."""


def curve_weights(n: int = NUM_CURVE_POINTS) -> np.ndarray:
    """w = linspace(0, 1, n)."""
    if n < 1:
        raise ValueError(f"n={n}: need at least one curve point")
    return np.linspace(0.0, 1.0, n)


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


__all__ = ["Metric", "NO_CURVE_SCT", "NUM_CURVE_POINTS", "SPEED_RANGE_COEFF", "crop_bounds",
           "curve_weights", "longest_run", "tradeoff_metric"]
