"""The pooled evaluator's traceable multi-device entry (``pooled_steps``): the layout that
spreads valid items over devices, skipped items, and agreement with a vmap of the step."""

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import Action, ModelParams, stack_actions, thesis
from compassgait.batch import _balanced_layout, pooled_steps
from compassgait.step import step_unchecked

HEIGHTS = jnp.asarray([0.01, 0.0, -0.01])
# The pool and a vmap of step_unchecked run the same float64 arithmetic, but XLA fuses (and
# contracts into FMAs) differently: last-bit differences (see tests/test_step.py). Integer
# outcomes must agree exactly.
FUSION_TOL = 1e-10


def test_balanced_layout_spreads_valid_items_round_robin():
    rng = np.random.default_rng(0)
    for m, d in ((11, 3), (8, 2), (5, 1), (3, 4)):
        valid = rng.random(m) < 0.6
        layout, counts, position = (np.asarray(a) for a in _balanced_layout(
            jnp.asarray(valid), d))
        p = layout.size // d
        assert layout.size == d * -(-m // d)
        n = int(valid.sum())
        assert counts.sum() == n and counts.max() - counts.min() <= 1  # even shares
        # each block's first counts[b] slots hold valid items, each valid item exactly once,
        # in their original order across the round-robin
        front = np.concatenate([layout[b * p: b * p + counts[b]] for b in range(d)])
        assert sorted(front.tolist()) == np.flatnonzero(valid).tolist()
        for i in np.flatnonzero(valid):
            assert layout[position[i]] == i


def test_pooled_steps_skip_invalid_items_and_match_vmap():
    params = ModelParams(max_step_time=1.0)
    rng = np.random.default_rng(2)
    lo = np.array([-0.03, 0.3, -100 * thesis.DEG, -10 * thesis.DEG])
    hi = np.array([0.03, 0.6, -40 * thesis.DEG, 10 * thesis.DEG])
    xs = jnp.asarray(rng.uniform(lo, hi, size=(24, 4)))
    acts = stack_actions([Action.ramped((20 + i % 3 * 5) * thesis.DEG, 2.0 + 0.1 * i, 1.0, 1.0)
                          for i in range(24)])
    valid = jnp.asarray(rng.random(24) < 0.5)
    ref = jax.jit(jax.vmap(lambda x, a: step_unchecked(params, x, a, HEIGHTS,
                                                       track_convergence=True)))(xs, acts)
    out = jax.jit(lambda x, a, v: pooled_steps(params, x, a, HEIGHTS, v, pool=4,
                                               refill_every=16, track_convergence=True))(
        xs, acts, valid)
    v = np.asarray(valid)
    for f in ("fallen", "crossing_updates", "updates", "status"):
        np.testing.assert_array_equal(np.asarray(getattr(out, f))[v],
                                      np.asarray(getattr(ref, f))[v], err_msg=f)
    for f in ("next_state", "distance", "duration", "energy", "max_backward_rate",
              "convergence_height"):
        np.testing.assert_allclose(np.asarray(getattr(out, f))[v],
                                   np.asarray(getattr(ref, f))[v], atol=FUSION_TOL, err_msg=f)
    # skipped items are never simulated: the pool leaves their outputs at zero
    assert np.all(np.asarray(out.updates)[~v] == 0)
