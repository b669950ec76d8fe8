"""JAX's persistent compilation cache, switched on by the entry points only.

Most of a short run's wall time (``compassgait step``: one step, microseconds of work) is XLA
compiling the step program. With the persistent cache, a compiled program is written to disk
and every later process that compiles the same program (same code, shapes, dtypes, device
count and XLA flags: JAX's cache key) loads it instead. The ``compassgait`` CLI (and so
``compassgait reproduce``), the experiments' command lines and the benchmarks call
:func:`enable_compile_cache` at entry; importing or calling the library never does (no global
JAX setting changes on import, as with float64).

Where the cache lives, first match wins:

1. the CLI's ``--jax-cache DIR`` (``--jax-cache off`` disables it for that run);
2. the environment variable ``COMPASSGAIT_JAX_CACHE`` (a folder, or ``off``);
3. ``${XDG_CACHE_HOME:-~/.cache}/compassgait/jax``.

Every program is cached, however short its compile (JAX's default skips those under 1 s,
which is most of this package's programs). The folder is bounded: when a process enables the
cache and finds the folder above :data:`MAX_SIZE_BYTES`, it deletes the oldest entries until
the folder is under :data:`PRUNE_TO_FRACTION` of it (:func:`prune`; once per process, so a
compile does not pay for a scan of the folder, as JAX's own size limit does on every write).
Deleting the folder clears it; nothing else refers to it.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "COMPASSGAIT_JAX_CACHE"
"""Environment variable: the cache folder, or ``off`` (also ``0``, ``none``, ``false``)."""
OFF_VALUES = ("off", "0", "none", "false", "no")
"""Values of ``--jax-cache`` / :data:`ENV_VAR` that disable the cache (case-insensitive)."""
MAX_SIZE_BYTES = 2 * 1024**3
"""Size bound of the cache folder [bytes] (2 GiB), checked when the cache is enabled."""
PRUNE_TO_FRACTION = 0.75
"""A folder above :data:`MAX_SIZE_BYTES` is pruned to this fraction of it, oldest first."""


def default_cache_dir(environ=None) -> Path:
    """``${XDG_CACHE_HOME:-~/.cache}/compassgait/jax`` (``environ`` default ``os.environ``)."""
    env = os.environ if environ is None else environ
    base = env.get("XDG_CACHE_HOME") or str(Path("~/.cache").expanduser())
    return Path(base) / "compassgait" / "jax"


def resolve_cache_dir(choice: str | None = None, environ=None) -> Path | None:
    """The cache folder for ``choice`` (the ``--jax-cache`` value; None = not given), else
    :data:`ENV_VAR`, else :func:`default_cache_dir`; None when the cache is off."""
    env = os.environ if environ is None else environ
    value = choice if choice is not None else env.get(ENV_VAR)
    if value is None or value.strip() == "":
        return default_cache_dir(env)
    if value.strip().lower() in OFF_VALUES:
        return None
    return Path(value).expanduser()


def enable_compile_cache(choice: str | None = None, environ=None) -> Path | None:
    """Switch JAX's persistent compilation cache on at the folder :func:`resolve_cache_dir`
    picks (call it at an entry point, before the first compilation); returns the folder, or
    None when the cache is off. Every program is cached (no minimum compile time or entry
    size), the folder bounded by :data:`MAX_SIZE_BYTES`."""
    import jax

    path = resolve_cache_dir(choice, environ)
    if path is None:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # -1: no minimum
    jax.config.update("jax_compilation_cache_max_size", -1)  # bounded by prune() instead
    prune(path)
    return path


def prune(path, max_bytes: int = MAX_SIZE_BYTES) -> int:
    """Delete the oldest files (by modification time) of the cache folder ``path`` until it
    holds at most ``PRUNE_TO_FRACTION * max_bytes``, if it holds more than ``max_bytes``;
    returns the number of files deleted (0 for a missing folder). Files another process
    deletes meanwhile are skipped; a deleted entry is only compiled again."""
    try:
        entries = [(e.stat().st_mtime, e.stat().st_size, e.path)
                   for e in os.scandir(path) if e.is_file()]
    except (FileNotFoundError, NotADirectoryError):
        return 0
    total = sum(size for _, size, _ in entries)
    if total <= max_bytes:
        return 0
    removed = 0
    for _, size, name in sorted(entries):
        if total <= PRUNE_TO_FRACTION * max_bytes:
            break
        try:
            os.remove(name)
        except FileNotFoundError:
            continue
        total -= size
        removed += 1
    return removed


__all__ = ["ENV_VAR", "MAX_SIZE_BYTES", "OFF_VALUES", "PRUNE_TO_FRACTION", "default_cache_dir",
           "enable_compile_cache", "prune", "resolve_cache_dir"]
