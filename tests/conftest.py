"""Test configuration: float64 everywhere (the library's default precision policy), a
derandomised hypothesis profile so every run draws the same examples (no unseeded RNG in CI),
and JAX's persistent compilation cache in one folder shared by the xdist workers.

``HYPOTHESIS_PROFILE=dev`` selects the ordinary randomised search for local bug hunting.
The compilation cache lives in pytest's cache folder (``.pytest_cache/d/jax-compile-cache``;
with ``-p no:cacheprovider`` a temporary folder keyed by the xdist run), so a program
compiled by one worker or one module is loaded by the others, by the processes the tests
start (the variable below is set for them) and by the next run;
``COMPASSGAIT_JAX_CACHE=<dir>`` or ``=off`` overrides it (compassgait.compile_cache).

The suite's programs are tiny (a few states, a few walkers), so compiling them costs more
than running them: XLA is asked for its cheapest code generation
(``jax_disable_most_optimizations``: LLVM at -O0 and no expensive LLVM passes; the HLO
optimisation pipeline is unchanged), here and, through ``JAX_DISABLE_MOST_OPTIMIZATIONS``, in
the processes the tests start. Measured (benchmarks/suite_codegen.py,
docs/performance.md): cold runs 1.15x faster on tests/mdp/test_operator.py +
tests/test_appendix.py, warm ones 0.89x. Results differ from the optimised build in the last
bits only (tests/test_step.py::test_cheap_codegen_matches_the_optimised_build), far inside
every tolerance here.
``JAX_DISABLE_MOST_OPTIMIZATIONS=0`` runs the suite on the optimised build. A test that
asserts two *different* programs agree bit for bit takes the ``optimised_codegen`` fixture:
its programs are compiled as a user's are (at -O0 one of two programs with the same loop body
rounded a convergence height 1 ulp apart, which the optimised build does not).
"""

import contextlib
import os
import tempfile
from pathlib import Path

import jax
import pytest
from hypothesis import settings

jax.config.update("jax_enable_x64", True)
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
CHEAP_CODEGEN = os.environ["JAX_DISABLE_MOST_OPTIMIZATIONS"].lower() in ("1", "true", "yes")
jax.config.update("jax_disable_most_optimizations", CHEAP_CODEGEN)

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def _test_cache_dir(config) -> str:
    """The suite's compilation-cache folder (see the module docstring)."""
    from compassgait.compile_cache import ENV_VAR

    if os.environ.get(ENV_VAR):
        return os.environ[ENV_VAR]
    cache = getattr(config, "cache", None)
    if cache is not None:
        return str(cache.mkdir("jax-compile-cache"))
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID", f"pid{os.getpid()}")
    return str(Path(tempfile.gettempdir()) / f"compassgait-pytest-jax-{run}")


def pytest_configure(config):
    from compassgait.compile_cache import ENV_VAR, enable_compile_cache

    path = _test_cache_dir(config)
    enable_compile_cache(path)
    # the processes the tests start (the CLI, the examples, the experiments' scripts) inherit
    # the folder, so they load what the workers and each other compiled
    os.environ[ENV_VAR] = path


@contextlib.contextmanager
def codegen(cheap: bool):
    """Programs compiled inside use the cheap (True) or the optimised (False) code
    generation; the suite's setting is restored on exit (see the module docstring)."""
    jax.config.update("jax_disable_most_optimizations", bool(cheap))
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", CHEAP_CODEGEN)


@pytest.fixture
def optimised_codegen():
    """XLA's optimised code generation for one test (see the module docstring)."""
    with codegen(False):
        yield


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module: the suite compiles hundreds of
    step programs in one process, and keeping them all resident only grows its memory (one
    suite run, sharing the machine with a 9 GiB job, died in an XLA compile late in the run)."""
    yield
    jax.clear_caches()
