"""The wheel ships everything ``compassgait reproduce`` needs (issue 14, item 5).

Builds the wheel from a copy of the source tree (offline: ``--no-build-isolation``, so the
build backend ``setuptools`` + ``wheel`` of the test environment is used), installs it into a
fresh virtual environment (``--system-site-packages`` for JAX & co., ``--no-deps``, no index),
and runs, from a folder outside the source tree, ``compassgait reproduce --help`` and one
experiment on its tiny configuration. Real processes are the point here: the
editable install of the test session must not be what gets imported.
"""

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXCLUDE = {".git", "results", "build", "dist", ".venv", "cache", "__pycache__",
           ".pytest_cache", ".ruff_cache", ".hypothesis"}


def _run(cmd, cwd, env=None, timeout=600):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd} failed ({r.returncode}):\n{r.stdout[-3000:]}\n" \
                              f"{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pkg")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=lambda d, names: [
        n for n in names if n in EXCLUDE or n.endswith((".egg-info", ".tmp"))])
    dist = tmp / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
          "--no-index", "--disable-pip-version-check", "-q", "-w", str(dist), str(src)],
         cwd=tmp)
    (wheel,) = dist.glob("compassgait-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)],
         cwd=tmp)
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / "python"
    # The system pip is visible through --system-site-packages; it installs into the venv.
    _run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", "--ignore-installed",
          "--disable-pip-version-check", "-q", str(wheel)], cwd=tmp)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{bindir}{os.pathsep}{env.get('PATH', '')}"
    work = tmp / "elsewhere"
    work.mkdir()
    return {"wheel": wheel, "venv": venv, "py": py, "bin": bindir, "env": env, "work": work}


def test_wheel_contains_the_experiments(installed):
    names = zipfile.ZipFile(installed["wheel"]).namelist()
    from compassgait.reproduce import EXPERIMENTS

    for name in EXPERIMENTS:
        assert f"compassgait/experiments/{name}.py" in names
    assert "compassgait/cli.py" in names and "compassgait/commands/walk.py" in names


def test_installed_package_is_imported_not_the_source_tree(installed):
    r = _run([str(installed["py"]), "-c",
              "import compassgait, compassgait.experiments.ch5_robustness as m; "
              "print(compassgait.__file__); print(m.__file__)"],
             cwd=installed["work"], env=installed["env"])
    for line in r.stdout.split():
        assert Path(line).resolve().is_relative_to(installed["venv"].resolve()), line


def test_reproduce_help_from_the_wheel(installed):
    r = _run([str(installed["bin"] / "compassgait"), "reproduce", "--help"],
             cwd=installed["work"], env=installed["env"])
    for name in ("ch3_genetic", "ch4_heuristic", "ch5_robustness", "ch6_walking"):
        assert name in r.stdout


@pytest.mark.slow
def test_tiny_experiment_from_the_wheel(installed):
    """The ch. 3 GA experiment on its TINY settings (about 15 s of CPU, mostly compilation),
    imported from the installed wheel and run from a folder outside the source tree."""
    out = installed["work"] / "ch3"
    code = ("from compassgait.experiments.ch3_genetic import main; "
            f"main(['--tiny', '--out', {str(out)!r}])")
    _run([str(installed["py"]), "-c", code], cwd=installed["work"], env=installed["env"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_points"] == 2 and (out / "config.json").is_file()
