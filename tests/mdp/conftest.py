"""Shared small fixtures for the MDP tests: a tiny simulated table and synthetic chains."""

import jax.numpy as jnp
import numpy as np
import pytest

from compassgait.control.heuristic import robustness_actions
from compassgait.mdp import Grid, TransitionTable, build_table
from compassgait.model.params import ModelParams
from compassgait.thesis import step_sizes_rad

TINY_PARAMS = ModelParams(max_step_time=1.5)
TINY_GRID = Grid(x1=[-0.02, 0.0, 0.02], x2=[0.34, 0.46, 0.58],
                 x3=np.deg2rad([-100.0, -70.0, -40.0]), x4=np.deg2rad([-10.0, 10.0]))
TINY_HEIGHTS = np.array([0.02, 0.01, 0.0, -0.01, -0.02])


def tiny_actions():
    return robustness_actions(step_sizes_rad()[[3, 5]])


@pytest.fixture(scope="session")
def tiny_table():
    return build_table(TINY_PARAMS, TINY_GRID, tiny_actions(), TINY_HEIGHTS, chunk_size=64,
                       progress=False)


def synthetic_table(seed: int, shape=(2, 2, 2, 3), n_actions=3, n_heights=4,
                    fall_prob=0.1) -> TransitionTable:
    """Random table on a small grid: successors uniform over grid states, falls w.p. fall_prob."""
    rng = np.random.default_rng(seed)
    grid = Grid(*(np.arange(n, dtype=float) for n in shape))
    s = grid.n_states
    nxt = rng.integers(1, s, size=(s, n_actions, n_heights)).astype(np.int32)
    nxt[rng.random(nxt.shape) < fall_prob] = 0
    nxt[0] = 0
    dist = rng.uniform(0.2, 0.6, nxt.shape)
    dur = rng.uniform(0.3, 1.0, nxt.shape)
    en = rng.uniform(1.0, 10.0, nxt.shape)
    for a in (dist, dur, en):
        a[0] = 0.0
    fallen = nxt == 0
    return TransitionTable(next_index=jnp.asarray(nxt), distance=jnp.asarray(dist),
                           duration=jnp.asarray(dur), energy=jnp.asarray(en),
                           fallen=jnp.asarray(fallen), heights=jnp.linspace(0.01, -0.01,
                                                                            n_heights),
                           grid=grid)
