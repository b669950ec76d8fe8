"""The closed loop's end rate by conditional Monte Carlo (compassgait.analysis.end_rate).

Oracles:
- each step's end probability against its definition, computed independently: the closed
  loop's own one-step function (``closed_loop_step``, a ``vmap``-free single step per height,
  not the lane pool) at every height, with the walker's on-grid test;
- the ends' compensator: for walks that stop at their first end, counted ends and the sum of
  the end probabilities have the same mean, and their difference has variance
  E[sum h (1 - h)] <= E[sum h];
- the ratio interval and the Poisson interval by hand / closed form.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import terrain, thesis
from compassgait.analysis.end_rate import (
    closed_loop_end_rate,
    poisson_mfpt_interval,
    ratio_interval,
    step_end_probabilities,
)
from compassgait.closed_loop import closed_loop_step, run_closed_loop
from compassgait.control.heuristic import heuristic_actions
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.interpolation import state_weights
from compassgait.model.params import ModelParams

PARAMS = ModelParams(max_step_time=1.5)
HEIGHTS = np.asarray(thesis.TERRAIN_HEIGHTS_M)
PROBS = np.asarray(terrain.gaussian(0.01, HEIGHTS))
X0 = thesis.state_si(thesis.WALK_START_STATE)


@pytest.fixture(scope="module")
def walks():
    """64 closed-loop walks on a coarse Table 5.1 (every 6th/3rd/4th/4th value) under an
    arbitrary (random-Q) simplex policy: they end within a few steps, so ends are many."""
    g = Grid(*(np.asarray(a)[::k] for a, k in zip(Grid.thesis().axes, (6, 3, 4, 4),
                                                   strict=True)))
    actions = heuristic_actions(thesis.TABLE_6_2_BOUNDS, [0.0, 1.0], np.deg2rad([25.0, 30.0]))
    q = np.asarray(jax.random.uniform(jax.random.PRNGKey(0), (g.n_states, 4)))
    res_cl = run_closed_loop(jax.random.PRNGKey(1), PARAMS, g, actions, q, X0, PROBS, 64,
                             heights=HEIGHTS, target_m=float("inf"), max_steps=200,
                             off_grid="stop", interpolation="simplex", record=True)
    st, rec = res_cl.stats, res_cl.records
    return g, actions, q, st, rec


def test_step_end_probabilities_match_the_closed_loop_step(walks):
    g, actions, q, _, rec = walks
    act = np.asarray(rec.active)
    x, a = np.asarray(rec.x)[act][:4], np.asarray(rec.action)[act][:4]
    p = step_end_probabilities(PARAMS, g, actions, x, a, PROBS, HEIGHTS, rule="simplex")
    one_step = jax.jit(closed_loop_step, static_argnums=(6, 7))  # one compile, 68 calls
    for i in range(x.shape[0]):
        end = fall = 0.0
        for k, h in enumerate(HEIGHTS):
            on, ai, out = one_step(PARAMS, g, actions, q, jnp.asarray(x[i]), h, "stop",
                                   "simplex")
            assert bool(on) and int(ai) == a[i]  # the recorded action is the lookup's
            off = int(state_weights(g, out.next_state[0], "simplex")[0][0]) == FALL_STATE
            end += PROBS[k] * float(bool(out.fallen[0]) or off)
            fall += PROBS[k] * float(bool(out.fallen[0]))
        # float64 sums of the same 17 probabilities; the pool and the single step agree on
        # every fall / exit here (a flip would move the sum by p_k >= 1e-4)
        assert p["end"][i] == pytest.approx(end, abs=1e-12)
        assert p["fall"][i] == pytest.approx(fall, abs=1e-12)
        sides = sum(p[f"x{d}_{s}"][i] for d in range(1, 5) for s in ("below", "above"))
        assert p["fall"][i] <= p["end"][i] + 1e-12 <= p["fall"][i] + sides + 2e-12


def test_end_sum_is_the_compensator_of_the_counted_ends(walks):
    g, actions, _, st, rec = walks
    r = closed_loop_end_rate(PARAMS, g, actions, rec, PROBS, HEIGHTS, rule="simplex",
                             stats=st)
    ends = int(np.sum(np.asarray(st.fell)) + np.sum(np.asarray(st.left_grid)))
    assert r["ends_counted"] == ends > 30
    # every on-grid step is a step of WalkStats.steps or the falling one
    assert r["steps_on_grid"] == int(np.sum(np.asarray(st.steps)) + np.sum(np.asarray(st.fell)))
    # E[ends - sum h] = 0 with variance E[sum h (1 - h)] <= E[sum h]: 4 sigma
    assert abs(ends - r["end_sum"]) <= 4.0 * np.sqrt(r["end_sum"])
    assert r["mfpt"] == pytest.approx(r["steps_on_grid"] / r["end_sum"])
    lo, hi = r["mfpt_95"]
    assert lo < r["mfpt"] < hi
    # the conditional estimate is no wider than the counted one here
    c_lo, c_hi = r["mfpt_counted_95"]
    assert hi - lo < c_hi - c_lo
    assert sum(r["per_step"].values()) >= r["rate_per_step"] - 1e-12


def test_ratio_interval_by_hand():
    r, lo, hi = ratio_interval([1.0, 3.0], [2.0, 2.0])
    # R = 4 / 4 = 1; residuals -1, +1; se = sqrt(2 / 2) / 2 = 0.5
    assert r == 1.0
    assert lo == pytest.approx(1.0 - 1.959963984540054 * 0.5)
    assert hi == pytest.approx(1.0 + 1.959963984540054 * 0.5)
    r, lo, hi = ratio_interval([2.0, 4.0, 6.0], [1.0, 2.0, 3.0])  # equal ratios: no spread
    assert (r, lo, hi) == (2.0, 2.0, 2.0)
    with pytest.raises(ValueError, match="W >= 2"):
        ratio_interval([1.0], [1.0])


def test_poisson_interval_closed_forms():
    # 0 ends: the rate's 95 % upper bound is -ln(0.025) (chi2(0.975, 2) / 2)
    lo, hi = poisson_mfpt_interval(1000.0, 0)
    assert lo == pytest.approx(1000.0 / -np.log(0.025)) and hi == float("inf")
    # 1 end: the lower rate bound solves P(N >= 1) = 1 - exp(-m) = 0.025
    lo, hi = poisson_mfpt_interval(1000.0, 1)
    assert hi == pytest.approx(1000.0 / -np.log(0.975))


def test_bad_inputs_name_the_field(walks):
    g, actions, _, _, rec = walks
    with pytest.raises(ValueError, match="action_idx"):
        step_end_probabilities(PARAMS, g, actions, np.zeros((2, 4)), [0, 9], PROBS, HEIGHTS)
    with pytest.raises(ValueError, match="probs"):
        step_end_probabilities(PARAMS, g, actions, np.zeros((2, 4)), [0, 1], PROBS[:3],
                               HEIGHTS)
    with pytest.raises(ValueError, match="rule"):
        step_end_probabilities(PARAMS, g, actions, np.zeros((2, 4)), [0, 1], PROBS, HEIGHTS,
                               rule="cubic")
