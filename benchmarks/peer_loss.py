"""How fast a multi-process table build stops when one process dies (docs/trust.md).

    python benchmarks/peer_loss.py [--json PATH] [--heartbeat-s 5] [--only kill1 kill0 busy]

Each scenario launches ``compassgait table --stride 8 --max-step-time 0.5 --chunk-size 16``
as 2 processes on 127.0.0.1 (one XLA device each) and SIGKILLs one of them right after its
second chunk (a hook in its ``on_chunk``; the kill is real, its moment fixed):

- ``kill1``: process 1 dies, process 0 (which hosts JAX's coordination service) survives;
- ``kill0``: process 0 dies;
- ``busy``: process 1 dies while process 0 sleeps 60 s in its chunk callback (a long chunk),
  so only the heartbeat (``--heartbeat-s``) can tell it.

Printed per scenario: the survivor's exit code, the seconds from the killed process's exit to
the survivor's (both polled every 20 ms), its stderr lines other than the progress bar and
XLA's slow-compile alarm, and the first 100 characters of its report.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time

ARGS = ["table", "--stride", "8", "--max-step-time", "0.5", "--chunk-size", "16"]
HOOK = """
import os, signal, sys, time
import compassgait.mdp as mdp
build_table = mdp.build_table
rank = int(sys.argv[sys.argv.index("--process-id") + 1])
def on_chunk(i, n):
    if i == 1 and os.environ["PEER_LOSS_KILL"] == str(rank):
        os.kill(os.getpid(), signal.SIGKILL)
    if i == 1 and os.environ["PEER_LOSS_BUSY"] == str(rank):
        time.sleep(60)
mdp.build_table = lambda *a, **kw: build_table(*a, on_chunk=on_chunk, **kw)
from compassgait.cli import main
sys.exit(main(sys.argv[1:]))
"""
SCENARIOS = {"kill1": (1, None), "kill0": (0, None), "busy": (1, 0)}
NOT_THE_REPORT = ("transition table:", "*****", "[Compiling module")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(name: str, heartbeat_s: int, work: str) -> dict:
    kill, busy = SCENARIOS[name]
    out = os.path.join(work, f"{name}.npz")
    for old in (out, out[:-4] + ".json", out + ".lock"):  # a reused --work starts afresh
        if os.path.exists(old):
            os.remove(old)
    shutil.rmtree(out[:-4] + ".parts", ignore_errors=True)
    port = _free_port()
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=1",
               PEER_LOSS_KILL=str(kill), PEER_LOSS_BUSY=str(busy))
    procs = [subprocess.Popen([sys.executable, "-c", HOOK, *ARGS, "--out", out, "--coordinator",
                               f"127.0.0.1:{port}", "--num-processes", "2", "--process-id",
                               str(i), "--heartbeat-s", str(heartbeat_s)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for i in range(2)]
    ends = [None, None]
    t_end = time.monotonic() + 1200
    while None in ends and time.monotonic() < t_end:
        for i, p in enumerate(procs):
            if ends[i] is None and p.poll() is not None:
                ends[i] = time.monotonic()
        time.sleep(0.02)
    for p in procs:
        if p.poll() is None:
            p.kill()
    logs = [p.communicate() for p in procs]
    survivor = 1 - kill
    err = logs[survivor][1].replace("\r", "\n").splitlines()
    lines = [ln for ln in err if ln.strip() and not ln.startswith(NOT_THE_REPORT)
             and "slow_operation_alarm.cc" not in ln]
    report = next((ln for ln in lines if "was lost" in ln), "")
    return {"scenario": name, "killed": kill, "survivor_rc": procs[survivor].returncode,
            "exit_after_kill_s": (None if None in ends else ends[survivor] - ends[kill]),
            "stderr_lines": len(lines), "report": report, "heartbeat_s": heartbeat_s}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="write the rows to this file")
    ap.add_argument("--heartbeat-s", type=int, default=5, help="(default %(default)s)")
    ap.add_argument("--only", nargs="+", choices=sorted(SCENARIOS), default=list(SCENARIOS))
    ap.add_argument("--work", default=None, help="folder for the tables (default: a temporary one)")
    args = ap.parse_args(argv)
    work = args.work or tempfile.mkdtemp(prefix="peer_loss_")
    rows = []
    print(f"{'scenario':>8} {'rc':>4} {'exit_after_kill_s':>18} {'stderr_lines':>13}  report")
    for name in args.only:
        r = run(name, args.heartbeat_s, work)
        rows.append(r)
        t = "-" if r["exit_after_kill_s"] is None else f"{r['exit_after_kill_s']:.2f}"
        print(f"{name:>8} {r['survivor_rc']:>4} {t:>18} {r['stderr_lines']:>13}  "
              f"{r['report'][:100]}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "load_average": os.getloadavg()}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
