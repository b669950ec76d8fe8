"""What a long run measures about itself: peak memory per phase, a progress line with the cost
model's ETA, and the git commit it ran at. Standard library only (tqdm on a terminal).

**Peak memory per phase.** All phases of a run share one process, so the process-lifetime
``ru_maxrss`` only grows. On Linux the kernel's high-water mark is reset before a phase
(:func:`reset_peak_rss`: ``/proc/self/clear_refs`` <- ``5``) and read after it
(:func:`peak_rss_gib`: ``VmHWM`` in ``/proc/self/status``); elsewhere ``ru_maxrss`` is an upper
bound.
"""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

_CLEAR_REFS = Path("/proc/self/clear_refs")
_STATUS = Path("/proc/self/status")


def reset_peak_rss() -> bool:
    """Reset the kernel's RSS high-water mark of this process (Linux); True if done."""
    try:
        _CLEAR_REFS.write_text("5")
        return True
    except OSError:
        return False


def peak_rss_gib(exact: bool) -> float:
    """``VmHWM`` (since the last reset) if ``exact``, else ``ru_maxrss`` (the peak so far)."""
    if exact:
        try:
            for line in _STATUS.read_text().splitlines():
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 2**20  # kB -> GiB
        except (OSError, ValueError, IndexError):
            pass
    import resource
    import sys

    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / (2**30 if sys.platform == "darwin" else 2**20)  # bytes on macOS, kB on Linux


class PhaseProgress:
    """Elapsed vs predicted seconds of one phase, with the ETA from the cost model
    (:mod:`compassgait.costmodel`), ticked by a daemon thread: a tqdm bar on a terminal, one
    line a minute otherwise (logs). Past the prediction it says so instead of an ETA."""

    def __init__(self, name: str, predicted_s: float, enabled: bool, every_s: float = 60.0):
        import sys

        self.enabled, self.name, self.every = enabled, name, every_s
        if not enabled:
            return
        self.total = max(1.0, float(predicted_s))
        self.tty = sys.stderr.isatty()
        self.bar = None
        if self.tty:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=round(self.total), desc=f"[reproduce] {name}", unit="s",
                            bar_format="{desc}: {percentage:3.0f}% {n}/{total} s predicted "
                                       "[elapsed {elapsed}, ETA {remaining}]{postfix}")
        self.t0 = time.perf_counter()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._tick, daemon=True)
        self.thread.start()

    def _tick(self):
        last = 0.0
        while not self.stop.wait(1.0 if self.tty else 5.0):
            el = time.perf_counter() - self.t0
            if self.bar is not None:
                if el > self.total:
                    self.bar.total = round(el) + 1
                    self.bar.set_postfix_str(f"past the {self.total:.0f} s prediction",
                                             refresh=False)
                self.bar.n = round(el)
                self.bar.refresh()
            elif el - last >= self.every:
                last = el
                eta = (f"ETA {self.total - el:.0f} s" if el < self.total
                       else f"past the {self.total:.0f} s prediction")
                print(f"[reproduce] {self.name}: {el:.0f} s elapsed of ~{self.total:.0f} s "
                      f"predicted ({eta})", flush=True)

    def close(self):
        if self.enabled:
            self.stop.set()
            self.thread.join()
            if self.bar is not None:
                self.bar.n = self.bar.total = max(1, round(time.perf_counter() - self.t0))
                self.bar.refresh()
                self.bar.close()




def git_commit(root: Path) -> tuple[str | None, bool | None]:
    """(HEAD's hash, working tree dirty?) of the checkout at ``root``; (None, None) outside
    a git checkout."""
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"],
                             check=True, capture_output=True, text=True, timeout=30).stdout
        if Path(top.strip()).resolve() != Path(root).resolve():
            return None, None  # an installed package inside some other repository
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True, timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                "--untracked-files=no"], check=True, capture_output=True,
                               text=True, timeout=30).stdout.strip() != ""
        return head or None, dirty
    except (OSError, subprocess.SubprocessError):
        return None, None


__all__ = ["PhaseProgress", "git_commit", "peak_rss_gib", "reset_peak_rss"]
