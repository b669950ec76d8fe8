"""Helpers for input validation at checked entry points (never inside traced code)."""

from __future__ import annotations

import jax
import numpy as np


def concrete(x):
    """Return ``x`` as a NumPy array if it is concrete, ``None`` if it is a tracer."""
    if isinstance(x, jax.core.Tracer):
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
