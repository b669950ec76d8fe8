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
from compassgait.model.dynamics import dynamics
from compassgait.model.impact import impact
from compassgait.model.kinematics import (
    check_states,
    joint_state_unchecked,
    section_state,
    swing_foot_position,
)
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


def _advance(params: ModelParams, q, tau):
    """One integration update of length dt with the torque held (zero-order hold)."""
    dt = params.dt
    if params.integrator == "semi_implicit_euler":
        acc = dynamics(params, q, tau)
        w = q[2:] + acc * dt
        th = q[:2] + w * dt
        return jnp.concatenate([th, w])

    def f(s):
        return jnp.concatenate([s[2:], dynamics(params, s, tau)])

    k1 = f(q)
    k2 = f(q + 0.5 * dt * k1)
    k3 = f(q + 0.5 * dt * k2)
    k4 = f(q + dt * k3)
    return q + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


def swing_unchecked(params: ModelParams, q_post, action: Action, heights, *,
                    valid=True, track_convergence: bool = True,
                    early_stop: bool = True) -> SwingOutcome:
    """Traced core of :func:`swing` (no input checks). ``valid=False`` marks all fallen."""
    heights = jnp.asarray(heights)
    valid = jnp.asarray(valid, dtype=bool)
    dtype = q_post.dtype
    k = heights.shape[0]
    L = params.leg_length
    n_max = params.max_updates
    min_height = jnp.min(heights)

    def probes(q):
        foot = swing_foot_position(params, q)
        hip_y = L * jnp.sin(q[0])
        alpha = q[1] - jnp.pi
        converged = ((jnp.abs(alpha - action.alpha_des) < CONVERGENCE_ANGLE_TOL_RAD)
                     & (jnp.abs(q[3]) < CONVERGENCE_RATE_TOL_RADPS))
        return foot, hip_y, converged

    foot0, hip0, conv0 = probes(q_post)
    dead0 = (hip0 <= heights) | ~valid
    conv_over0 = conv0 | (hip0 <= min_height) | ~valid
    init = dict(
        n=jnp.zeros((), jnp.int32), q=q_post, y_prev=foot0[1],
        e_pos=jnp.zeros((), dtype), e_neg=jnp.zeros((), dtype), vmax=q_post[2],
        resolved=dead0, crossed=jnp.zeros(k, bool), at_n=jnp.zeros(k, jnp.int32),
        at_q=jnp.zeros((k, 4), dtype), at_work=jnp.zeros(k, dtype),
        at_vback=jnp.broadcast_to(q_post[2], (k,)).astype(dtype),
        conv_over=conv_over0,
        h_c=jnp.where(conv0 & valid, foot0[1], -L).astype(dtype),
    )

    def cond(c):
        more = c["n"] < n_max
        if not early_stop:
            return more
        pending = ~jnp.all(c["resolved"])
        if track_convergence:
            pending = pending | ~c["conv_over"]
        return more & pending

    def body(c):
        q = c["q"]
        alpha, alpha_dot = q[1] - jnp.pi, q[3]
        tau = control_torque(action, alpha, alpha_dot)
        q_new = _advance(params, q, tau)
        work = tau * (q_new[1] - q[1])
        e_pos = c["e_pos"] + jnp.maximum(work, 0.0)
        e_neg = c["e_neg"] + jnp.minimum(work, 0.0)
        vmax = jnp.maximum(c["vmax"], q_new[2])
        n = c["n"] + 1
        foot, hip_y, conv = probes(q_new)
        open_ = ~c["resolved"]
        dead = open_ & (hip_y <= heights)
        cross = (open_ & ~dead & (foot[1] <= heights) & (heights < c["y_prev"])
                 & (foot[0] > params.scuff_clearance))
        event = dead | cross
        total_work = e_pos - e_neg
        conv_now = ~c["conv_over"] & conv
        return dict(
            n=n, q=q_new, y_prev=foot[1], e_pos=e_pos, e_neg=e_neg, vmax=vmax,
            resolved=c["resolved"] | event, crossed=c["crossed"] | cross,
            at_n=jnp.where(event, n, c["at_n"]),
            at_q=jnp.where(event[:, None], q_new[None, :], c["at_q"]),
            at_work=jnp.where(event, total_work, c["at_work"]),
            at_vback=jnp.where(event, vmax, c["at_vback"]),
            conv_over=c["conv_over"] | conv | (hip_y <= min_height),
            h_c=jnp.where(conv_now, foot[1], c["h_c"]),
        )

    c = jax.lax.while_loop(cond, body, init)
    crossed = c["crossed"]
    timed_out = ~c["resolved"]
    fallen = ~crossed
    x_next = jax.vmap(lambda qq: section_state(params, qq))(c["at_q"])
    x_next = jnp.where(crossed[:, None], x_next, 0.0)
    at_n = jnp.where(timed_out, c["n"], c["at_n"])
    work = jnp.where(timed_out, c["e_pos"] - c["e_neg"], c["at_work"])
    vback = jnp.where(timed_out, c["vmax"], c["at_vback"])
    return SwingOutcome(
        next_state=x_next, fallen=fallen, distance=jnp.where(crossed, x_next[:, 1], 0.0),
        duration=at_n.astype(dtype) * params.dt, hip_work=work,
        crossing_updates=jnp.where(crossed, c["at_n"], -1),
        max_backward_rate=vback,
        convergence_height=c["h_c"] if track_convergence else None,
        updates=c["n"],
    )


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
