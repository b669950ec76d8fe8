"""Tables built across processes (``compassgait table --coordinator``, jax.distributed with gloo
on 127.0.0.1): a process killed mid-build makes its peer stop at once with one line naming it
and the command that resumes; relaunching resumes from the saved chunks, and the table equals
a one-process build over the same number of devices, bit for bit."""

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from compassgait.mdp.table import ARRAY_FIELDS

HEARTBEAT_S = 5
# 24 states x 9 actions = 216 pairs in chunks of 16 (14 chunks); 0.5 s swings: seconds per build
ARGS = ["table", "--stride", "8", "--max-step-time", "0.5", "--chunk-size", "16"]

# stderr lines that precede the failure: tqdm's progress bar and, on a loaded machine, XLA's
# slow-compile alarm (a compile over 2 min)
NOT_THE_REPORT = ("transition table:", "*****", "[Compiling module")
SLOW_COMPILE_ALARM = "slow_operation_alarm.cc"
# process 1 kills itself (SIGKILL: no cleanup, no atexit) right after its second chunk; the
# kill is real, only its moment is fixed (a kill from outside could land after the last chunk).
# With BUSY set, process 0 sleeps 60 s in its second chunk's callback (a long chunk): only the
# heartbeat can tell it that process 1 is gone.
KILL_AFTER_SECOND_CHUNK = """
import os, signal, sys, time
import compassgait.mdp as mdp
build_table = mdp.build_table
rank = int(sys.argv[sys.argv.index("--process-id") + 1])
def on_chunk(i, n):
    if i == 1 and rank == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    if i == 1 and rank == 0 and os.environ.get("BUSY"):
        time.sleep(60)
mdp.build_table = lambda *a, **kw: build_table(*a, on_chunk=on_chunk, **kw)
from compassgait.cli import main
sys.argv[0] = "compassgait"
sys.exit(main())  # as the command line does (its compile cache too)
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(n_devices):
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n_devices}"
    return env


def _launch(out, port, kill_process_1=False, busy=False):
    procs = []
    for i in range(2):
        argv = [*ARGS, "--out", str(out), "--coordinator", f"127.0.0.1:{port}",
                "--num-processes", "2", "--process-id", str(i), "--heartbeat-s",
                str(HEARTBEAT_S)]
        head = ([sys.executable, "-c", KILL_AFTER_SECOND_CHUNK] if kill_process_1
                else [sys.executable, "-m", "compassgait.cli"])
        # COMPASSGAIT_TRACEBACK: if the loss were not caught, its traceback shows in the log
        env = dict(_env(1), COMPASSGAIT_TRACEBACK="1", BUSY="1" if busy else "")
        procs.append(subprocess.Popen(head + argv, env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
    return procs


def _wait_both(procs, timeout=600):
    """Wait for both processes; return their exit times (monotonic s), (stdout, stderr) and
    exit codes."""
    ends = [None, None]
    t_end = time.monotonic() + timeout
    while None in ends and time.monotonic() < t_end:
        for i, p in enumerate(procs):
            if ends[i] is None and p.poll() is not None:
                ends[i] = time.monotonic()
        time.sleep(0.02)
    for p in procs:
        if p.poll() is None:
            p.kill()
    logs = [p.communicate() for p in procs]
    return ends, logs, [p.returncode for p in procs]


@pytest.mark.slow
def test_killed_process_is_reported_and_the_relaunch_resumes(tmp_path):
    """About 3 compiles of the tiny table (two 2-process launches and the one-process
    reference); each process runs 14 chunks of 16 pairs."""
    out = tmp_path / "two.npz"
    parts = tmp_path / "two.parts"
    ends, logs, rcs = _wait_both(_launch(out, _free_port(), kill_process_1=True))
    (out0, err0), (_, err1) = logs
    assert ends[1] is not None and ends[0] is not None, (err0[-2000:], err1[-2000:])
    assert rcs == [3, -9], (rcs, err0[-2000:])  # the survivor's code 3; SIGKILL
    # the survivor: exit code 3, exactly one line on stderr, within the heartbeat of the kill
    # (it notices at its next exchange of results, so well within; the bound is the promise)
    lines = _report_lines(err0)
    assert len(lines) == 1, err0[:3000]
    line = lines[0]
    assert line.startswith("compassgait table: error:") and "process 1 of 2 was lost" in line
    assert ends[0] - ends[1] < HEARTBEAT_S, (ends, line)
    saved = sorted(parts.glob("chunk_*.npz"))
    assert len(saved) >= 1 and f"{len(saved)} of 14 chunks are saved in {parts}" in line
    resume = line.split("resume: run on every process again (each with its own "
                        "--process-id): ", 1)[1]
    assert resume.startswith("compassgait table --out ") and "--process-id 0" in resume
    assert "coordination" not in out0 + err0 and "Check failure" not in out0 + err0

    # relaunch both with the same command: the saved chunks are loaded, not recomputed
    port = _free_port()
    ends, logs, rcs = _wait_both(_launch(out, port))
    assert rcs == [0, 0], logs
    (out0, err0), (out1, err1) = logs
    assert f"[table] resumed {len(saved)} of 14 chunks from {parts} (computed " \
           f"{14 - len(saved)})" in out0, out0[-2000:] + err0[-2000:]
    assert out.exists() and not parts.exists()  # process 0 wrote the table and cleaned up

    # the one-process build over the same 2 devices
    one = tmp_path / "one.npz"
    single = subprocess.run([sys.executable, "-m", "compassgait.cli", *ARGS, "--out", str(one)],
                            env=_env(2), capture_output=True, text=True, timeout=600)
    assert single.returncode == 0, single.stderr[-2000:]
    a, b = np.load(one), np.load(out)
    for name in ARRAY_FIELDS + ("heights",):
        # same per-device programs (2 devices either way): identical arithmetic, so exact
        assert np.array_equal(a[name], b[name]), name


def _report_lines(err):
    return [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and not
            ln.startswith(NOT_THE_REPORT) and SLOW_COMPILE_ALARM not in ln]


@pytest.mark.slow
def test_busy_survivor_learns_of_the_loss_from_the_heartbeat(tmp_path):
    """Process 0 is in a 60 s chunk when process 1 dies: no collective fails, so the report
    comes from watch_peers, at most 11/8 of the heartbeat after the death (a beat every
    quarter, a check every eighth) and before JAX's own heartbeat (4x ours) would end it
    with its log. The compiled program comes from the persistent cache of the test above."""
    ends, logs, rcs = _wait_both(_launch(tmp_path / "t.npz", _free_port(), kill_process_1=True,
                                         busy=True))
    err0 = logs[0][1]
    dt = ends[0] - ends[1]
    assert rcs == [3, -9], (rcs, dt, err0[-2000:])
    lines = _report_lines(err0)
    assert len(lines) == 1, (dt, err0[-3000:])
    line = lines[0]
    assert "process 1 of 2 was lost (no heartbeat for 5 s); process 0 stops" in line, line
    # between 3/4 of the heartbeat (the last beat seen may predate the kill by a quarter) and
    # 11/8 of it; the margin to 2x covers polling the exits every 20 ms on a loaded machine
    assert 0.75 * HEARTBEAT_S <= dt < 2 * HEARTBEAT_S, dt
    assert "coordination" not in logs[0][0] + err0


def test_bad_distributed_arguments_are_one_line_errors(capsys):
    from compassgait.cli import main

    assert main([*ARGS, "--out", "x.npz", "--num-processes", "2"]) == 2
    assert "--coordinator" in capsys.readouterr().err
    assert main([*ARGS, "--out", "x.npz", "--coordinator", "nohost",
                 "--num-processes", "2"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert main([*ARGS, "--out", "x.npz", "--coordinator", "127.0.0.1:1234",
                 "--num-processes", "2", "--process-id", "2"]) == 2
    assert "--process-id" in capsys.readouterr().err
    assert main([*ARGS, "--out", "x.npz", "--coordinator", "127.0.0.1:1234",
                 "--num-processes", "2", "--heartbeat-s", "0"]) == 2
    assert "--heartbeat-s" in capsys.readouterr().err


def test_resume_command_is_the_same_build_without_overwrite():
    """The command in the report parses back to the same build, minus ``--overwrite`` (which
    would discard the saved chunks)."""
    import shlex

    from compassgait.cli import build_parser
    from compassgait.commands.mdp import resume_command

    argv = [*ARGS, "--out", "dir with space/t.npz", "--coordinator", "127.0.0.1:1234",
            "--num-processes", "3", "--process-id", "2", "--heartbeat-s", "7", "--overwrite"]
    args = build_parser().parse_args(argv)
    cmd = shlex.split(resume_command(args))
    assert cmd[0] == "compassgait"
    again = vars(build_parser().parse_args(cmd[1:]))
    assert again.pop("overwrite") is False
    assert again == {k: v for k, v in vars(args).items() if k != "overwrite"}
