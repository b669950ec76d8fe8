"""Step status codes (compassgait.status): one code per step and height, ``fallen`` derived."""

import importlib

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, status, step, terrain, thesis
from compassgait.batch import step_batch
from compassgait.control.action import control_torque
from compassgait.model.dynamics import dynamics, trig
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.step import stance_normal_force, swing_status
from compassgait.trajectory import step_trajectory

HEIGHTS = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
X61 = thesis.state_si(thesis.TABLE_6_1["state"])


def _walking(kp_scale=1.366):
    return Action.ramped(27.5 * thesis.DEG, 3.558, kp_scale, 1.08)


def _assert_finite(out):
    chex.assert_tree_all_finite({f: getattr(out, f) for f in (
        "next_state", "distance", "duration", "energy", "max_backward_rate", "impulse_energy",
        "collision_loss")})


def test_walking_step_crosses_every_height():
    out = step(ModelParams(), X61, _walking(), HEIGHTS)
    np.testing.assert_array_equal(out.status, status.CROSSED)
    np.testing.assert_array_equal(out.fallen, out.status != status.CROSSED)


def test_issue14_huge_gain_is_not_a_success():
    # Issue 14 item 3: KP x 1e6 at Table 6.1's state used to return fallen=False at all 17
    # heights with X2 = -0.71 m, X3 = -2e23 rad/s and 1e40 J.
    out = step(ModelParams(), X61, _walking(1.366e6), HEIGHTS)
    s = np.asarray(out.status)
    assert np.all(s != status.CROSSED), status.counts(s)
    assert np.all(np.asarray(out.fallen))
    _assert_finite(out)
    # energy is bounded by what a physical step could take: the impulse plus 0 hip work where
    # the outcome is non-physical, or the finite work of a fall (1e6 J is 10^5 x a walking step)
    assert np.all(np.abs(np.asarray(out.energy)) < 1e6)
    np.testing.assert_array_equal(out.distance, 0.0)


def test_issue14_tiny_leg_mass_is_not_a_success():
    out = step(ModelParams(leg_mass=1e-4), X61, _walking(), HEIGHTS)
    s = np.asarray(out.status)
    assert np.all(s != status.CROSSED), status.counts(s)
    _assert_finite(out)
    assert np.all(np.abs(np.asarray(out.energy)) < 1e6)


def test_nonphysical_input_and_falls_have_their_codes():
    params = ModelParams(max_step_time=2.0)
    xs = np.array([[0.0, -0.1, 0.0, 0.0],     # leading foot behind: non-physical input
                   [0.0, 0.6, -0.05, 0.0],    # far too slow: the hip comes down
                   [0.0, 0.46, -1.2, 0.0]])   # a normal step
    out = step_batch(params, xs, Action.robustness_pd(25 * thesis.DEG), HEIGHTS)
    s = np.asarray(out.status)
    np.testing.assert_array_equal(s[0], status.NONPHYSICAL_INPUT)
    np.testing.assert_array_equal(s[1], status.HIP_DOWN)
    np.testing.assert_array_equal(out.fallen, s != status.CROSSED)
    # the same walking swing, cut short: a time-out at every height it had not reached
    short = ModelParams(max_step_time=0.05)
    o2 = step(short, xs[2], Action.robustness_pd(25 * thesis.DEG), HEIGHTS)
    np.testing.assert_array_equal(o2.status, status.TIMED_OUT)
    _assert_finite(out)
    _assert_finite(o2)


def test_status_priority_and_checks():
    # swing_status on synthetic records (one row per case)
    x = np.array([[0.0, 0.5, -1.0, 0.5],   # fine
                  [0.0, -0.1, -1.0, 0.5],  # X2 <= 0
                  [0.0, 0.5, -200.0, 0.5],  # overspeed
                  [0.0, 0.5, -1.0, 0.5],   # foot below terrain before the crossing
                  [0.0, 0.5, -1.0, 0.5],   # liftoff
                  [0.0, 0.5, np.nan, 0.5],  # non-finite
                  [0.0, 0.0, 0.0, 0.0],    # hip down
                  [0.0, 0.0, 0.0, 0.0]])   # timed out
    crossed = np.array([1, 1, 1, 1, 1, 1, 0, 0], bool)
    resolved = np.array([1, 1, 1, 1, 1, 1, 1, 0], bool)
    below = np.array([0, 0, 0, 1, 0, 0, 0, 0], bool)
    lifted = np.array([0, 0, 0, 0, 1, 0, 0, 0], bool)
    work = np.ones(8)
    s = swing_status(jnp.asarray(crossed), jnp.asarray(resolved), jnp.asarray(True),
                     jnp.asarray(x), jnp.asarray(work), jnp.asarray(below), jnp.asarray(lifted))
    assert [status.name(c) for c in np.asarray(s)] == [
        "crossed", "nonpositive_step", "overspeed", "foot_below_terrain", "stance_liftoff",
        "overspeed", "hip_down", "timed_out"]
    s_bad = swing_status(jnp.asarray(crossed), jnp.asarray(resolved), jnp.asarray(False),
                         jnp.asarray(x), jnp.asarray(work), jnp.asarray(below),
                         jnp.asarray(lifted))
    np.testing.assert_array_equal(s_bad, status.NONPHYSICAL_INPUT)
    with pytest.raises(ValueError, match="status code"):
        status.name(99)


def test_normal_force_matches_finite_differences_of_momentum():
    # Oracle: N = M g + d^2/dt^2 (sum_i m_i y_i), the y_i from the recorded swing positions
    # (second central differences of the point-mass heights). Semi-implicit Euler makes the
    # recorded positions an O(dt) perturbation of the exact motion and the central difference
    # adds O(dt^2): with dt = 1e-4 s the two agree to ~1e-2 N on forces of ~100 N.
    params = ModelParams(dt=1e-4, max_step_time=0.2)
    action = _walking()
    tr = step_trajectory(params, X61, action, -0.04, 400)
    q = np.asarray(tr.q)
    m, mh, L, b = 2.0, 2.0, 1.0, 0.5
    y = (m * (L - b) * np.sin(q[:, 0]) + mh * L * np.sin(q[:, 0])
         + m * (L * np.sin(q[:, 0]) + b * np.sin(q[:, 0] + q[:, 1])))
    n_fd = 6 * 9.81 + (y[2:] - 2 * y[1:-1] + y[:-2]) / params.dt**2

    def force(qq):
        tau = control_torque(action, qq[1] - jnp.pi, qq[3])
        return stance_normal_force(params, qq, trig(qq), dynamics(params, qq, tau))

    n_model = np.asarray(jax.vmap(force)(jnp.asarray(q[1:-1])))
    np.testing.assert_allclose(n_model, n_fd, atol=0.5)
    # the thesis's walking step pulls on its stance pivot right after the impact
    q_pre, _ = joint_state_unchecked(params, jnp.asarray(X61))
    q0 = impact(params, q_pre, action.impulse).q_post
    assert float(force(q0)) < 0


def test_liftoff_check_is_opt_in():
    out = step(ModelParams(check_liftoff=True), X61, _walking(), HEIGHTS)
    np.testing.assert_array_equal(out.status, status.STANCE_LIFTOFF)
    assert np.all(np.asarray(out.fallen))
    # an unpowered, slow step from rest-like rates keeps its foot down
    slow = step(ModelParams(check_liftoff=True), np.array([0.0, 0.3, -0.6, 0.0]),
                Action(alpha_des=0.3, impulse=0.0, kp=[0.0], kd=[0.0], sector_bounds=[]),
                HEIGHTS)
    assert not np.any(np.asarray(slow.status) == status.STANCE_LIFTOFF)


@pytest.mark.parametrize("h", [[0.0, 0.0], [0.01, -0.01, 0.01]])
def test_one_heights_validator_rejects_duplicates(h):
    with pytest.raises(ValueError, match="distinct"):
        step(ModelParams(), X61, _walking(), np.array(h))
    with pytest.raises(ValueError, match="distinct"):
        terrain.check_heights(np.array(h))
    # the step's validator is the terrain's (``compassgait.step`` the attribute is the function)
    step_core = importlib.import_module("compassgait.step.core")
    assert step_core.check_heights is terrain.check_heights


def test_counts_and_names():
    assert status.counts(np.array([0, 0, 3, 5])) == {
        "crossed": 2, "nonphysical_input": 1, "overspeed": 1}
    # one name per code 0..9 (9 = NOT_CONVERGED, the appendix GOA variant's convergence fall)
    assert len(status.NAMES) == 10 and status.NAMES[status.NOT_CONVERGED] == "not_converged"
    assert bool(status.is_nonphysical_outcome(np.array(6)))
