"""Least-squares polynomial fits with R², and the Pareto frontier of (speed, cost) points."""

from __future__ import annotations

import numpy as np


def polyfit_r2(x, y, degree: int) -> dict:
    """Fit y ~ poly(x) of ``degree``; returns {'coefficients' (highest power first), 'r2'}.

    R² = 1 - SS_res / SS_tot (1.0 when y is constant and fitted exactly).
    """
    x = np.asarray(x, np.float64).reshape(-1)
    y = np.asarray(y, np.float64).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"x {x.shape} and y {y.shape}: must have the same length")
    if degree < 0:
        raise ValueError(f"degree={degree}: must be >= 0")
    if x.size <= degree:
        raise ValueError(f"need more than degree={degree} points, got {x.size}")
    coef = np.polyfit(x, y, degree)
    resid = y - np.polyval(coef, x)
    ss_res = float(np.sum(resid**2))
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
    return {"coefficients": coef.tolist(), "r2": r2}


def linear_fit(x, y) -> dict:
    """Straight-line fit with R²."""
    return polyfit_r2(x, y, 1)


def quadratic_fit(x, y) -> dict:
    """Quadratic fit with R² (Fig. 3.3)."""
    return polyfit_r2(x, y, 2)


def pareto_front(speed, cost) -> np.ndarray:
    """Indices of the non-dominated points (higher speed and lower cost are better), sorted by
    speed. A point is dominated if another is at least as fast and at most as costly, and
    strictly better in one."""
    s = np.asarray(speed, np.float64).reshape(-1)
    c = np.asarray(cost, np.float64).reshape(-1)
    if s.shape != c.shape:
        raise ValueError(f"speed {s.shape} and cost {c.shape}: must have the same length")
    keep = []
    for i in range(s.size):
        dom = (s >= s[i]) & (c <= c[i]) & ((s > s[i]) | (c < c[i]))
        if not dom.any():
            keep.append(i)
    keep = np.array(keep, dtype=int)
    return keep[np.argsort(s[keep])] if keep.size else keep


__all__ = ["linear_fit", "pareto_front", "polyfit_r2", "quadratic_fit"]
