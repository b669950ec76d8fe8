"""The Markov decision process of chapters 5-6.

:mod:`.grid` the state grid (Table 5.1) and binning; :mod:`.table` the stored transition
table (``TransitionTable``, its spec/hash, save/load) and its builder; :mod:`.costs` Eq. 5.3 and
Eq. 6.1; :mod:`.value_iteration` synchronous VI (one core, batched); :mod:`.learning` the
on-trajectory VI and the learning loop; :mod:`.mfpt` mean first-passage time; :mod:`.walk`
walks on the chain; :mod:`.mesh` a policy's chain on a mesh of the states it reaches.
"""

from compassgait.mdp.build import build_table
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.table import (
    TransitionTable,
    load_table,
    read_metadata,
    save_table,
)

__all__ = ["FALL_STATE", "Grid", "TransitionTable", "build_table", "load_table",
           "read_metadata", "save_table"]
