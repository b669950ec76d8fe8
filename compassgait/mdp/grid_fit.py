"""Continuous successors of a grid, and a grid fitted to where they go (``Grid.fit``).

The transition table stores each successor binned to its nearest grid state. Interpolated
operators (:mod:`compassgait.mdp.interpolation`) and grid fitting need the successor states
themselves, so :func:`simulate_successors` runs the same pooled evaluator as the table build
(:func:`compassgait.batch.pool_steps`, sharded over ``jax.devices()``) and keeps
``next_state`` [S, A, K, 4] beside the step outcomes. :meth:`Successors.table` bins them into
the ordinary :class:`~compassgait.mdp.table.TransitionTable` (identical to
:func:`~compassgait.mdp.build_table` on the same inputs), and :meth:`Successors.weights` gives
the interpolation weights [S, A, K, V] under an off-grid rule:

- ``off_grid='fall'`` (the thesis's and the table's rule): a successor outside the grid is the
  absorbing state 0 (end of walk);
- ``off_grid='clamp'``: it is projected onto the grid's box first (the chain then walks on from
  the edge, like the closed loop's 'nearest' mode).

Grid fitting (:func:`fit_axes`, attached as ``Grid.fit``) chooses each axis from a cloud of
successor states weighted by their probability:

1. range: the weighted ``tail`` and ``1 - tail`` quantiles with ``tail = (1 - coverage) / 8``
   (a union bound over 8 tails: at least ``coverage`` of the mass lies inside the box);
2. values: the base axis's values inside that range, plus its spacing continued outward
   where the range extends past it (and the range ends themselves);
3. refinement where dense (a per-axis form of Saglam & Byl's meshing rule "add a point when a
   successor is farther than a threshold from every mesh point"): while the gap holding the
   most mass holds more than ``max_gap_mass`` of it and is wider than ``2 min_spacing``,
   insert its midpoint (at most ``max_added`` points per axis).

:func:`fit_grid` iterates: simulate the successors of the current grid, fit, repeat until the
fitted grid's own successors are covered (``coverage`` of their mass inside) or ``iterations``
runs out. Saglam & Byl's unstructured mesh itself (scattered points added one at a time) is not
used because everything downstream (row-major numbering, the Kuhn triangulation, the table
files) assumes a tensor grid; applying their distance rule per axis keeps that structure.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.control.action import Action
from compassgait.mdp.build import DEFAULT_CHUNK_SIZE, chunk_layout, start_chunk
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.interpolation import N_VERTICES, check_rule, clamp_to_grid, state_weights
from compassgait.mdp.table import TransitionTable, spec_hash, table_spec
from compassgait.model.params import ModelParams
from compassgait.sharding import fetch, leading_sharding, mesh_1d
from compassgait.terrain import check_heights, thesis_heights

OFF_GRID_RULES = ("fall", "clamp")
"""What a successor outside the grid becomes: the absorbing state, or its projection."""
WEIGHTS_BLOCK = 1 << 18
"""Successors per block when computing interpolation weights (bounds the temporaries)."""


def check_off_grid(off_grid: str) -> str:
    if off_grid not in OFF_GRID_RULES:
        raise ValueError(f"off_grid={off_grid!r}: must be one of {OFF_GRID_RULES}")
    return off_grid


class Successors(eqx.Module):
    """Every grid state x action x height simulated, successors kept continuous.

    next_state [S, A, K, 4] (SI; zeros where the step fell and on row 0), fallen [S, A, K]
    (row 0 True), distance [m], duration [s], energy [J] [S, A, K], heights [K] [m], grid.
    """

    next_state: jnp.ndarray
    fallen: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    heights: jnp.ndarray
    grid: Grid
    spec_hash: str = eqx.field(static=True, default="")

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(np.shape(self.fallen))

    def _states(self, off_grid: str):
        x = jnp.asarray(self.next_state)
        return clamp_to_grid(self.grid, x) if off_grid == "clamp" else x

    def table(self, off_grid: str = "fall") -> TransitionTable:
        """The nearest-bin transition table. ``fall``: identical to ``build_table``;
        ``clamp``: off-grid successors binned at the box's edge (the box's half-open last
        value is stepped below, so the edge bin is used)."""
        check_off_grid(off_grid)
        x = jnp.asarray(self.next_state)
        if off_grid == "clamp":
            lo = jnp.stack([jnp.asarray(a)[0] for a in self.grid.axes])
            hi = jnp.stack([jnp.nextafter(jnp.asarray(a)[-1], -jnp.inf)
                            for a in self.grid.axes])
            x = jnp.clip(x, lo, hi)
        idx = jnp.where(self.fallen, FALL_STATE, self.grid.bin(x)).astype(jnp.int32)
        return TransitionTable(next_index=idx, distance=self.distance, duration=self.duration,
                               energy=self.energy, fallen=self.fallen, heights=self.heights,
                               grid=self.grid, spec_hash=self.spec_hash)

    def weights(self, rule: str = "simplex", off_grid: str = "fall"):
        """Interpolation of every successor: (index [S, A, K, V] int32, weight [S, A, K, V]).

        A fallen step gets index 0 with weight 1; so does an off-grid successor under
        ``off_grid='fall'``. V = 1, 5 or 16 (``nearest``, ``simplex``, ``multilinear``).
        """
        check_rule(rule)
        check_off_grid(off_grid)
        shp = tuple(np.shape(self.fallen))
        x = np.asarray(self._states(off_grid)).reshape(-1, 4)
        fl = np.asarray(self.fallen).reshape(-1)
        n, v = fl.size, N_VERTICES[rule]
        block = min(WEIGHTS_BLOCK, n)
        idx = np.zeros((n, v), np.int32)
        w = np.zeros((n, v), x.dtype)
        for lo in range(0, n, block):  # fixed-size blocks (one compile, bounded memory)
            hi = min(lo + block, n)
            xb = np.zeros((block, 4), x.dtype)
            fb = np.ones(block, bool)
            xb[: hi - lo], fb[: hi - lo] = x[lo:hi], fl[lo:hi]
            ib, wb = _weights_jit(self.grid, jnp.asarray(xb), jnp.asarray(fb), rule)
            idx[lo:hi], w[lo:hi] = np.asarray(ib)[: hi - lo], np.asarray(wb)[: hi - lo]
        return idx.reshape(*shp, v), w.reshape(*shp, v)

    def operator(self, rule: str = "simplex", off_grid: str = "fall", support=None):
        """The :class:`~compassgait.mdp.operator.TransitionOperator` of these successors under
        ``rule`` (``nearest`` with ``fall`` is ``from_table(self.table())``)."""
        from compassgait.mdp.operator import TransitionOperator

        idx, w = self.weights(rule, off_grid)
        return TransitionOperator.from_successors(np.asarray(idx), np.asarray(w),
                                                  support=support)

    def inside_fraction(self, probs) -> float:
        """Probability-weighted fraction of non-fallen successors (rows 1..N) inside the grid's
        closed box (every coordinate within [first, last])."""
        return coverage(self.grid, self.next_state[1:], ~np.asarray(self.fallen[1:]),
                        probs)

    def policy_cloud(self, probs, policy, state_weights):
        """(states [M, 4], weights [M]) of the non-fallen successors of (s, policy[s]) for
        rows 1..N, weighted by state_weights[s] p_k (e.g. a quasi-stationary distribution:
        where the walker goes under that policy); weights sum to 1."""
        pol = np.asarray(policy)
        s = np.arange(1, self.grid.n_states)
        x = np.asarray(self.next_state)[s, pol[1:]]  # [N, K, 4]
        fl = np.asarray(self.fallen)[s, pol[1:]]
        w = np.asarray(state_weights, np.float64)[1:, None] * np.asarray(probs)[None, :]
        ok = ~fl & (w > 0)
        return x[ok], w[ok] / w[ok].sum()

    def cloud(self, probs):
        """(states [M, 4], weights [M]) of the non-fallen successors of rows 1..N, each with
        its terrain probability (weights sum to 1)."""
        x = np.asarray(self.next_state[1:]).reshape(-1, 4)
        p = np.broadcast_to(np.asarray(probs, np.float64), np.shape(self.fallen[1:]))
        ok = ~np.asarray(self.fallen[1:]).ravel() & (p.ravel() > 0)
        w = p.ravel()[ok]
        return x[ok], w / w.sum()


@functools.partial(jax.jit, static_argnames=("rule",))
def _weights_jit(grid, states, fallen, rule):
    shp = fallen.shape
    idx, w = jax.vmap(lambda s: state_weights(grid, s, rule))(states.reshape(-1, 4))
    v = N_VERTICES[rule]
    idx, w = idx.reshape(*shp, v), w.reshape(*shp, v)
    first = jnp.zeros((v,), w.dtype).at[0].set(1.0)
    idx = jnp.where(fallen[..., None], FALL_STATE, idx)
    w = jnp.where(fallen[..., None], first, w)
    return idx.astype(jnp.int32), w


def coverage(grid: Grid, states, mask, probs) -> float:
    """Probability-weighted fraction of ``states [..., K, 4]`` with ``mask [..., K]`` that lie in
    the grid's closed box; probs [K]."""
    x = np.asarray(states)
    m = np.asarray(mask, bool)
    p = np.broadcast_to(np.asarray(probs, np.float64), m.shape) * m
    inside = np.ones(m.shape, bool)
    for d, a in enumerate(grid.axes):
        a = np.asarray(a)
        inside &= (x[..., d] >= a[0]) & (x[..., d] <= a[-1])
    tot = p.sum()
    return float((p * inside).sum() / tot) if tot > 0 else 1.0


# --- Simulation -------------------------------------------------------------------------------

def simulate_successors(params: ModelParams, grid: Grid, actions: Action, heights=None, *,
                        chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = False,
                        devices=None) -> Successors:
    """Simulate every grid state x action x height; keep the continuous successors.

    Same inputs and evaluator as :func:`compassgait.mdp.build_table` (so ``.table()`` equals
    it); memory ~ S A K x 8 floats (the full 54-action Table 5.1: 25,651 x 54 x 17 -> 0.75 GB
    of next states).
    """
    if not isinstance(grid, Grid):
        raise ValueError("grid: expected a compassgait.mdp.Grid")
    if not isinstance(actions, Action) or len(np.shape(actions.alpha_des)) != 1:
        raise ValueError("actions: expected a stacked Action [A] (compassgait.stack_actions)")
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size={chunk_size}: must be >= 1")
    h = thesis_heights() if heights is None else check_heights(heights)
    n_act = int(np.shape(actions.alpha_des)[0])
    shash = spec_hash(table_spec(params, grid, actions, h))
    devices = tuple(jax.devices() if devices is None else devices)
    n_grid, k = grid.n_grid, h.shape[0]
    n_pairs = n_grid * n_act
    csize, n_chunks = chunk_layout(n_pairs, chunk_size, len(devices))
    shard = leading_sharding(mesh_1d(devices))
    states_all = grid.states()
    out = {"next_state": np.zeros((n_pairs, k, 4)), "fallen": np.zeros((n_pairs, k), bool),
           "distance": np.zeros((n_pairs, k)), "duration": np.zeros((n_pairs, k)),
           "energy": np.zeros((n_pairs, k))}
    from tqdm.auto import tqdm

    h_dev = jnp.asarray(h)

    def dispatch(i):
        return start_chunk(params, h_dev, actions, states_all, i, csize, n_act, shard, devices)

    # chunk i + 1 is dispatched before chunk i is fetched (JAX dispatch is asynchronous), so
    # the devices compute while the host copies
    pending = dispatch(0)
    for i in tqdm(range(n_chunks), desc="successors", disable=not progress):
        res = pending
        pending = dispatch(i + 1) if i + 1 < n_chunks else None
        lo, hi = i * csize, min((i + 1) * csize, n_pairs)
        for name in out:
            out[name][lo:hi] = fetch(res[name])[: hi - lo]
    full = {}
    for name, arr in out.items():
        f = np.zeros((grid.n_states, n_act) + arr.shape[1:], arr.dtype)
        f[1:] = arr.reshape((n_grid, n_act) + arr.shape[1:])
        full[name] = f
    full["fallen"][FALL_STATE] = True
    return Successors(heights=jnp.asarray(h), grid=grid, spec_hash=shash,
                      **{n: jnp.asarray(v) for n, v in full.items()})


# --- Files ------------------------------------------------------------------------------------

_SUCC_FIELDS = ("next_state", "fallen", "distance", "duration", "energy", "heights")


def save_successors(path, succ: Successors):
    """Write ``succ`` to ``path`` (.npz, atomic): arrays, grid axes and spec hash."""
    from compassgait.io import atomic_savez

    g = succ.grid
    atomic_savez(path, spec_hash=np.asarray(succ.spec_hash), x1=np.asarray(g.x1),
                 x2=np.asarray(g.x2), x3=np.asarray(g.x3), x4=np.asarray(g.x4),
                 **{n: np.asarray(getattr(succ, n)) for n in _SUCC_FIELDS})
    return path


def load_successors(path, expected_hash: str | None = None) -> Successors | None:
    """Read a :func:`save_successors` file; None if missing, unreadable or of another spec."""
    try:
        with np.load(path) as z:
            shash = str(z["spec_hash"])
            if expected_hash is not None and shash != expected_hash:
                return None
            g = Grid(z["x1"], z["x2"], z["x3"], z["x4"])
            return Successors(grid=g, spec_hash=shash,
                              **{n: jnp.asarray(z[n]) for n in _SUCC_FIELDS})
    except (OSError, ValueError, KeyError):
        return None


def successors_path(table_path):
    """``<table stem>.successors.npz`` beside a table file."""
    from pathlib import Path

    p = Path(table_path)
    return p.with_name(p.stem + ".successors.npz")


def successors_for_table(table_path, *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                         progress: bool = True) -> Successors:
    """The continuous successors of a saved table: loaded from ``<stem>.successors.npz`` when
    its spec hash matches the table's, else re-simulated from the inputs recorded in the
    table's metadata (params, grid, actions, heights; the rebuilt spec must hash to the
    table's) and saved there."""
    from compassgait.mdp.table import read_metadata

    meta = read_metadata(table_path)
    shash = meta["spec_hash"]
    sp = successors_path(table_path)
    succ = load_successors(sp, shash) if sp.exists() else None
    if succ is not None:
        return succ
    spec = meta.get("spec") or {}
    try:
        pspec = dict(spec["params"])
        if isinstance(pspec.get("mechanics"), dict):  # a recorded AppendixMechanics
            from compassgait.model.appendix import AppendixMechanics

            pspec["mechanics"] = AppendixMechanics(**pspec["mechanics"])
        params = ModelParams(**pspec)
        actions = Action(**{k: np.asarray(v) for k, v in spec["actions"].items()})
        grid = Grid.from_dict(spec["grid"])
        heights = np.asarray(spec["heights"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"table {table_path}: its metadata does not record the inputs needed "
                         f"to re-simulate the successors ({exc})") from exc
    if spec_hash(table_spec(params, grid, actions, heights)) != shash:
        raise ValueError(f"table {table_path}: the inputs rebuilt from its metadata do not "
                         "hash to its spec_hash (built by another package version?); rebuild "
                         "the table")
    succ = simulate_successors(params, grid, actions, heights, chunk_size=chunk_size,
                               progress=progress)
    save_successors(sp, succ)
    return succ


# --- Fitting ----------------------------------------------------------------------------------

def _weighted_quantile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    cw /= cw[-1]
    return float(x[order][min(np.searchsorted(cw, q, side="left"), x.size - 1)])


def fit_axis(base, samples, weights, *, tail: float, max_gap_mass: float,
             min_spacing: float, max_added: int) -> np.ndarray:
    """One axis (see the module docstring, steps 1-3). base [n] increasing; samples [M]."""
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
    axis's smallest spacing); max_added: refinement points per axis. See the module
    docstring for the rule.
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


def fit_grid(params: ModelParams, actions: Action, probs, heights=None, *,
             base: Grid | None = None, coverage: float = 0.999, iterations: int = 3,
             chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = False, **fit_kw):
    """Iterated fit: simulate the current grid's successors, :func:`fit_axes` to them, repeat
    until the fitted grid's own successors have ``coverage`` of their mass inside.

    Returns (grid, successors of that grid, history: list of dicts with n_states and the
    coverage of each grid's successors).
    """
    base0 = Grid.thesis() if base is None else base
    g = base0
    history = []
    succ = simulate_successors(params, g, actions, heights, chunk_size=chunk_size,
                               progress=progress)
    for it in range(int(iterations)):
        cov = succ.inside_fraction(probs)
        history.append({"iteration": it, "n_grid": g.n_grid, "shape": list(g.shape),
                        "coverage": cov})
        if it > 0 and cov >= coverage:
            break
        xs, ws = succ.cloud(probs)
        g = fit_axes(xs, ws, base=base0, coverage=coverage,
                     **fit_kw)
        succ = simulate_successors(params, g, actions, heights, chunk_size=chunk_size,
                                   progress=progress)
    else:
        history.append({"iteration": int(iterations), "n_grid": g.n_grid,
                        "shape": list(g.shape), "coverage": succ.inside_fraction(probs)})
    return g, succ, history


WALK_REFINE = (4, 2, 2)
"""Default refinement of Table 5.1's median spacing on X2, X3, X4 in :func:`fit_walk_axes`
(0.015 m, 5 deg/s, 2.5 deg/s)."""


MARGIN_SPACINGS = ("base", "fine")
"""Spacings of :func:`fit_walk_axes`'s ``margin`` values: the base grid's, or the fine one."""


def _walk_axis(base, x, start: float, *, tail: float, refine: float,
               margin=(0, 0), margin_spacing: str = "base") -> np.ndarray:
    """X2..X4 of :func:`fit_walk_axes`: fine over the visited range, coarse out to the rest,
    then ``margin`` = (below, above) more values beyond the two ends, spaced by the base
    spacing or (``margin_spacing="fine"``) the fine one."""
    step = float(np.median(np.diff(np.asarray(base, np.float64))))
    fine = step / float(refine)
    lo = float(np.quantile(x, tail)) - fine
    hi = float(np.quantile(x, 1.0 - tail)) + fine
    vals = lo + fine * np.arange(int(np.ceil((hi - lo) / fine)) + 1)
    # out to the walk's start and every visited value, at the base spacing; the grid's upper
    # edge is exclusive (Grid.bin), so the top value lies strictly above them
    low, high = min(start, float(np.min(x))), max(start, float(np.max(x)))
    below, above = [vals[0]], [vals[-1]]
    while below[-1] > low:
        below.append(below[-1] - step)
    while above[-1] <= high:
        above.append(above[-1] + step)
    m_step = step if margin_spacing == "base" else fine
    below += [below[-1] - m_step * (i + 1) for i in range(int(margin[0]))]
    above += [above[-1] + m_step * (i + 1) for i in range(int(margin[1]))]
    return np.unique(np.concatenate([below[1:], vals, above[1:]]))


def fit_walk_axes(states, x0, heights, *, base: Grid | None = None,
                  refine=WALK_REFINE, coverage: float = 0.999, margin=None,
                  margin_spacing: str = "base") -> Grid:
    """A grid meshed where a closed-loop walker goes: ``states`` [M, 4] (SI) are the Poincaré
    states it visited (e.g. :func:`compassgait.closed_loop.closed_loop_walks` with
    ``record=True``), ``x0`` [4] the walks' start, ``heights`` [K] the terrain heights (m).

    - X1: after a step onto a height h the next X1 is -h plus a small residual (about 1 mm
      here), so the axis has one value per height, at -h plus the visited median residual,
      its two ends widened to hold every visited X1 and x0.
    - X2, X3, X4: the base grid's median spacing / ``refine`` [3] over the range holding
      ``coverage`` of the visited values (a ``(1 - coverage) / 2`` tail each side) widened by
      one fine step; beyond it the base spacing, out to x0 and every visited value.
    - ``margin`` [3, 2] (integers >= 0; None = none): for X2, X3, X4, that many more
      base-spacing values below and above the axis's ends (room for successors that the
      walks did not reach, e.g. those of the chain's vertices).
    - ``margin_spacing``: ``"base"`` (the base grid's spacing, as above) or ``"fine"`` (the
      axis's fine spacing, base / ``refine``: room at the edge without coarser edge cells).

    Saglam & Byl's meshing puts mesh points where the walker goes; this keeps a tensor grid,
    so its points go along each axis.
    """
    base = Grid.thesis() if base is None else base
    x = np.asarray(states, np.float64)
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] != 4 or not np.all(np.isfinite(x)):
        raise ValueError(f"states: expected finite visited states [M, 4] with M >= 1, got "
                         f"shape {x.shape}")
    x0 = np.asarray(x0, np.float64)
    if x0.shape != (4,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0: expected a finite start state [4], got {x0.tolist()}")
    h = np.asarray(check_heights(heights), np.float64)
    r = np.broadcast_to(np.asarray(refine, np.float64), (3,))
    if not np.all(r >= 1.0):
        raise ValueError(f"refine={list(r)}: each must be >= 1 (a base spacing divisor)")
    if not 0.5 < coverage < 1.0:
        raise ValueError(f"coverage={coverage}: must lie in (0.5, 1)")
    lattice = np.unique(-h)
    near = lattice[np.argmin(np.abs(x[:, :1] - lattice[None, :]), axis=1)]
    res = x[:, 0] - near  # the residual of X1 about -h
    x1 = lattice + float(np.median(res))
    gap = float(np.min(np.diff(lattice))) if lattice.size > 1 else 1e-3
    # the ends hold every height's residual range seen, not only the visited extremes
    x1[0] = min(x1[0], lattice[0] + float(np.min(res)), float(np.min(x[:, 0])), x0[0]) \
        - 0.1 * gap
    x1[-1] = max(x1[-1], lattice[-1] + float(np.max(res)), float(np.max(x[:, 0])), x0[0]) \
        + 0.1 * gap
    if x1.size == 1:
        x1 = np.array([x1[0] - gap, x1[0] + gap])
    mg = np.zeros((3, 2)) if margin is None else np.asarray(margin, np.float64)
    if mg.shape != (3, 2) or not np.all(np.isfinite(mg)) or np.any(mg < 0) or np.any(
            mg != np.round(mg)):
        raise ValueError(f"margin={np.asarray(margin).tolist()}: expected [3, 2] integers >= 0 "
                         f"(cells below, above X2, X3, X4)")
    if margin_spacing not in MARGIN_SPACINGS:
        raise ValueError(f"margin_spacing={margin_spacing!r}: must be one of {MARGIN_SPACINGS}")
    tail = (1.0 - coverage) / 2.0
    axes = [x1] + [_walk_axis(base.axes[d], x[:, d], float(x0[d]), tail=tail,
                              refine=float(r[d - 1]), margin=mg[d - 1],
                              margin_spacing=margin_spacing) for d in (1, 2, 3)]
    return Grid(*axes)


__all__ = ["MARGIN_SPACINGS", "OFF_GRID_RULES", "WALK_REFINE", "Successors", "coverage",
           "fit_axes", "fit_axis", "fit_grid", "fit_walk_axes", "load_successors",
           "save_successors", "simulate_successors", "successors_for_table", "successors_path"]
