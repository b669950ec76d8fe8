"""Numbers and figures from results: :mod:`.metrics` (speed, SCT: the one SCT normalisation),
:mod:`.fits` (polynomial fits, Pareto fronts), :mod:`.walks` (walk summaries, MFPT from walks,
operating points) and :mod:`.animation` (stick-figure GIFs, state plots)."""


__all__ = ["animation", "end_rate", "fits", "metrics", "walks"]
