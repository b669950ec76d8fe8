"""Continuous successors of a grid: every grid state x action x height simulated and kept.

The transition table stores each successor binned to its nearest grid state. Interpolated
operators (:mod:`compassgait.mdp.interpolation`) and grid fitting
(:mod:`compassgait.mdp.grid_fit`) need the successor states themselves, so
:func:`simulate_successors` runs the same pooled evaluator as the table build
(:func:`compassgait.batch.pool_steps`, sharded over ``jax.devices()``) and keeps
``next_state`` [S, A, K, 4] beside the step outcomes. :meth:`Successors.table` bins them into
the ordinary :class:`~compassgait.mdp.table.TransitionTable` (identical to
:func:`~compassgait.mdp.build_table` on the same inputs), and :meth:`Successors.weights` gives
the interpolation weights [S, A, K, V] under an off-grid rule:

- ``off_grid='stop'`` (the thesis's and the table's rule): a successor outside the grid is the
  absorbing state 0 (end of walk);
- ``off_grid='nearest'``: it is projected onto the grid's box first (the chain then walks on
  from the edge, as the closed loop does in its 'nearest' mode).

These are the package's one off-grid vocabulary (:data:`compassgait.mdp.grid.OFF_GRID_MODES`);
the older names 'fall' and 'clamp' still work, with a DeprecationWarning.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.control.action import Action
from compassgait.io import atomic_savez
from compassgait.mdp.build import DEFAULT_CHUNK_SIZE, chunk_layout, start_chunk
from compassgait.mdp.grid import FALL_STATE, OFF_GRID_MODES, Grid, check_off_grid
from compassgait.mdp.interpolation import N_VERTICES, check_rule, clamp_to_grid, state_weights
from compassgait.mdp.operator import TransitionOperator
from compassgait.mdp.table import TransitionTable, read_metadata, spec_hash, table_spec
from compassgait.model.appendix import AppendixMechanics
from compassgait.model.params import ModelParams
from compassgait.sharding import fetch, leading_sharding, mesh_1d
from compassgait.terrain import check_heights, thesis_heights

OFF_GRID_RULES = OFF_GRID_MODES
"""What a successor outside the grid becomes (the package's one vocabulary, kept under this
name): the absorbing state ('stop'), or its projection onto the box ('nearest')."""
WEIGHTS_BLOCK = 1 << 18
"""Successors per block when computing interpolation weights (bounds the temporaries)."""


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
        return clamp_to_grid(self.grid, x) if off_grid == "nearest" else x

    def table(self, off_grid: str = "stop") -> TransitionTable:
        """The nearest-bin transition table. ``stop``: identical to ``build_table``;
        ``nearest``: off-grid successors binned at the box's edge (the box's half-open last
        value is stepped below, so the edge bin is used)."""
        off_grid = check_off_grid(off_grid)
        x = jnp.asarray(self.next_state)
        if off_grid == "nearest":
            lo = jnp.stack([jnp.asarray(a)[0] for a in self.grid.axes])
            hi = jnp.stack([jnp.nextafter(jnp.asarray(a)[-1], -jnp.inf)
                            for a in self.grid.axes])
            x = jnp.clip(x, lo, hi)
        idx = jnp.where(self.fallen, FALL_STATE, self.grid.bin(x)).astype(jnp.int32)
        return TransitionTable(next_index=idx, distance=self.distance, duration=self.duration,
                               energy=self.energy, fallen=self.fallen, heights=self.heights,
                               grid=self.grid, spec_hash=self.spec_hash)

    def weights(self, rule: str = "simplex", off_grid: str = "stop"):
        """Interpolation of every successor: (index [S, A, K, V] int32, weight [S, A, K, V]).

        A fallen step gets index 0 with weight 1; so does an off-grid successor under
        ``off_grid='stop'``. V = 1, 5 or 16 (``nearest``, ``simplex``, ``multilinear``).
        """
        check_rule(rule)
        off_grid = check_off_grid(off_grid)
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

    def operator(self, rule: str = "simplex", off_grid: str = "stop", support=None):
        """The :class:`~compassgait.mdp.operator.TransitionOperator` of these successors under
        ``rule`` (``nearest`` with ``stop`` is ``from_table(self.table())``)."""
        idx, w = self.weights(rule, check_off_grid(off_grid))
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


def cached_successors(folder, params: ModelParams, grid: Grid, actions: Action, heights, *,
                      chunk_size: int = DEFAULT_CHUNK_SIZE, label: str = "successors",
                      progress: bool = False) -> Successors:
    """:func:`simulate_successors`, cached as ``<folder>/<spec hash[:16]>.npz`` by content (the
    same grid, actions, heights and params are simulated once, under any label); ``label``
    names the grid in the progress lines."""
    d = Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    shash = spec_hash(table_spec(params, grid, actions, heights))
    f = d / f"{shash[:16]}.npz"
    succ = load_successors(f, shash) if f.exists() else None
    if succ is not None:
        print(f"[successors] {label}: cached ({f.name})")
        return succ
    t0 = time.perf_counter()
    succ = simulate_successors(params, grid, actions, heights, chunk_size=chunk_size,
                               progress=progress)
    print(f"[successors] {label} {succ.shape}: {time.perf_counter() - t0:.1f} s")
    save_successors(f, succ)
    return succ


def successors_path(table_path):
    """``<table stem>.successors.npz`` beside a table file."""
    p = Path(table_path)
    return p.with_name(p.stem + ".successors.npz")


def successors_for_table(table_path, *, chunk_size: int = DEFAULT_CHUNK_SIZE,
                         progress: bool = True) -> Successors:
    """The continuous successors of a saved table: loaded from ``<stem>.successors.npz`` when
    its spec hash matches the table's, else re-simulated from the inputs recorded in the
    table's metadata (params, grid, actions, heights; the rebuilt spec must hash to the
    table's) and saved there."""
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


__all__ = ["OFF_GRID_RULES", "Successors", "cached_successors", "coverage", "load_successors",
           "save_successors", "simulate_successors", "successors_for_table", "successors_path"]
