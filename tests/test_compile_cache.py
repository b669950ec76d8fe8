"""JAX's persistent compilation cache (compassgait.compile_cache): where it lives, that the
entry points switch it on and the library does not, and that a second process loads what the
first compiled (JAX's own cache-hit events, not timing)."""

import json
import os
import subprocess
import sys
from pathlib import Path

from compassgait.compile_cache import (
    ENV_VAR,
    PRUNE_TO_FRACTION,
    default_cache_dir,
    prune,
    resolve_cache_dir,
)

ROOT = Path(__file__).resolve().parents[1]


def test_cache_folder_flag_then_env_then_xdg():
    env = {"XDG_CACHE_HOME": "/x/cache"}
    assert default_cache_dir(env) == Path("/x/cache/compassgait/jax")
    assert resolve_cache_dir(None, env) == Path("/x/cache/compassgait/jax")
    assert resolve_cache_dir(None, {}) == Path("~/.cache/compassgait/jax").expanduser()
    assert resolve_cache_dir(None, {**env, ENV_VAR: "/e"}) == Path("/e")
    assert resolve_cache_dir("/f", {**env, ENV_VAR: "/e"}) == Path("/f")  # the flag wins
    for off in ("off", "OFF", "0", "none"):
        assert resolve_cache_dir(off, env) is None
        assert resolve_cache_dir(None, {ENV_VAR: off}) is None
    assert resolve_cache_dir("/f", {ENV_VAR: "off"}) == Path("/f")


# One child process: the CLI's runtime set-up with --jax-cache DIR, then a small program
# (compiled in well under JAX's default 1 s threshold), counting JAX's cache-hit events.
_CHILD = r"""
import argparse, json, sys
import compassgait, compassgait.mdp  # the library's import changes no JAX setting
import jax
before = jax.config.jax_compilation_cache_dir
hits = []
jax.monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name == "/jax/compilation_cache/cache_hits" else None)
from compassgait.cli import setup_runtime
note = setup_runtime(argparse.Namespace(jax_cache=sys.argv[1]), command_line=True)
y = jax.jit(lambda x: (x * 3.0 + 1.0).sum())(jax.numpy.arange(7.0))
print(json.dumps({"before": before, "note": note, "y": float(y), "hits": len(hits),
                  "enabled": jax.config.jax_enable_compilation_cache,
                  "min_time": jax.config.jax_persistent_cache_min_compile_time_secs,
                  "max_size": jax.config.jax_compilation_cache_max_size}))
"""


def _child(arg: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    out = subprocess.run([sys.executable, "-c", _CHILD, arg], capture_output=True, text=True,
                         env=env, cwd=ROOT, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_entry_point_caches_small_programs_and_a_second_process_loads_them(tmp_path):
    folder = tmp_path / "jax"
    first = _child(str(folder))
    assert first["before"] is None  # importing compassgait left the cache off
    assert first["y"] == 70.0 and first["hits"] == 0 and first["min_time"] == 0.0
    assert first["max_size"] == -1 and str(folder) in first["note"]  # bounded by prune()
    entries = sorted(p.name for p in folder.iterdir() if p.name.endswith("-cache"))
    assert entries  # the sub-second program was written
    second = _child(str(folder))
    assert second["hits"] >= 1  # loaded, not compiled again
    assert sorted(p.name for p in folder.iterdir() if p.name.endswith("-cache")) == entries


def test_off_disables_the_cache():
    import jax

    from compassgait.compile_cache import enable_compile_cache

    keep = jax.config.jax_compilation_cache_dir  # the suite's own cache (conftest)
    try:
        assert enable_compile_cache("off") is None
        assert jax.config.jax_enable_compilation_cache is False
    finally:
        enable_compile_cache(keep)
    assert jax.config.jax_enable_compilation_cache is True


def test_prune_deletes_the_oldest_files_of_an_oversized_folder(tmp_path):
    for i in range(10):  # 10 files of 100 bytes, file i written at time 1000 + i
        f = tmp_path / f"e{i}-cache"
        f.write_bytes(b"x" * 100)
        os.utime(f, (1000 + i, 1000 + i))
    assert prune(tmp_path, max_bytes=1000) == 0  # at the bound: nothing deleted
    assert prune(tmp_path, max_bytes=800) == 4  # 1000 B > 800 B: down to 0.75 * 800 = 600 B
    assert PRUNE_TO_FRACTION == 0.75
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"e{i}-cache" for i in range(4, 10)]
    assert prune(tmp_path / "missing", max_bytes=1) == 0
