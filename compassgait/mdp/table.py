"""The MDP transition table: every grid state x action x terrain height, one vectorised build.

A :class:`TransitionTable` holds, for S = N + 1 states (0 = fall), A actions and K heights,
arrays of shape [S, A, K]:

- ``next_index`` (int32): the successor state (the step's next Poincaré state binned on the
  grid; 0 when the step fell or the next state left the grid),
- ``distance`` [m], ``duration`` [s], ``energy`` [J]: the step's own outcome (what
  :func:`compassgait.step.step` returned, also where the successor is the fall state),
- ``fallen`` (bool): the step itself fell (a successor 0 with ``fallen`` False means the step
  landed off the grid).

Row 0 (the fall state) points to itself with zero distance/duration/energy and
``fallen=True``. This is the sparse transition tensor: (s, a) has at most K successors, with
probability ``probs[k]`` each (see :mod:`compassgait.terrain`).

:func:`build_table` runs the pooled batch evaluator :func:`compassgait.batch.pool_steps` over
(state, action) pairs in fixed-size chunks, each chunk sharded over ``jax.devices()`` along
one mesh axis (the same code runs on one CPU, several GPUs or several hosts). With ``path``
it writes ``<path>`` (``.npz``) + ``<path minus .npz>.json`` (metadata: grid, heights,
actions, params, package version, ``spec_hash`` of the inputs and ``data_hash`` of the
arrays); finished chunks go to ``<stem>.parts/`` first, so an interrupted build resumes
where it stopped. All writes are atomic (temporary file + rename).
"""

from __future__ import annotations

import functools
import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.batch import pool_steps
from compassgait.control.action import Action
from compassgait.io import atomic_savez, write_json
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.model.params import ModelParams
from compassgait.terrain import check_heights, thesis_heights

TABLE_FORMAT_VERSION = 1
"""Bump when the on-disk layout or the meaning of a field changes."""
DEFAULT_CHUNK_SIZE = 2048
"""(state, action) pairs per chunk: bounds memory at ~C x K x (4 + 4) floats per array."""
ARRAY_FIELDS = ("next_index", "distance", "duration", "energy", "fallen")
MESH_AXIS = "pairs"


class TransitionTable(eqx.Module):
    """Transition tensor [S, A, K] (see module docstring). ``spec_hash`` identifies the inputs."""

    next_index: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    fallen: jnp.ndarray
    heights: jnp.ndarray
    grid: Grid
    spec_hash: str = eqx.field(static=True, default="")

    def __check_init__(self):
        shp = np.shape(self.next_index)
        if len(shp) != 3:
            raise ValueError(f"TransitionTable.next_index: expected shape [S, A, K], got {shp}")
        for name in ARRAY_FIELDS[1:]:
            if np.shape(getattr(self, name)) != shp:
                raise ValueError(f"TransitionTable.{name}: expected shape {shp}, got "
                                 f"{np.shape(getattr(self, name))}")
        if np.shape(self.heights) != (shp[2],):
            raise ValueError(f"TransitionTable.heights: expected shape [{shp[2]}], got "
                             f"{np.shape(self.heights)}")
        if shp[0] != self.grid.n_states:
            raise ValueError(f"TransitionTable: {shp[0]} rows but the grid has "
                             f"{self.grid.n_states} states (N + 1)")

    @property
    def n_states(self) -> int:
        return int(np.shape(self.next_index)[0])

    @property
    def n_actions(self) -> int:
        return int(np.shape(self.next_index)[1])

    @property
    def n_heights(self) -> int:
        return int(np.shape(self.next_index)[2])


# --- Specification and hashing ------------------------------------------------------------

def _leaves_dict(module) -> dict:
    out = {}
    for f in module.__dataclass_fields__:
        v = getattr(module, f)
        out[f] = np.asarray(v).tolist() if not isinstance(v, (str, int, float)) else v
    return out


def table_spec(params: ModelParams, grid: Grid, actions: Action, heights) -> dict:
    """JSON-able description of everything the table depends on (hashed into ``spec_hash``)."""
    from compassgait._version import __version__

    return {
        "format": TABLE_FORMAT_VERSION,
        "package_version": __version__,
        "params": _leaves_dict(params),
        "grid": grid.to_dict(),
        "heights": np.asarray(heights, dtype=np.float64).tolist(),
        "actions": _leaves_dict(actions),
    }


def spec_hash(spec: dict) -> str:
    """sha256 of the canonical JSON of a :func:`table_spec` (floats printed round-trip exact)."""
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()


def data_hash(arrays: dict) -> str:
    """sha256 over the table arrays (fixed field order, dtype and shape included)."""
    h = hashlib.sha256()
    for name in ARRAY_FIELDS:
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def metadata_path(path) -> Path:
    p = Path(path)
    return p.with_suffix(".json")


def parts_dir(path) -> Path:
    p = Path(path)
    return p.with_suffix(".parts")


# --- Building -----------------------------------------------------------------------------

def _check_actions(actions: Action) -> int:
    if not isinstance(actions, Action):
        raise ValueError("actions: expected a stacked Action (compassgait.stack_actions)")
    a = np.shape(actions.alpha_des)
    if len(a) != 1 or a[0] == 0:
        raise ValueError(f"actions: expected a stacked Action with one batch axis [A], got "
                         f"alpha_des shape {a}")
    return int(a[0])


def _chunk_core(params, grid: Grid, heights, actions, states, action_idx):
    """states [C, 4], action_idx [C] -> dict of [C, K] arrays.

    The steps run through :func:`compassgait.batch.pool_steps` (a cache-resident pool of
    lanes refilled as swings finish), which gives the same outcomes as a ``vmap`` of
    :func:`~compassgait.step.step_unchecked` without waiting on each chunk's slowest swing.
    """
    acts = jax.tree_util.tree_map(lambda v: v[action_idx], actions)
    out = pool_steps(params, states, acts, heights, track_convergence=False)
    idx = jnp.where(out.fallen, FALL_STATE, grid.bin(out.next_state))
    return {"next_index": idx.astype(jnp.int32), "distance": out.distance,
            "duration": out.duration, "energy": out.energy, "fallen": out.fallen}


@functools.lru_cache(maxsize=8)
def _sharded_chunk_jit(devices: tuple):
    """The chunk function with the pair axis split over a 1-D mesh of ``devices``.

    Each device runs its own lane pool on its slice (``jax.shard_map``, no communication).
    A single device uses the same shard_map program (a 1-device mesh), so that the compiled
    per-device arithmetic, and hence the table, is bit-identical for any device count.
    """
    from jax.sharding import Mesh, NamedSharding
    from jax.sharding import PartitionSpec as P

    mesh = Mesh(np.array(devices), (MESH_AXIS,))
    shard = NamedSharding(mesh, P(MESH_AXIS))

    def sharded(params, grid, heights, actions, states, action_idx):
        local = jax.shard_map(
            lambda s, a: _chunk_core(params, grid, heights, actions, s, a), mesh=mesh,
            in_specs=(P(MESH_AXIS), P(MESH_AXIS)), out_specs=P(MESH_AXIS), check_vma=False)
        return local(states, action_idx)

    return jax.jit(sharded), shard


def _put(arr: np.ndarray, sharding):
    if sharding is None:
        return jnp.asarray(arr)
    return jax.make_array_from_callback(arr.shape, sharding, lambda idx: arr[idx])


def _fetch(x) -> np.ndarray:
    if jax.process_count() > 1:  # pragma: no cover - multi-host only
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _load_chunk(f: Path, n: int, k: int) -> dict | None:
    try:
        with np.load(f) as z:
            d = {name: np.asarray(z[name]) for name in ARRAY_FIELDS}
    except Exception:
        return None
    if any(v.shape != (n, k) for v in d.values()):
        return None
    return d


def build_table(params: ModelParams, grid: Grid, actions: Action, heights=None, *,
                path=None, chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = True,
                devices=None, resume: bool = True, overwrite: bool = False,
                keep_parts: bool = False,
                on_chunk: Callable[[int, int], None] | None = None) -> TransitionTable:
    """Simulate every grid state x action x height and bin the successors (see module doc).

    Args:
        params: model parameters (``max_step_time`` bounds each swing).
        grid: the state grid (N states; the table has S = N + 1 rows).
        actions: stacked :class:`Action` [A].
        heights: terrain heights [K] (m); default the thesis's 17.
        path: optional ``.npz`` cache. If it exists with the same ``spec_hash`` it is loaded
            (after verifying ``data_hash``); a different hash raises ``ValueError`` unless
            ``overwrite``. Partial results go to ``<stem>.parts/`` and are resumed.
        chunk_size: pairs per chunk (rounded up to a multiple of the device count).
        progress: show a tqdm bar over chunks.
        devices: devices to shard each chunk over (default ``jax.devices()``).
        resume: reuse finished chunks of an interrupted build (same spec and chunk size).
        keep_parts: keep the chunk folder after the final table is written.
        on_chunk: called as ``on_chunk(i, n_chunks)`` after chunk ``i`` is finished and saved.
    Returns:
        the :class:`TransitionTable`.
    """
    if not isinstance(grid, Grid):
        raise ValueError("grid: expected a compassgait.mdp.Grid")
    h = thesis_heights() if heights is None else check_heights(heights)
    n_act = _check_actions(actions)
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size={chunk_size}: must be >= 1")
    spec = table_spec(params, grid, actions, h)
    shash = spec_hash(spec)

    path = None if path is None else Path(path)
    if path is not None and path.suffix != ".npz":
        raise ValueError(f"path={path}: the table file must end in .npz")
    if path is not None and path.exists() and not overwrite:
        meta = read_metadata(path)
        if meta.get("spec_hash") != shash:
            diff = sorted(k for k in spec if meta.get("spec", {}).get(k) != spec[k])
            raise ValueError(
                f"cached table {path} was built from different inputs (spec_hash "
                f"{str(meta.get('spec_hash'))[:12]} != {shash[:12]}; differing: {diff}); "
                "delete it, pass overwrite=True, or choose another path")
        return load_table(path)

    devices = tuple(jax.devices() if devices is None else devices)
    n_dev = len(devices)
    csize = -(-int(chunk_size) // n_dev) * n_dev
    n_grid, k = grid.n_grid, h.shape[0]
    n_pairs = n_grid * n_act
    n_chunks = -(-n_pairs // csize)
    writer = jax.process_index() == 0

    parts = None
    if path is not None:
        parts = parts_dir(path)
        manifest = {"spec_hash": shash, "chunk_size": csize, "n_chunks": n_chunks,
                    "n_pairs": n_pairs}
        mf = parts / "manifest.json"
        if parts.exists() and overwrite:  # --overwrite: never resume stale chunks
            shutil.rmtree(parts)
        if parts.exists() and mf.exists() and resume:
            try:
                old = json.loads(mf.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise ValueError(f"partial build {parts}: unreadable manifest ({exc}); delete "
                                 "the folder to start over") from exc
            if old != manifest:
                raise ValueError(
                    f"partial build {parts} belongs to a different build (its manifest "
                    f"{ {k_: old.get(k_) for k_ in manifest} } != {manifest}); delete the "
                    "folder, or resume with the same inputs and chunk_size")
        elif parts.exists():
            shutil.rmtree(parts)
        if writer:
            parts.mkdir(parents=True, exist_ok=True)
            write_json(mf, manifest)

    fn, sharding = _sharded_chunk_jit(devices)
    h_dev = jnp.asarray(h)
    states_all = grid.states()
    out = {name: np.zeros((n_pairs, k), dtype=dt) for name, dt in
           (("next_index", np.int32), ("distance", np.float64), ("duration", np.float64),
            ("energy", np.float64), ("fallen", bool))}

    from tqdm.auto import tqdm

    bar = tqdm(range(n_chunks), desc="transition table", unit="chunk", disable=not progress)
    for i in bar:
        lo, hi = i * csize, min((i + 1) * csize, n_pairs)
        cf = None if parts is None else parts / f"chunk_{i:06d}.npz"
        done = _load_chunk(cf, hi - lo, k) if (cf is not None and cf.exists()) else None
        if done is None:
            pair = np.arange(lo, lo + csize) % n_pairs
            s_idx, a_idx = pair // n_act, (pair % n_act).astype(np.int32)
            res = fn(params, grid, h_dev, actions, _put(states_all[s_idx], sharding),
                     _put(a_idx, sharding))
            done = {name: _fetch(res[name])[: hi - lo] for name in ARRAY_FIELDS}
            if cf is not None and writer:
                atomic_savez(cf, **done)
            if on_chunk is not None:
                on_chunk(i, n_chunks)
        for name in ARRAY_FIELDS:
            out[name][lo:hi] = done[name]

    arrays = {}
    for name, arr in out.items():
        full = np.zeros((grid.n_states, n_act, k), dtype=arr.dtype)
        full[1:] = arr.reshape(n_grid, n_act, k)
        arrays[name] = full
    arrays["fallen"][FALL_STATE] = True
    table = TransitionTable(heights=jnp.asarray(h), grid=grid, spec_hash=shash,
                            **{n: jnp.asarray(v) for n, v in arrays.items()})
    if path is not None and writer:
        save_table(path, table, spec=spec, arrays=arrays)
        if not keep_parts and parts is not None:
            shutil.rmtree(parts, ignore_errors=True)
    return table


# --- Saving and loading -------------------------------------------------------------------

def save_table(path, table: TransitionTable, *, spec: dict | None = None,
               arrays: dict | None = None) -> Path:
    """Write ``table`` to ``path`` (.npz) and its metadata JSON (atomic, arrays first)."""
    path = Path(path)
    arrays = arrays or {n: np.asarray(getattr(table, n)) for n in ARRAY_FIELDS}
    atomic_savez(path, heights=np.asarray(table.heights), **arrays)
    meta = {
        "format": TABLE_FORMAT_VERSION,
        "spec_hash": table.spec_hash,
        "data_hash": data_hash(arrays),
        "shape": list(arrays["next_index"].shape),
        "grid": table.grid.to_dict(),
        "heights": np.asarray(table.heights).tolist(),
        "spec": spec,
        "n_devices": len(jax.devices()),  # provenance only (results do not depend on it)
    }
    write_json(metadata_path(path), meta)
    return path


def read_metadata(path) -> dict:
    """The JSON metadata of a saved table; ``ValueError`` if missing or unreadable."""
    mp = metadata_path(path)
    try:
        meta = json.loads(Path(mp).read_text())
    except FileNotFoundError as exc:
        raise ValueError(f"table metadata {mp} is missing (a table file needs its .json)") \
            from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"table metadata {mp} is corrupted ({exc}); delete it and rebuild") \
            from exc
    if not isinstance(meta, dict) or "spec_hash" not in meta or "data_hash" not in meta:
        raise ValueError(f"table metadata {mp} lacks spec_hash/data_hash; not a table file")
    return meta


def load_table(path, *, expected_hash: str | None = None) -> TransitionTable:
    """Load a saved table, verifying its data hash (and ``expected_hash`` if given)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"table file {path} not found")
    meta = read_metadata(path)
    if meta.get("format") != TABLE_FORMAT_VERSION:
        raise ValueError(f"table {path}: format {meta.get('format')} != "
                         f"{TABLE_FORMAT_VERSION}; rebuild it")
    if expected_hash is not None and meta["spec_hash"] != expected_hash:
        raise ValueError(f"table {path}: spec_hash {meta['spec_hash'][:12]} != expected "
                         f"{expected_hash[:12]} (built from different inputs)")
    try:
        with np.load(path) as z:
            arrays = {n: np.asarray(z[n]) for n in ARRAY_FIELDS}
            heights = np.asarray(z["heights"])
    except Exception as exc:
        raise ValueError(f"table file {path} is corrupted or unreadable ({exc}); delete it "
                         "and rebuild") from exc
    if data_hash(arrays) != meta["data_hash"]:
        raise ValueError(f"table file {path} is corrupted: its data hash does not match the "
                         "metadata; delete it and rebuild")
    grid = Grid.from_dict(meta["grid"])
    return TransitionTable(heights=jnp.asarray(heights), grid=grid,
                           spec_hash=meta["spec_hash"],
                           **{n: jnp.asarray(v) for n, v in arrays.items()})


__all__ = [
    "ARRAY_FIELDS", "DEFAULT_CHUNK_SIZE", "TABLE_FORMAT_VERSION", "TransitionTable",
    "build_table", "data_hash", "load_table", "read_metadata", "save_table", "spec_hash",
    "table_spec",
]
