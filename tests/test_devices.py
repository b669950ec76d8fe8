"""Every core by default: the entry-point helper sets one XLA host device per available core,
and never overrides a user's XLA_FLAGS."""

import os
import subprocess
import sys

from compassgait import devices


def test_use_all_cores_respects_user_flags():
    env = {}
    n = devices.use_all_cores(env)
    assert n == devices.available_cores() == len(os.sched_getaffinity(0))
    assert env["XLA_FLAGS"] == f"--xla_force_host_platform_device_count={n}"
    user = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}
    assert devices.use_all_cores(user) is None
    assert user == {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}
    assert devices.use_all_cores({"XLA_FLAGS": ""}) is None  # set, even if empty


def test_a_fresh_process_gets_one_device_per_core():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    script = ("from compassgait.devices import use_all_cores, available_cores\n"
              "use_all_cores()\nimport jax\nprint(len(jax.devices()), available_cores())")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout.split()
    assert out[0] == out[1]
