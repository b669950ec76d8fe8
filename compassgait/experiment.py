"""Experiment-script plumbing: plain config dicts, ``--set key=value`` overrides, ``--quick``,
``--out DIR``, the resolved config saved next to the results.

An experiment script defines ``CONFIG`` (full thesis settings) and ``QUICK`` (overrides for a
fast run) and calls :func:`parse_config`; it then writes figures and ``summary.json`` into the
returned output folder with :func:`compassgait.io.write_json`.
"""

from __future__ import annotations

import argparse
import ast
import copy
from pathlib import Path
from typing import Any

from compassgait.io import write_json


def enable_x64() -> None:
    """Enable float64 (called at every entry point: CLI, experiments, tests)."""
    import jax

    jax.config.update("jax_enable_x64", True)


def _parse_value(text: str) -> Any:
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def apply_overrides(config: dict, overrides: list[str]) -> dict:
    """Apply ``key=value`` (``a.b=value`` for nested dicts) overrides to a copy of ``config``.

    Unknown keys raise ``KeyError`` naming the key and the known ones.
    """
    out = copy.deepcopy(config)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        parts = key.strip().split(".")
        node = out
        for p in parts[:-1]:
            if p not in node or not isinstance(node[p], dict):
                raise KeyError(f"--set {key}: unknown section {p!r}; known: {sorted(node)}")
            node = node[p]
        if parts[-1] not in node:
            raise KeyError(f"--set {key}: unknown key {parts[-1]!r}; known: {sorted(node)}")
        node[parts[-1]] = _parse_value(value)
    return out


def deep_update(base: dict, new: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_update(out[k], v)
        else:
            out[k] = v
    return out


def build_parser(name: str, description: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=name, description=description)
    ap.add_argument("--quick", action="store_true", help="small, fast settings (labelled quick)")
    ap.add_argument("--out", default=None, help=f"output folder (default results/{name})")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config entry (repeatable), e.g. --set seeds=3")
    return ap


def parse_config(name: str, description: str, config: dict, quick: dict,
                 argv: list[str] | None = None) -> tuple[dict, Path]:
    """Parse the command line; return (resolved config, output folder).

    The resolved config (with ``quick`` flag) is written to ``<out>/config.json``.
    """
    if argv is None:  # a real command line: every core by default (compassgait.devices)
        from compassgait.devices import use_all_cores

        use_all_cores()
    args = build_parser(name, description).parse_args(argv)
    return resolve_config(name, config, quick, args.quick, args.set, args.out)


def resolve_config(name: str, config: dict, quick: dict, use_quick: bool,
                   overrides: list[str], out: str | None) -> tuple[dict, Path]:
    enable_x64()
    cfg = deep_update(config, quick) if use_quick else copy.deepcopy(config)
    cfg = apply_overrides(cfg, overrides)
    cfg["quick"] = bool(use_quick)
    from compassgait.devices import device_header

    print(f"{name}{' (quick)' if use_quick else ''}: {device_header()}")
    out_dir = Path(out) if out else Path("results") / name
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "config.json", cfg)
    return cfg, out_dir
