"""The controllers shipped beside Action (LinearFeedback, TorqueProfile) and the controller
checks of the entry points."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compassgait as cg
from compassgait import thesis
from compassgait.control import (
    Controller,
    LinearFeedback,
    TorqueProfile,
    check_controller,
    stack_controllers,
)
from compassgait.trajectory import step_trajectory

PARAMS = cg.ModelParams(max_step_time=1.5)
H = np.asarray(thesis.TERRAIN_HEIGHTS_M)
X0 = thesis.state_si(thesis.WALK_START_STATE)
ALPHA = np.deg2rad(27.5)
KP, KD, P = 10.0 / thesis.DEG, 1.0 / thesis.DEG, 2.0
# same float64 expression as the oracle Action (see tests/control/test_user_controller.py)
TOL = 1e-12


def _same(a, b, tol=TOL):
    np.testing.assert_array_equal(a.status, b.status)
    for f in ("next_state", "distance", "duration", "energy"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=tol, atol=tol, err_msg=f)


def test_linear_feedback_without_bias_is_the_robustness_pd():
    # Action.robustness_pd has equal gains in its three sectors: the same torque law
    lf = LinearFeedback(ALPHA, P, KP, KD)
    _same(cg.step(PARAMS, X0, lf, H), cg.step(PARAMS, X0, cg.Action.robustness_pd(ALPHA), H))
    # the bias is a constant torque: a different step
    biased = cg.step(PARAMS, X0, LinearFeedback(ALPHA, P, KP, KD, bias=5.0), H)
    assert not np.allclose(biased.next_state, cg.step(PARAMS, X0, lf, H).next_state)


def _walk(controller, n_steps, height=0.0):
    """A Python loop of ``step`` on flat ground: (steps before the first fall, states)."""
    x, states = X0, []
    for i in range(n_steps):
        out = cg.step(PARAMS, x, controller, [height])
        if bool(out.fallen[0]):
            return i, states
        x = np.asarray(out.next_state[0])
        states.append(x)
    return n_steps, states


def test_linear_feedback_walks():
    n, states = _walk(LinearFeedback(ALPHA, P, KP, KD), 12)
    assert n == 12
    # walking, not stumbling: every step moves forward by a step length near 2 sin(alpha/2)
    steps = np.array([s[1] for s in states])
    np.testing.assert_allclose(steps, 2 * np.sin(ALPHA / 2), rtol=0.1)


def test_torque_profile_replays_the_pd_swing():
    # the PD's torque at every update of its swing (from the recorded trajectory), replayed
    # open loop at the same sample times, gives the same step: an independent route to the
    # same torques (interpolation at the knots returns the samples up to rounding)
    pd = cg.Action.robustness_pd(ALPHA)
    n_up = int(PARAMS.max_updates)
    tr = step_trajectory(PARAMS, X0, pd, 0.0, n_up)
    q = np.vstack([np.asarray(tr.q_post)[None], np.asarray(tr.q)[:-1]])
    tau = np.asarray(jax.vmap(lambda qq: pd.torque(qq[1] - jnp.pi, qq[3], 0.0))(q))
    prof = TorqueProfile(ALPHA, P, tau, PARAMS.dt)
    a, b = cg.step(PARAMS, X0, prof, [0.0]), cg.step(PARAMS, X0, pd, [0.0])
    assert not bool(b.fallen[0])
    # rounding of t / dt moves the interpolation by ~1e-16 of a sample: states to 1e-9
    _same(a, b, tol=1e-9)
    # open loop: the replay is a torque sequence, not a feedback law, so another start state
    # gives another step than the PD's
    x1 = X0 + np.array([0.0, 0.02, 0.0, 0.0])
    assert not np.allclose(cg.step(PARAMS, x1, prof, [0.0]).next_state,
                           cg.step(PARAMS, x1, pd, [0.0]).next_state, atol=1e-6)


def test_torque_profile_with_feedback_walks_and_stacks():
    # zero feed-forward plus the robustness PD's gains: the PD itself
    zero = TorqueProfile(ALPHA, P, np.zeros(8), 0.1, kp=KP, kd=KD)
    _same(cg.step(PARAMS, X0, zero, H), cg.step(PARAMS, X0, cg.Action.robustness_pd(ALPHA), H))
    # a constant feed-forward torque held over the swing, with feedback: walks on flat ground
    ff = TorqueProfile(ALPHA, P, np.full(4, 2.0), 0.2, kp=KP, kd=KD)
    assert _walk(ff, 10)[0] == 10
    assert float(ff.feedforward(0.3)) == 2.0 and float(ff.feedforward(99.0)) == 2.0
    # a stacked set (one type, same sample count) runs in the pooled batch evaluator
    acts = stack_controllers([zero, TorqueProfile(ALPHA + 0.05, P, np.ones(8), 0.1, KP, KD)])
    out = cg.step_batch(PARAMS, np.stack([X0, X0]), acts, H)
    one = cg.step(PARAMS, X0, jax.tree_util.tree_map(lambda v: v[1], acts), H)
    np.testing.assert_array_equal(out.status[1], one.status)
    np.testing.assert_allclose(out.next_state[1], one.next_state, rtol=1e-10, atol=1e-10)


def test_torque_profile_interpolates_linearly():
    prof = TorqueProfile(0.4, 1.0, [0.0, 1.0, 3.0], 0.5)
    np.testing.assert_allclose([float(prof.feedforward(t)) for t in (0.0, 0.25, 0.5, 0.75,
                                                                     1.0, 2.0)],
                               [0.0, 0.5, 1.0, 2.0, 3.0, 3.0], atol=1e-15)


def test_controller_checks():
    with pytest.raises(ValueError, match="expected a compassgait.control.Controller"):
        cg.step(PARAMS, X0, {"alpha_des": 0.4}, H)
    with pytest.raises(ValueError, match=r"action.alpha_des=.*\(0, pi\)"):
        cg.step(PARAMS, X0, LinearFeedback(-0.1, P, KP, KD), H)
    with pytest.raises(ValueError, match="impulse.*>= 0"):
        cg.step(PARAMS, X0, LinearFeedback(ALPHA, -1.0, KP, KD), H)
    with pytest.raises(ValueError, match="expected one controller"):
        cg.step(PARAMS, X0, stack_controllers([LinearFeedback(ALPHA, P, KP, KD)] * 2), H)
    with pytest.raises(ValueError, match="contains NaN"):
        LinearFeedback(ALPHA, P, np.nan, KD)
    with pytest.raises(ValueError, match="sample_dt_s"):
        TorqueProfile(ALPHA, P, [0.0, 1.0], 0.0)
    with pytest.raises(ValueError, match="one type"):
        stack_controllers([LinearFeedback(ALPHA, P, KP, KD), cg.Action.robustness_pd(ALPHA)])
    with pytest.raises(ValueError, match="field shapes differ"):
        stack_controllers([TorqueProfile(ALPHA, P, np.zeros(3), 0.1),
                           TorqueProfile(ALPHA, P, np.zeros(4), 0.1)])
    # a stacked set whose field lacks the leading axis is refused before any work
    bad = LinearFeedback(jnp.array([0.4, 0.5]), jnp.array([1.0, 1.0]), jnp.array([1.0, 1.0]),
                         jnp.array([1.0, 1.0]), jnp.array([0.0, 0.0]))
    bad = jax.tree_util.tree_map(lambda v: v, bad)
    object.__setattr__(bad, "bias", jnp.zeros(()))
    with pytest.raises(ValueError, match="leading axis"):
        check_controller(bad, "actions", stacked=True)
    with pytest.raises(ValueError, match="stacked set"):
        cg.build_table(PARAMS, cg.Grid.strided(8), LinearFeedback(ALPHA, P, KP, KD), H,
                       progress=False)
    # the abstract protocol cannot be instantiated without torque
    class NoTorque(Controller):
        alpha_des: jnp.ndarray
        impulse: jnp.ndarray

    with pytest.raises(TypeError):
        NoTorque(jnp.asarray(0.4), jnp.asarray(1.0))


def test_appendix_mechanics_take_any_controller():
    # the appendix's step variants read only alpha_des, impulse and the torque, so a
    # controller with the Action's torque law gives the Action's outcomes under them too
    for mech in ("appendix", cg.AppendixMechanics.full("goa")):
        p = cg.ModelParams(mechanics=mech)
        _same(cg.step(p, X0, LinearFeedback(ALPHA, P, KP, KD), H),
              cg.step(p, X0, cg.Action.robustness_pd(ALPHA), H))
