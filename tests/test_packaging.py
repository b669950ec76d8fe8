"""The wheel ships everything ``compassgait reproduce`` needs (issue 14, item 5).

Builds the wheel from a copy of the source tree (offline: ``--no-build-isolation``, so the
build backend ``setuptools`` + ``wheel`` of the test environment is used), installs it into a
fresh virtual environment (``--no-deps``, no index), and runs, from a folder outside the source
tree, ``compassgait reproduce --help`` and one experiment on its tiny configuration. Real
processes are the point here: the editable install of the test session must not be what gets
imported.

The fresh venv sees JAX & co. through a ``.pth`` file listing the running interpreter's package
folders (:func:`_package_dirs`), so it works whether the tests run from a venv (where
``--system-site-packages`` would expose the *base* interpreter's packages, without JAX) or from
a system install. A ``.pth`` line only adds its folder to ``sys.path``: the ``.pth`` files
inside that folder (the test session's editable-install finder among them) are not run, and
the fresh venv's own site-packages, holding the wheel, comes first on ``sys.path``.
"""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXCLUDE = {".git", "results", "build", "dist", ".venv", "cache", "__pycache__",
           ".pytest_cache", ".ruff_cache", ".hypothesis"}


def _package_dirs() -> list[str]:
    """The running interpreter's package folders: every ``sys.path`` folder except the
    standard library and the source tree (a venv's or the system's site-packages, the user
    site, ``PYTHONPATH`` entries). A folder inside the source tree counts only below a
    ``site-packages`` / ``dist-packages`` folder (a venv kept in the checkout, ``.venv/``)."""
    stdlib = {Path(sysconfig.get_path(k)).resolve() for k in ("stdlib", "platstdlib")}
    stdlib |= {d / "lib-dynload" for d in stdlib}
    out = []
    for entry in sys.path:
        p = Path(entry or os.getcwd()).resolve()
        if not p.is_dir() or p in stdlib or str(p) in out:
            continue
        if p.is_relative_to(ROOT) and not {"site-packages", "dist-packages"} & set(
                p.relative_to(ROOT).parts):
            continue
        out.append(str(p))
    return out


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
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=tmp)
    bindir = venv / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / "python"
    site_dir = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                         cwd=tmp).stdout.strip())
    dirs = _package_dirs()
    (site_dir / "_test_session_packages.pth").write_text("".join(f"{d}\n" for d in dirs))
    # The test session's pip is visible through that .pth; it installs into the fresh venv.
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
