"""Every CPU core by default: split the host into one XLA device per available core.

XLA's CPU backend runs one jitted computation per device on one thread pool, and the pooled
evaluators (:func:`compassgait.batch.step_batch`, the table builder, the GA and the closed
loop) reach all cores by splitting their items over ``jax.devices()``. A plain ``import jax``
gives one CPU device, so entry points (the ``compassgait`` CLI, the experiments, the
benchmarks) call :func:`use_all_cores` first. It only acts when the user has not set
``XLA_FLAGS`` and no JAX backend is initialised yet; the library itself never calls it (no
global state is changed by importing or using ``compassgait``).

A library user who wants the same in their own script does, before any JAX computation::

    from compassgait.devices import use_all_cores
    use_all_cores()          # or: XLA_FLAGS=--xla_force_host_platform_device_count=N

and then passes nothing else: ``step_batch``, ``run_ga`` / ``sweep``, ``closed_loop_walks`` and
``build_table`` use every local device by default.
"""

from __future__ import annotations

import os
import sys

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def available_cores() -> int:
    """CPU cores this process may run on (``os.sched_getaffinity``; ``os.cpu_count`` else)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _backend_initialised() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # pragma: no cover - private API moved: assume the worst
        return True


def use_all_cores(environ=None) -> int | None:
    """Set ``XLA_FLAGS`` to one host device per available core, if the user has not set it.

    Call it before the first JAX computation (before ``import jax`` is safest). Returns the
    device count it asked for, or ``None`` when it left things alone (``XLA_FLAGS`` already
    set, even to an empty string, or a JAX backend already initialised).
    """
    env = os.environ if environ is None else environ
    if "XLA_FLAGS" in env or (environ is None and _backend_initialised()):
        return None
    n = available_cores()
    env["XLA_FLAGS"] = f"{DEVICE_COUNT_FLAG}={n}"
    return n


def device_header() -> str:
    """One line for a run header: device count and kind (initialises the JAX backend)."""
    import jax

    devs = jax.devices()
    return (f"{len(devs)} {devs[0].platform} device(s) "
            f"({available_cores()} cores available; XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r})")


def n_devices() -> int:
    """``len(jax.devices())`` (for benchmark JSON and table metadata)."""
    import jax

    return len(jax.devices())


__all__ = ["DEVICE_COUNT_FLAG", "available_cores", "device_header", "n_devices", "use_all_cores"]
