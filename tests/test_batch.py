"""The pooled evaluator's traceable multi-device entry (``pooled_steps``): the layout that
spreads valid items over devices, skipped items, and agreement with a vmap of the step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, stack_actions, thesis
from compassgait.batch import balanced_layout, pooled_steps, step_batch
from compassgait.step import step_unchecked

HEIGHTS = jnp.asarray([0.01, 0.0, -0.01])
# The pool and a vmap of step_unchecked run the same float64 arithmetic, but XLA fuses (and
# contracts into FMAs) differently: last-bit differences (see tests/test_step.py). Integer
# outcomes must agree exactly.
FUSION_TOL = 1e-10


def _sample(n, seed, impulse_step):
    """n random walking states [n, 4] (SI) and ramped actions [n] (impulses 2.0 + step * i)."""
    rng = np.random.default_rng(seed)
    lo = np.array([-0.03, 0.3, -100 * thesis.DEG, -10 * thesis.DEG])
    hi = np.array([0.03, 0.6, -40 * thesis.DEG, 10 * thesis.DEG])
    xs = jnp.asarray(rng.uniform(lo, hi, size=(n, 4)))
    acts = stack_actions([Action.ramped((20 + i % 3 * 5) * thesis.DEG,
                                        2.0 + impulse_step * i, 1.0, 1.0) for i in range(n)])
    return rng, xs, acts


def test_balanced_layout_spreads_valid_items_round_robin():
    rng = np.random.default_rng(0)
    for m, d in ((11, 3), (8, 2), (5, 1), (3, 4)):
        valid = rng.random(m) < 0.6
        layout, counts, position = (np.asarray(a) for a in balanced_layout(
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
    rng, xs, acts = _sample(24, 2, 0.1)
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


def test_refill_servicing_limit_keeps_every_item_and_its_bits():
    # pool 64, refill_every 128: swings here take 400-1000 updates, so about 10 lanes finish
    # per block, more than the 8 a refill services with refill_divisor 16 (m = max(MIN_POOL,
    # 64 / 16)): finished lanes wait a block, and the impact buffer (64 queue items) is
    # refreshed several times over 150 items.
    params = ModelParams(max_step_time=1.0)
    _, xs, acts = _sample(150, 5, 0.01)
    ref = jax.jit(jax.vmap(lambda x, a: step_unchecked(params, x, a, HEIGHTS,
                                                       track_convergence=False)))(xs, acts)
    runs = [step_batch(params, xs, acts, HEIGHTS, pool=64, refill_every=128, devices=1,
                       refill_divisor=d) for d in (1, 16)]
    for f in runs[0].__dataclass_fields__:
        a, b = getattr(runs[0], f), getattr(runs[1], f)
        if a is not None:  # servicing fewer lanes per refill changes no bit of any outcome
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f)
    out = runs[1]
    for f in ("fallen", "crossing_updates", "updates", "status"):
        np.testing.assert_array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(ref, f)),
                                      err_msg=f)
    for f in ("next_state", "distance", "duration", "energy", "max_backward_rate"):
        np.testing.assert_allclose(np.asarray(getattr(out, f)), np.asarray(getattr(ref, f)),
                                   atol=FUSION_TOL, err_msg=f)
    assert np.all(np.asarray(out.updates) > 0)  # every item was run


@pytest.mark.parametrize("name", ["pool", "refill_every", "refill_divisor"])
def test_step_batch_rejects_non_positive_scheduler_sizes(name):
    with pytest.raises(ValueError, match=name):
        step_batch(ModelParams(), jnp.zeros((2, 4)).at[:, 1].set(0.4),
                   Action.robustness_pd(0.4), HEIGHTS, **{name: 0})
