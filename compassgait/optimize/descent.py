"""The thesis's 64-probe "diagonal" descent of the six heuristic bounds (§4, appendix
``GradientDescentHeuristic.m``): from the current bounds try all 2^6 sign combinations of
the Table 4.2 deltas, move to the best probe's cropped bounds, stop when that point was
visited before (or after ``max_iterations``)."""

from __future__ import annotations

import time

import equinox as eqx
import numpy as np

from compassgait import thesis
from compassgait.control.heuristic import (
    NUM_BOUNDS,
    RAMPED_KD_SI,
    RAMPED_KP_SI,
    check_bounds,
)
from compassgait.model.params import ModelParams
from compassgait.optimize.curves import evaluate_bounds
from compassgait.optimize.metric import SPEED_RANGE_COEFF, curve_weights

REVISIT_ATOL = 1e-9
"""Two bound sets closer than this in every entry count as the same point (revisit stop)."""


def probe_signs(n: int = NUM_BOUNDS) -> np.ndarray:
    """All 2^n sign vectors [2^n, n]; probe s has sign +1 on entry j iff bit j of s is set
    (the appendix's ``dec2binvec(s - 1, 6) * 2 - 1``)."""
    s = np.arange(2**n)
    return ((s[:, None] >> np.arange(n)[None, :]) & 1) * 2.0 - 1.0


class DescentResult(eqx.Module):
    """bounds: the final point [6]; metric: its probe's P; history_bounds [I + 1, 6] (start
    first), history_metric [I + 1] (the start's own P first, then each move's best probe P);
    iterations: moves made; converged: stopped on a revisit (False = iteration cap);
    steps: steps simulated; wall_s: wall time [s]."""

    bounds: np.ndarray
    metric: float
    history_bounds: np.ndarray
    history_metric: np.ndarray
    iterations: int
    converged: bool
    steps: int
    wall_s: float


APPENDIX_START_BOUNDS = (2.93, 5.6, 0.65, 2.3, 0.66, 1.4)
"""The appendix tuner's start (``GradientDescentHeuristic.m``; docs/fidelity.md)."""
APPENDIX_DELTAS = (0.1, 0.1, 0.1, 0.1, 0.05, 0.05)
"""The appendix tuner's step sizes (instead of Table 4.2's 0.125 x 4, 0.05 x 2)."""
APPENDIX_ITERATIONS = 50
"""The appendix tuner runs a fixed 50 iterations (no revisit stop)."""


class DescentSettings(eqx.Module):
    """Keyword settings of :func:`descend`: ``descend(params, x, alpha, h, **s.kwargs())``.

    :meth:`thesis` is Table 4.2 with the text's revisit stop (capped at 50 iterations, the
    defaults of :func:`descend`); :meth:`appendix` the appendix code's deltas, start and fixed
    50 iterations. The SCT normalisation (3 g) is the same in both.
    """

    start: tuple = eqx.field(static=True, default=thesis.TABLE_4_2_START_BOUNDS)
    deltas: tuple = eqx.field(static=True, default=thesis.TABLE_4_2_DELTAS)
    max_iterations: int = eqx.field(static=True, default=50)
    stop_on_revisit: bool = eqx.field(static=True, default=True)

    @classmethod
    def thesis(cls, **overrides) -> DescentSettings:
        return cls(**overrides)

    @classmethod
    def appendix(cls, **overrides) -> DescentSettings:
        return cls(**{"start": APPENDIX_START_BOUNDS, "deltas": APPENDIX_DELTAS,
                      "max_iterations": APPENDIX_ITERATIONS, "stop_on_revisit": False,
                      **overrides})

    def kwargs(self) -> dict:
        return {"start": self.start, "deltas": self.deltas,
                "max_iterations": self.max_iterations, "stop_on_revisit": self.stop_on_revisit}


def descend(params: ModelParams, x, alpha_des, terrain, *,
            start=thesis.TABLE_4_2_START_BOUNDS, deltas=thesis.TABLE_4_2_DELTAS,
            kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI, weights=None,
            max_iterations: int = 50, normalization: str = "thesis_3g",
            speed_coeff: float = SPEED_RANGE_COEFF, progress=None,
            stop_on_revisit: bool = True, pooled: bool = False) -> DescentResult:
    """The 64-probe diagonal descent from ``start`` (Table 4.2), stopping on a revisit.

    Probes are clamped at 0 (negative impulse or gain scaling is not an action). ``progress``
    is an optional callable(iteration, metric) for progress display. ``stop_on_revisit=False``
    runs exactly ``max_iterations`` moves (the appendix; see :class:`DescentSettings`).
    ``pooled=True`` evaluates each iteration's probes through the lane pool
    (:func:`evaluate_bounds`).
    """
    check_bounds(start)
    d = np.asarray(deltas, np.float64)
    if d.shape != (NUM_BOUNDS,) or np.any(d <= 0):
        raise ValueError(f"deltas: expected 6 positive step sizes, got {d}")
    if max_iterations < 1:
        raise ValueError(f"max_iterations={max_iterations}: must be >= 1")
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    signs = probe_signs()
    t0 = time.perf_counter()
    current = np.asarray(start, np.float64)
    opts = {"kp_base": kp_base, "kd_base": kd_base, "normalization": normalization,
            "speed_coeff": speed_coeff, "pooled": pooled}
    _, m0 = evaluate_bounds(params, current[None], x, alpha_des, terrain, weights, **opts)
    hist_b, hist_m = [current.copy()], [float(m0.value[0])]
    steps = weights.size
    converged = False
    for it in range(max_iterations):
        probes = np.maximum(current[None, :] + signs * d[None, :], 0.0)
        _, m = evaluate_bounds(params, probes, x, alpha_des, terrain, weights, **opts)
        steps += probes.shape[0] * weights.size
        values = np.asarray(m.value)
        best = int(np.argmin(values))
        new = np.asarray(m.cropped[best])
        hist_b.append(new.copy())
        hist_m.append(float(values[best]))
        if progress is not None:
            progress(it, float(values[best]))
        if stop_on_revisit and any(np.all(np.abs(new - v) <= REVISIT_ATOL)
                                   for v in hist_b[:-1]):
            converged = True
            current = new
            break
        current = new
    return DescentResult(bounds=current, metric=hist_m[-1], history_bounds=np.array(hist_b),
                         history_metric=np.array(hist_m), iterations=len(hist_b) - 1,
                         converged=converged, steps=int(steps),
                         wall_s=time.perf_counter() - t0)


__all__ = ["APPENDIX_DELTAS", "APPENDIX_ITERATIONS", "APPENDIX_START_BOUNDS", "DescentResult",
           "DescentSettings", "REVISIT_ATOL", "descend", "probe_signs"]
