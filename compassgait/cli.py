"""The ``compassgait`` command line."""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = (
    "compassgait.commands.step",
    "compassgait.commands.mdp",
    "compassgait.commands.walk",
)
"""Modules that each define ``register(subparsers)``; their subcommands set ``func``."""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="compassgait",
        description="Compass-gait walking on stochastic terrain (JAX): the step-to-step "
                    "transfer function, controller synthesis (GA, heuristic, tuner), MDP "
                    "transition tables, value iteration, MFPT and sustained walks.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    from compassgait.devices import device_header, use_all_cores
    from compassgait.experiment import enable_x64

    if argv is None:  # a real command line (not an in-process call): every core by default
        use_all_cores()
    enable_x64()
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "func", None):
        ap.print_help()
        return 0
    try:
        if not getattr(args, "coordinator", None):  # multi-process runs print it after joining
            print(f"compassgait {args.command}: {device_header()}")
        return int(args.func(args) or 0)
    except (ValueError, KeyError, OSError) as exc:
        # User errors (bad option values, bad or unwritable files): one line, exit code 2,
        # no traceback. Programming errors (anything else) still raise.
        print(f"compassgait {args.command}: error: {error_line(exc)}", file=sys.stderr)
        return 2


def error_line(exc: BaseException) -> str:
    """A one-line message for a user error (``OSError`` names the file and the reason)."""
    if isinstance(exc, OSError) and exc.strerror:
        msg = f"{exc.strerror}: {exc.filename}" if exc.filename else exc.strerror
    elif isinstance(exc, KeyError) and exc.args:
        msg = str(exc.args[0])
    else:
        msg = str(exc) or exc.__class__.__name__
    return " ".join(msg.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
