"""Shared plumbing of the 'beyond the thesis' experiments (mass_ratio, state_sensitivity,
evosax_compare, env_baselines): argument parsing with ``--tiny`` and call adapters that keep
them working across the GA's argument order (``run_ga_unchecked(key, params, config)``)."""

from __future__ import annotations

import inspect

from compassgait.experiment import deep_update, parse_config
from compassgait.optimize import ga


def parse(name: str, doc: str, config: dict, quick: dict, tiny: dict, argv):
    """:func:`compassgait.experiment.parse_config` with the experiment's TINY overrides
    (``--tiny``: TINY on top of QUICK). Returns (cfg, out_dir)."""

    description = doc.strip().splitlines()[0]
    if "tiny" in inspect.signature(parse_config).parameters:
        return parse_config(name, description, config, quick, argv, tiny=tiny)
    argv = list(argv) if argv is not None else None
    if argv is not None and "--tiny" in argv:
        argv = [a for a in argv if a != "--tiny"] + ["--quick"]
        quick = deep_update(quick, tiny)
    return parse_config(name, description, config, quick, argv)


def _key_first(fn) -> bool:
    return next(iter(inspect.signature(fn).parameters)) == "key" or next(
        iter(inspect.signature(fn).parameters)) == "keys"


def run_ga_core(key, params, config):
    """One traced GA run (:func:`compassgait.optimize.ga.run_ga_unchecked`), key first."""

    f = ga.run_ga_unchecked
    return f(key, params, config) if _key_first(f) else f(params, key, config)


def run_many(keys, params, w_energy, w_speed, config):
    """:func:`compassgait.optimize.ga.run_many` (R runs, one call), keys first."""

    f = ga.run_many
    if _key_first(f):
        return f(keys, params, w_energy, w_speed, config)
    return f(params, keys, w_energy, w_speed, config)


def to_py(obj):
    """NumPy/JAX scalars and arrays inside dicts/lists -> plain Python (for JSON)."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): to_py(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_py(v) for v in obj]
    if hasattr(obj, "shape"):
        a = np.asarray(obj)
        return a.tolist() if a.ndim else a.item()
    return obj
