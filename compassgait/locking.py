"""One writer per output file: an exclusive lock beside it, released on exit and on a crash.

:func:`output_lock` holds ``<file>.lock`` (an OS file lock through the ``filelock`` package:
``flock`` on POSIX, ``msvcrt.locking`` on Windows) while a long job writes ``<file>``. The
operating system drops the lock when the holding process ends, however it ends (a normal
exit, an exception, ``SIGKILL``, a crash), so a lock left by a killed process never blocks:
the next job takes it at once. There is no lock-age or pid heuristic to get wrong. The empty
``<file>.lock`` stays on disk; it holds no state (only whether a process holds its lock).
Beside it, the holder writes ``<file>.lock.json`` (pid, host, start time) so that a second job
can say whom it waits for; the holder removes it on a normal release.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import filelock

from compassgait.io import write_json


def lock_path(path) -> Path:
    """``<file>.lock`` for the output ``path``."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


def _owner_path(path) -> Path:
    return lock_path(path).with_name(lock_path(path).name + ".json")


def holder(path) -> str:
    """Who holds ``path``'s lock, as written by the holder (``pid N on HOST since T``), or
    ``"another process"`` if that record is missing or unreadable."""
    try:
        d = json.loads(_owner_path(path).read_text())
        since = time.strftime("%H:%M:%S", time.localtime(float(d["since"])))
        return f"pid {int(d['pid'])} on {d['host']} since {since}"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process"


class OutputLock:
    """The lock of one output file (see the module doc). ``try_acquire()`` never waits."""

    def __init__(self, path):
        self.path = Path(path)
        self._lock = filelock.FileLock(str(lock_path(self.path)))

    def try_acquire(self) -> bool:
        try:
            self._lock.acquire(timeout=0)
        except filelock.Timeout:
            return False
        write_json(_owner_path(self.path), {"pid": os.getpid(), "host": socket.gethostname(),
                                            "since": time.time()})
        return True

    def release(self) -> None:
        if self._lock.is_locked:
            with contextlib.suppress(OSError):
                _owner_path(self.path).unlink()
            self._lock.release()


def busy_message(path, what: str = "build") -> str:
    return (f"{path} is being written by another {what} ({holder(path)}; lock "
            f"{lock_path(path)}); wait for it (leave out --no-wait) or choose another path")


@contextlib.contextmanager
def output_lock(path, *, wait: bool = True, poll_s: float = 0.5, what: str = "build",
                on_wait: Callable[[str], None] | None = print) -> Iterator[OutputLock]:
    """Hold ``path``'s lock for the block. If another process holds it: with ``wait``, say so
    once through ``on_wait`` and poll every ``poll_s`` s until it is free; without,
    raise ``BlockingIOError`` with one line naming the holder. Released when the block ends
    (also by an exception); the OS releases it if the process dies."""
    lock = OutputLock(path)
    if not lock.try_acquire():
        if not wait:
            raise BlockingIOError(busy_message(path, what))
        if on_wait is not None:
            on_wait(f"[{what}] waiting: {path} is being written by {holder(path)} "
                    f"(lock {lock_path(path)})")
        while not lock.try_acquire():
            time.sleep(poll_s)
    try:
        yield lock
    finally:
        lock.release()


__all__ = ["OutputLock", "busy_message", "holder", "lock_path", "output_lock"]
