"""The Markov decision process of chapters 5-6.

:mod:`.grid` the state grid (Table 5.1) and binning; :mod:`.table` the stored transition
table (``TransitionTable``, its spec/hash, save/load) and its builder; :mod:`.costs` Eq. 5.3 and
Eq. 6.1; :mod:`.value_iteration` synchronous VI (one core, batched); :mod:`.learning` the
on-trajectory VI and the learning loop; :mod:`.mfpt` mean first-passage time; :mod:`.walk`
walks on the chain; :mod:`.chain` a policy's chain (one type for every chain evaluator);
:mod:`.mesh` a policy's chain on a mesh of the states it reaches.
"""

from compassgait.mdp.build import build_table
from compassgait.mdp.chain import PolicyChain, end_mass, operator_chain, tensor_chain
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.interpolation import interpolation_weights
from compassgait.mdp.mfpt import MFPTResult, chain_mfpt
from compassgait.mdp.table import (
    TransitionTable,
    load_table,
    read_metadata,
    save_table,
)
from compassgait.mdp.value_iteration import VIResult
from compassgait.mdp.walk import WalkStats, walk_chain

__all__ = [
    "FALL_STATE", "Grid", "MFPTResult", "PolicyChain", "TransitionTable", "VIResult",
    "WalkStats", "build_table", "chain_mfpt", "end_mass", "interpolation_weights",
    "load_table", "operator_chain", "read_metadata", "save_table", "tensor_chain",
    "walk_chain",
]
