"""Tables built across processes (``compassgait table --coordinator``, jax.distributed with gloo
on 127.0.0.1) equal a one-process build over the same number of devices, bit for bit."""

import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from compassgait.mdp.table import ARRAY_FIELDS

ARGS = ["table", "--stride", "8", "--max-step-time", "0.5", "--chunk-size", "64"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cmd(out, *extra):
    return [sys.executable, "-m", "compassgait.cli", *ARGS, "--out", str(out), *extra]


def _env(n_devices):
    env = dict(os.environ)
    env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n_devices}"
    return env


@pytest.mark.slow
def test_two_process_build_equals_one_process_build(tmp_path):
    one = tmp_path / "one.npz"
    single = subprocess.run(_cmd(one), env=_env(2), capture_output=True, text=True,
                            timeout=900)
    # the two processes start after the one-process build: run beside it (three compiling
    # processes on CI's 2 cores, next to another test worker), one process once reached Gloo's
    # context setup more than its 30 s key-value timeout after the other
    port = _free_port()
    two = tmp_path / "two.npz"
    procs = [subprocess.Popen(_cmd(two, "--coordinator", f"127.0.0.1:{port}",
                                   "--num-processes", "2", "--process-id", str(i)),
                              env=_env(1), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True) for i in range(2)]
    logs = [p.communicate(timeout=900)[0] for p in procs]
    assert single.returncode == 0, single.stderr[-2000:]
    assert all(p.returncode == 0 for p in procs), "\n".join(x[-2000:] for x in logs)
    assert "process 0 of 2; 2 cpu device(s)" in logs[0]  # both processes' devices in one mesh
    a, b = np.load(one), np.load(two)
    for name in ARRAY_FIELDS + ("heights",):
        # same per-device programs (2 devices either way): identical arithmetic, so exact
        assert np.array_equal(a[name], b[name]), name
    assert not (tmp_path / "two.parts").exists()  # process 0 wrote the table and cleaned up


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
