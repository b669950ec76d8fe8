"""A grid fitted to where a grid's successors go (``Grid.fit``, :func:`fit_grid`).

The continuous successors it fits to come from :mod:`compassgait.mdp.successors`
(:func:`simulate_successors`, :class:`Successors`; re-exported here).

Grid fitting (:func:`fit_axes`, attached as ``Grid.fit``) chooses each axis from a cloud of
successor states weighted by their probability:

1. range: the weighted ``tail`` and ``1 - tail`` quantiles with ``tail = (1 - coverage) / 8``
   (a union bound over 8 tails: at least ``coverage`` of the mass lies inside the box);
2. values: the base axis's values inside that range, plus its spacing continued outward
   where the range extends past it (and the range ends themselves);
3. refinement where dense (a per-axis form of Saglam & Byl's meshing rule "add a point when a
   successor is farther than a threshold from every mesh point"): while the gap holding the
   most mass holds more than ``max_gap_mass`` of it and is wider than ``2 min_spacing``,
   insert its midpoint (at most ``max_added`` points per axis).

:func:`fit_grid` iterates: simulate the successors of the current grid, fit, repeat until the
fitted grid's own successors are covered (``coverage`` of their mass inside) or ``iterations``
runs out. Saglam & Byl's unstructured mesh itself (scattered points added one at a time) is not
used because everything downstream (row-major numbering, the Kuhn triangulation, the table
files) assumes a tensor grid; applying their distance rule per axis keeps that structure.
"""

from __future__ import annotations

import numpy as np

from compassgait.control.action import Action
from compassgait.mdp.build import DEFAULT_CHUNK_SIZE
from compassgait.mdp.grid import Grid, check_off_grid, fit_axes, fit_axis
from compassgait.mdp.successors import (
    OFF_GRID_RULES,
    Successors,
    coverage,
    load_successors,
    save_successors,
    simulate_successors,
    successors_for_table,
    successors_path,
)
from compassgait.model.params import ModelParams
from compassgait.terrain import check_heights


def fit_grid(params: ModelParams, actions: Action, probs, heights=None, *,
             base: Grid | None = None, coverage: float = 0.999, iterations: int = 3,
             chunk_size: int = DEFAULT_CHUNK_SIZE, progress: bool = False, **fit_kw):
    """Iterated fit: simulate the current grid's successors, :func:`fit_axes` to them, repeat
    until the fitted grid's own successors have ``coverage`` of their mass inside.

    Returns (grid, successors of that grid, history: list of dicts with n_states and the
    coverage of each grid's successors).
    """
    base0 = Grid.thesis() if base is None else base
    g = base0
    history = []
    succ = simulate_successors(params, g, actions, heights, chunk_size=chunk_size,
                               progress=progress)
    for it in range(int(iterations)):
        cov = succ.inside_fraction(probs)
        history.append({"iteration": it, "n_grid": g.n_grid, "shape": list(g.shape),
                        "coverage": cov})
        if it > 0 and cov >= coverage:
            break
        xs, ws = succ.cloud(probs)
        g = fit_axes(xs, ws, base=base0, coverage=coverage,
                     **fit_kw)
        succ = simulate_successors(params, g, actions, heights, chunk_size=chunk_size,
                                   progress=progress)
    else:
        history.append({"iteration": int(iterations), "n_grid": g.n_grid,
                        "shape": list(g.shape), "coverage": succ.inside_fraction(probs)})
    return g, succ, history


WALK_REFINE = (4, 2, 2)
"""Default refinement of Table 5.1's median spacing on X2, X3, X4 in :func:`fit_walk_axes`
(0.015 m, 5 deg/s, 2.5 deg/s)."""


MARGIN_SPACINGS = ("base", "fine")
"""Spacings of :func:`fit_walk_axes`'s ``margin`` values: the base grid's, or the fine one."""


def _walk_axis(base, x, start: float, *, tail: float, refine: float,
               margin=(0, 0), margin_spacing: str = "base") -> np.ndarray:
    """X2..X4 of :func:`fit_walk_axes`: fine over the visited range, coarse out to the rest,
    then ``margin`` = (below, above) more values beyond the two ends, spaced by the base
    spacing or (``margin_spacing="fine"``) the fine one."""
    step = float(np.median(np.diff(np.asarray(base, np.float64))))
    fine = step / float(refine)
    lo = float(np.quantile(x, tail)) - fine
    hi = float(np.quantile(x, 1.0 - tail)) + fine
    vals = lo + fine * np.arange(int(np.ceil((hi - lo) / fine)) + 1)
    # out to the walk's start and every visited value, at the base spacing; the grid's upper
    # edge is exclusive (Grid.bin), so the top value lies strictly above them
    low, high = min(start, float(np.min(x))), max(start, float(np.max(x)))
    below, above = [vals[0]], [vals[-1]]
    while below[-1] > low:
        below.append(below[-1] - step)
    while above[-1] <= high:
        above.append(above[-1] + step)
    m_step = step if margin_spacing == "base" else fine
    below += [below[-1] - m_step * (i + 1) for i in range(int(margin[0]))]
    above += [above[-1] + m_step * (i + 1) for i in range(int(margin[1]))]
    return np.unique(np.concatenate([below[1:], vals, above[1:]]))


def fit_walk_axes(states, x0, heights, *, base: Grid | None = None,
                  refine=WALK_REFINE, coverage: float = 0.999, margin=None,
                  margin_spacing: str = "base") -> Grid:
    """A grid meshed where a closed-loop walker goes: ``states`` [M, 4] (SI) are the Poincaré
    states it visited (e.g. :func:`compassgait.closed_loop.closed_loop_walks` with
    ``record=True``), ``x0`` [4] the walks' start, ``heights`` [K] the terrain heights (m).

    - X1: after a step onto a height h the next X1 is -h plus a small residual (about 1 mm
      here), so the axis has one value per height, at -h plus the visited median residual,
      its two ends widened to hold every visited X1 and x0.
    - X2, X3, X4: the base grid's median spacing / ``refine`` [3] over the range holding
      ``coverage`` of the visited values (a ``(1 - coverage) / 2`` tail each side) widened by
      one fine step; beyond it the base spacing, out to x0 and every visited value.
    - ``margin`` [3, 2] (integers >= 0; None = none): for X2, X3, X4, that many more
      base-spacing values below and above the axis's ends (room for successors that the
      walks did not reach, e.g. those of the chain's vertices).
    - ``margin_spacing``: ``"base"`` (the base grid's spacing, as above) or ``"fine"`` (the
      axis's fine spacing, base / ``refine``: room at the edge without coarser edge cells).

    Saglam & Byl's meshing puts mesh points where the walker goes; this keeps a tensor grid,
    so its points go along each axis.
    """
    base = Grid.thesis() if base is None else base
    x = np.asarray(states, np.float64)
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] != 4 or not np.all(np.isfinite(x)):
        raise ValueError(f"states: expected finite visited states [M, 4] with M >= 1, got "
                         f"shape {x.shape}")
    x0 = np.asarray(x0, np.float64)
    if x0.shape != (4,) or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0: expected a finite start state [4], got {x0.tolist()}")
    h = np.asarray(check_heights(heights), np.float64)
    r = np.broadcast_to(np.asarray(refine, np.float64), (3,))
    if not np.all(r >= 1.0):
        raise ValueError(f"refine={list(r)}: each must be >= 1 (a base spacing divisor)")
    if not 0.5 < coverage < 1.0:
        raise ValueError(f"coverage={coverage}: must lie in (0.5, 1)")
    lattice = np.unique(-h)
    near = lattice[np.argmin(np.abs(x[:, :1] - lattice[None, :]), axis=1)]
    res = x[:, 0] - near  # the residual of X1 about -h
    x1 = lattice + float(np.median(res))
    gap = float(np.min(np.diff(lattice))) if lattice.size > 1 else 1e-3
    # the ends hold every height's residual range seen, not only the visited extremes
    x1[0] = min(x1[0], lattice[0] + float(np.min(res)), float(np.min(x[:, 0])), x0[0]) \
        - 0.1 * gap
    x1[-1] = max(x1[-1], lattice[-1] + float(np.max(res)), float(np.max(x[:, 0])), x0[0]) \
        + 0.1 * gap
    if x1.size == 1:
        x1 = np.array([x1[0] - gap, x1[0] + gap])
    mg = np.zeros((3, 2)) if margin is None else np.asarray(margin, np.float64)
    if mg.shape != (3, 2) or not np.all(np.isfinite(mg)) or np.any(mg < 0) or np.any(
            mg != np.round(mg)):
        raise ValueError(f"margin={np.asarray(margin).tolist()}: expected [3, 2] integers >= 0 "
                         f"(cells below, above X2, X3, X4)")
    if margin_spacing not in MARGIN_SPACINGS:
        raise ValueError(f"margin_spacing={margin_spacing!r}: must be one of {MARGIN_SPACINGS}")
    tail = (1.0 - coverage) / 2.0
    axes = [x1] + [_walk_axis(base.axes[d], x[:, d], float(x0[d]), tail=tail,
                              refine=float(r[d - 1]), margin=mg[d - 1],
                              margin_spacing=margin_spacing) for d in (1, 2, 3)]
    return Grid(*axes)


__all__ = [
    "MARGIN_SPACINGS", "OFF_GRID_RULES", "Successors", "WALK_REFINE", "check_off_grid", "coverage",
    "fit_axes", "fit_axis", "fit_grid", "fit_walk_axes", "load_successors", "save_successors",
    "simulate_successors", "successors_for_table", "successors_path",
]
