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
import math
from pathlib import Path
from typing import Any

from compassgait.io import write_json


def enable_x64() -> None:
    """Enable float64 (called at every entry point: CLI, experiments, tests)."""
    import jax

    jax.config.update("jax_enable_x64", True)


def release_compiled() -> None:
    """Drop JAX's compiled programs (and the arrays they hold as constants) and collect
    garbage. Long runs that compile many distinct programs in one process (one per static
    configuration, e.g. per appendix switch) call it between units of work: XLA:CPU keeps every
    executable's code mapped, and a run that kept ~100 of them failed with "LLVM compilation
    error: Cannot allocate memory" at 4 GiB RSS (the claims audit's full run). Results do not
    change: programs are recompiled on demand."""
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


class _NonFinite(ast.NodeTransformer):
    """``nan`` / ``inf`` as float literals, so the range checks (not a type error) name them."""

    def visit_Name(self, node):
        if node.id.lower() in ("nan", "inf", "infinity"):
            return ast.copy_location(ast.Constant(float(node.id.lower())), node)
        return node


def _parse_value(text: str) -> Any:
    try:
        tree = _NonFinite().visit(ast.parse(text.strip(), mode="eval"))
        return ast.literal_eval(tree)
    except (ValueError, SyntaxError, TypeError):
        return text


def _type_name(v) -> str:
    if isinstance(v, bool):
        return "true/false"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (list, tuple)):
        return "a list"
    return type(v).__name__


def _coerce(key: str, default, text: str):
    """Parse ``text`` for config entry ``key`` and check it has the type of ``default``.

    int entries take integers only (``2.7`` is rejected, never truncated; ``2.0`` is 2), float
    entries take any number, bool entries True/False, str entries the raw text (or None),
    lists a list whose items match the default's items; a ``None`` default takes anything.
    """
    if isinstance(default, str):
        return None if text.strip() == "None" else text
    value = _parse_value(text)
    if default is None:
        return value
    bad = ValueError(f"--set {key}={text}: expected {_type_name(default)} (default "
                     f"{default!r})")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise bad
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        if isinstance(value, float):
            if not value.is_integer():
                raise ValueError(f"--set {key}={text}: expected an integer (default "
                                 f"{default!r}); {value} is not one")
            value = int(value)
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if isinstance(default, (list, tuple)):
        if not isinstance(value, (list, tuple)):
            raise bad
        if default:
            proto = default[0]
            if isinstance(proto, str):  # items are parsed already: a str item is itself
                if not all(isinstance(v, str) for v in value):
                    raise bad
                return list(value)
            return [_coerce(f"{key}[{i}]", proto, repr(v)) for i, v in enumerate(value)]
        return list(value)
    if isinstance(default, dict):
        raise ValueError(f"--set {key}={text}: {key} is a section; set its entries "
                         f"({', '.join(sorted(default))}) one by one")
    return value


def apply_overrides(config: dict, overrides: list[str]) -> dict:
    """Apply ``key=value`` (``a.b=value`` for nested dicts) overrides to a copy of ``config``.

    Unknown keys raise ``KeyError`` naming the key and the known ones; a value of the wrong
    type (see :func:`_coerce`) raises ``ValueError`` naming the key, the value and the type.
    """
    out = copy.deepcopy(config)
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            if p not in node or not isinstance(node[p], dict):
                raise KeyError(f"--set {key}: unknown section {p!r}; known: {sorted(node)}")
            node = node[p]
        if parts[-1] not in node:
            raise KeyError(f"--set {key}: unknown key {parts[-1]!r}; known: {sorted(node)}")
        node[parts[-1]] = _coerce(key, node[parts[-1]], value)
    return out


# --- Config validation (before any work) -----------------------------------------------------

def _get(cfg: dict, key: str):
    node = cfg
    for p in key.split("."):
        if not isinstance(node, dict) or p not in node:
            return _MISSING
        node = node[p]
    return node


_MISSING = object()

POSITIVE = {"lo": 0.0, "lo_open": True}
"""A finite number > 0."""
NONNEG = {"lo": 0.0}
"""A finite number >= 0."""
COUNT = {"lo": 1, "integer": True}
"""An integer >= 1."""
SEED = {"lo": 0, "integer": True}
"""An integer >= 0 (PRNG seeds)."""
UNIT_OPEN = {"lo": 0.0, "hi": 1.0, "lo_open": True, "hi_open": True}
"""A number in (0, 1) (discount factors)."""
UNIT = {"lo": 0.0, "hi": 1.0}
"""A number in [0, 1] (heuristic weights)."""
STRIDE = {"lo": 1, "integer": True}


def _one_step_set(cfg: dict) -> None:
    """ch6: ``appendix_step_sizes`` replaces the step sizes, so it excludes ``step_sizes_deg``."""
    if cfg.get("appendix_step_sizes") and cfg.get("step_sizes_deg") is not None:
        raise ValueError("--set appendix_step_sizes=True: takes the appendix's 3 step sizes, "
                         "so step_sizes_deg must stay None (got "
                         f"{cfg['step_sizes_deg']})")


def _sigma_range_ok(cfg):
    s = cfg["sigmas"]
    if s["stop"] < s["start"]:
        raise ValueError(f"sigmas.stop={s['stop']}: must be >= sigmas.start={s['start']} m")


CONFIG_RULES: dict[str, dict] = {
    "ch3_genetic": {
        "seed": SEED, "n_ratios": COUNT, "n_seeds": COUNT, "ratio_max": POSITIVE,
        "ratio_min": POSITIVE, "n_offspring": COUNT, "max_generations": COUNT,
        "n_test_states": COUNT, "n_validation": COUNT, "max_step_time_s": POSITIVE,
    },
    "ch4_heuristic": {
        "seed": SEED, "max_step_time_s": POSITIVE, "sel_generations": COUNT,
        "sel_w_energy": NONNEG, "n_walks": COUNT, "window": POSITIVE,
        "descent_iterations": COUNT, "gradient_iterations": COUNT,
        "gradient_learning_rate": POSITIVE, "second_ga.n_ratios": COUNT,
        "second_ga.n_seeds": COUNT, "second_ga.max_generations": COUNT,
        "second_ga.n_test_states": COUNT, "second_ga.n_validation": COUNT,
    },
    "ch5_robustness": {
        "grid_stride": STRIDE, "max_step_time_s": POSITIVE, "chunk_size": COUNT,
        "sigmas.start": POSITIVE, "sigmas.stop": POSITIVE, "sigmas.num": COUNT,
        "gamma": UNIT_OPEN, "tol": POSITIVE, "async.sigma": POSITIVE, "async.n_steps": COUNT,
        "async.record_every": COUNT, "async.seed": SEED, "walk.n_walkers": COUNT,
        "walk.max_steps": COUNT, "walk.seed": SEED, "__check__": _sigma_range_ok,
    },
    "ch6_walking": {
        "seed": SEED, "grid_stride": STRIDE, "max_step_time_s": POSITIVE, "chunk_size": COUNT,
        "sigma": POSITIVE, "weights": NONNEG, "step_sizes_deg": {**POSITIVE, "hi": 180.0,
                                                                   "hi_open": True},
        "heuristic_weights": UNIT, "tune.max_iterations": COUNT, "sweep.n_random": SEED,
        "sweep.batch_size": COUNT, "km_m": POSITIVE, "chain_walk.n_walkers": COUNT,
        "chain_walk.max_steps": COUNT, "closed_loop.n_walkers": COUNT,
        "closed_loop.max_steps": COUNT, "closed_loop.sweep_walkers": COUNT,
        "learn.max_steps": COUNT, "learn.max_km": COUNT, "animation.steps": COUNT,
        "animation.fps": COUNT, "__check__": _one_step_set,
    },
    "fidelity_step": {
        "alpha_des_deg": {**POSITIVE, "hi": 180.0, "hi_open": True}, "w": UNIT,
        "appendix_pushoff_angle_deg": {"lo": 0.0, "hi": 90.0}, "appendix_window_s": POSITIVE,
    },
}
"""Allowed ranges per experiment: dotted key -> :func:`compassgait._validate.require_number`
keyword arguments (applied to every item of a list entry; ``None`` entries are skipped), plus an
optional ``"__check__"`` callable for cross-entry rules. Experiments may pass their own rules to
:func:`resolve_config` / :func:`parse_config`; these are the defaults by experiment name."""


def validate_config(cfg: dict, rules: dict | None) -> dict:
    """Check ``cfg`` against ``rules`` (see :data:`CONFIG_RULES`); ``ValueError`` naming the
    entry (as ``--set key=...``) and its allowed range. Returns ``cfg`` unchanged."""
    from compassgait._validate import require_number

    for key, kw in (rules or {}).items():
        if key == "__check__":
            continue
        v = _get(cfg, key)
        if v is _MISSING or v is None:
            continue
        if isinstance(v, (list, tuple)):
            for i, item in enumerate(v):
                require_number(f"--set {key}[{i}]", item, **kw)
        else:
            require_number(f"--set {key}", v, **kw)
    _require_finite_leaves(cfg)
    check = (rules or {}).get("__check__")
    if check is not None:
        check(cfg)
    return cfg


def _require_finite_leaves(node, prefix: str = "") -> None:
    """No config entry is NaN or inf, ruled or not (e.g. a state vector)."""
    items = (node.items() if isinstance(node, dict)
             else enumerate(node) if isinstance(node, (list, tuple)) else ())
    for k, v in items:
        key = f"{prefix}.{k}" if isinstance(node, dict) and prefix else (
            str(k) if isinstance(node, dict) else f"{prefix}[{k}]")
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"--set {key}={v}: must be a finite number")
        _require_finite_leaves(v, key)


RESULT_FILES = ("summary.json", ".reproduce.json")
"""Files that say "these results are complete"; removed when the config they describe changes."""


def retire_stale_results(out_dir: Path, cfg: dict) -> list[str]:
    """If ``out_dir`` holds results of a different config, remove their completion files
    (``summary.json`` and reproduce's marker) before the new run starts, so no summary ever sits
    beside a ``config.json`` it does not describe; the content-keyed caches inside stay and are
    reused where still valid. Returns the top-level config entries that differ (printed)."""
    import json

    old_path = out_dir / "config.json"
    try:
        old = json.loads(old_path.read_text())
    except (OSError, json.JSONDecodeError):
        old = None
    from compassgait.io import to_jsonable

    new = json.loads(json.dumps(to_jsonable(cfg)))
    if old is None or old == new:
        return []
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    gone = [f for f in RESULT_FILES if (out_dir / f).exists()]
    for f in gone:
        (out_dir / f).unlink()
    if gone:
        print(f"[{out_dir}] config changed (differs in: {', '.join(diff)}); the previous "
              "results there are superseded by this run")
    return diff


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
    ap.add_argument("--tiny", action="store_true",
                    help="seconds-long settings for tests (implies --quick; numbers meaningless)")
    ap.add_argument("--out", default=None, help=f"output folder (default results/{name})")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config entry (repeatable), e.g. --set seeds=3")
    return ap


def parse_config(name: str, description: str, config: dict, quick: dict,
                 argv: list[str] | None = None, *, tiny: dict | None = None,
                 rules: dict | None = None) -> tuple[dict, Path]:
    """Parse the command line; return (resolved config, output folder).

    ``--set`` errors (unknown key, wrong type, out of range: see :func:`resolve_config`) end
    the program like any argparse error: one line on stderr, exit code 2, no traceback.

    ``tiny``: the experiment's seconds-long overrides, applied on top of ``quick`` with
    ``--tiny`` (tests of the orchestration). The resolved config (with ``quick`` flag) is
    written to ``<out>/config.json``.
    """
    if argv is None:  # a real command line: every core by default (compassgait.devices)
        from compassgait.devices import use_all_cores

        use_all_cores()
    ap = build_parser(name, description)
    args = ap.parse_args(argv)
    if argv is None:  # and compiled programs kept between runs (compassgait.compile_cache)
        from compassgait.compile_cache import enable_compile_cache

        enable_compile_cache()
    try:
        if args.tiny:
            quick = deep_update(quick, tiny or {})
        return resolve_config(name, config, quick, args.quick or args.tiny, args.set, args.out,
                              rules=rules)
    except (ValueError, KeyError) as exc:  # a user error: one line (argparse style), exit 2
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
        ap.error(" ".join(str(msg).split()))


def resolve_config(name: str, config: dict, quick: dict, use_quick: bool,
                   overrides: list[str], out: str | None, *,
                   rules: dict | None = None) -> tuple[dict, Path]:
    """Resolve (config + quick + ``--set`` overrides), validate it, prepare the output folder.

    Every override is type-checked against the entry it replaces and the resolved config is
    checked against ``rules`` (default :data:`CONFIG_RULES` ``[name]``) *before* anything is
    written or computed; the output folder must be creatable. Raises ``ValueError``/``KeyError``
    with a one-line message naming the entry and its allowed range.
    """
    from compassgait.io import check_output_path

    enable_x64()
    cfg = deep_update(config, quick) if use_quick else copy.deepcopy(config)
    cfg = apply_overrides(cfg, overrides)
    validate_config(cfg, CONFIG_RULES.get(name) if rules is None else rules)
    cfg["quick"] = bool(use_quick)
    check_output_path(Path(out) if out else Path("results") / name, "--out", directory=True)
    from compassgait.devices import device_header

    print(f"{name}{' (quick)' if use_quick else ''}: {device_header()}")
    out_dir = Path(out) if out else Path("results") / name
    out_dir.mkdir(parents=True, exist_ok=True)
    retire_stale_results(out_dir, cfg)
    write_json(out_dir / "config.json", cfg)
    return cfg, out_dir


__all__ = [
    "CONFIG_RULES", "COUNT", "NONNEG", "POSITIVE", "RESULT_FILES", "SEED", "STRIDE", "UNIT",
    "UNIT_OPEN", "apply_overrides", "build_parser", "deep_update", "enable_x64", "parse_config",
    "release_compiled", "resolve_config", "retire_stale_results", "validate_config",
]
