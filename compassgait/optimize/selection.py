"""Selection-pressure analysis of GA histories against Gaussian random walks (thesis §4,
Fig. 4.4-4.11).

A parameter mutated by N(0, sigma) each generation with no selection would drift like a
Gaussian random walk. Its drift ``history[t] - history[t0]`` is compared with the percentile
bands (1, 5, 10, 25, 50, 75, 90, 95, 99 %) of ``n_walks`` simulated walks of the same sigma,
and a "stagnation" test counts how many walks stay within a window (0.08 in the thesis) of
their start. Clipping at the GA bounds is not part of the walks (as in the thesis).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

PERCENTILES = (1.0, 5.0, 10.0, 25.0, 50.0, 75.0, 90.0, 95.0, 99.0)
"""The thesis's percentile bands (Fig. 4.4, 4.10, 4.11)."""
N_WALKS = 5000
"""Random walks per mutation rate (§4)."""
STAGNATION_WINDOW = 0.08
"""Window around the start used for the stagnation test (Fig. 4.7) [units of the parameter]."""


def random_walks(key, sigma, n_walks: int = N_WALKS, n_steps: int = 100):
    """``n_walks`` Gaussian random walks [n_walks, n_steps + 1] starting at 0 (column 0)."""
    if n_walks < 1 or n_steps < 1:
        raise ValueError(f"n_walks={n_walks}, n_steps={n_steps}: must be >= 1")
    steps = sigma * jax.random.normal(key, (n_walks, n_steps))
    return jnp.concatenate([jnp.zeros((n_walks, 1), steps.dtype), jnp.cumsum(steps, axis=1)],
                           axis=1)


def percentile_bands(walks, percentiles=PERCENTILES):
    """Percentiles over walks at every step: [P, n_steps + 1]."""
    return jnp.percentile(walks, jnp.asarray(percentiles), axis=0)


def window_fraction(walks, window: float = STAGNATION_WINDOW):
    """Fraction [n_steps + 1] of walks that stayed within ``window`` of their start at every
    step up to and including each step (Fig. 4.7)."""
    if window < 0:
        raise ValueError(f"window={window}: must be >= 0")
    inside = jnp.abs(walks - walks[:, :1]) <= window
    return jnp.mean(jnp.cumprod(inside, axis=1).astype(walks.dtype), axis=0)


def drift(history, start: int = 0):
    """Drift of each parameter from generation ``start``: [G - start, P] = history[t] -
    history[start] for t >= start (history [G, P])."""
    history = jnp.asarray(history)
    if not 0 <= start < history.shape[0]:
        raise ValueError(f"start={start}: must lie in [0, {history.shape[0]})")
    return history[start:] - history[start]


class BandReport(eqx.Module):
    """Which parameters leave the random-walk band over a drift segment.

    above [P], below [P]: drift exceeded the upper (99 %) / fell under the lower (1 %) band at
    some generation; outside [P] = above | below; first_outside [P]: first generation offset
    (from the segment start) where it did, -1 if never; stagnant [P]: stayed within the window
    for the whole segment; p_stagnant [P]: fraction of random walks with that sigma that stay
    within the window that long (small = implausibly stagnant).
    """

    above: jnp.ndarray
    below: jnp.ndarray
    outside: jnp.ndarray
    first_outside: jnp.ndarray
    stagnant: jnp.ndarray
    p_stagnant: jnp.ndarray


def band_report(key, drift_, sigma, low: float = 1.0, high: float = 99.0,
                n_walks: int = N_WALKS, window: float = STAGNATION_WINDOW) -> BandReport:
    """Compare each parameter's drift [T, P] with ``n_walks`` walks of its own sigma [P].

    Uses unit-sigma walks scaled per parameter (the percentiles of a Gaussian walk scale
    linearly with sigma, so this equals simulating each sigma separately). Step 0 (drift 0) is
    never counted as outside.
    """
    drift_ = jnp.asarray(drift_)
    sigma = jnp.broadcast_to(jnp.asarray(sigma, drift_.dtype), drift_.shape[1:])
    if drift_.ndim != 2 or drift_.shape[0] < 1:
        raise ValueError(f"drift: expected [T >= 1, P], got shape {drift_.shape}")
    t = drift_.shape[0]
    steps = max(t - 1, 1)
    unit = random_walks(key, 1.0, n_walks, steps)[:, :t]
    band = jnp.percentile(unit, jnp.asarray([low, high]), axis=0)  # [2, T]
    lo = band[0][:, None] * sigma[None, :]
    hi = band[1][:, None] * sigma[None, :]
    later = (jnp.arange(t) > 0)[:, None]
    above_t = later & (drift_ > hi)
    below_t = later & (drift_ < lo)
    out_t = above_t | below_t
    first = jnp.where(jnp.any(out_t, axis=0), jnp.argmax(out_t, axis=0), -1)
    stagnant = jnp.all(jnp.abs(drift_) <= window, axis=0)

    def p_stag(s):
        inside = jnp.abs(unit * s) <= window
        return jnp.mean(jnp.all(inside, axis=1).astype(drift_.dtype))

    return BandReport(above=jnp.any(above_t, axis=0), below=jnp.any(below_t, axis=0),
                      outside=jnp.any(out_t, axis=0), first_outside=first,
                      stagnant=stagnant, p_stagnant=jax.vmap(p_stag)(sigma))


def analytic_percentile(percentile, n, sigma):
    """Percentile of a Gaussian random walk after n steps: sigma sqrt(n) Phi^{-1}(p / 100)."""
    from scipy.stats import norm

    return sigma * np.sqrt(np.asarray(n, dtype=np.float64)) * norm.ppf(
        np.asarray(percentile, dtype=np.float64) / 100.0)


__all__ = [
    "BandReport", "N_WALKS", "PERCENTILES", "STAGNATION_WINDOW", "analytic_percentile",
    "band_report", "drift", "percentile_bands", "random_walks", "window_fraction",
]
