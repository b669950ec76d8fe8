"""The GA's cost (Eq. 3.3-3.11) as a plain batched fitness function for ask/tell optimisers.

:func:`ga_fitness` scores a population of genomes [P, 21] (SI, the layout of
:mod:`compassgait.optimize.ga`) exactly as one GA generation scores its children: every genome
on the same ``config.n_test_states`` states drawn uniformly from the Table 3.2 box with the
key, the mean of :func:`compassgait.optimize.ga.ga_cost` over those states (the GA's own
evaluation, ``ga._outcomes``, is called; nothing is re-implemented). Genomes are first clipped
to ``[config.lower, config.upper]`` as the GA's mutation clips its children, so an
unconstrained optimiser (CMA-ES, OpenES, ...) searches the same box.

Lower is better (a cost). One call = P cost evaluations (P genomes, each on the same
``n_test_states`` states); the GA spends ``n_offspring`` of them per generation.

    from compassgait.optimize.fitness import make_fitness
    f = make_fitness(params, config)          # jitted: (key, genomes [P, 21]) -> cost [P]
    cost = f(key, genomes)

:func:`normalize` / :func:`denormalize` map genomes to and from the unit box (for optimisers
whose step size is isotropic).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from compassgait.model.params import ModelParams
from compassgait.optimize import ga


def ga_fitness(key, params: ModelParams, genomes, config: ga.GAConfig):
    """Mean GA cost of each genome [P, 21] over ``config.n_test_states`` states from the box
    (the same states for every genome, drawn with ``key``). Returns cost [P] (traceable)."""
    genomes = jnp.clip(jnp.asarray(genomes, config.initial.dtype), config.lower, config.upper)
    states = ga.sample_states(key, config.state_low, config.state_high, config.n_test_states)
    cost = ga._outcomes(params, genomes, states, config)[0]
    return jnp.mean(cost, axis=1)


def make_fitness(params: ModelParams, config: ga.GAConfig):
    """Jitted ``fitness(key, genomes [P, 21]) -> cost [P]`` for fixed params and config.

    Raises ``ValueError`` later, at call time, for genomes not of shape [P, 21].
    """
    f = jax.jit(lambda key, g: ga_fitness(key, params, g, config))

    def fitness(key, genomes):
        shp = np.shape(genomes)
        if len(shp) != 2 or shp[1] != ga.GENOME_SIZE:
            raise ValueError(f"genomes: expected [P, {ga.GENOME_SIZE}] (P, KP[10], KD[10]), "
                             f"got shape {shp}")
        return f(key, genomes)

    return fitness


def normalize(genomes, config: ga.GAConfig):
    """Genome(s) [..., 21] (SI) -> unit box coordinates (0 at ``lower``, 1 at ``upper``)."""
    lo, hi = config.lower, config.upper
    return (jnp.asarray(genomes) - lo) / jnp.where(hi > lo, hi - lo, 1.0)


def denormalize(u, config: ga.GAConfig):
    """Unit box coordinates [..., 21] -> genome(s) (SI), not clipped."""
    lo, hi = config.lower, config.upper
    return lo + jnp.asarray(u) * (hi - lo)


__all__ = ["denormalize", "ga_fitness", "make_fitness", "normalize"]
