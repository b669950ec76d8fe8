"""Single-step controller synthesis (thesis chapters 3-4): the genetic algorithm
(:mod:`.ga`), the selection-pressure analysis (:mod:`.selection`) and the heuristic tuners
(:mod:`.tuner`). See ``docs/optimize.md``."""

from compassgait.optimize.ga import (
    GAConfig,
    GAResult,
    ValidationStats,
    ga_cost,
    run_ga,
    run_many,
    sweep,
    sweep_weights,
)

__all__ = ["GAConfig", "GAResult", "ValidationStats", "ga_cost", "run_ga", "run_many",
           "sweep", "sweep_weights"]
