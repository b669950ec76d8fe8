import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, section_state, stack_actions, step, swing, thesis
from compassgait.batch import step_batch
from compassgait.control.action import control_torque
from compassgait.model.dynamics import trig
from compassgait.model.kinematics import swing_foot_position
from compassgait.model.params import stack_params
from compassgait.step import step_unchecked
from compassgait.step.core import _advance
from tests.conftest import codegen
from tests.refdata import drake, drake_to_thesis, octave

HEIGHTS = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
# jit/vmap/pool variants run the same float64 arithmetic but XLA may fuse (and contract into
# FMAs) differently; over ~10^3 updates that reaches ~1e-12 in the state. Integer outcomes
# (fall flags, crossing updates) must agree exactly.
FUSION_TOL = 1e-10


def _case_action(case):
    return Action.from_per_degree(case["alpha_des_deg"], case["impulse_Ns"], case["kp_per_deg"],
                                  case["kd_per_deg"], case["sector_bounds"])


def _first_hip_below(params, case, heights):
    """First update at which the hip is at/below each height (max_updates + 1 if never)."""
    action = _case_action(case)
    q = jnp.asarray(case["post_impact_joint_state_si"])

    def body(q, _):
        tau = control_torque(action, q[1] - jnp.pi, q[3])
        q = _advance(params, q, trig(q), tau)
        return q, params.leg_length * jnp.sin(q[0])

    _, hip = jax.lax.scan(body, q, None, length=params.max_updates)
    below = np.asarray(hip)[:, None] <= np.asarray(heights)[None, :]
    return np.where(below.any(0), below.argmax(0) + 1, params.max_updates + 1)


def test_swing_reproduces_octave_crossings():
    cases = octave()["cases"]
    exact = explained = 0
    for case in cases:
        params = ModelParams(max_step_time=case["max_updates"] * 1e-3)
        heights = np.array([r["terrain_height_m"] for r in case["rows"]])
        out = swing(params, np.array(case["post_impact_joint_state_si"]), _case_action(case),
                    heights)
        ref = np.array([r["crossing_updates"] for r in case["rows"]])
        got = np.asarray(out.crossing_updates)
        np.testing.assert_array_equal(np.asarray(out.fallen), got < 0)
        same = got == ref
        exact += int(same.sum())
        if not same.all():
            # The appendix has no hip-on-the-ground check: the only rows allowed to differ are
            # ones where we report a fall because the hip reached the terrain before the
            # appendix's (later) crossing, i.e. the walker pitched through the ground.
            hip_down = _first_hip_below(params, case, heights)
            bad = ~same
            assert np.all(got[bad] == -1)
            assert np.all(hip_down[bad] < ref[bad])
            explained += int(bad.sum())
    assert exact + explained == 17 * len(cases)
    assert explained <= 5  # measured: 5 of 1020 rows, all in one head-over-heels case


_EAGER_PARAMS = ModelParams(max_step_time=0.8)  # eager runs the loop in Python: keep it short
_EAGER_X = thesis.state_si(thesis.TABLE_6_1["state"])
_EAGER_ACTION = Action.ramped(27.5 * thesis.DEG, 3.5, 1.3, 1.1)
_EAGER_HEIGHTS = jnp.array([0.02, 0.0, -0.02])


@functools.cache
def _eager_step():
    """The oracle: ``step`` with jit disabled (every update a Python loop iteration), once."""
    with jax.disable_jit():
        return step(_EAGER_PARAMS, _EAGER_X, _EAGER_ACTION, _EAGER_HEIGHTS)


class StepJitVariantsTest(chex.TestCase):
    """The step core jitted and not (chex variants) against the jit-disabled step."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_step_jit_equals_nojit(self):
        out = self.variant(lambda x, a, h: step_unchecked(_EAGER_PARAMS, x, a, h))(
            _EAGER_X, _EAGER_ACTION, _EAGER_HEIGHTS)
        eager = _eager_step()
        assert not bool(np.any(out.fallen))
        np.testing.assert_array_equal(out.crossing_updates, eager.crossing_updates)
        np.testing.assert_allclose(out.next_state, eager.next_state, atol=FUSION_TOL)
        np.testing.assert_allclose(out.energy, eager.energy, atol=FUSION_TOL)


def _grid_sample(n, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.array([-0.03, 0.3, -100 * thesis.DEG, -10 * thesis.DEG])
    hi = np.array([0.03, 0.6, -40 * thesis.DEG, 10 * thesis.DEG])
    return rng.uniform(lo, hi, size=(n, 4))


def _assert_outcomes_equal(a, b, tol=FUSION_TOL):
    np.testing.assert_array_equal(np.asarray(a.fallen), np.asarray(b.fallen))
    np.testing.assert_array_equal(np.asarray(a.crossing_updates), np.asarray(b.crossing_updates))
    for f in ("next_state", "distance", "duration", "energy", "max_backward_rate"):
        np.testing.assert_allclose(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), atol=tol,
                                   err_msg=f)


class StepVmapVariantsTest(chex.TestCase):
    """The step core vmapped, jitted and not (chex variants), against a loop of ``step``."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_vmap_over_states_equals_loop(self):
        params = ModelParams(max_step_time=1.5)
        action = Action.ramped(25 * thesis.DEG, 3.0, 1.0, 1.0)
        xs = _grid_sample(6)
        batched = self.variant(jax.vmap(lambda x: step_unchecked(params, x, action,
                                                                 HEIGHTS)))(xs)
        chex.assert_shape(batched.next_state, (6, HEIGHTS.size, 4))
        for i, x in enumerate(xs):
            single = step(params, x, action, HEIGHTS)
            _assert_outcomes_equal(jax.tree_util.tree_map(lambda a, i=i: a[i], batched), single)
            assert float(batched.convergence_height[i]) == pytest.approx(
                float(single.convergence_height), abs=FUSION_TOL)

    @chex.variants(with_jit=True, without_jit=True)
    def test_vmap_over_actions_and_params_equals_loop(self):
        x = thesis.state_si(thesis.TABLE_4_1["state"])
        actions = [Action.ramped(a * thesis.DEG, p, 1.0, 1.0) for a, p in ((20, 2.0), (25, 3.0),
                                                                           (30, 4.0))]
        params = ModelParams(max_step_time=1.5)
        batched = self.variant(jax.vmap(lambda a: step_unchecked(params, x, a, HEIGHTS)))(
            stack_actions(actions))
        for i, a in enumerate(actions):
            _assert_outcomes_equal(jax.tree_util.tree_map(lambda v, i=i: v[i], batched),
                                   step(params, x, a, HEIGHTS))
        plist = [ModelParams(max_step_time=1.5, leg_mass=m) for m in (1.5, 2.0, 2.5)]
        batched = self.variant(jax.vmap(lambda p: step_unchecked(p, x, actions[1], HEIGHTS)))(
            stack_params(plist))
        for i, p in enumerate(plist):
            _assert_outcomes_equal(jax.tree_util.tree_map(lambda v, i=i: v[i], batched),
                                   step(p, x, actions[1], HEIGHTS))


def test_cheap_codegen_matches_the_optimised_build():
    """The suite compiles with XLA's cheap code generation (tests/conftest.py): the same step
    program compiled both ways gives the same integer outcomes and floats within FUSION_TOL
    (instruction selection, e.g. FMA contraction, only rounds differently)."""
    params = ModelParams(max_step_time=1.5)
    action = Action.ramped(25 * thesis.DEG, 3.0, 1.0, 1.0)
    xs = _grid_sample(8, seed=2)
    out = {}
    for cheap in (True, False):
        with codegen(cheap):
            run = jax.jit(jax.vmap(lambda x: step_unchecked(params, x, action, HEIGHTS)))
            out[cheap] = run(xs)
    _assert_outcomes_equal(out[True], out[False])


def test_early_stop_never_changes_outcome(optimised_codegen):
    params = ModelParams(max_step_time=2.0)
    xs = _grid_sample(8, seed=1)
    xs[0] = [0.0, 0.16, -5 * thesis.DEG, 0.0]  # slow: falls backward / times out
    action = Action.ramped(30 * thesis.DEG, 2.5, 1.0, 1.0)
    run = jax.jit(jax.vmap(lambda x, es: step_unchecked(params, x, action, HEIGHTS,
                                                        early_stop=es), in_axes=(0, None)),
                  static_argnums=1)
    early, full = run(xs, True), run(xs, False)
    _assert_outcomes_equal(early, full, tol=0.0)  # identical loop bodies: bit-for-bit
    np.testing.assert_array_equal(early.convergence_height, full.convergence_height)
    # ``updates`` counts the updates each lane needed, the same with or without early stopping
    np.testing.assert_array_equal(early.updates, full.updates)
    assert bool(np.any(np.asarray(early.updates) < params.max_updates))


def test_step_batch_pool_equals_vmap():
    params = ModelParams(max_step_time=2.0)
    xs = _grid_sample(40, seed=2)
    xs[3] = [0.0, -0.1, 0.0, 0.0]  # non-physical: fallen everywhere, no NaN
    acts = stack_actions([Action.ramped((20 + i % 3 * 5) * thesis.DEG, 2.0 + 0.1 * i, 1.0, 1.0)
                          for i in range(40)])
    ref = jax.jit(jax.vmap(lambda x, a: step_unchecked(params, x, a, HEIGHTS,
                                                       track_convergence=False)))(xs, acts)
    for pool, refill in ((8, 5), (64, 32)):
        out = step_batch(params, xs, acts, HEIGHTS, pool=pool, refill_every=refill)
        _assert_outcomes_equal(out, ref)
        np.testing.assert_array_equal(out.updates, ref.updates)
    assert not bool(out.physical[3]) and bool(np.all(out.fallen[3]))
    chex.assert_tree_all_finite(out.next_state)


def test_outcome_fields_are_consistent():
    params = ModelParams()
    x = thesis.state_si(thesis.TABLE_6_1["state"])
    action = Action.ramped(27.5 * thesis.DEG, 3.558, 1.366, 1.08)
    out = step(params, x, action, HEIGHTS)
    ok = ~np.asarray(out.fallen)
    assert ok.all()  # the thesis's walking step survives every height
    np.testing.assert_allclose(out.next_state[:, 0], -HEIGHTS, atol=0.01)  # X1 ~ -delta
    np.testing.assert_allclose(out.duration, out.crossing_updates * params.dt, atol=1e-12)
    np.testing.assert_array_equal(out.distance, out.next_state[:, 1])
    assert float(out.impulse_energy) > 0
    assert np.all(np.asarray(out.energy) > float(out.impulse_energy))
    # crossing lower terrain takes longer
    assert np.all(np.diff(np.asarray(out.crossing_updates)) >= 0)


@pytest.mark.parametrize("x,match", [(np.zeros(3), "shape"), (np.array([0, -0.2, 0, 0]), "X2"),
                                     (np.array([0, 0.4, np.nan, 0]), "NaN")])
def test_step_rejects_bad_states(x, match):
    with pytest.raises(ValueError, match=match):
        step(ModelParams(), x, Action.robustness_pd(0.4), HEIGHTS)


@pytest.mark.parametrize("h,match", [(np.array([]), "heights"), (np.zeros((2, 2)), "heights"),
                                     (np.array([0.0, np.inf]), "heights")])
def test_step_rejects_bad_heights(h, match):
    with pytest.raises(ValueError, match=match):
        step(ModelParams(), np.array([0, 0.4, -1, 0]), Action.robustness_pd(0.4), h)


@pytest.mark.parametrize("kwargs,match", [
    (dict(alpha_des=-0.1, impulse=1.0, kp=[1.0] * 3, kd=[1.0] * 3, sector_bounds=[-1, 1]),
     "alpha_des"),
    (dict(alpha_des=0.4, impulse=-1.0, kp=[1.0] * 3, kd=[1.0] * 3, sector_bounds=[-1, 1]),
     "impulse"),
    (dict(alpha_des=0.4, impulse=1.0, kp=[1.0] * 2, kd=[1.0] * 3, sector_bounds=[-1, 1]), "kp"),
    (dict(alpha_des=0.4, impulse=1.0, kp=[1.0] * 3, kd=[1.0] * 3, sector_bounds=[1, -1]),
     "sector_bounds")])
def test_bad_actions_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Action(**kwargs)


def test_torque_schedule_sectors():
    action = Action.from_per_degree(20.0, 1.0, np.arange(10.0), np.zeros(10))
    alpha_des = 20 * thesis.DEG
    # r = alpha/alpha_des; sector = number of bounds strictly below r
    for r, k in ((-2.0, 0), (-1.0, 0), (-0.9, 1), (0.0, 4), (0.1, 5), (1.0, 8), (1.5, 9)):
        alpha = r * alpha_des
        tau = float(control_torque(action, alpha, 0.0))
        assert tau == pytest.approx(k * thesis.PER_DEG_TO_SI * (alpha_des - alpha))


def _passive_fixed_point_error(integrator, dt, steps=40):
    """Walk passively down Drake's 0.0525 rad ramp from its limit cycle; error of the state
    we settle on against Drake's pre-impact state (both on our Poincaré section)."""
    lc = drake()["passive_walking"]["project_masses_on_drake_slope"]
    slope = lc["params"]["slope"]
    params = ModelParams(slope=slope, integrator=integrator, dt=dt)
    q_ref = drake_to_thesis(lc["limit_cycle"]["pre_impact_state"], slope)
    x_ref = np.asarray(section_state(params, q_ref))
    passive = Action(alpha_des=0.3, impulse=0.0, kp=[0.0], kd=[0.0], sector_bounds=[])
    x = x_ref
    for _ in range(steps):
        out = step(params, x, passive, np.array([0.0]))
        assert not bool(out.fallen[0])
        x = np.asarray(out.next_state[0])
    return np.abs(x - x_ref), float(out.duration[0]), lc["limit_cycle"]["step_period_s"]


def test_passive_walker_settles_on_drakes_limit_cycle():
    # The state is reported at the first sample at/below the ramp, up to one dt after the
    # true impact; near impact the interleg rate changes at ~100 rad/s^2, so X4 carries an
    # O(100 * dt) error, X2 and X3 O(10 * dt): one sample of quantisation. Measured at
    # dt = 1e-3: |dX| = (5e-4, 7e-3, 3e-3, 0.10); at dt = 1e-4 (SIE and RK4) up to
    # (5e-5, 7e-4, 1.7e-3, 5e-3) depending on where the sample falls.
    err, period, ref_period = _passive_fixed_point_error("semi_implicit_euler", 1e-3)
    assert np.all(err < [2e-3, 2e-2, 1e-2, 0.15])
    assert abs(period - ref_period) < 0.02
    fine, _, _ = _passive_fixed_point_error("semi_implicit_euler", 1e-4)
    assert np.all(fine < [2e-4, 2e-3, 3e-3, 1.5e-2])
    rk4, _, _ = _passive_fixed_point_error("rk4", 1e-4)
    assert np.all(rk4 < [2e-4, 2e-3, 3e-3, 1.5e-2])
    # RK4 is not tighter here: the one-sample crossing quantisation dominates both
    # integrators' error (RK4's higher order shows in the passive energy test instead).


def test_hip_reached_marks_fall_not_nan():
    params = ModelParams(max_step_time=2.0)
    slow = np.array([0.0, 0.6, -0.05, 0.0])  # far too slow: falls backward
    out = step(params, slow, Action.robustness_pd(25 * thesis.DEG), HEIGHTS)
    assert bool(np.all(out.fallen))
    assert np.all(np.asarray(out.crossing_updates) == -1)
    chex.assert_tree_all_finite(out.energy)
    foot = swing_foot_position(params, jnp.zeros(4))
    chex.assert_tree_all_finite(foot)
