"""The appendix code's swing variants and output switches (see :mod:`compassgait.model.appendix`):
the ``"get_energy"`` / ``"goa"`` records kept during the swing and the outputs read from them.
The text's swing (:mod:`compassgait.step.core`) calls these only when a switch is on."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from compassgait import status as st
from compassgait.control.base import Controller
from compassgait.model.appendix import GOA_VARIANTS, energy_window_samples, octave_ke, octave_pe
from compassgait.model.dynamics import Trig, trig
from compassgait.model.kinematics import section_state
from compassgait.model.params import ModelParams
from compassgait.step.carry import (
    SwingCarry,
    SwingOutcome,
    VariantCarry,
    swing_status,
    updates_needed,
)


def goa_converged(action: Controller, q):
    """``StepToStepGOA.m``'s meet_threshold_vec at joint state q, in its degrees:
    |angle_des + interleg_angle| < 1 and |interleg_velocity| < 5."""
    deg = 180 / jnp.pi
    return ((jnp.abs(action.alpha_des * deg + (jnp.pi - q[1]) * deg) < 1.0)
            & (jnp.abs(q[3] * deg) < 5.0))


def variant_init(params: ModelParams, q_post, t0: Trig, action: Controller, foot_y, k: int):
    w = energy_window_samples(params)
    dtype = q_post.dtype
    pe1 = octave_pe(params, t0)
    e1 = (pe1 - pe1) + octave_ke(params, t0, q_post[2:])
    zero = jnp.zeros((), dtype)
    v = VariantCarry(pe1=pe1, e_cur=e1, e_cum=zero, snap_cum=zero, snap_e=e1, q_a=q_post,
                     q_b=q_post)
    if params.mechanics.variant not in GOA_VARIANTS:  # "get_energy"
        return eqx.tree_at(lambda v: (v.e_lim, v.e_cum_lim), v,
                           (jnp.asarray(w, jnp.int32), zero), is_leaf=lambda x: x is None)
    conv = goa_converged(action, q_post) & (1 <= w - 1)
    return eqx.tree_at(
        lambda v: (v.snap_vmax, v.ev_e_cum, v.ev_y_min, v.conv_j, v.y_conv, v.y_min), v,
        (q_post[2], jnp.zeros(k + 2, dtype), jnp.zeros(k + 2, dtype),
         jnp.where(conv, 1, w + 1).astype(jnp.int32),
         jnp.where(conv, foot_y, 0.0).astype(dtype), foot_y.astype(dtype)),
        is_leaf=lambda x: x is None)


def variant_update(params: ModelParams, action: Controller, v: VariantCarry, active, j, q_new,
                    t_new: Trig, foot_y, cross, vmax_prev, write):
    """Advance the variant records to sample j (= updates + 1) at joint state q_new; ``write``:
    the event slot this update writes (K + 1: none)."""
    w = energy_window_samples(params)
    k = cross.shape[0]
    e = (octave_pe(params, t_new) - v.pe1) + octave_ke(params, t_new, q_new[2:])
    e_cum = v.e_cum + jnp.where(active, jnp.abs(e - v.e_cur), 0.0)
    at_snap = active & (j == w - 2)
    new = dict(
        e_cur=jnp.where(active, e, v.e_cur), e_cum=e_cum,
        snap_cum=jnp.where(at_snap, e_cum, v.snap_cum), snap_e=jnp.where(at_snap, e, v.snap_e),
        q_a=jnp.where(active & (j == w - 1), q_new, v.q_a),
        q_b=jnp.where(active & (j == w), q_new, v.q_b))
    if params.mechanics.variant not in GOA_VARIANTS:  # "get_energy"
        # final_index(1) = smallest (c - 1) K + r of a first crossing (rows 1-based)
        lin = jnp.where(cross, (j - 1) * k + jnp.arange(1, k + 1), w).astype(jnp.int32)
        e_lim = jnp.where(active, jnp.minimum(v.e_lim, jnp.min(lin)), v.e_lim)
        new.update(e_lim=e_lim,
                   e_cum_lim=jnp.where(active & (j <= jnp.minimum(e_lim, w - 2)), e_cum,
                                       v.e_cum_lim))
    else:
        conv = active & goa_converged(action, q_new) & (j <= w - 1) & (v.conv_j > w)
        new.update(
            snap_vmax=jnp.where(at_snap, jnp.maximum(vmax_prev, q_new[2]), v.snap_vmax),
            # a crossing is an event: its slot keeps e_cum and the lowest foot height before it
            ev_e_cum=v.ev_e_cum.at[write].set(e_cum), ev_y_min=v.ev_y_min.at[write].set(v.y_min),
            conv_j=jnp.where(conv, j, v.conv_j).astype(jnp.int32),
            y_conv=jnp.where(conv, foot_y, v.y_conv),
            y_min=jnp.where(active, jnp.minimum(v.y_min, foot_y), v.y_min))
    return eqx.tree_at(lambda v: tuple(getattr(v, f) for f in new), v, tuple(new.values()),
                       is_leaf=lambda x: x is None)


def variant_window_sums(params: ModelParams, v: VariantCarry):
    """(A(W-1), A(W)): sum |dE| over samples 1..W-1 and 1..W with ``BipedOneStepEOM.m``'s last
    two samples (sample W-1 holds sample W's rates, sample W zero rates)."""
    ta, tb = trig(v.q_a), trig(v.q_b)
    e_a = (octave_pe(params, ta) - v.pe1) + octave_ke(params, ta, v.q_b[2:])
    e_b = (octave_pe(params, tb) - v.pe1) + octave_ke(params, tb, jnp.zeros(2, v.q_b.dtype))
    a1 = v.snap_cum + jnp.abs(e_a - v.snap_e)
    return a1, a1 + jnp.abs(e_b - e_a)


def finalize_appendix(params: ModelParams, c: SwingCarry, track_convergence: bool):
    """swing_finalize with the appendix's output switches (see compassgait.model.appendix)."""
    mech = params.mechanics
    dtype = c.q.dtype
    k = c.crossed.shape[0]
    slot = c.slot
    n_last = params.max_updates  # updates in the window; the appendix's num_max = n_last + 1
    crossed = c.crossed
    if mech.recross_falls:
        recrossed = crossed & (c.n_cross > 1)
        crossed = crossed & ~recrossed
    else:
        recrossed = jnp.zeros_like(crossed)
    timed_out = ~c.resolved
    ev_n = c.ev_n[slot]
    at_n = jnp.where(timed_out, c.n, ev_n)
    x_event = jax.vmap(lambda qq: section_state(params, qq))(c.ev_q[slot])
    duration = at_n.astype(dtype) * params.dt
    if mech.output_sample_early:
        # HitList = floor(linear_index / K): one sample early for every height but the last,
        # whose duration is one sample late (and which falls if that is past the window).
        last = jnp.arange(k) == k - 1
        x_early = jax.vmap(lambda qq: section_state(params, qq))(c.ev_q_prev[slot])
        # the appendix overwrites the rates of its second-to-last sample with the final ones
        x_early = jnp.where((ev_n == n_last)[:, None], x_early.at[:, 2].set(c.q[2]), x_early)
        x_event = jnp.where(last[:, None], x_event, x_early)
        duration = jnp.where(last, (at_n + 1).astype(dtype) * params.dt, duration)
        crossed = crossed & ~(last & (ev_n == n_last))
    work = jnp.where(timed_out, c.e_pos - c.e_neg, c.ev_work[slot])
    vback = jnp.where(timed_out, c.vmax, c.ev_vback[slot])
    if mech.outcome_checks_off:
        status = jnp.where(crossed, st.CROSSED,
                           jnp.where(recrossed, st.RECROSSED,
                                     jnp.where(c.resolved & ~c.crossed, st.HIP_DOWN,
                                               st.TIMED_OUT))).astype(jnp.int32)
        status = jnp.where(c.valid, status, st.NONPHYSICAL_INPUT)
    else:
        x_end = jnp.where(timed_out[:, None], section_state(params, c.q)[None, :], x_event)
        status = swing_status(crossed, c.resolved, c.valid, x_end, work, c.below,
                              c.lift_n < at_n)
        # a recrossed height reads as resolved-but-not-crossed (hip down) to swing_status
        status = jnp.where(recrossed & (status == st.HIP_DOWN), st.RECROSSED, status)
    ok = status == st.CROSSED
    any_ok = jnp.any(ok)
    if mech.fallen_states:
        # fallen heights: the window's last sample, whose stance rate the appendix leaves at 0
        x_fall = section_state(params, c.q).at[2].set(0.0)
        next_state = jnp.where(ok[:, None], x_event, x_fall[None, :])
        duration = jnp.where(ok, duration, 0.0)
    else:
        next_state = jnp.where(ok[:, None], x_event, 0.0)
    if mech.distance_row:
        distance = jnp.where(any_ok, jnp.broadcast_to(next_state[min(1, k - 1), 0], (k,)), 0.0)
    else:
        distance = jnp.where(ok, x_event[:, 1], 0.0)
    hip_work = jnp.where(st.is_nonphysical_outcome(status) | ~jnp.isfinite(work), 0.0, work)
    if mech.energy_window:
        hip_work = jnp.zeros_like(work)  # impulse work only (see step_energy)
    return SwingOutcome(
        next_state=next_state, fallen=~ok, distance=distance, duration=duration,
        hip_work=hip_work, crossing_updates=jnp.where(ok, ev_n, -1),
        max_backward_rate=jnp.where(jnp.isfinite(vback), vback, 0.0),
        convergence_height=c.h_c if track_convergence else None,
        updates=updates_needed(c, track_convergence), status=status,
    )


def get_energy_hip(params: ModelParams, c: SwingCarry, like):
    """``StepToStepGetEnergy``'s sum |dE| over samples 1..min(final_index(1), W), every height."""
    v = c.var
    w = energy_window_samples(params)
    a1, a2 = variant_window_sums(params, v)
    s = jnp.where(v.e_lim <= w - 2, v.e_cum_lim, jnp.where(v.e_lim == w - 1, a1, a2))
    return jnp.broadcast_to(s, like.shape).astype(like.dtype)


def finalize_goa(params: ModelParams, c: SwingCarry, track_convergence: bool):
    """Per-height outcome of ``StepToStepGOA.m``, each height alone: the walking copy
    (``"goa"``) or the GA section's (``"goa_ga"``, ``"goa_ga_parens"``)."""
    v = c.var
    w = energy_window_samples(params)  # = max_updates + 1: the whole window
    dtype = c.q.dtype
    crossed = c.crossed
    ev_n = c.ev_n[c.slot]
    q_end = c.q.at[2:].set(0.0)
    if params.mechanics.variant == "goa":
        cs = jnp.where(crossed, ev_n + 1, w + 1)  # sample of the first crossing (w + 1: none)
        # the state at sample c - 1: ev_q_prev, with the final rates at sample w - 1 and zero
        # rates at sample w (no crossing)
        q_prev = c.ev_q_prev[c.slot]
        q_prev = jnp.where((cs - 1 == w - 1)[:, None], q_prev.at[:, 2:].set(c.q[2:]), q_prev)
        q_out = jnp.where(crossed[:, None], q_prev, q_end[None, :])
        n_out = cs - 1  # final_index as pushed: the state's sample, the duration, the search
        timed_out = ~crossed
        y_min_c = v.ev_y_min[c.slot]  # lowest over samples 1..c-1
    else:
        # GA copy: no final_index - 1, and final_index = w (= length(HitCheck_raw) - 1) with no
        # crossing; the state at sample c itself, with the window's rate quirk (sample w - 1
        # has the final rates, sample w zero rates)
        cs = jnp.where(crossed, ev_n + 1, w)
        q_hit = c.ev_q[c.slot]
        q_hit = jnp.where((cs == w - 1)[:, None], q_hit.at[:, 2:].set(c.q[2:]), q_hit)
        q_hit = jnp.where((cs == w)[:, None], q_hit.at[:, 2:].set(0.0), q_hit)
        q_out = jnp.where(crossed[:, None], q_hit, q_end[None, :])
        n_out = cs
        timed_out = cs == w  # is_fallen = (final_index == length(HitCheck_raw) - 1)
        t_hit = jax.vmap(trig)(c.ev_q[c.slot])
        y_hit = params.leg_length * (t_hit.s1 + t_hit.s12)  # swing-foot height at sample c
        y_min_c = jnp.minimum(v.ev_y_min[c.slot], y_hit)  # lowest over samples 1..c
    x = jax.vmap(lambda qq: section_state(params, qq))(q_out)
    converged = v.conv_j <= n_out
    y_conv = jnp.where(converged, v.y_conv, jnp.where(crossed, y_min_c, v.y_min))
    a1, a2 = variant_window_sums(params, v)
    e = jnp.where(cs <= w - 2, v.ev_e_cum[c.slot], jnp.where(cs == w - 1, a1, a2))
    status = jnp.where(timed_out, st.TIMED_OUT,
                       jnp.where(converged, st.CROSSED, st.NOT_CONVERGED)).astype(jnp.int32)
    status = jnp.where(c.valid, status, st.NONPHYSICAL_INPUT)
    ok = status == st.CROSSED
    k = crossed.shape[0]
    vback = jnp.maximum(v.snap_vmax, c.q[2])
    return SwingOutcome(
        next_state=x, fallen=~ok, distance=x[:, 1], duration=n_out.astype(dtype) * params.dt,
        hip_work=e, crossing_updates=jnp.where(crossed, ev_n, -1),
        max_backward_rate=jnp.broadcast_to(jnp.where(jnp.isfinite(vback), vback, 0.0), (k,)),
        convergence_height=y_conv if track_convergence else None,
        updates=c.n, status=status,
    )


__all__ = [
    "finalize_appendix", "finalize_goa", "get_energy_hip", "goa_converged", "variant_init",
    "variant_update", "variant_window_sums",
]
