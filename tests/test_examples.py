"""Every tutorial script in examples/ runs with --tiny in a fresh process and says what it is.

Each example is run exactly as a user runs it (``python examples/<name>.py --tiny``, a new
interpreter, so no state leaks from the test process). An example whose import of an
optional extra fails (``ModuleNotFoundError`` for a package that is not a core dependency in
pyproject.toml, e.g. gymnasium without the ``gym`` extra) is skipped, not failed; a missing
core dependency or a missing ``compassgait`` module fails.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
# Core dependencies (import names) of pyproject.toml's [project] dependencies: a missing one of
# these is a broken install, not an optional extra.
CORE = {"jax", "jaxlib", "equinox", "optax", "matplotlib", "numpy", "scipy", "tqdm", "compassgait"}
MISSING = re.compile(r"ModuleNotFoundError: No module named '([^']+)'")
TIMEOUT_S = 900  # generous: a --tiny example is ~1 min of CPU, mostly compilation, on 2 cores


def test_there_are_examples():
    assert len(EXAMPLES) >= 3, [p.name for p in EXAMPLES]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_has_a_header_and_a_tiny_flag(path):
    """The module docstring says what the example shows and how long it takes."""
    doc = ast.get_docstring(ast.parse(path.read_text()))
    assert doc, f"{path.name}: no module docstring"
    assert "--tiny" in path.read_text(), f"{path.name}: no --tiny flag"
    assert re.search(r"how long|takes|seconds|minute", doc, re.I), \
        f"{path.name}: the header does not say how long it takes"


@pytest.mark.slow
@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_example_runs_tiny(path):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, str(path), "--tiny"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT_S)
    if proc.returncode != 0:
        m = MISSING.search(proc.stderr)
        if m and m.group(1).split(".")[0] not in CORE:
            pytest.skip(f"{path.name} needs the optional package {m.group(1)!r}")
        raise AssertionError(f"{path.name} --tiny exited {proc.returncode}:\n"
                             f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    assert proc.stdout.strip(), f"{path.name} --tiny printed nothing"
