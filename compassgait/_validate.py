"""Helpers for input validation at checked entry points (never inside traced code)."""

from __future__ import annotations

import sys

import numpy as np


def concrete(x):
    """Return ``x`` as a NumPy array if it is concrete, ``None`` if it is a tracer."""
    jax = sys.modules.get("jax")  # no tracer exists before jax is imported (keeps the CLI's
    if jax is not None and isinstance(x, jax.core.Tracer):  # argument checks free of JAX)
        return None
    try:
        return np.asarray(x)
    except Exception:  # pragma: no cover - exotic leaves
        return None


def require_shape(name: str, x, shape_tail: tuple[int, ...]) -> np.ndarray:
    """Check the trailing dimensions of ``x``; raise ``ValueError`` naming ``name``."""
    a = np.asarray(x)
    if a.shape[a.ndim - len(shape_tail):] != shape_tail or a.ndim < len(shape_tail):
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, shape_tail))}], "
                         f"got {a.shape}")
    return a


def require_finite(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _fmt_range(lo, hi, lo_open: bool, hi_open: bool, integer: bool, unit: str) -> str:
    kind = "an integer" if integer else "a finite number"
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return (f"{kind} in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
                f"{u}")
    if lo is not None:
        return f"{kind} {'>' if lo_open else '>='} {lo:g}{u}"
    if hi is not None:
        return f"{kind} {'<' if hi_open else '<='} {hi:g}{u}"
    return kind + u


def require_number(name: str, value, *, lo=None, hi=None, lo_open: bool = False,
                   hi_open: bool = False, integer: bool = False, unit: str = ""):
    """Check one scalar setting (a CLI option or a config entry); return it as int/float.

    Raises ``ValueError("<name>=<value>: must be <allowed range>")`` for a bool, a non-number,
    NaN/inf, a non-integer where ``integer`` (2.7 is not silently truncated), or a value outside
    ``[lo, hi]`` (open ends with ``lo_open``/``hi_open``). ``unit`` is only used in the message.
    """
    want = _fmt_range(lo, hi, lo_open, hi_open, integer, unit)
    bad = ValueError(f"{name}={value!r}: must be {want}")
    if isinstance(value, (bool, np.bool_)) or value is None or isinstance(value, (str, bytes)):
        raise bad
    try:
        a = np.asarray(value)
    except Exception as exc:  # pragma: no cover - exotic objects
        raise bad from exc
    if a.ndim != 0 or not (np.issubdtype(a.dtype, np.integer)
                           or np.issubdtype(a.dtype, np.floating)):
        raise bad
    v = a.item()
    if not np.isfinite(v):
        raise bad
    if integer:
        if isinstance(v, float) and not float(v).is_integer():
            raise bad
        if not np.issubdtype(a.dtype, np.integer) and not isinstance(v, float):
            raise bad
        v = int(v)
    else:
        v = float(v)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise bad
    if hi is not None and (v >= hi if hi_open else v > hi):
        raise bad
    return v


def require_numbers(name: str, values, **kw) -> list:
    """:func:`require_number` on every entry of a sequence (``name[i]`` in the message)."""
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise ValueError(f"{name}={values!r}: expected a list of numbers")
    return [require_number(f"{name}[{i}]", v, **kw) for i, v in enumerate(values)]
