"""The discrete Poincaré state grid of the MDP (Table 5.1) and nearest-value binning.

State numbering: index 0 is the absorbing fall state; grid states are 1..N in row-major
(X1, X2, X3, X4) order, i.e. ``index = 1 + ravel_multi_index((i1, i2, i3, i4), shape)``.
Binning (digest §5): each coordinate goes to its nearest grid value with bin boundaries at the
midpoints between neighbours (a value exactly on a midpoint goes to the upper bin); a state with
any coordinate outside ``[first, last)`` of its axis (or NaN) bins to the fall state 0.
All values are SI (m, m, rad/s, rad/s).
"""

from __future__ import annotations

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
        ``coverage`` of the mass, finer where dense. See
        :func:`compassgait.mdp.grid_fit.fit_axes` (keywords) and ``fit_grid`` (iterated)."""
        from compassgait.mdp.grid_fit import fit_axes

        return fit_axes(states, weights, **kwargs)


__all__ = ["AXIS_NAMES", "FALL_STATE", "Grid"]
