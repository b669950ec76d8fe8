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
which is most of this package's programs). The folder is bounded: past
:data:`MAX_SIZE_BYTES` the least recently used entries are deleted. Deleting the folder
clears it; nothing else refers to it.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "COMPASSGAIT_JAX_CACHE"
"""Environment variable: the cache folder, or ``off`` (also ``0``, ``none``, ``false``)."""
OFF_VALUES = ("off", "0", "none", "false", "no")
"""Values of ``--jax-cache`` / :data:`ENV_VAR` that disable the cache (case-insensitive)."""
MAX_SIZE_BYTES = 2 * 1024**3
"""Size bound of the cache folder [bytes] (2 GiB): JAX deletes the least recently used
entries past it."""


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
    jax.config.update("jax_compilation_cache_max_size", MAX_SIZE_BYTES)
    return path


__all__ = ["ENV_VAR", "MAX_SIZE_BYTES", "OFF_VALUES", "default_cache_dir",
           "enable_compile_cache", "resolve_cache_dir"]
