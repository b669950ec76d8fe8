"""One way to split work over devices: a 1-D mesh and ``jax.shard_map`` along the leading axis.

Every parallel evaluator (``step_batch``, the table builder, successor simulation) shards its
items over a 1-D :class:`jax.sharding.Mesh` of devices with no communication: each device runs
the same per-device program on its slice. The same code runs on one CPU (a 1-device mesh), the
host split into several XLA devices, several GPUs, or several processes (``jax.distributed``).
"""

from __future__ import annotations

import os
import re
import sys
import threading
import time
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "items"
"""Name of the one mesh axis."""


def mesh_1d(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh over ``devices`` (default ``jax.devices()``)."""
    devs = tuple(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("devices: expected at least one device")
    return Mesh(np.array(devs), (AXIS,))


def leading_sharding(mesh: Mesh) -> NamedSharding:
    """Arrays split along their leading axis over ``mesh``."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def shard_leading(fn: Callable, mesh: Mesh, sharded: Sequence[bool]) -> Callable:
    """``fn`` run per device: arguments with ``sharded[i]`` True are split along their leading
    axis (every leaf), the others replicated; outputs are concatenated along the leading axis.
    No communication between devices (``check_vma=False``: the bodies are independent)."""
    specs = tuple(PartitionSpec(AXIS) if s else PartitionSpec() for s in sharded)
    return jax.shard_map(fn, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(AXIS),
                         check_vma=False)


def put_leading(arr: np.ndarray, sharding: NamedSharding | None):
    """Place a host array split along its leading axis (works with several processes: each
    process supplies its addressable shards)."""
    if sharding is None:
        return jax.numpy.asarray(arr)
    return jax.make_array_from_callback(arr.shape, sharding, lambda idx: arr[idx])


def fetch(x) -> np.ndarray:
    """A (possibly multi-process) sharded array as one host array."""
    if jax.process_count() > 1:  # pragma: no cover - multi-process only
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


DEFAULT_HEARTBEAT_S = 10
"""Seconds without a sign of life after which a multi-process run declares a peer lost
(:func:`watch_peers`). JAX's own coordination heartbeat is set to four times this
(:data:`JAX_HEARTBEAT_FACTOR`), so that the one-line report of :func:`watch_peers` comes
first and JAX's multi-line log does not."""

JAX_HEARTBEAT_FACTOR = 4
"""JAX's ``heartbeat_timeout_seconds`` over ours. With twice ours, JAX's service once declared
the killed peer dead at the same moment as :func:`watch_peers` (its log came first, on the
loaded 2-core machine); :func:`watch_peers` reports within 11/8 of ours."""

_heartbeat_s = DEFAULT_HEARTBEAT_S


def init_distributed(coordinator: str, num_processes: int, process_id: int, *,
                     heartbeat_s: int = DEFAULT_HEARTBEAT_S) -> None:
    """Join a multi-process JAX run (``jax.distributed``) before any JAX computation.

    coordinator: ``HOST:PORT`` of process 0; every process passes the same address and
    ``num_processes`` and its own ``process_id`` in [0, num_processes). On CPU the processes'
    collectives go through gloo. Afterwards ``jax.devices()`` lists every process's devices,
    so the sharded evaluators split their work over all of them (each process computes its
    addressable shards); process 0 writes the results. ``heartbeat_s`` (integer >= 1): a peer
    silent this long is reported lost by :func:`watch_peers`; JAX's coordination service
    declares it dead after ``JAX_HEARTBEAT_FACTOR * heartbeat_s``
    (``heartbeat_timeout_seconds``).
    """
    global _heartbeat_s
    host, sep, port = str(coordinator).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--coordinator={coordinator!r}: expected HOST:PORT (port 1-65535)")
    if int(num_processes) < 1:
        raise ValueError(f"--num-processes={num_processes}: must be an integer >= 1")
    if not 0 <= int(process_id) < int(num_processes):
        raise ValueError(f"--process-id={process_id}: must lie in [0, {int(num_processes) - 1}]")
    if isinstance(heartbeat_s, bool) or int(heartbeat_s) != heartbeat_s or heartbeat_s < 1:
        raise ValueError(f"--heartbeat-s={heartbeat_s}: must be an integer >= 1 (seconds)")
    # CPU processes exchange shards through gloo (GPU processes use NCCL regardless)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=str(coordinator),
                               num_processes=int(num_processes), process_id=int(process_id),
                               heartbeat_timeout_seconds=JAX_HEARTBEAT_FACTOR * int(heartbeat_s))
    _heartbeat_s = int(heartbeat_s)


def _coordination_client():
    """The ``jax.distributed`` key-value client (private JAX API; ``None`` if it moved)."""
    try:
        from jax._src import distributed

        return distributed.global_state.client
    except Exception:  # pragma: no cover - private API moved
        return None


def exit_on_peer_lost(message: str) -> None:
    """Default ``on_lost`` of :func:`watch_peers`: print ``message`` as one line on stderr
    (after a newline) and end the process at once with exit code 3 (``os._exit``: JAX's
    shutdown barrier would wait for the lost peer and end in a multi-line log)."""
    # the newline ends a progress bar's line (tqdm redraws it with a carriage return)
    print(f"\n{message}", file=sys.stderr, flush=True)
    os._exit(3)


class watch_peers:  # noqa: N801 - used as a context manager, like a function
    """Context manager: report a lost peer process of a multi-process run within the heartbeat.

    Enter it in every process at the same point, right after a collective (so that all
    start beating together). Inside the block, a daemon thread beats every
    ``heartbeat_s / 4`` in the coordination service's key-value store
    (``compassgait/beat/<n>/<rank>``) and reads the other processes' beats; a peer whose beat
    has not changed for ``heartbeat_s`` (or, on a process other than 0, a coordination service
    that has not answered for that long: process 0 is gone) is reported once through
    ``on_lost(message)``, whose default prints one line and ends the process
    (:func:`exit_on_peer_lost`). A second thread does the checking, so a hung key-value call
    cannot hide a loss, and both work while the main thread is busy (a long chunk, a
    compile; XLA compiles without holding the GIL). An exception leaving the block goes
    through :meth:`collective_failed` first, which turns a collective's failure into the same
    report. A normal exit marks this process done, so that its peers stop watching it. With
    one process, or without JAX's key-value client, the block does nothing.
    """

    _count = 0

    def __init__(self, on_lost=None, heartbeat_s: float | None = None, what: str = ""):
        self.on_lost = exit_on_peer_lost if on_lost is None else on_lost
        self.heartbeat_s = float(_heartbeat_s if heartbeat_s is None else heartbeat_s)
        self.what = what
        self.rank, self.n = jax.process_index(), jax.process_count()
        self.client = _coordination_client() if self.n > 1 else None
        self.lost: list[int] = []
        self._lock = threading.Lock()
        self._reported = threading.Event()
        self._stop = threading.Event()

    def message(self, lost, cause: str) -> str:
        """One line: who was lost, why it is known, which process stops."""
        who = ", ".join(f"process {p}" for p in lost) if lost else "a peer process"
        head = f"{self.what}: " if self.what else ""
        return f"{head}{who} of {self.n} was lost ({cause}); process {self.rank} stops"

    def _report(self, lost, cause: str) -> None:
        with self._lock:
            if self._reported.is_set():
                return
            self.lost = list(lost)
            self._reported.set()
        self.on_lost(self.message(lost, cause))

    def __enter__(self):
        if self.client is None:
            return self
        watch_peers._count += 1
        self._prefix = f"compassgait/beat/{watch_peers._count}/"
        now = time.monotonic()
        self._seen = {p: (None, now) for p in range(self.n) if p != self.rank}
        self._done: set[int] = set()
        self._last_ok = now
        for target, name in ((self._beat, "compassgait-beat"), (self._check, "compassgait-check")):
            threading.Thread(target=target, daemon=True, name=name).start()
        return self

    def _beat(self) -> None:
        k = 0
        while not self._stop.is_set():
            try:
                self.client.key_value_set(f"{self._prefix}{self.rank}", str(k),
                                          allow_overwrite=True)
                k += 1
                for p in list(self._seen):
                    try:
                        v = self.client.key_value_try_get(f"{self._prefix}{p}")
                    except Exception:  # not written yet (NOT_FOUND)
                        continue
                    if v == "done":
                        self._done.add(p)
                    elif v != self._seen[p][0]:
                        self._seen[p] = (v, time.monotonic())
                self._last_ok = time.monotonic()
            except Exception:  # the service did not answer: the checker judges the silence
                pass
            self._stop.wait(self.heartbeat_s / 4)

    def _check(self) -> None:
        while not self._stop.wait(self.heartbeat_s / 8):
            now = time.monotonic()
            if self.rank != 0 and now - self._last_ok > self.heartbeat_s:
                self._report([0], "the coordination service on process 0 has not answered "
                                  f"for {self.heartbeat_s:g} s")
                return
            stale = [p for p, (_, t) in self._seen.items()
                     if p not in self._done and now - t > self.heartbeat_s]
            if stale:
                self._report(stale, f"no heartbeat for {self.heartbeat_s:g} s")
                return

    def collective_failed(self, exc: BaseException) -> bool:
        """Report the peer lost behind ``exc``, an exception raised during the run: with two
        processes and a connection error (gloo), the other process at once; for another
        connection or runtime error, the process whose beat stops within the heartbeat
        (waited for). Returns whether a loss was reported (``False``: ``exc`` is an error of
        its own, e.g. a ``ValueError`` every process raises alike; re-raise it)."""
        if self.n < 2:
            return False
        text = " ".join(str(exc).split())
        link = "Gloo" in text or "onnection" in text
        if self.n == 2 and link:
            # gloo: "... [pair.cc:538] Read error [HOST]:PORT: Connection reset by peer" or
            # "... [pair.cc:547] Connection closed by peer [HOST]:PORT"
            reason = re.sub(r"^\[[^\]]*\]\s*", "", text.rsplit(": ", 1)[-1]).split(" [")[0][:80]
            self._report([1 - self.rank], f"its connection closed: {reason}")
        elif self.client is not None and (link or isinstance(exc, RuntimeError)):
            self._reported.wait(1.5 * self.heartbeat_s)  # the checker reports a silent peer
        return self._reported.is_set()

    def __exit__(self, exc_type, exc, tb):
        if self.n > 1 and isinstance(exc, Exception):
            self.collective_failed(exc)  # reports (and by default exits) if a peer was lost
        if self.client is None:
            return False
        self._stop.set()
        if exc_type is None:  # on an error the beat just stops: the peers see it within
            try:              # the heartbeat
                self.client.key_value_set(f"{self._prefix}{self.rank}", "done",
                                          allow_overwrite=True)
            except Exception:  # pragma: no cover - the service is gone: nobody to tell
                pass
        return False


__all__ = ["AXIS", "DEFAULT_HEARTBEAT_S", "JAX_HEARTBEAT_FACTOR", "exit_on_peer_lost", "fetch",
           "init_distributed", "leading_sharding", "mesh_1d", "put_leading", "shard_leading",
           "watch_peers"]
