"""One build per table file at a time (``<table>.npz.lock``, compassgait.locking).

A second build of the same path waits for the first and reuses its table (nothing simulated)
or, with ``--no-wait``, refuses with one line naming the holder; a lock left by a killed build
(SIGKILL: no cleanup at all) never blocks, and the next build resumes the killed one's chunks.
The first build is a real process (a subprocess) that pauses after its first chunk until the
test lets it go, so the overlap is certain, not a race.
"""

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from conftest import TINY_GRID, TINY_HEIGHTS, TINY_PARAMS, tiny_actions

from compassgait.locking import OutputLock, lock_path, output_lock
from compassgait.mdp import build_table, load_table
from compassgait.mdp.table import ARRAY_FIELDS, parts_dir

CHUNK = 16
N_CHUNKS = -(-TINY_GRID.n_grid * 2 // CHUNK)


def _first_build(path, go):
    """A build of ``path`` in another process that stops after chunk 0 until ``go`` exists."""
    script = textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        import jax
        jax.config.update("jax_enable_x64", True)
        from conftest import TINY_GRID, TINY_HEIGHTS, TINY_PARAMS, tiny_actions
        from compassgait.mdp import build_table

        def pause(i, n):
            while i == 0 and not os.path.exists({str(go)!r}):
                time.sleep(0.05)

        build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path={str(path)!r},
                    chunk_size={CHUNK}, progress=False, on_chunk=pause)
    """)
    return subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(cond, proc, timeout=300):
    t_end = time.monotonic() + timeout
    while not cond():
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < t_end, "timed out"
        time.sleep(0.05)


def _same(a, b):
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)),
                                      err_msg=name)


@pytest.mark.slow
def test_second_build_waits_then_reuses_and_no_wait_refuses(tmp_path, capsys):
    from compassgait.cli import main

    path, go = tmp_path / "t.npz", tmp_path / "go"
    first = _first_build(path, go)
    try:
        # the first build holds the lock and has finished chunk 0
        _wait_for(lambda: (parts_dir(path) / "chunk_000000.npz").exists(), first)
        assert not OutputLock(path).try_acquire()
        # --no-wait: one line naming the holder, exit code 2, nothing built
        argv = ["table", "--out", str(path), "--no-wait"]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"pid {first.pid} on " in err, err
        assert "is being written by another table build" in err and "--no-wait" in err

        calls, result = [], {}

        def second():
            result["table"] = build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS,
                                          path=path, chunk_size=CHUNK, progress=True,
                                          on_chunk=lambda i, n: calls.append(i))

        t = threading.Thread(target=second)
        t.start()
        time.sleep(1.0)
        assert t.is_alive() and not path.exists()  # waiting, not building beside the first
        go.touch()
        t.join(timeout=300)
        assert not t.is_alive()
        assert first.wait(timeout=300) == 0, first.communicate()[1][-3000:]
    finally:
        if first.poll() is None:
            first.kill()
    out = capsys.readouterr().out
    assert f"waiting: {path} is being written by pid {first.pid} on " in out, out
    assert f"[table] reused {path}" in out
    assert calls == []  # nothing simulated twice: the first build's table was reused
    _same(result["table"], load_table(path))
    # released on exit: a third process-local lock is free at once
    lock = OutputLock(path)
    assert lock.try_acquire()
    lock.release()


@pytest.mark.slow
def test_lock_of_a_killed_build_never_blocks_and_its_chunks_are_resumed(tmp_path, tiny_table):
    path, go = tmp_path / "t.npz", tmp_path / "go"
    first = _first_build(path, go)
    _wait_for(lambda: (parts_dir(path) / "chunk_000000.npz").exists(), first)
    assert not OutputLock(path).try_acquire()  # held by the live first build
    os.kill(first.pid, signal.SIGKILL)
    first.wait(timeout=60)
    assert lock_path(path).exists()  # the lock file stays; the OS dropped the lock itself
    calls = []
    t0 = time.monotonic()
    with output_lock(path, wait=False):  # free at once: wait=False would raise otherwise
        pass
    assert time.monotonic() - t0 < 1.0
    table = build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, path=path,
                        chunk_size=CHUNK, progress=False, on_chunk=lambda i, n: calls.append(i))
    assert calls == list(range(1, N_CHUNKS))  # chunk 0 came from the killed build
    # the same simulation as one uninterrupted build (the session's tiny table; chunking does
    # not change the per-pair arithmetic)
    _same(table, tiny_table)


def test_output_lock_refuses_without_waiting_and_is_released_by_an_exception(tmp_path):
    path = tmp_path / "x.npz"
    with output_lock(path):
        with pytest.raises(BlockingIOError, match=r"pid \d+ on .*lock .*x\.npz\.lock"):
            with output_lock(path, wait=False):
                pass
    with pytest.raises(KeyError), output_lock(path):
        raise KeyError("boom")
    with output_lock(path, wait=False):  # released by the exception above
        pass
