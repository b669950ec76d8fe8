"""Content-keyed caches for resumable work: one helper for every experiment phase and runner.

A cached piece of work is stored beside its **key**: a JSON-able dict of everything its result
depends on (the resolved config entries it reads, hashes of its inputs) plus the **code version**
(:func:`code_version`: a hash of the package's own source). A piece is reused only when the
stored key equals the new one; otherwise it is recomputed and the mismatching key entries are
printed, so nothing stale is ever reported. Writes are atomic (:mod:`compassgait.io`).

* :func:`cached_phase` — a JSON-able result (a dict of numbers, lists ...), stored as
  ``<dir>/<name>.json`` = ``{"key", "value", "seconds"}``.
* :func:`cached_arrays` — a dict of NumPy arrays, stored as ``<dir>/<name>.npz`` with the key
  in ``<dir>/<name>.json``.

Transition tables have their own spec hash (:mod:`compassgait.mdp.table`), which includes
:func:`code_version` of the step layer.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from compassgait.code_version import code_version
from compassgait.io import atomic_savez, to_jsonable, write_json

CACHE_FORMAT = 1
"""Bumped when the stored layout of a cache entry changes."""


def full_key(key: dict) -> dict:
    """``key`` made JSON-canonical, with the cache format and the package's code version."""
    return to_jsonable({"cache_format": CACHE_FORMAT, "code": code_version(), **key})


def key_hash(key: dict) -> str:
    """A short hash of a JSON-able key (for folder names and summaries)."""
    text = json.dumps(to_jsonable(key), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def key_diff(old: dict, new: dict) -> list[str]:
    """Top-level entries that differ between two keys (sorted)."""
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def _stored_key(meta_path: Path) -> dict | None:
    try:
        return json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _report_stale(label: str, old: dict | None, new: dict) -> None:
    if old is not None and isinstance(old.get("key"), dict):
        print(f"[{label}] cache is stale (differs in: {', '.join(key_diff(old['key'], new))});"
              " recomputing")


def cached_phase(directory, name: str, key: dict, fn: Callable[[], object], *,
                 label: str | None = None):
    """Return ``fn()``'s JSON-able result, reusing ``<directory>/<name>.json`` when its key
    equals ``key`` (+ code version); otherwise compute it and store it atomically."""
    label = label or name
    path = Path(directory) / f"{name}.json"
    key = full_key(key)
    old = _stored_key(path)
    if old is not None and old.get("key") == key and "value" in old:
        print(f"[{label}] reused (computed in {old.get('seconds', 0.0):.1f} s)")
        return old["value"]
    _report_stale(label, old, key)
    t0 = time.perf_counter()
    value = to_jsonable(fn())
    seconds = time.perf_counter() - t0
    write_json(path, {"key": key, "value": value, "seconds": seconds})
    print(f"[{label}] {seconds:.1f} s")
    return value


def cached_arrays(directory, name: str, key: dict, fn: Callable[[], dict], *,
                  label: str | None = None) -> tuple[dict, bool]:
    """Return (``fn()``'s dict of arrays, reused?), reusing ``<directory>/<name>.npz`` when
    the key stored in ``<name>.json`` equals ``key`` (+ code version)."""
    label = label or name
    directory = Path(directory)
    data, meta = directory / f"{name}.npz", directory / f"{name}.json"
    key = full_key(key)
    old = _stored_key(meta)
    if old is not None and old.get("key") == key and data.is_file():
        try:
            with np.load(data) as z:
                return {k: z[k] for k in z.files}, True
        except (OSError, ValueError):
            print(f"[{label}] cached {data.name} unreadable; recomputing")
    else:
        _report_stale(label, old, key)
    t0 = time.perf_counter()
    arrays = {k: np.asarray(v) for k, v in fn().items()}
    seconds = time.perf_counter() - t0
    atomic_savez(data, **arrays)
    write_json(meta, {"key": key, "seconds": seconds})
    return arrays, False


__all__ = ["cached_arrays", "cached_phase", "code_version", "full_key", "key_diff", "key_hash"]
