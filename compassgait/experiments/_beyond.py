"""Shared plumbing of the 'beyond the thesis' experiments (mass_ratio, state_sensitivity,
evosax_compare, env_baselines, seed_spread): argument parsing with ``--tiny``."""

from __future__ import annotations

from compassgait.experiment import parse_config


def parse(name: str, doc: str, config: dict, quick: dict, tiny: dict, argv):
    """:func:`compassgait.experiment.parse_config` with the experiment's TINY overrides
    (``--tiny``: TINY on top of QUICK) and the first line of its docstring as the
    description. Returns (cfg, out_dir)."""
    return parse_config(name, doc.strip().splitlines()[0], config, quick, argv, tiny=tiny)


__all__ = ["parse"]
