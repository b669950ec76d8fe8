"""Stochastic terrain: the thesis's 17 discrete heights and distributions over them.

A terrain distribution is a probability vector ``probs [K]`` over heights ``heights [K]`` (m,
relative to the stance foot, constant over one stride; digest §5). The Gaussian roughness of
chapter 5 is binned exactly with the normal CDF (bin edges at midpoints between sorted heights,
outer bins open), probabilities below :data:`PROB_CUTOFF` are dropped and the rest
renormalised; :func:`uniform` and the heavy-tailed :func:`laplace` are binned the same way
(:func:`binned_probs`). Measured terrain enters through :func:`from_samples` (each sample
counted at its nearest height; :func:`read_samples` reads one height per line from a file).
Any other discrete distribution (stairs, hurdles) is accepted through :func:`discrete` after
validation.

``gaussian_probs`` is traceable (``jax.vmap`` it over sigma); ``gaussian`` validates concrete
input first. Sampling takes an explicit PRNG key.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr

from compassgait import thesis
from compassgait._validate import concrete

PROB_CUTOFF = 1e-4
"""Bin probabilities below this are dropped before renormalising (digest §5)."""
SUM_TOL = 1e-9
"""|sum(probs) - 1| allowed for a user-supplied distribution."""
HEIGHT_MATCH_TOL_M = 1e-9
"""How close a requested stair/hurdle height must be to one of the discrete heights [m]."""


def thesis_heights() -> np.ndarray:
    """The 17 terrain heights of Table 5.1 [K=17], metres, in the thesis's (descending) order."""
    return np.array(thesis.TERRAIN_HEIGHTS_M, dtype=np.float64)


def check_heights(heights, name: str = "heights") -> np.ndarray | None:
    """The one terrain-heights validator (used by ``step``, ``step_batch``, tables and terrain).

    Heights must be a non-empty, finite 1-D vector [K] of distinct values (metres). Returns them
    as float64; traced (non-concrete) heights are not checked and give ``None``.
    """
    c = concrete(heights)
    if c is None:
        return None
    h = np.asarray(c, dtype=np.float64)
    if h.ndim != 1 or h.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D vector of terrain heights [K] in "
                         f"metres, got shape {h.shape}")
    if not np.all(np.isfinite(h)):
        raise ValueError(f"{name}: contains NaN or inf")
    if np.unique(h).size != h.size:
        raise ValueError(f"{name}: values must be distinct, got {h.tolist()}")
    return h


def valid_sigma(sigma, mean=0.0):
    """Traceable: whether ``sigma`` [m] (and ``mean`` [m]) are a valid roughness (finite,
    sigma > 0); bool with sigma's shape."""
    sigma = jnp.asarray(sigma)
    return jnp.isfinite(sigma) & (sigma > 0) & jnp.isfinite(jnp.asarray(mean))


def gaussian_probs(sigma, heights, mean=0.0, cutoff: float = PROB_CUTOFF):
    """Traced core of :func:`gaussian` (no checks): probs [K] in the order of ``heights``.

    Bin of height h_i (in sorted order) is [mid_{i-1}, mid_i) with open outer bins; its mass
    is Phi((mid_i - mean)/sigma) - Phi((mid_{i-1} - mean)/sigma). Masses < cutoff -> 0, then
    renormalise.

    Failure is data: for an invalid ``sigma`` (<= 0, NaN or inf; see :func:`valid_sigma`) the
    result is all zeros, which sums to 0 and so is *not* a distribution (no NaN). Concrete
    callers use :func:`gaussian`, which raises ``ValueError`` instead; traced callers that
    cannot validate beforehand check ``valid_sigma(sigma)`` or ``probs.sum() == 1``.
    """
    heights = jnp.asarray(heights)
    ok = valid_sigma(sigma, mean)
    safe_sigma = jnp.where(ok, sigma, 1.0)  # keeps the dead branch (and its gradient) finite
    order = jnp.argsort(heights)
    hs = heights[order]
    mids = 0.5 * (hs[1:] + hs[:-1])
    z = (mids - jnp.where(ok, mean, 0.0)) / safe_sigma
    cdf = jnp.concatenate([jnp.zeros(1, hs.dtype), ndtr(z), jnp.ones(1, hs.dtype)])
    mass_sorted = jnp.diff(cdf)
    mass_sorted = jnp.where(mass_sorted < cutoff, 0.0, mass_sorted)
    mass_sorted = mass_sorted / jnp.sum(mass_sorted)
    mass_sorted = jnp.where(ok, mass_sorted, 0.0)
    return jnp.zeros_like(hs).at[order].set(mass_sorted)


def gaussian(sigma, heights=None, mean: float = 0.0, cutoff: float = PROB_CUTOFF):
    """Exact Gaussian roughness binned on ``heights`` [K] (default: the thesis's 17).

    sigma [m] > 0 (scalar, or a vector [B] -> probs [B, K]); returns float64 probabilities in
    the order of ``heights``. Raises ``ValueError`` for sigma <= 0 or NaN.
    """
    h = thesis_heights() if heights is None else check_heights(heights)
    s = concrete(sigma)
    if s is not None:
        s = np.asarray(s, dtype=np.float64)
        if s.ndim > 1:
            raise ValueError(f"sigma: expected a scalar or a 1-D vector [B], got shape {s.shape}")
        if not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"sigma={s.tolist()}: terrain roughness must be finite and > 0 m")
    if not (np.isfinite(mean)):
        raise ValueError(f"mean={mean}: must be finite (m)")
    if not (0.0 <= cutoff < 1.0 / h.size):
        raise ValueError(f"cutoff={cutoff}: must lie in [0, 1/K={1.0 / h.size:.4g})")
    f = lambda sg: gaussian_probs(sg, jnp.asarray(h), mean, cutoff)
    sig = jnp.asarray(sigma, dtype=jnp.float64)
    return jax.vmap(f)(sig) if sig.ndim == 1 else f(sig)


def _check_family(name: str, value, heights, mean: float, cutoff: float) -> np.ndarray:
    """The shared checks of the parametric families: heights [K], ``name`` > 0 finite (a
    scalar), finite mean, cutoff in [0, 1/K). Returns the heights (float64)."""
    h = thesis_heights() if heights is None else check_heights(heights)
    v = np.asarray(value, dtype=np.float64)
    if v.ndim != 0 or not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name}={value}: must be one finite number > 0 m")
    if not np.isfinite(mean):
        raise ValueError(f"mean={mean}: must be finite (m)")
    if not (0.0 <= cutoff < 1.0 / h.size):
        raise ValueError(f"cutoff={cutoff}: must lie in [0, 1/K={1.0 / h.size:.4g})")
    return h


def binned_probs(cdf, heights, cutoff: float = PROB_CUTOFF):
    """Traceable: the masses [K] of a distribution with CDF ``cdf`` (a function of m) in the
    bins of ``heights`` [K] (edges at the midpoints of the sorted heights, outer bins open, as
    :func:`gaussian_probs`), masses below ``cutoff`` dropped and the rest renormalised; in
    the order of ``heights``."""
    heights = jnp.asarray(heights)
    order = jnp.argsort(heights)
    hs = heights[order]
    mids = 0.5 * (hs[1:] + hs[:-1])
    c = jnp.concatenate([jnp.zeros(1, hs.dtype), cdf(mids), jnp.ones(1, hs.dtype)])
    mass = jnp.diff(c)
    mass = jnp.where(mass < cutoff, 0.0, mass)
    mass = mass / jnp.sum(mass)
    return jnp.zeros_like(hs).at[order].set(mass)


def uniform(half_width_m, heights=None, mean: float = 0.0,
            cutoff: float = PROB_CUTOFF) -> np.ndarray:
    """Uniform terrain on [mean - half_width_m, mean + half_width_m] (m), binned on
    ``heights`` [K] (default the thesis's 17) as :func:`gaussian` bins: bin masses below
    ``cutoff`` dropped, the rest renormalised. Returns probs [K] (float64, order of heights).
    """
    h = _check_family("half_width_m", half_width_m, heights, mean, cutoff)
    w = float(half_width_m)
    cdf = lambda x: jnp.clip((x - mean + w) / (2.0 * w), 0.0, 1.0)
    return np.asarray(binned_probs(cdf, jnp.asarray(h), cutoff), np.float64)


def laplace(scale_m, heights=None, mean: float = 0.0,
            cutoff: float = PROB_CUTOFF) -> np.ndarray:
    """Heavy-tailed (Laplace) terrain: density exp(-|h - mean| / scale_m) / (2 scale_m), so
    the standard deviation is sqrt(2) scale_m; binned on ``heights`` [K] as :func:`gaussian`
    bins (``cutoff`` as there). Returns probs [K] (float64, order of heights)."""
    h = _check_family("scale_m", scale_m, heights, mean, cutoff)
    b = float(scale_m)

    def cdf(x):
        z = (x - mean) / b
        return jnp.where(z < 0, 0.5 * jnp.exp(jnp.minimum(z, 0.0)),
                         1.0 - 0.5 * jnp.exp(-jnp.maximum(z, 0.0)))

    return np.asarray(binned_probs(cdf, jnp.asarray(h), cutoff), np.float64)


def bin_edges(heights=None) -> tuple[np.ndarray, float, float]:
    """(midpoints [K - 1] of the sorted heights, lower outer edge, upper outer edge) [m]: the
    bins :func:`from_samples` counts in. The outer edges lie half the outermost spacing beyond
    the extreme heights, so every bin is the set of values nearest to its height."""
    h = thesis_heights() if heights is None else check_heights(heights)
    if h.size < 2:
        raise ValueError(f"heights: need at least 2 terrain heights to bin samples, got "
                         f"{h.size}")
    hs = np.sort(h)
    mids = 0.5 * (hs[1:] + hs[:-1])
    return mids, hs[0] - 0.5 * (hs[1] - hs[0]), hs[-1] + 0.5 * (hs[-1] - hs[-2])


def from_samples(samples_m, heights=None, clip: bool = False) -> np.ndarray:
    """Terrain you bring: the fraction of ``samples_m`` [N] (measured heights, m) nearest to
    each of ``heights`` [K] (default the thesis's 17). A sample belongs to the height nearest
    to it: bin edges at the midpoints of the sorted heights (as :func:`gaussian` bins; a sample
    on a midpoint goes to the upper bin), and the outer bins end half the outermost spacing
    beyond the extreme heights (:func:`bin_edges`). Samples beyond those edges are refused
    (``ValueError`` saying how many and where) unless ``clip=True`` counts them in the outer
    bins. No cutoff is applied: the result is the empirical distribution. Returns probs [K]
    (float64, in the order of ``heights``).
    """
    h = thesis_heights() if heights is None else check_heights(heights)
    x = np.asarray(samples_m, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"samples_m: expected a non-empty 1-D vector of heights [N] (m), got "
                         f"shape {x.shape}")
    bad = ~np.isfinite(x)
    if bad.any():
        raise ValueError(f"samples_m: {int(bad.sum())} of {x.size} samples are NaN or inf "
                         f"(first at index {int(np.argmax(bad))})")
    mids, lo, hi = bin_edges(h)
    below, above = x < lo, x > hi
    if not clip and (below.any() or above.any()):
        parts = []
        if below.any():
            parts.append(f"{int(below.sum())} below {lo:.6g} m (min {x.min():.6g})")
        if above.any():
            parts.append(f"{int(above.sum())} above {hi:.6g} m (max {x.max():.6g})")
        raise ValueError(f"samples_m: {int(below.sum() + above.sum())} of {x.size} samples "
                         f"lie outside the outer bin edges [{lo:.6g}, {hi:.6g}] m of the "
                         f"heights: {'; '.join(parts)}; pass clip=True to count them in the "
                         "outer bins, or give heights that span them")
    idx_sorted = np.searchsorted(mids, x, side="right")
    counts = np.bincount(idx_sorted, minlength=h.size).astype(np.float64)
    order = np.argsort(h)
    p = np.empty_like(counts)
    p[order] = counts / x.size
    return p


def read_samples(path) -> np.ndarray:
    """Heights [N] (m) from a text file with one height in metres per line (blank lines and
    lines starting with ``#`` are skipped); ``ValueError`` naming the first bad line."""
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"terrain samples file {p} not found")
    values = []
    for i, line in enumerate(p.read_text().splitlines(), start=1):
        t = line.strip()
        if not t or t.startswith("#"):
            continue
        try:
            values.append(float(t))
        except ValueError:
            raise ValueError(f"terrain samples file {p}, line {i}: {t[:40]!r} is not a number "
                             "(one height in metres per line)") from None
    if not values:
        raise ValueError(f"terrain samples file {p}: no heights in it (one height in metres "
                         "per line)")
    return np.asarray(values, np.float64)


def discrete(probs, heights=None) -> np.ndarray:
    """Validate an arbitrary discrete distribution ``probs [K]`` over ``heights [K]``.

    Entries must be finite and >= 0, sum to 1 within :data:`SUM_TOL`, and the length must be K.
    Returns the probabilities as float64 (renormalised to sum exactly 1).
    """
    h = thesis_heights() if heights is None else check_heights(heights)
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 1 or p.shape[0] != h.shape[0]:
        raise ValueError(f"probs: expected shape [{h.shape[0]}] (one per terrain height), got "
                         f"{p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("probs: contains NaN or inf")
    if np.any(p < 0):
        raise ValueError(f"probs: must be >= 0, got min {p.min():.3g}")
    total = p.sum()
    if abs(total - 1.0) > SUM_TOL:
        raise ValueError(f"probs: must sum to 1 (within {SUM_TOL:g}), got {total:.12g}")
    return p / total


def _height_index(h: np.ndarray, value: float, name: str) -> int:
    i = int(np.argmin(np.abs(h - value)))
    if abs(h[i] - value) > HEIGHT_MATCH_TOL_M:
        raise ValueError(f"{name}={value} m: not one of the discrete terrain heights "
                         f"{h.tolist()}")
    return i


def stairs(rise_m: float = 0.02, heights=None, down_fraction: float = 0.0) -> np.ndarray:
    """A staircase: every step rises by ``rise_m`` (or descends by it with ``down_fraction``).

    ``down_fraction`` in [0, 1] is the probability that a step goes down the same height
    instead (0 = going up a staircase, 1 = going down one). ``rise_m`` and ``-rise_m`` must be
    discrete heights. Returns probs [K].
    """
    h = thesis_heights() if heights is None else check_heights(heights)
    if not 0.0 <= down_fraction <= 1.0:
        raise ValueError(f"down_fraction={down_fraction}: must lie in [0, 1]")
    p = np.zeros_like(h)
    p[_height_index(h, rise_m, "rise_m")] += 1.0 - down_fraction
    if down_fraction > 0:
        p[_height_index(h, -rise_m, "-rise_m")] += down_fraction
    return p


def hurdles(hurdle_m: float = 0.03, rate: float = 0.1, heights=None) -> np.ndarray:
    """Flat ground with hurdles: a step lands ``hurdle_m`` higher with probability ``rate``.

    Returns probs [K] with mass 1 - rate at height 0 and ``rate`` at ``hurdle_m``.
    """
    h = thesis_heights() if heights is None else check_heights(heights)
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"rate={rate}: hurdle probability must lie in [0, 1]")
    p = np.zeros_like(h)
    p[_height_index(h, 0.0, "flat height 0")] += 1.0 - rate
    p[_height_index(h, hurdle_m, "hurdle_m")] += rate
    return p


def sample_indices(key, probs, shape=()):
    """Sample terrain-height indices in [0, K) with probabilities ``probs [K]``; int32 ``shape``."""
    probs = jnp.asarray(probs)
    return jax.random.categorical(key, jnp.log(probs), shape=shape).astype(jnp.int32)


def sample_heights(key, probs, heights=None, shape=()):
    """Sample terrain heights [m] of the given ``shape`` from ``probs [K]`` over ``heights``."""
    h = jnp.asarray(thesis_heights() if heights is None else heights)
    return h[sample_indices(key, probs, shape)]


__all__ = [
    "HEIGHT_MATCH_TOL_M", "PROB_CUTOFF", "SUM_TOL", "bin_edges", "binned_probs",
    "check_heights", "discrete", "from_samples", "gaussian", "gaussian_probs", "hurdles",
    "laplace", "read_samples", "sample_heights", "sample_indices", "stairs", "thesis_heights",
    "uniform", "valid_sigma",
]
