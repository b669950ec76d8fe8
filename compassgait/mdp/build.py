"""Building the transition table: every grid state x action x height, chunked and resumable.

:func:`build_table` runs :func:`simulate_chunk` (the pooled batch evaluator
:func:`compassgait.batch.pool_steps`, sharded over devices by :mod:`compassgait.sharding`)
over (state, action) pairs in fixed-size chunks and bins the successors on the grid. With a
``path`` it writes the table (:func:`compassgait.mdp.table.save_table`); finished chunks go to
``<stem>.parts/`` first, so an interrupted build resumes where it stopped. A cached table is
reused only if its ``spec_hash`` (inputs + the step layer's code version) matches.
"""

from __future__ import annotations

import contextlib
import functools
import json
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import status as step_status
from compassgait.batch import pool_steps
from compassgait.control.action import Action
from compassgait.control.base import check_controller
from compassgait.io import atomic_savez, write_json
from compassgait.locking import OutputLock, busy_message, holder, lock_path, output_lock
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.table import (
    ARRAY_FIELDS,
    OFF_GRID,
    TransitionTable,
    load_table,
    parts_dir,
    read_metadata,
    save_table,
    spec_hash,
    table_spec,
)
from compassgait.model.params import ModelParams
from compassgait.sharding import (
    exit_on_peer_lost,
    fetch,
    leading_sharding,
    mesh_1d,
    put_leading,
    shard_leading,
    watch_peers,
)
from compassgait.terrain import check_heights, thesis_heights

DEFAULT_CHUNK_SIZE = 65536
"""(state, action) pairs per chunk: bounds memory at ~C x K x (4 + 4) floats per array (about
80 MB of outputs at 65,536 pairs and K = 17). Each chunk is its own lane-pool run, which idles
lanes while its last swings finish, so larger chunks waste less: at 2,048 pairs that tail cost
45 % of the stride-2 walking table's build, and 8,192 built it 1.8x faster. For the full
54-action table (22 chunks), 65,536 built it 1.14-1.16x faster than 8,192 in two alternating
same-process pairs (67.4 / 77.2 s, 71.8 / 83.2 s), and one 65,536-pair chunk ran at 1.09-1.11x
eight 8,192-pair chunks of the same pairs (docs/performance.md)."""


def chunk_layout(n_pairs: int, chunk_size: int, n_devices: int) -> tuple[int, int]:
    """(pairs per chunk, chunks) for ``n_pairs`` pairs in chunks of at most ``chunk_size``
    (rounded up to a multiple of the device count), the chunks made equal so that the last
    one is not mostly padding."""
    cap = -(-int(chunk_size) // n_devices) * n_devices
    n_chunks = max(1, -(-int(n_pairs) // cap))
    per = -(-int(n_pairs) // n_chunks)
    return -(-per // n_devices) * n_devices, n_chunks


def start_chunk(params: ModelParams, heights, actions: Action, states_all, i: int, csize: int,
                n_act: int, sharding, devices: tuple, grid: Grid | None = None) -> dict:
    """Dispatch chunk ``i`` (pairs ``i * csize ..``, wrapping around to pad the last one) of
    the states_all [N, 4] x A actions pairs, state-major, to :func:`simulate_chunk`;
    asynchronous (fetch the result to wait for it)."""
    n_pairs = states_all.shape[0] * n_act
    pair = np.arange(i * csize, (i + 1) * csize) % n_pairs
    return simulate_chunk(params, heights, actions,
                          put_leading(states_all[pair // n_act], sharding),
                          put_leading((pair % n_act).astype(np.int32), sharding), grid,
                          devices=devices)


def _check_actions(actions: Action) -> int:
    # any controller type (compassgait.control.Controller), stacked [A]
    return check_controller(actions, "actions", stacked=True)


def simulate_pairs(params: ModelParams, heights, actions: Action, states, action_idx,
                   grid: Grid | None = None) -> dict:
    """One device's share: states [C, 4], action_idx [C] -> dict of [C, K] outcomes.

    The steps run through :func:`compassgait.batch.pool_steps` (a cache-resident pool of
    lanes refilled as swings finish), which gives the same outcomes as a ``vmap`` of
    :func:`~compassgait.step.step_unchecked` without waiting on each chunk's slowest swing.
    Returns next_state [C, K, 4] (SI, 0 where the step failed), distance, duration, energy,
    fallen and status [C, K]; with a ``grid`` also next_index [C, K] (the binned successor, 0
    for a failed step or one that left the grid) and status ``OFF_GRID`` for the latter.
    """
    acts = jax.tree_util.tree_map(lambda v: v[action_idx], actions)
    out = pool_steps(params, states, acts, heights, track_convergence=False)
    res = {"next_state": jnp.where(out.fallen[..., None], 0.0, out.next_state),
           "distance": out.distance, "duration": out.duration, "energy": out.energy,
           "fallen": out.fallen, "status": out.status.astype(jnp.int8)}
    if grid is not None:
        idx = jnp.where(out.fallen, FALL_STATE, grid.bin(out.next_state))
        res["next_index"] = idx.astype(jnp.int32)
        res["status"] = jnp.where(~out.fallen & (idx == FALL_STATE), OFF_GRID,
                                  res["status"]).astype(jnp.int8)
    return res


@functools.partial(jax.jit, static_argnames=("devices",))
def simulate_chunk(params: ModelParams, heights, actions: Action, states, action_idx,
                   grid: Grid | None = None, *, devices: tuple) -> dict:
    """:func:`simulate_pairs` with the pair axis split over a 1-D mesh of ``devices``.

    Each device runs its own lane pool on its slice (``jax.shard_map``, no communication).
    A single device uses the same shard_map program (a 1-device mesh), so that the compiled
    per-device arithmetic, and hence the table, is bit-identical for any device count.
    """
    mesh = mesh_1d(devices)
    return shard_leading(lambda s, a: simulate_pairs(params, heights, actions, s, a, grid),
                         mesh, (True, True))(states, action_idx)


def _load_chunk(f: Path, n: int, k: int) -> dict | None:
    try:
        with np.load(f) as z:
            d = {name: np.asarray(z[name]) for name in ARRAY_FIELDS}
    except Exception:
        return None
    if any(v.shape != (n, k) for v in d.values()):
        return None
    return d


def _reuse_existing(path: Path | None, spec: dict, shash: str, overwrite: bool,
                    progress: bool) -> TransitionTable | None:
    """The table at ``path`` if it was built from the same inputs (``None`` if there is none
    or ``overwrite``); ``ValueError`` if it was built from other inputs."""
    if path is None or overwrite or not path.exists():
        return None
    meta = read_metadata(path)
    if meta.get("spec_hash") != shash:
        diff = sorted(k for k in spec if meta.get("spec", {}).get(k) != spec[k])
        raise ValueError(
            f"cached table {path} was built from different inputs (spec_hash "
            f"{str(meta.get('spec_hash'))[:12]} != {shash[:12]}; differing: {diff}); "
            "delete it, pass overwrite=True, or choose another path")
    table = load_table(path)
    if progress:
        print(f"[table] reused {path} (same inputs and step code, data hash verified)")
    return table


@contextlib.contextmanager
def _table_lock(path: Path | None, wait: bool, progress: bool):
    """Hold ``path``'s build lock (:mod:`compassgait.locking`) for the block. With several
    processes only process 0 holds it; every process polls its verdict through a
    collective (one per 0.5 s), so all of them wait, proceed or refuse together."""
    if path is None:
        yield
        return
    if jax.process_count() == 1:
        with output_lock(path, wait=wait, what="table build",
                         on_wait=print if progress else None):
            yield
        return
    from jax.experimental import multihost_utils

    lock, writer, told = OutputLock(path), jax.process_index() == 0, False
    try:
        while True:
            got = lock.try_acquire() if writer else False
            if bool(np.asarray(multihost_utils.broadcast_one_to_all(np.int32(got)))):
                break
            if not wait:
                raise BlockingIOError(busy_message(path, "table build"))
            if progress and not told:
                print(f"[table build] waiting: {path} is being written by {holder(path)} "
                      f"(lock {lock_path(path)})")
                told = True
            time.sleep(0.5)
        yield
    finally:
        lock.release()


def build_table(params: ModelParams, grid: Grid, actions: Action, heights=None, *,
                path=None, chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = True,
                devices=None, resume: bool = True, overwrite: bool = False,
                keep_parts: bool = False,
                on_chunk: Callable[[int, int], None] | None = None, wait: bool = True,
                on_peer_lost: Callable[[str], None] | None = None) -> TransitionTable:
    """Simulate every grid state x action x height and bin the successors (see module doc).

    Args:
        params: model parameters (``max_step_time`` bounds each swing).
        grid: the state grid (N states; the table has S = N + 1 rows).
        actions: stacked :class:`Action` [A].
        heights: terrain heights [K] (m); default the thesis's 17.
        path: optional ``.npz`` cache. If it exists with the same ``spec_hash`` it is loaded
            (after verifying ``data_hash``); a different hash raises ``ValueError`` unless
            ``overwrite``. Partial results go to ``<stem>.parts/`` and are resumed. The
            build holds ``<path>.lock`` (:mod:`compassgait.locking`): a second build of the
            same path waits for it and then reuses its table (or resumes its chunks if it
            died), or, with ``wait=False``, raises ``BlockingIOError`` naming the holder.
        chunk_size: at most this many pairs per chunk (:func:`chunk_layout`: equal chunks,
            a multiple of the device count).
        progress: show a tqdm bar over chunks.
        devices: devices to shard each chunk over (default ``jax.devices()``).
        resume: reuse finished chunks of an interrupted build (same spec and chunk size).
        keep_parts: keep the chunk folder after the final table is written.
        on_chunk: called as ``on_chunk(i, n_chunks)`` after chunk ``i`` is finished and saved.
        wait: wait for another build of the same ``path`` (default) instead of refusing.
        on_peer_lost: several processes (``jax.distributed``) only: called with one line
            (which process was lost, why, how many chunks are saved where) when a peer
            process dies; default: print it and end this process with exit code 3
            (:func:`compassgait.sharding.exit_on_peer_lost`). The loss is noticed at the next
            exchange of results, or within the heartbeat
            (:func:`compassgait.sharding.watch_peers`) while this process is busy.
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
    table = _reuse_existing(path, spec, shash, overwrite, progress)
    if table is not None:
        return table

    devices = tuple(jax.devices() if devices is None else devices)
    csize, n_chunks = chunk_layout(grid.n_grid * n_act, chunk_size, len(devices))
    build = functools.partial(_build, params, grid, actions, h, n_act, spec, shash, path,
                              csize, n_chunks, progress, devices, resume, overwrite,
                              keep_parts, on_chunk)
    if path is not None and not lock_path(path).exists():
        # no build of this path has run here: a partial build of other inputs is refused before
        # the lock file is made (a refused run leaves nothing behind); with a lock file, a
        # running build is waited for (or named with --no-wait) and the verdict is the lock's
        _partial_verdict(parts_dir(path), {"spec_hash": shash, "chunk_size": csize,
                                           "n_chunks": n_chunks,
                                           "n_pairs": grid.n_grid * n_act}, resume, overwrite)
    if jax.process_count() == 1:
        with _table_lock(path, wait, progress):
            # a build of the same path that we waited for may have finished it meanwhile
            table = _reuse_existing(path, spec, shash, overwrite, progress)
            return build() if table is None else table

    from jax.experimental import multihost_utils

    report = on_peer_lost or (lambda msg: exit_on_peer_lost(f"compassgait build_table: {msg}"))

    def lost(msg: str) -> None:
        if path is not None:
            saved = len(list(parts_dir(path).glob("chunk_*.npz")))
            msg = f"{msg}; {saved} of {n_chunks} chunks are saved in {parts_dir(path)}"
        report(msg)

    # a dead peer shows as a JaxRuntimeError of the next collective (gloo: "connection reset
    # by peer"); watch_peers tells it from an error of this process's own and reports it
    watch = watch_peers(lost)
    try:
        # every process starts watching the others' heartbeats at the same moment
        multihost_utils.sync_global_devices("compassgait.build_table: start")
    except Exception as exc:
        if watch.collective_failed(exc):
            raise RuntimeError(watch.message(watch.lost, "reported above")) from exc
        raise
    with watch, _table_lock(path, wait, progress):
        table = _reuse_existing(path, spec, shash, overwrite, progress)
        return build() if table is None else table


def _partial_verdict(parts: Path, manifest: dict, resume: bool, overwrite: bool) -> bool:
    """Whether the partial build in ``parts`` is resumed; ``ValueError`` (one line) if it
    belongs to another build or is unreadable (refused: nothing is touched)."""
    mf = parts / "manifest.json"
    resuming = resume and not overwrite and parts.exists() and mf.exists()
    if resuming:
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
    return resuming


def _build(params, grid, actions, h, n_act, spec, shash, path, csize, n_chunks, progress,
           devices, resume, overwrite, keep_parts, on_chunk) -> TransitionTable:
    """The build itself (:func:`build_table` holds the lock and watches the peers)."""
    n_grid, k = grid.n_grid, h.shape[0]
    n_pairs = n_grid * n_act
    writer = jax.process_index() == 0

    parts = None
    if path is not None:
        parts = parts_dir(path)
        manifest = {"spec_hash": shash, "chunk_size": csize, "n_chunks": n_chunks,
                    "n_pairs": n_pairs}
        mf = parts / "manifest.json"
        # every process reads the same files, so all reach the same verdict; only process 0
        # removes, creates or writes, and the others wait for it (a process that removed a
        # folder process 0 was writing into once crashed a 2-process build)
        resuming = _partial_verdict(parts, manifest, resume, overwrite)
        if writer:
            if parts.exists() and not resuming:  # --overwrite, or a stale partial build
                shutil.rmtree(parts)
            parts.mkdir(parents=True, exist_ok=True)
            write_json(mf, manifest)
        if jax.process_count() > 1:
            from jax.experimental import multihost_utils

            multihost_utils.sync_global_devices("compassgait.build_table: chunk folder ready")

    sharding = leading_sharding(mesh_1d(devices))
    h_dev = jnp.asarray(h)
    states_all = grid.states()
    # the table's arrays [S, A, K], row 0 = the fall state; chunks are written straight into
    # their grid-state rows (a view [N * A, K]), so the build holds one host copy, not two
    arrays = {name: np.zeros((grid.n_states, n_act, k), dtype=dt) for name, dt in
              (("next_index", np.int32), ("distance", np.float64), ("duration", np.float64),
               ("energy", np.float64), ("fallen", bool), ("status", np.int8))}
    out = {name: arr[1:].reshape(n_pairs, k) for name, arr in arrays.items()}

    from tqdm.auto import tqdm

    bar = tqdm(range(n_chunks), desc="transition table", unit="chunk", disable=not progress)
    resumed = 0

    def dispatch(i):
        """Start chunk i on the devices (asynchronous) unless it is on disk already."""
        lo, hi = i * csize, min((i + 1) * csize, n_pairs)
        cf = None if parts is None else parts / f"chunk_{i:06d}.npz"
        done = _load_chunk(cf, hi - lo, k) if (cf is not None and cf.exists()) else None
        if done is not None:
            return lo, hi, cf, done, None
        res = start_chunk(params, h_dev, actions, states_all, i, csize, n_act, sharding,
                          devices, grid)
        return lo, hi, cf, None, res

    # the next chunk is dispatched before this one is fetched and saved, so the devices
    # compute while the host copies, writes and refills (JAX dispatch is asynchronous)
    pending = dispatch(0) if n_chunks else None
    for i in bar:
        lo, hi, cf, done, res = pending
        pending = dispatch(i + 1) if i + 1 < n_chunks else None
        resumed += done is not None
        if done is None:
            done = {name: fetch(res[name])[: hi - lo] for name in ARRAY_FIELDS}
            if cf is not None and writer:
                atomic_savez(cf, **done)
            if on_chunk is not None:
                on_chunk(i, n_chunks)
        for name in ARRAY_FIELDS:
            out[name][lo:hi] = done[name]

    if resumed and progress:
        print(f"[table] resumed {resumed} of {n_chunks} chunks from {parts} (computed "
              f"{n_chunks - resumed})")
    arrays["fallen"][FALL_STATE] = True
    arrays["status"][FALL_STATE] = step_status.HIP_DOWN  # the absorbing fall state
    table = TransitionTable(heights=jnp.asarray(h), grid=grid, spec_hash=shash,
                            **{n: jnp.asarray(v) for n, v in arrays.items()})
    if path is not None and writer:
        save_table(path, table, spec=spec, arrays=arrays)
        if not keep_parts and parts is not None:
            shutil.rmtree(parts, ignore_errors=True)
    return table


__all__ = ["DEFAULT_CHUNK_SIZE", "build_table", "chunk_layout", "simulate_chunk",
           "simulate_pairs", "start_chunk"]
