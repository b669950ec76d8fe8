"""Controllers (thesis chapters 2-4): :mod:`.action` the gain-scheduled PD action with its
push-off impulse (an immutable pytree, SI units), :mod:`.heuristic` the tradeoff-conducive
heuristic (Eq. 4.1-4.3) and the action sets of chapters 5-6."""
