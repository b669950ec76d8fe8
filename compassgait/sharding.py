"""One way to split work over devices: a 1-D mesh and ``jax.shard_map`` along the leading axis.

Every parallel evaluator (``step_batch``, the table builder, successor simulation) shards its
items over a 1-D :class:`jax.sharding.Mesh` of devices with no communication: each device runs
the same per-device program on its slice. The same code runs on one CPU (a 1-device mesh), the
host split into several XLA devices, several GPUs, or several processes (``jax.distributed``).
"""

from __future__ import annotations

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


def init_distributed(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join a multi-process JAX run (``jax.distributed``) before any JAX computation.

    coordinator: ``HOST:PORT`` of process 0; every process passes the same address and
    ``num_processes`` and its own ``process_id`` in [0, num_processes). On CPU the processes'
    collectives go through gloo. Afterwards ``jax.devices()`` lists every process's devices,
    so the sharded evaluators split their work over all of them (each process computes its
    addressable shards); process 0 writes the results.
    """
    host, sep, port = str(coordinator).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--coordinator={coordinator!r}: expected HOST:PORT (port 1-65535)")
    if int(num_processes) < 1:
        raise ValueError(f"--num-processes={num_processes}: must be an integer >= 1")
    if not 0 <= int(process_id) < int(num_processes):
        raise ValueError(f"--process-id={process_id}: must lie in [0, {int(num_processes) - 1}]")
    # CPU processes exchange shards through gloo (GPU processes use NCCL regardless)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=str(coordinator),
                               num_processes=int(num_processes), process_id=int(process_id))


__all__ = ["AXIS", "fetch", "init_distributed", "leading_sharding", "mesh_1d", "put_leading",
           "shard_leading"]
