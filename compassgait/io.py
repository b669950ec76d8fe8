"""Atomic file writes and JSON helpers shared by experiments, tables and benchmarks."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

JSON_INF = 1e308
"""How :func:`to_jsonable` writes +-inf (JSON has no infinity; NaN is written as null)."""


def to_jsonable(obj: Any) -> Any:
    """Convert NumPy/JAX arrays and scalars (recursively) to plain JSON types (NaN -> None,
    +-inf -> +-:data:`JSON_INF`)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "__array__") and not isinstance(obj, (str, bytes)):
        arr = np.asarray(obj)
        if arr.ndim == 0:
            return to_jsonable(arr.item())
        return to_jsonable(arr.tolist())
    if isinstance(obj, float):
        if np.isnan(obj) or np.isinf(obj):
            return None if np.isnan(obj) else (JSON_INF if obj > 0 else -JSON_INF)
        return obj
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return to_jsonable(float(obj))
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def from_jsonable(obj: Any) -> Any:
    """The floats of a :func:`to_jsonable` value back (recursively): None -> nan,
    +-:data:`JSON_INF` -> +-inf. For records whose None can only mean NaN (e.g. a cached
    phase of numbers), so that a value read back equals the one first computed."""
    if isinstance(obj, dict):
        return {k: from_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_jsonable(v) for v in obj]
    if obj is None:
        return float("nan")
    if isinstance(obj, float) and abs(obj) >= JSON_INF:
        return float("inf") if obj > 0 else float("-inf")
    return obj


def _umask() -> int:
    """The process umask (read without changing it where /proc allows)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)  # portable fallback: read by setting and restoring
    os.umask(old)
    return old


def file_mode() -> int:
    """Permission bits of a new output file: 0o666 minus the umask (like ``open(path, "w")``)."""
    return 0o666 & ~_umask()


def check_output_path(path: str | os.PathLike, option: str = "path", *,
                      directory: bool = False, suffix: str | None = None) -> Path:
    """Check, before any work, that ``path`` can be written; return it as a ``Path``.

    A file output must not be an existing folder; a folder output (``directory=True``) must not
    be an existing file. Missing parent folders are allowed (they are created when writing) as
    long as the nearest existing ancestor is a folder in which a file can be created (probed
    with a temporary file, so read-only mounts are caught even for root). ``suffix`` (e.g.
    ``".npz"``) is required of a file name. Raises ``ValueError("<option> <path>: ...")``.
    """
    p = Path(path)
    if str(path) == "":
        raise ValueError(f"{option}: empty path")
    if p.exists():
        if directory and not p.is_dir():
            raise ValueError(f"{option} {p}: exists and is not a folder")
        if not directory and p.is_dir():
            raise ValueError(f"{option} {p}: is a folder, expected a file path")
    if suffix is not None and p.suffix != suffix:
        raise ValueError(f"{option} {p}: must end in {suffix}")
    anc = p if directory else p.parent
    anc = anc if str(anc) else Path(".")
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{option} {p}: {anc} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=anc, prefix=".cg-write-probe."):
            pass
    except OSError as exc:
        raise ValueError(f"{option} {p}: cannot write in {anc} "
                         f"({exc.strerror or exc.__class__.__name__})") from None
    return p


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename.

    The file gets the usual permissions of a new file (0o666 minus the umask), not the 0o600
    of the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        if hasattr(os, "fchmod"):  # POSIX
            os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Atomically write ``obj`` as indented JSON (arrays converted)."""
    text = json.dumps(to_jsonable(obj), indent=2, sort_keys=False)
    return atomic_write_bytes(path, (text + "\n").encode())


def atomic_savez(path: str | os.PathLike, **arrays) -> Path:
    """Atomically write an ``.npz`` archive."""
    import io as _io

    buf = _io.BytesIO()
    np.savez(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


__all__ = [
    "JSON_INF", "atomic_savez", "atomic_write_bytes", "check_output_path", "file_mode",
    "from_jsonable", "to_jsonable", "write_json",
]
