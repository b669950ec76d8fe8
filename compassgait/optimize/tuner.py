"""Tuning the six heuristic bounds (thesis §4 "Heuristic Parameter Tuning", digest §4).

Tradeoff curve: the heuristic (Eq. 4.1-4.3) at ``w = linspace(0, 1, 10)``, each tested for one
step from a single state/step size/terrain height (Tables 4.1, 4.3, 6.1).
Metric (Eq. 4.4, appendix ``GetHeuristicFitness.m``): over the longest run of consecutive
non-failing points (first one on ties),

    P = mean(SCT) - 2.0 (S_max - S_min),

and the bounds are cropped to that run (each pair becomes the pair's interpolants at the run's
first and last w). With no non-failing point, P = :data:`NO_CURVE_SCT` and the bounds are kept.

Two tuners:

* :func:`descend` -- the thesis's 64-probe "diagonal" descent: from the current bounds try all
  2^6 sign combinations of the Table 4.2 deltas, move to the best probe's cropped bounds, stop
  when that point was visited before (or after ``max_iterations``). One iteration = 64 probes
  x 10 weights = 640 steps in a single vmapped call.
* :func:`gradient_tune` -- beyond the thesis: optax Adam on a smoothed metric. The step's
  swing is a ``lax.while_loop``, which reverse-mode ``jax.grad`` cannot differentiate, so the
  gradient is taken in forward mode (``jax.jacfwd``: 6 tangents, one batched pass). The
  crossing time is made continuous by interpolating the terrain crossing within its sample,
  and max/min speed are replaced by a log-sum-exp soft max/min.

The SCT inside the metric uses the appendix's 3·g normalisation by default
(``normalization="thesis_3g"``), because the coefficient 2.0 was hand-tuned against it;
``"total_mass"`` (M = 6 kg) halves the energy term's weight.

The pieces, one concept per module: :mod:`compassgait.optimize.metric` (Eq. 4.4 and the crop
rule), :mod:`compassgait.optimize.curves` (tradeoff curves and the metric of a bound set),
:mod:`compassgait.optimize.descent` (the 64-probe descent) and
:mod:`compassgait.optimize.gradient` (the gradient tuner). This module re-exports their public
names.
"""

from compassgait.optimize.curves import (
    Curve,
    curve_points,
    evaluate_bounds,
    evaluate_bounds_at_states,
    heuristic_curves,
    tradeoff_curve_unchecked,
)
from compassgait.optimize.descent import (
    APPENDIX_DELTAS,
    APPENDIX_ITERATIONS,
    APPENDIX_START_BOUNDS,
    REVISIT_ATOL,
    DescentResult,
    DescentSettings,
    descend,
    probe_signs,
)
from compassgait.optimize.gradient import (
    SOFT_SPEED_TEMPERATURE,
    GradientResult,
    gradient_tune,
    smoothed_metric,
)
from compassgait.optimize.metric import (
    NO_CURVE_SCT,
    NUM_CURVE_POINTS,
    SPEED_RANGE_COEFF,
    Metric,
    crop_bounds,
    curve_weights,
    longest_run,
    tradeoff_metric,
)

__all__ = [
    "APPENDIX_DELTAS", "APPENDIX_ITERATIONS", "APPENDIX_START_BOUNDS", "Curve", "DescentResult",
    "DescentSettings", "GradientResult", "Metric", "NO_CURVE_SCT", "NUM_CURVE_POINTS",
    "REVISIT_ATOL", "SOFT_SPEED_TEMPERATURE", "SPEED_RANGE_COEFF", "crop_bounds", "curve_points",
    "curve_weights", "descend", "evaluate_bounds", "evaluate_bounds_at_states", "gradient_tune",
    "heuristic_curves", "longest_run", "probe_signs", "smoothed_metric",
    "tradeoff_curve_unchecked", "tradeoff_metric",
]
