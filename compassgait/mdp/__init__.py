"""The Markov decision process of chapters 5-6: state grid, transition table, value iteration,
mean first-passage time and walks on the chain."""

from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.table import (
    TransitionTable,
    build_table,
    load_table,
    read_metadata,
    robustness_actions,
    save_table,
    walking_actions,
)

__all__ = [
    "FALL_STATE", "Grid", "TransitionTable", "build_table", "load_table", "read_metadata",
    "robustness_actions", "save_table", "walking_actions",
]
