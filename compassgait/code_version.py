"""The package's code version: a hash of its own Python sources (cache keys, table specs)."""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
"""The installed package's folder (whose sources :func:`code_version` hashes)."""


@functools.cache
def code_version(*parts: str) -> str:
    """SHA-256 (16 hex digits) of the package's Python sources under ``parts`` (paths relative
    to the package: ``"model"``, ``"step.py"``; none = the whole package), in sorted order.

    Any change to that code changes the version, so caches built by other code are not reused.
    """
    roots = [PACKAGE_DIR / p for p in parts] if parts else [PACKAGE_DIR]
    h = hashlib.sha256()
    for root in roots:
        files = [root] if root.is_file() else sorted(root.rglob("*.py"))
        for f in files:
            h.update(str(f.relative_to(PACKAGE_DIR)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


__all__ = ["PACKAGE_DIR", "code_version"]
