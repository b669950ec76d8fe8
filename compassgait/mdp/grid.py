"""The discrete Poincaré state grid of the MDP (Table 5.1) and nearest-value binning.

State numbering: index 0 is the absorbing fall state; grid states are 1..N in row-major
(X1, X2, X3, X4) order, i.e. ``index = 1 + ravel_multi_index((i1, i2, i3, i4), shape)``.
Binning (digest §5): each coordinate goes to its nearest grid value with bin boundaries at the
midpoints between neighbours (a value exactly on a midpoint goes to the upper bin); a state with
any coordinate outside ``[first, last)`` of its axis (or NaN) bins to the fall state 0.
All values are SI (m, m, rad/s, rad/s).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from compassgait import thesis

FALL_STATE = 0
"""Index of the absorbing fall state."""
AXIS_NAMES = ("x1", "x2", "x3", "x4")
MIN_AXIS_VALUES = 2
"""Each axis needs at least two values ([first, last) must be non-empty)."""


def _check_axis(name: str, values) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 1 or v.size < MIN_AXIS_VALUES:
        raise ValueError(f"Grid.{name}: expected a 1-D array of at least {MIN_AXIS_VALUES} "
                         f"values, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"Grid.{name}: contains NaN or inf")
    if not np.all(np.diff(v) > 0):
        raise ValueError(f"Grid.{name}: values must be strictly increasing, got {v.tolist()}")
    return v


class Grid(eqx.Module):
    """A 4-D tensor grid of Poincaré states (SI) plus the fall state.

    Fields x1 [n1], x2 [n2], x3 [n3], x4 [n4] are strictly increasing axes (m, m, rad/s,
    rad/s). ``n_grid`` = N = n1 n2 n3 n4, ``n_states`` = S = N + 1.
    """

    x1: np.ndarray = eqx.field(converter=lambda v: _check_axis("x1", v))
    x2: np.ndarray = eqx.field(converter=lambda v: _check_axis("x2", v))
    x3: np.ndarray = eqx.field(converter=lambda v: _check_axis("x3", v))
    x4: np.ndarray = eqx.field(converter=lambda v: _check_axis("x4", v))

    @classmethod
    def thesis(cls) -> Grid:
        """Table 5.1: 19 x 10 x 15 x 9 = 25,650 grid states (SI)."""
        return cls(*thesis.grid_axes_si())

    @classmethod
    def strided(cls, stride=1, base: Grid | None = None) -> Grid:
        """``base`` (default Table 5.1) keeping every ``stride``-th value per axis; ``stride``
        is one int or four (x1..x4), each an integer >= 1."""
        raw = np.asarray(stride)
        if raw.shape not in ((), (4,)) or raw.dtype.kind not in "iu":
            raise ValueError(f"stride={stride!r}: expected one integer or 4 integers (x1..x4), "
                             "each >= 1")
        s = np.broadcast_to(raw, (4,))
        if np.any(s < 1):
            raise ValueError(f"stride={stride}: every axis stride must be an integer >= 1")
        g = cls.thesis() if base is None else base
        return cls(*(np.asarray(a)[::int(k)] for a, k in zip(g.axes, s, strict=True)))

    @property
    def axes(self) -> tuple:
        """(x1, x2, x3, x4) as stored (NumPy arrays; tracers under jit)."""
        return (self.x1, self.x2, self.x3, self.x4)

    def _np_axes(self) -> tuple[np.ndarray, ...]:
        return tuple(np.asarray(a) for a in self.axes)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return tuple(int(np.shape(a)[0]) for a in (self.x1, self.x2, self.x3, self.x4))

    @property
    def n_grid(self) -> int:
        """N, the number of grid states (without the fall state)."""
        return int(np.prod(self.shape))

    @property
    def n_states(self) -> int:
        """S = N + 1 (the fall state 0 plus the grid states)."""
        return self.n_grid + 1

    def states(self) -> np.ndarray:
        """All grid states [N, 4] (SI), row ``i`` is state index ``i + 1``."""
        mesh = np.meshgrid(*self._np_axes(), indexing="ij")
        return np.stack(mesh, axis=-1).reshape(-1, 4)

    def index_to_state(self, index) -> np.ndarray:
        """State index/indices in 1..N -> grid states [..., 4] (SI). 0 (fall) raises."""
        idx = np.asarray(index)
        if np.any(idx < 1) or np.any(idx > self.n_grid):
            raise ValueError(f"index: grid state indices must lie in [1, {self.n_grid}] "
                             f"(0 is the fall state), got {idx.min()}..{idx.max()}")
        multi = np.unravel_index(idx - 1, self.shape)
        return np.stack([a[m] for a, m in zip(self._np_axes(), multi, strict=True)], axis=-1)

    def multi_index(self, index) -> tuple[np.ndarray, ...]:
        """State index/indices in 1..N -> per-axis indices (i1, i2, i3, i4)."""
        idx = np.asarray(index)
        if np.any(idx < 1) or np.any(idx > self.n_grid):
            raise ValueError(f"index: must lie in [1, {self.n_grid}]")
        return np.unravel_index(idx - 1, self.shape)

    def index_of(self, i1, i2, i3, i4):
        """Per-axis indices -> state index (1..N)."""
        return 1 + np.ravel_multi_index((i1, i2, i3, i4), self.shape)

    def bin(self, x):
        """Traceable: Poincaré state(s) x [..., 4] (SI) -> state index [...] (int32, 0 = fall).

        A last axis other than 4 raises ``ValueError`` (shapes are static, also under jit).
        """
        x = jnp.asarray(x)
        if x.ndim == 0 or x.shape[-1] != 4:
            raise ValueError(f"Grid.bin: x must have shape [..., 4] (X1, X2, X3, X4), got "
                             f"{tuple(x.shape)}")
        flat = jnp.zeros(x.shape[:-1], jnp.int32)
        inside = jnp.ones(x.shape[:-1], bool)
        stride = 1
        for d in reversed(range(4)):
            axis = jnp.asarray(self.axes[d])
            v = x[..., d]
            mids = 0.5 * (axis[1:] + axis[:-1])
            i = jnp.searchsorted(mids, v, side="right").astype(jnp.int32)
            inside = inside & (v >= axis[0]) & (v < axis[-1])
            flat = flat + i * stride
            stride *= int(axis.shape[0])
        return jnp.where(inside, flat + 1, FALL_STATE).astype(jnp.int32)

    def to_dict(self) -> dict:
        axes = self._np_axes()
        return {n: a.tolist() for n, a in zip(AXIS_NAMES, axes, strict=True)}

    @classmethod
    def from_dict(cls, d: dict) -> Grid:
        return cls(*(d[n] for n in AXIS_NAMES))

    @classmethod
    def fit(cls, states, weights=None, **kwargs) -> Grid:
        """A grid fitted to (successor) states [M, 4] (SI) with weights [M]: ranges holding
        ``coverage`` of the mass, finer where dense. See :func:`fit_axes` (keywords) and
        :func:`compassgait.mdp.grid_fit.fit_grid` (iterated)."""
        return fit_axes(states, weights, **kwargs)


def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    cw /= cw[-1]
    return float(x[order][min(np.searchsorted(cw, q, side="left"), x.size - 1)])


def fit_axis(base, samples, weights, *, tail: float, max_gap_mass: float,
             min_spacing: float, max_added: int) -> np.ndarray:
    """One axis (:mod:`compassgait.mdp.grid_fit`'s rule, steps 1-3). base [n] increasing;
    samples [M]."""
    base = np.asarray(base, np.float64)
    x = np.asarray(samples, np.float64)
    w = np.asarray(weights, np.float64)
    lo, hi = _weighted_quantile(x, w, tail), _weighted_quantile(x, w, 1.0 - tail)
    if not hi > lo:  # a degenerate cloud: keep a small interval around it
        lo, hi = lo - min_spacing, hi + min_spacing
    h0, h1 = base[1] - base[0], base[-1] - base[-2]
    vals = list(base[(base > lo) & (base < hi)])
    v = base[0] - h0
    while v > lo:
        vals.append(v)
        v -= h0
    v = base[-1] + h1
    while v < hi:
        vals.append(v)
        v += h1
    # interior values (rounded, to merge the float noise of the extension) at least
    # min_spacing / 2 from the range ends (no tiny edge cells); the ends themselves exact
    mid = np.unique(np.round(np.asarray(vals, np.float64), 12))
    mid = mid[(mid - lo >= 0.5 * min_spacing) & (hi - mid >= 0.5 * min_spacing)]
    vals = np.concatenate([[lo], mid, [hi]])
    inside = (x >= lo) & (x <= hi)
    xs, ws = x[inside], w[inside] / max(w[inside].sum(), 1e-300)
    for _ in range(int(max_added)):
        cell = np.clip(np.searchsorted(vals, xs, side="right") - 1, 0, vals.size - 2)
        mass = np.bincount(cell, weights=ws, minlength=vals.size - 1)
        width = np.diff(vals)
        mass = np.where(width > 2.0 * min_spacing, mass, 0.0)
        j = int(np.argmax(mass))
        if mass[j] <= max_gap_mass:
            break
        vals = np.insert(vals, j + 1, 0.5 * (vals[j] + vals[j + 1]))
    return vals


def fit_axes(states, weights=None, *, base: Grid | None = None, coverage: float = 0.999,
             max_gap_mass: float = 0.15, min_spacing=None, max_added: int = 6) -> Grid:
    """``Grid.fit``: a grid whose box holds ``coverage`` of the (weighted) states [M, 4] (SI).

    base: the grid whose values and spacing are kept and extended (default Table 5.1);
    min_spacing [4]: the finest spacing refinement may create (default half of each base
    axis's smallest spacing); max_added: refinement points per axis. The rule is
    :mod:`compassgait.mdp.grid_fit`'s module docstring.
    """
    base = Grid.thesis() if base is None else base
    x = np.asarray(states, np.float64).reshape(-1, 4)
    w = np.ones(x.shape[0]) if weights is None else np.asarray(weights, np.float64).ravel()
    if x.shape[0] == 0 or w.shape != (x.shape[0],):
        raise ValueError(f"states, weights: expected [M, 4] and [M] with M >= 1, got "
                         f"{x.shape}, {w.shape}")
    ok = np.all(np.isfinite(x), axis=1) & (w > 0)
    if not ok.any():
        raise ValueError("states: no finite state with positive weight to fit to")
    if not 0.5 < coverage < 1.0:
        raise ValueError(f"coverage={coverage}: must lie in (0.5, 1)")
    if not 0.0 < max_gap_mass <= 1.0:
        raise ValueError(f"max_gap_mass={max_gap_mass}: must lie in (0, 1]")
    ms = (np.array([0.5 * np.min(np.diff(np.asarray(a))) for a in base.axes])
          if min_spacing is None else np.broadcast_to(np.asarray(min_spacing, float), (4,)))
    tail = (1.0 - coverage) / 8.0
    axes = [fit_axis(np.asarray(base.axes[d]), x[ok, d], w[ok], tail=tail,
                     max_gap_mass=max_gap_mass, min_spacing=float(ms[d]),
                     max_added=max_added) for d in range(4)]
    return Grid(*axes)


def box_sides(grid: Grid, x, *, closed: bool = True):
    """Which sides of the grid's box each state x [..., 4] (SI) lies beyond: (below [..., 4],
    above [..., 4]) bool, NumPy.

    The one edge convention of the package, the closed-loop lookup's: a state is inside when
    every coordinate lies in ``[first, last]`` of its axis (``closed``, the interpolating
    rules of :mod:`compassgait.mdp.interpolation`) or in ``[first, last)`` (``closed=False``,
    :meth:`Grid.bin`, the nearest rule). So ``below`` is ``x < first`` and ``above`` is
    ``x > last`` (closed) or ``x >= last`` (half-open). NaN lies on no side.
    """
    x = np.asarray(x, np.float64)
    if x.ndim == 0 or x.shape[-1] != 4:
        raise ValueError(f"x: expected shape [..., 4] (SI Poincaré states), got {x.shape}")
    lo = np.array([float(np.asarray(a)[0]) for a in grid.axes])
    hi = np.array([float(np.asarray(a)[-1]) for a in grid.axes])
    below = x < lo
    above = x > hi if closed else x >= hi
    return below, above


OFF_GRID_MODES = ("stop", "nearest")
"""What a state outside the grid's box becomes, everywhere in the package (the closed loop,
successor tables and interpolation weights, chains): ``'stop'`` ends the walk there (a grid
exit, the thesis's table rule: no policy outside the grid), ``'nearest'`` uses the nearest
point of the box (each coordinate clamped) and walks on."""
OFF_GRID_ALIASES = {"fall": "stop", "clamp": "nearest"}
"""Older names of :data:`OFF_GRID_MODES` (accepted with a DeprecationWarning)."""


def check_off_grid(off_grid: str) -> str:
    """``off_grid`` as one of :data:`OFF_GRID_MODES` (an :data:`OFF_GRID_ALIASES` name is
    mapped, with a DeprecationWarning); anything else is refused in one line."""
    if off_grid in OFF_GRID_ALIASES:
        new = OFF_GRID_ALIASES[off_grid]
        warnings.warn(f"off_grid={off_grid!r} is deprecated; use {new!r} (same rule)",
                      DeprecationWarning, stacklevel=3)
        return new
    if off_grid not in OFF_GRID_MODES:
        raise ValueError(f"off_grid={off_grid!r}: must be one of {OFF_GRID_MODES}")
    return off_grid


__all__ = ["AXIS_NAMES", "FALL_STATE", "Grid", "OFF_GRID_ALIASES", "OFF_GRID_MODES",
           "box_sides", "check_off_grid", "fit_axes", "fit_axis"]
