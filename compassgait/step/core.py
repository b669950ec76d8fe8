"""The step-to-step transfer function: Poincaré state + action + K terrain heights -> outcome.

One pure function, written for one example (state, action) and K heights at once: the swing
does not depend on the terrain height, so a single simulated swing serves every height; each
height records its own crossing. Batch it with ``jax.vmap`` at the call site (over states,
stacked actions or stacked params).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import status as st
from compassgait._validate import concrete, require_finite
from compassgait.control.base import Controller, check_controller
from compassgait.model.appendix import GOA_VARIANTS
from compassgait.model.dynamics import Trig, dynamics_from_trig, trig
from compassgait.model.impact import impact
from compassgait.model.kinematics import check_states, joint_state_unchecked, section_state
from compassgait.model.params import ModelParams
from compassgait.step.appendix import (
    finalize_appendix,
    finalize_goa,
    get_energy_hip,
    variant_init,
    variant_update,
)
from compassgait.step.bits import (
    all_bits,
    count_crossings,
    mask_if,
    n_words,
    pack_tests,
    unpack_bits,
)
from compassgait.step.carry import (
    CONVERGENCE_ANGLE_TOL_RAD,
    CONVERGENCE_RATE_TOL_RADPS,
    FOOT_PENETRATION_TOL_M,
    StepOutcome,
    SwingCarry,
    SwingOutcome,
    step_energy,
    swing_status,
    updates_needed,
)
from compassgait.terrain import check_heights


def _advance(params: ModelParams, q, t: Trig, tau):
    """One integration update of length dt with the torque held (zero-order hold): q_next [4].

    ``t`` holds the trigonometric terms of ``q`` (reused from the previous update's probes).
    """
    return _advance_acc(params, q, t, tau)[0]


def _advance_acc(params: ModelParams, q, t: Trig, tau):
    """:func:`_advance` that also returns the accelerations at ``q`` [2]."""
    dt = params.dt
    if params.integrator == "semi_implicit_euler":
        acc = dynamics_from_trig(params, t, q[2:], tau)
        w = q[2:] + acc * dt
        th = q[:2] + w * dt
        return jnp.concatenate([th, w]), acc

    def f(s, ts):
        return jnp.concatenate([s[2:], dynamics_from_trig(params, ts, s[2:], tau)])

    k1 = f(q, t)
    s2 = q + 0.5 * dt * k1
    k2 = f(s2, trig(s2))
    s3 = q + 0.5 * dt * k2
    k3 = f(s3, trig(s3))
    s4 = q + dt * k3
    k4 = f(s4, trig(s4))
    return q + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4), k1[2:]


def stance_normal_force(params: ModelParams, q, t: Trig, acc):
    """Ground normal force on the stance foot [N] (ramp-normal; negative = the foot would lift).

    From Newton's law for the three point masses (stance-leg mass at L - b from the foot, hip at
    L, swing-leg mass at b from the hip): N = M g cos(slope) + sum_i m_i a_i,y, with a_i,y the
    ramp-normal acceleration of mass i at joint state q [4] with accelerations acc [2].
    """
    m, mh, L, b = params.leg_mass, params.hip_mass, params.leg_length, params.leg_com
    w1, w12 = q[2], q[2] + q[3]
    a1, a12 = acc[0], acc[0] + acc[1]
    lever = m * (L - b) + mh * L + m * L
    may = lever * (t.c1 * a1 - t.s1 * w1**2) + m * b * (t.c12 * a12 - t.s12 * w12**2)
    return (2 * m + mh) * params.gravity * jnp.cos(params.slope) + may


def _probes(params: ModelParams, action: Controller, q, t: Trig):
    """(foot x, foot y, hip height, controller converged) of joint state q."""
    L = params.leg_length
    foot_x = L * (t.c1 + t.c12)
    foot_y = L * (t.s1 + t.s12)
    hip_y = L * t.s1
    alpha = q[1] - jnp.pi
    converged = ((jnp.abs(alpha - action.alpha_des) < CONVERGENCE_ANGLE_TOL_RAD)
                 & (jnp.abs(q[3]) < CONVERGENCE_RATE_TOL_RADPS))
    return foot_x, foot_y, hip_y, converged


def swing_init(params: ModelParams, q_post, action: Controller, heights, valid=True) -> SwingCarry:
    """Initial swing carry for one example (post-impact joint state q_post [4], heights [K])."""
    heights = jnp.asarray(heights)
    valid = jnp.asarray(valid, dtype=bool)
    dtype = q_post.dtype
    k = heights.shape[0]
    t0 = trig(q_post)
    _, foot_y, hip_y, conv = _probes(params, action, q_post, t0)
    mech = params.mechanics
    w = n_words(k)
    hip0 = (jnp.zeros(w, jnp.uint32) if mech.hip_check_off
            else pack_tests(lambda h: hip_y <= h, heights))
    dead0 = hip0 | mask_if(~valid, k)
    return SwingCarry(
        n=jnp.zeros((), jnp.int32), q=q_post, trig=t0, y_prev=foot_y,
        e_pos=jnp.zeros((), dtype), e_neg=jnp.zeros((), dtype), vmax=q_post[2],
        valid=valid, resolved_bits=dead0, crossed_bits=jnp.zeros(w, jnp.uint32),
        below_bits=jnp.zeros(w, jnp.uint32),
        lift_n=jnp.asarray(params.max_updates + 1, jnp.int32),
        ev_bits=jnp.zeros((k + 2, w), jnp.uint32).at[k].set(dead0),
        n_slots=jnp.zeros((), jnp.int32),
        ev_n=jnp.zeros(k + 2, jnp.int32),
        ev_q=jnp.zeros((k + 2, 4), dtype).at[k].set(q_post),
        ev_work=jnp.zeros(k + 2, dtype),
        ev_vback=jnp.zeros(k + 2, dtype).at[k].set(q_post[2]),
        conv_over=conv | (hip_y <= jnp.min(heights)) | ~valid,
        conv_n=jnp.zeros((), jnp.int32),
        h_c=jnp.where(conv & valid, foot_y, -params.leg_length).astype(dtype),
        ev_q_prev=(jnp.zeros((k + 2, 4), dtype).at[k].set(q_post)
                   if mech.output_sample_early or mech.variant == "goa" else None),
        cross_bits=jnp.zeros((2, w), jnp.uint32) if mech.recross_falls else None,
        var=(variant_init(params, q_post, t0, action, foot_y, k)
             if mech.variant != "table" else None),
    )


def swing_pending(params: ModelParams, c: SwingCarry, track_convergence: bool = True):
    """Whether the example still needs integration updates (some height unresolved, or the
    convergence height not yet found when tracked) and has time left."""
    if params.mechanics.recross_falls or params.mechanics.variant != "table":
        return c.n < params.max_updates  # every crossing / the whole window counts
    pending = jnp.any(c.resolved_bits != all_bits(c.n_heights))
    if track_convergence:
        pending = pending | ~c.conv_over
    return pending & (c.n < params.max_updates)


def swing_update(params: ModelParams, action: Controller, heights, c: SwingCarry,
                 active=True) -> SwingCarry:
    """One integration update of one example's swing; ``active=False`` leaves it unchanged."""
    heights = jnp.asarray(heights)
    active = jnp.asarray(active, dtype=bool)
    q = c.q
    # the controller's torque at the update's start (zero-order hold over dt); t = the time
    # since the swing began (unused by Action, whose torque is control_torque's)
    tau = action.torque(q[1] - jnp.pi, q[3], c.n.astype(q.dtype) * params.dt)
    q_adv, acc = _advance_acc(params, q, c.trig, tau)
    q_new = jnp.where(active, q_adv, q)
    t_new = trig(q_new)
    work = jnp.where(active, tau * (q_new[1] - q[1]), 0.0)
    e_pos = c.e_pos + jnp.maximum(work, 0.0)
    e_neg = c.e_neg + jnp.minimum(work, 0.0)
    vmax = jnp.maximum(c.vmax, q_new[2])
    n = c.n + active.astype(jnp.int32)
    foot_x, foot_y, hip_y, conv = _probes(params, action, q_new, t_new)
    mech = params.mechanics
    k = heights.shape[0]
    # per-height tests as bit masks [W] (see SwingCarry): the same boolean algebra as on
    # bool [K] arrays, bit by bit
    hip_test = (jnp.zeros_like(c.resolved_bits) if mech.hip_check_off
                else pack_tests(lambda h: hip_y <= h, heights))
    foot_test = pack_tests(lambda h: (foot_y <= h) & (h < c.y_prev), heights)
    below_test = pack_tests(lambda h: foot_y < jnp.minimum(h, 0.0) - FOOT_PENETRATION_TOL_M,
                            heights)
    # computed once: XLA would otherwise fuse the K-fold tests into each consumer (measured:
    # six copies per update), and XLA:CPU drops optimization barriers before fusion. A
    # scatter's output is materialised, so the tests go through one (index 0, which XLA
    # cannot prove, so it keeps the scatter).
    zero = jnp.minimum(c.n_slots, 0)
    tests = jnp.zeros((1, 3) + hip_test.shape, jnp.uint32).at[zero].set(
        jnp.stack([hip_test, foot_test, below_test]), mode="promise_in_bounds")[0]
    hip_test, foot_test, below_test = tests[0], tests[1], tests[2]
    open_ = ~c.resolved_bits & mask_if(active, k)
    dead = open_ & hip_test
    ahead = mask_if(foot_x > params.scuff_clearance, k)
    downward = foot_test & ahead
    cross = open_ & ~dead & downward
    event = dead | cross
    below = c.below_bits | (open_ & ~event & ahead & below_test)
    if params.check_liftoff:
        lifting = active & (stance_normal_force(params, q, c.trig, acc) < 0)
        lift_n = jnp.where(lifting & (c.lift_n > c.n), c.n, c.lift_n)
    else:
        lift_n = c.lift_n
    any_event = jnp.any(event != 0)
    write = jnp.where(any_event, c.n_slots, k + 1)
    conv_now = ~c.conv_over & conv & active
    conv_over = c.conv_over | (active & (conv | (hip_y <= jnp.min(heights))))
    cross_k = unpack_bits(cross, k) if mech.variant != "table" else None
    return SwingCarry(
        n=n, q=q_new, trig=t_new, y_prev=jnp.where(active, foot_y, c.y_prev),
        e_pos=e_pos, e_neg=e_neg, vmax=vmax, valid=c.valid,
        resolved_bits=c.resolved_bits | event, crossed_bits=c.crossed_bits | cross,
        below_bits=below, lift_n=lift_n, ev_bits=c.ev_bits.at[write].set(event),
        n_slots=c.n_slots + any_event.astype(jnp.int32),
        ev_n=c.ev_n.at[write].set(n),
        ev_q=c.ev_q.at[write].set(q_new),
        ev_work=c.ev_work.at[write].set(e_pos - e_neg),
        ev_vback=c.ev_vback.at[write].set(vmax),
        conv_over=conv_over,
        conv_n=jnp.where(conv_over & ~c.conv_over, n, c.conv_n),
        h_c=jnp.where(conv_now, foot_y, c.h_c),
        ev_q_prev=(c.ev_q_prev.at[write].set(q)
                   if mech.output_sample_early or mech.variant == "goa" else None),
        cross_bits=(count_crossings(c.cross_bits, downward & mask_if(active, k))
                    if mech.recross_falls else None),
        var=(variant_update(params, action, c.var, active, n + 1, q_new, t_new, foot_y, cross_k,
                             c.vmax, write) if mech.variant != "table" else None),
    )


def swing_finalize(params: ModelParams, c: SwingCarry,
                   track_convergence: bool = True) -> SwingOutcome:
    """Per-height outcome from a finished swing carry."""
    m = params.mechanics
    if m.variant in GOA_VARIANTS:
        return finalize_goa(params, c, track_convergence)
    if m.variant == "get_energy":
        out = (finalize_appendix(params, c, track_convergence)
               if (m.recross_falls or m.output_sample_early or m.fallen_states or m.distance_row
                   or m.energy_window or m.outcome_checks_off)
               else _finalize_text(params, c, track_convergence))
        return eqx.tree_at(lambda o: o.hip_work, out, get_energy_hip(params, c, out.hip_work))
    if (m.recross_falls or m.output_sample_early or m.fallen_states or m.distance_row
            or m.energy_window or m.outcome_checks_off):
        return finalize_appendix(params, c, track_convergence)
    return _finalize_text(params, c, track_convergence)


def _finalize_text(params: ModelParams, c: SwingCarry, track_convergence: bool) -> SwingOutcome:
    """swing_finalize of the text mechanics (and of switches that do not touch the outputs)."""
    dtype = c.q.dtype
    crossed = c.crossed
    timed_out = ~c.resolved
    slot = c.slot
    x_event = jax.vmap(lambda qq: section_state(params, qq))(c.ev_q[slot])
    at_n = jnp.where(timed_out, c.n, c.ev_n[slot])
    work = jnp.where(timed_out, c.e_pos - c.e_neg, c.ev_work[slot])
    vback = jnp.where(timed_out, c.vmax, c.ev_vback[slot])
    x_end = jnp.where(timed_out[:, None], section_state(params, c.q)[None, :], x_event)
    status = swing_status(crossed, c.resolved, c.valid, x_end, work, c.below, c.lift_n < at_n)
    ok = status == st.CROSSED
    bad_outcome = st.is_nonphysical_outcome(status) | ~jnp.isfinite(work)
    return SwingOutcome(
        next_state=jnp.where(ok[:, None], x_event, 0.0), fallen=~ok,
        distance=jnp.where(ok, x_event[:, 1], 0.0),
        duration=at_n.astype(dtype) * params.dt, hip_work=jnp.where(bad_outcome, 0.0, work),
        crossing_updates=jnp.where(ok, at_n, -1),
        max_backward_rate=jnp.where(jnp.isfinite(vback), vback, 0.0),
        convergence_height=c.h_c if track_convergence else None,
        updates=updates_needed(c, track_convergence), status=status,
    )


def swing_unchecked(params: ModelParams, q_post, action: Controller, heights, *,
                    valid=True, track_convergence: bool = True,
                    early_stop: bool = True) -> SwingOutcome:
    """Traced core of :func:`swing` (no input checks). ``valid=False`` marks all fallen."""
    heights = jnp.asarray(heights)
    init = swing_init(params, q_post, action, heights, valid)
    if early_stop:
        def cond(c):
            return swing_pending(params, c, track_convergence)
    else:
        def cond(c):
            return c.n < params.max_updates
    c = jax.lax.while_loop(cond, lambda c: swing_update(params, action, heights, c), init)
    return swing_finalize(params, c, track_convergence)


def step_unchecked(params: ModelParams, x, action: Controller, heights, *,
                   track_convergence: bool = True, early_stop: bool = True) -> StepOutcome:
    """Traced core of :func:`step`: joint_state -> impact -> swing, no Python-level checks.

    Non-physical states give ``physical=False`` and every height NONPHYSICAL_INPUT (never NaN).
    """
    x = jnp.asarray(x)
    q_pre, physical = joint_state_unchecked(params, x)
    imp = impact(params, q_pre, action.impulse)
    sw = swing_unchecked(params, imp.q_post, action, heights, valid=physical,
                         track_convergence=track_convergence, early_stop=early_stop)
    return StepOutcome(
        next_state=sw.next_state, fallen=sw.fallen, distance=sw.distance,
        duration=sw.duration,
        energy=step_energy(imp.impulse_energy, sw.hip_work, sw.status, params),
        crossing_updates=sw.crossing_updates, max_backward_rate=sw.max_backward_rate,
        convergence_height=sw.convergence_height, impulse_energy=imp.impulse_energy,
        collision_loss=imp.collision_loss, physical=physical, updates=sw.updates,
        status=sw.status,
    )


@functools.partial(jax.jit, static_argnames=("track_convergence", "early_stop"))
def _step_jit(params, x, action, heights, track_convergence=True, early_stop=True):
    return step_unchecked(params, x, action, heights, track_convergence=track_convergence,
                          early_stop=early_stop)


@functools.partial(jax.jit, static_argnames=("track_convergence", "early_stop"))
def _swing_jit(params, q_post, action, heights, track_convergence=True, early_stop=True):
    return swing_unchecked(params, q_post, action, heights,
                           track_convergence=track_convergence, early_stop=early_stop)


def step(params: ModelParams, x, action: Controller, heights, *, track_convergence: bool = True,
         early_stop: bool = True) -> StepOutcome:
    """One step from Poincaré state ``x`` [4] (SI) with ``action`` for each of ``heights`` [K].

    Push-off along the trailing leg, plastic heel strike, leg swap, then the swing with the
    controller's torque (``action.torque``; the thesis's gain-scheduled PD for an
    :class:`~compassgait.control.action.Action`, or any
    :class:`~compassgait.control.base.Controller`) until each height's crossing. Pure and
    jitted; ``jax.vmap`` it over states, stacked actions or stacked params. Concrete inputs
    are validated (a non-physical state, empty heights, a mismatched shape, a controller that
    is not one raise ``ValueError``); traced inputs are not, and non-physical traced states
    come back fallen with ``physical=False``.

    ``track_convergence=False`` skips the convergence-height search (faster; the field is
    ``None``). ``early_stop=False`` integrates every swing to ``max_step_time`` (same results).
    """
    if concrete(x) is not None:
        xa = np.asarray(x)
        if xa.shape != (4,):
            raise ValueError(f"x: expected one Poincaré state of shape [4], got {xa.shape}; "
                             "use jax.vmap over step for batches")
        check_states(params, xa)
    check_controller(action, "action", stacked=False)
    check_heights(heights)
    return _step_jit(params, x, action, heights, track_convergence=track_convergence,
                     early_stop=early_stop)


def swing(params: ModelParams, q_post, action: Controller, heights, *,
          track_convergence: bool = True, early_stop: bool = True) -> SwingOutcome:
    """The continuous phase from post-impact joint state ``q_post`` [4] for ``heights`` [K].

    Returns a :class:`SwingOutcome` (hip work in place of total energy).
    """
    qa = concrete(q_post)
    if qa is not None:
        if qa.shape != (4,):
            raise ValueError(f"q_post: expected shape [4], got {qa.shape}")
        require_finite("q_post", qa)
    check_controller(action, "action", stacked=False)
    check_heights(heights)
    return _swing_jit(params, jnp.asarray(q_post), action, heights,
                      track_convergence=track_convergence, early_stop=early_stop)


__all__ = [
    "stance_normal_force", "step", "step_unchecked", "swing", "swing_finalize", "swing_init",
    "swing_pending", "swing_unchecked", "swing_update",
]
