"""The ``compassgait`` command line.

``main`` parses and checks the arguments without importing JAX (``--help``, ``--version`` and
a refused argument answer at once), then sets up JAX for the run (every CPU core as an XLA
device, float64, the persistent compilation cache of :mod:`compassgait.compile_cache`) and
runs the subcommand. The subcommands and their pattern: :mod:`compassgait.commands`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from compassgait._version import __version__

COMMAND_MODULES = (
    "compassgait.commands.step",
    "compassgait.commands.mdp",
    "compassgait.commands.walk",
)
"""Modules that each define ``register(subparsers)``; their subcommands set ``func`` (the
work) and ``check`` (argument validation without JAX)."""

USER_ERRORS = (ValueError, OSError)
"""Exceptions shown as one line (exit code 2): bad option values, bad or unwritable files.
Anything else is a bug and shows its traceback (exit code 1)."""
TRACEBACK_ENV = "COMPASSGAIT_TRACEBACK"
"""Set to 1 to see the traceback of a user error too."""

EPILOG = ("Each command: compassgait COMMAND --help. Documentation: README.md and docs/ in the "
          "source repository (docs/reproduce.md: the whole thesis run; docs/mdp.md: tables, "
          "value iteration, MFPT; docs/walking.md: ch. 6 walks; docs/performance.md: timings "
          "and the compilation cache).")


def build_parser() -> argparse.ArgumentParser:
    """The parser with every subcommand (imports no JAX)."""
    ap = argparse.ArgumentParser(
        prog="compassgait",
        description="Compass-gait walking on stochastic terrain (JAX): the step-to-step "
                    "transfer function, controller synthesis (GA, heuristic, tuner), MDP "
                    "transition tables, value iteration, MFPT and sustained walks.",
        epilog=EPILOG)
    ap.add_argument("--version", action="version", version=f"compassgait {__version__}")
    ap.add_argument("--jax-cache", default=None, metavar="DIR|off",
                    help="folder of JAX's persistent compilation cache, or 'off' (default: "
                         "$COMPASSGAIT_JAX_CACHE, else ${XDG_CACHE_HOME:-~/.cache}/"
                         "compassgait/jax)")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for p in sub.choices.values():
        p.epilog = p.epilog or EPILOG
    return ap


def setup_runtime(args, *, command_line: bool) -> str:
    """JAX for a run: every core (a real command line only), float64 and, for a real command
    line or an explicit ``--jax-cache``, the persistent compilation cache. Returns the cache
    note of the run header. In-process calls (``main(argv)``, the tests) keep the caller's
    device and cache settings."""
    from compassgait.devices import use_all_cores
    from compassgait.experiment import enable_x64

    if command_line:
        use_all_cores()
    enable_x64()
    if command_line or args.jax_cache is not None:
        from compassgait.compile_cache import enable_compile_cache

        path = enable_compile_cache(args.jax_cache)
        return f"compile cache {path if path else 'off'}"
    return "compile cache as configured by the caller"


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 0
    try:
        check = getattr(args, "check", None)
        if check is not None:
            check(args)  # every argument, before JAX is imported
        cache_note = setup_runtime(args, command_line=argv is None)
        if not getattr(args, "coordinator", None):  # multi-process runs print it after joining
            from compassgait.devices import device_header

            print(f"compassgait {args.command}: {device_header()}; {cache_note}")
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        if os.environ.get(TRACEBACK_ENV, "") not in ("", "0"):
            traceback.print_exc()
        print(f"compassgait {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2


def error_line(exc: BaseException) -> str:
    """A one-line message for a user error (``OSError`` names the file and the reason)."""
    if isinstance(exc, OSError) and exc.strerror:
        msg = f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    else:
        msg = str(exc) or exc.__class__.__name__
    return " ".join(msg.split())


__all__ = ["COMMAND_MODULES", "EPILOG", "USER_ERRORS", "build_parser", "error_line", "main",
           "setup_runtime"]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
