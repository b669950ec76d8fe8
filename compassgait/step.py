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

from compassgait._validate import concrete, require_finite
from compassgait.control.action import Action, control_torque
from compassgait.model.dynamics import Trig, dynamics_from_trig, trig
from compassgait.model.impact import impact
from compassgait.model.kinematics import check_states, joint_state_unchecked, section_state
from compassgait.model.params import ModelParams

CONVERGENCE_ANGLE_TOL_RAD = np.deg2rad(1.0)
"""|alpha - alpha_des| below which the controller counts as converged (digest §4)."""
CONVERGENCE_RATE_TOL_RADPS = np.deg2rad(5.0)
"""|alpha_dot| below which the controller counts as converged (digest §4)."""


class SwingOutcome(eqx.Module):
    """Per-height outcome of one swing. Shapes: K = number of terrain heights.

    next_state [K, 4]: Poincaré state at the crossing sample (zeros where fallen).
    fallen [K]: no crossing within max_step_time, or the hip at/below the terrain first.
    distance [K]: next X2 [m] (0 where fallen).
    duration [K]: time to the crossing [s]; where fallen, time until the fall was detected.
    hip_work [K]: positive + |negative| hip work up to the crossing (or fall) [J].
    crossing_updates [K]: integration updates from the post-impact state (-1 where fallen).
    max_backward_rate [K]: largest stance rate theta1_dot [rad/s] up to the crossing
        (positive = backward; negative means the walker always moved forward).
    convergence_height: swing-foot height [m] at the first sample with |alpha - alpha_des|
        < 1 deg and |alpha_dot| < 5 deg/s, integrating on as if no collision. If it never
        converges before the hip reaches the lowest terrain height or the time limit,
        -leg_length (finite sentinel, far below any terrain). ``None`` when not tracked.
    updates: integration updates actually run (for throughput accounting).
    """

    next_state: jnp.ndarray
    fallen: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    hip_work: jnp.ndarray
    crossing_updates: jnp.ndarray
    max_backward_rate: jnp.ndarray
    convergence_height: jnp.ndarray | None
    updates: jnp.ndarray


class StepOutcome(eqx.Module):
    """Outcome of :func:`step` for K terrain heights (see :class:`SwingOutcome` for fields).

    energy [K] = impulse_energy + hip_work [J] (digest §2); impulse_energy and
    collision_loss are scalars [J]; physical says whether the input state was physical
    (non-physical states are reported fallen for every height).
    """

    next_state: jnp.ndarray
    fallen: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    crossing_updates: jnp.ndarray
    max_backward_rate: jnp.ndarray
    convergence_height: jnp.ndarray | None
    impulse_energy: jnp.ndarray
    collision_loss: jnp.ndarray
    physical: jnp.ndarray
    updates: jnp.ndarray


def _advance(params: ModelParams, q, t: Trig, tau):
    """One integration update of length dt with the torque held (zero-order hold).

    ``t`` holds the trigonometric terms of ``q`` (reused from the previous update's probes).
    """
    dt = params.dt
    if params.integrator == "semi_implicit_euler":
        acc = dynamics_from_trig(params, t, q[2:], tau)
        w = q[2:] + acc * dt
        th = q[:2] + w * dt
        return jnp.concatenate([th, w])

    def f(s, ts):
        return jnp.concatenate([s[2:], dynamics_from_trig(params, ts, s[2:], tau)])

    k1 = f(q, t)
    s2 = q + 0.5 * dt * k1
    k2 = f(s2, trig(s2))
    s3 = q + 0.5 * dt * k2
    k3 = f(s3, trig(s3))
    s4 = q + dt * k3
    k4 = f(s4, trig(s4))
    return q + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def _probes(params: ModelParams, action: Action, q, t: Trig):
    """(foot x, foot y, hip height, controller converged) of joint state q."""
    L = params.leg_length
    foot_x = L * (t.c1 + t.c12)
    foot_y = L * (t.s1 + t.s12)
    hip_y = L * t.s1
    alpha = q[1] - jnp.pi
    converged = ((jnp.abs(alpha - action.alpha_des) < CONVERGENCE_ANGLE_TOL_RAD)
                 & (jnp.abs(q[3]) < CONVERGENCE_RATE_TOL_RADPS))
    return foot_x, foot_y, hip_y, converged


def swing_init(params: ModelParams, q_post, action: Action, heights, valid=True) -> dict:
    """Initial swing carry for one example (post-impact joint state q_post [4], heights [K])."""
    heights = jnp.asarray(heights)
    valid = jnp.asarray(valid, dtype=bool)
    dtype = q_post.dtype
    k = heights.shape[0]
    t0 = trig(q_post)
    _, foot_y, hip_y, conv = _probes(params, action, q_post, t0)
    dead0 = (hip_y <= heights) | ~valid
    return dict(
        n=jnp.zeros((), jnp.int32), q=q_post, trig=t0, y_prev=foot_y,
        e_pos=jnp.zeros((), dtype), e_neg=jnp.zeros((), dtype), vmax=q_post[2],
        resolved=dead0, crossed=jnp.zeros(k, bool),
        # Event records: heights resolved in the same update share one slot, so the per-update
        # cost is a [K] int32 select plus one slot write instead of [K, 7] float selects.
        # Slots 0..K-1: event updates; slot K: the initial sample; slot K+1: discarded writes.
        slot=jnp.where(dead0, k, k + 1).astype(jnp.int32), n_slots=jnp.zeros((), jnp.int32),
        ev_n=jnp.zeros(k + 2, jnp.int32),
        ev_q=jnp.zeros((k + 2, 4), dtype).at[k].set(q_post),
        ev_work=jnp.zeros(k + 2, dtype),
        ev_vback=jnp.zeros(k + 2, dtype).at[k].set(q_post[2]),
        conv_over=conv | (hip_y <= jnp.min(heights)) | ~valid,
        conv_n=jnp.zeros((), jnp.int32),
        h_c=jnp.where(conv & valid, foot_y, -params.leg_length).astype(dtype),
    )


def swing_pending(params: ModelParams, c: dict, track_convergence: bool = True):
    """Whether the example still needs integration updates (some height unresolved, or the
    convergence height not yet found when tracked) and has time left."""
    pending = ~jnp.all(c["resolved"])
    if track_convergence:
        pending = pending | ~c["conv_over"]
    return pending & (c["n"] < params.max_updates)


def swing_update(params: ModelParams, action: Action, heights, c: dict, active=True) -> dict:
    """One integration update of one example's swing; ``active=False`` leaves it unchanged."""
    heights = jnp.asarray(heights)
    active = jnp.asarray(active, dtype=bool)
    q = c["q"]
    tau = control_torque(action, q[1] - jnp.pi, q[3])
    q_adv = _advance(params, q, c["trig"], tau)
    q_new = jnp.where(active, q_adv, q)
    t_new = trig(q_new)
    work = jnp.where(active, tau * (q_new[1] - q[1]), 0.0)
    e_pos = c["e_pos"] + jnp.maximum(work, 0.0)
    e_neg = c["e_neg"] + jnp.minimum(work, 0.0)
    vmax = jnp.maximum(c["vmax"], q_new[2])
    n = c["n"] + active.astype(jnp.int32)
    foot_x, foot_y, hip_y, conv = _probes(params, action, q_new, t_new)
    open_ = ~c["resolved"] & active
    dead = open_ & (hip_y <= heights)
    cross = (open_ & ~dead & (foot_y <= heights) & (heights < c["y_prev"])
             & (foot_x > params.scuff_clearance))
    event = dead | cross
    any_event = jnp.any(event)
    k = heights.shape[0]
    write = jnp.where(any_event, c["n_slots"], k + 1)
    conv_now = ~c["conv_over"] & conv & active
    conv_over = c["conv_over"] | (active & (conv | (hip_y <= jnp.min(heights))))
    return dict(
        n=n, q=q_new, trig=t_new, y_prev=jnp.where(active, foot_y, c["y_prev"]),
        e_pos=e_pos, e_neg=e_neg, vmax=vmax,
        resolved=c["resolved"] | event, crossed=c["crossed"] | cross,
        slot=jnp.where(event, c["n_slots"], c["slot"]),
        n_slots=c["n_slots"] + any_event.astype(jnp.int32),
        ev_n=c["ev_n"].at[write].set(n),
        ev_q=c["ev_q"].at[write].set(q_new),
        ev_work=c["ev_work"].at[write].set(e_pos - e_neg),
        ev_vback=c["ev_vback"].at[write].set(vmax),
        conv_over=conv_over,
        conv_n=jnp.where(conv_over & ~c["conv_over"], n, c["conv_n"]),
        h_c=jnp.where(conv_now, foot_y, c["h_c"]),
    )


def swing_finalize(params: ModelParams, c: dict, track_convergence: bool = True) -> SwingOutcome:
    """Per-height outcome from a finished swing carry."""
    dtype = c["q"].dtype
    crossed = c["crossed"]
    timed_out = ~c["resolved"]
    slot = c["slot"]
    x_next = jax.vmap(lambda qq: section_state(params, qq))(c["ev_q"][slot])
    x_next = jnp.where(crossed[:, None], x_next, 0.0)
    at_n = jnp.where(timed_out, c["n"], c["ev_n"][slot])
    work = jnp.where(timed_out, c["e_pos"] - c["e_neg"], c["ev_work"][slot])
    vback = jnp.where(timed_out, c["vmax"], c["ev_vback"][slot])
    return SwingOutcome(
        next_state=x_next, fallen=~crossed, distance=jnp.where(crossed, x_next[:, 1], 0.0),
        duration=at_n.astype(dtype) * params.dt, hip_work=work,
        crossing_updates=jnp.where(crossed, at_n, -1),
        max_backward_rate=vback,
        convergence_height=c["h_c"] if track_convergence else None,
        updates=updates_needed(c, track_convergence),
    )


def updates_needed(c: dict, track_convergence: bool = True):
    """Integration updates the example needed: the last event (or the limit, if some height
    timed out), and the end of the convergence search when tracked. Equals the update count
    of an early-stopped loop, and stays exact when a lane idles past its finish."""
    resolved_n = jnp.max(jnp.where(c["resolved"], c["ev_n"][c["slot"]], 0))
    needed = jnp.where(jnp.all(c["resolved"]), resolved_n, c["n"])
    if track_convergence:
        needed = jnp.maximum(needed, jnp.where(c["conv_over"], c["conv_n"], c["n"]))
    return needed


def swing_unchecked(params: ModelParams, q_post, action: Action, heights, *,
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
            return c["n"] < params.max_updates
    c = jax.lax.while_loop(cond, lambda c: swing_update(params, action, heights, c), init)
    return swing_finalize(params, c, track_convergence)


def step_unchecked(params: ModelParams, x, action: Action, heights, *,
                   track_convergence: bool = True, early_stop: bool = True) -> StepOutcome:
    """Traced core of :func:`step`: joint_state -> impact -> swing, no Python-level checks.

    Non-physical states give ``physical=False`` and every height fallen (never NaN).
    """
    x = jnp.asarray(x)
    q_pre, physical = joint_state_unchecked(params, x)
    imp = impact(params, q_pre, action.impulse)
    sw = swing_unchecked(params, imp.q_post, action, heights, valid=physical,
                         track_convergence=track_convergence, early_stop=early_stop)
    return StepOutcome(
        next_state=sw.next_state, fallen=sw.fallen, distance=sw.distance,
        duration=sw.duration, energy=imp.impulse_energy + sw.hip_work,
        crossing_updates=sw.crossing_updates, max_backward_rate=sw.max_backward_rate,
        convergence_height=sw.convergence_height, impulse_energy=imp.impulse_energy,
        collision_loss=imp.collision_loss, physical=physical, updates=sw.updates,
    )


@functools.partial(jax.jit, static_argnames=("track_convergence", "early_stop"))
def _step_jit(params, x, action, heights, track_convergence=True, early_stop=True):
    return step_unchecked(params, x, action, heights, track_convergence=track_convergence,
                          early_stop=early_stop)


@functools.partial(jax.jit, static_argnames=("track_convergence", "early_stop"))
def _swing_jit(params, q_post, action, heights, track_convergence=True, early_stop=True):
    return swing_unchecked(params, q_post, action, heights,
                           track_convergence=track_convergence, early_stop=early_stop)


def check_heights(heights, name: str = "heights") -> np.ndarray:
    """Terrain heights must be a non-empty 1-D finite vector [K] (metres)."""
    h = concrete(heights)
    if h is None:
        return None
    if h.ndim != 1 or h.shape[0] == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D vector of terrain heights [K] "
                         f"in metres, got shape {h.shape}")
    return require_finite(name, h)


def step(params: ModelParams, x, action: Action, heights, *, track_convergence: bool = True,
         early_stop: bool = True) -> StepOutcome:
    """One step from Poincaré state ``x`` [4] (SI) with ``action`` for each of ``heights`` [K].

    Push-off along the trailing leg, plastic heel strike, leg swap, then the swing with the
    gain-scheduled PD torque until each height's crossing. Pure and jitted; ``jax.vmap`` it
    over states, stacked actions or stacked params. Concrete inputs are validated (a
    non-physical state, empty heights, a mismatched shape raise ``ValueError``); traced inputs
    are not, and non-physical traced states come back fallen with ``physical=False``.

    ``track_convergence=False`` skips the convergence-height search (faster; the field is
    ``None``). ``early_stop=False`` integrates every swing to ``max_step_time`` (same results).
    """
    if concrete(x) is not None:
        xa = np.asarray(x)
        if xa.shape != (4,):
            raise ValueError(f"x: expected one Poincaré state of shape [4], got {xa.shape}; "
                             "use jax.vmap over step for batches")
        check_states(params, xa)
    check_heights(heights)
    return _step_jit(params, x, action, heights, track_convergence=track_convergence,
                     early_stop=early_stop)


def swing(params: ModelParams, q_post, action: Action, heights, *,
          track_convergence: bool = True, early_stop: bool = True) -> SwingOutcome:
    """The continuous phase from post-impact joint state ``q_post`` [4] for ``heights`` [K].

    Returns a :class:`SwingOutcome` (hip work in place of total energy).
    """
    qa = concrete(q_post)
    if qa is not None:
        if qa.shape != (4,):
            raise ValueError(f"q_post: expected shape [4], got {qa.shape}")
        require_finite("q_post", qa)
    check_heights(heights)
    return _swing_jit(params, jnp.asarray(q_post), action, heights,
                      track_convergence=track_convergence, early_stop=early_stop)
