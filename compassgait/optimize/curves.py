"""Tradeoff curves of the heuristic: the heuristic (Eq. 4.1-4.3) at the curve's weights, each
tested for one step from a state/step size/terrain height (Tables 4.1, 4.3, 6.1), and the
metric of the bounds that made them (single state, or many states pooled)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.batch import pooled_steps
from compassgait.control.heuristic import (
    NUM_BOUNDS,
    RAMPED_KD_SI,
    RAMPED_KP_SI,
    heuristic_action,
)
from compassgait.metrics import sct_mass_kg
from compassgait.model.kinematics import joint_state_unchecked, swing_foot_position
from compassgait.model.params import ModelParams
from compassgait.optimize.metric import SPEED_RANGE_COEFF, Metric, curve_weights, tradeoff_metric
from compassgait.step import step_unchecked


class Curve(eqx.Module):
    """One tradeoff curve [W]: speed [m/s], sct (the requested normalisation), sct_total_mass,
    energy [J], fallen."""

    speed: jnp.ndarray
    sct: jnp.ndarray
    sct_total_mass: jnp.ndarray
    energy: jnp.ndarray
    fallen: jnp.ndarray


def smooth_crossing(params, out, terrain):
    """Sub-sample crossing time and distance: the crossing sample's overshoot below the
    terrain divided by the foot's vertical speed. Returns (distance [m], duration [s])."""
    x = out.next_state[0]
    q, _ = joint_state_unchecked(params, x)
    foot, foot_vel = jax.jvp(
        lambda th: swing_foot_position(params, jnp.concatenate([th, q[2:]])), (q[:2],),
        (q[2:],))
    vy = jnp.minimum(foot_vel[1], -1e-6)  # descending at a crossing; guard the division
    overshoot_t = jnp.clip((foot[1] - terrain) / vy, 0.0, params.dt)
    fallen = out.fallen[0]
    dist = jnp.where(fallen, 0.0, foot[0] - foot_vel[0] * overshoot_t)
    dur = jnp.where(fallen, out.duration[0], out.duration[0] - overshoot_t)
    return dist, dur


def _curve_point(params, mass, out, dist, dur):
    """One curve point from one step on one height (``out`` fields [1])."""
    g = params.gravity
    ok = ~out.fallen[0] & (dist > 0) & (dur > 0)
    safe_d = jnp.where(ok, dist, 1.0)
    spd = jnp.where(ok, safe_d / jnp.where(ok, dur, 1.0), 0.0)
    e = out.energy[0]
    return Curve(speed=spd, sct=jnp.where(ok, e / (mass * g * safe_d), 0.0),
                 sct_total_mass=jnp.where(ok, e / (params.total_mass * g * safe_d), 0.0),
                 energy=e, fallen=~ok)


def curve_points(params: ModelParams, out, normalization: str = "thesis_3g") -> Curve:
    """Curve points [M] from step outcomes on one height (``out`` fields [M, 1], e.g. from
    :func:`compassgait.batch.step_batch`): the same arithmetic as
    :func:`tradeoff_curve_unchecked`'s exact curve, for callers that run the steps through
    the pool themselves."""
    mass = sct_mass_kg(params, normalization)
    return jax.vmap(lambda o: _curve_point(params, mass, o, o.distance[0], o.duration[0]))(out)


def heuristic_curves(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base,
                     normalization, smooth: bool):
    """Run the W steps of a curve once: (exact :class:`Curve`, smoothed Curve or None)."""
    mass = sct_mass_kg(params, normalization)
    actions = heuristic_action(bounds, weights, alpha_des, kp_base, kd_base)
    heights = jnp.reshape(jnp.asarray(terrain, jnp.asarray(bounds).dtype), (1,))

    def make(out, dist, dur):
        return _curve_point(params, mass, out, dist, dur)

    def one(action):
        out = step_unchecked(params, x, action, heights, track_convergence=False)
        exact = make(out, out.distance[0], out.duration[0])
        if not smooth:
            return exact, None
        dist, dur = smooth_crossing(params, out, heights[0])
        return exact, make(out, dist, dur)

    return jax.vmap(one)(actions)


def tradeoff_curve_unchecked(params: ModelParams, bounds, x, alpha_des, terrain, weights,
                             kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI,
                             normalization: str = "thesis_3g", smooth: bool = False) -> Curve:
    """The W heuristic points for one bound set [6] from state ``x`` [4] (one vmapped call).

    ``smooth=True`` returns the sub-sample-interpolated (differentiable) speeds and SCTs.
    """
    exact, smoothed = heuristic_curves(params, bounds, x, alpha_des, terrain, weights, kp_base,
                                       kd_base, normalization, smooth)
    return smoothed if smooth else exact


def _probe_fn(params, bounds, x, alpha_des, terrain, weights, kp_base, kd_base,
              normalization, speed_coeff):
    curves = jax.vmap(lambda b: tradeoff_curve_unchecked(
        params, b, x, alpha_des, terrain, weights, kp_base, kd_base, normalization))(bounds)
    metrics = jax.vmap(lambda b, c: tradeoff_metric(b, c.speed, c.sct, c.fallen, weights,
                                                    speed_coeff))(bounds, curves)
    return curves, metrics


_probe_jit = jax.jit(_probe_fn, static_argnames=("normalization", "speed_coeff"))


def _probes_pooled_fn(params, bounds, xs, active, alpha_des, terrain, weights, kp_base,
                      kd_base, normalization, speed_coeff, n_devices):
    """:func:`_probe_fn` at N states at once, with the N x B x W steps through the lane pool
    (same arithmetic per step; each lane takes its next step as soon as its previous one
    ends): bounds [N, B, 6], xs [N, 4], active [N] (False: not stepped, outputs garbage) ->
    (curves [N, B, W], metrics [N, B])."""
    n, n_b, n_w = bounds.shape[0], bounds.shape[1], weights.shape[0]
    acts = jax.vmap(jax.vmap(
        lambda b: heuristic_action(b, weights, alpha_des, kp_base, kd_base)))(bounds)
    acts = jax.tree_util.tree_map(lambda a: a.reshape((n * n_b * n_w,) + a.shape[3:]), acts)
    x_all = jnp.broadcast_to(xs[:, None, None, :], (n, n_b, n_w, xs.shape[-1]))
    valid = jnp.broadcast_to(active[:, None, None], (n, n_b, n_w)).reshape(-1)
    heights = jnp.reshape(terrain.astype(bounds.dtype), (1,))
    out = pooled_steps(params, x_all.reshape(-1, xs.shape[-1]), acts, heights, valid,
                       n_devices=n_devices)
    curves = jax.tree_util.tree_map(lambda a: a.reshape((n, n_b, n_w) + a.shape[1:]),
                                    curve_points(params, out, normalization))
    metrics = jax.vmap(jax.vmap(lambda b, c: tradeoff_metric(b, c.speed, c.sct, c.fallen,
                                                             weights, speed_coeff)))(
        bounds, curves)
    return curves, metrics


_probes_pooled_jit = jax.jit(_probes_pooled_fn,
                             static_argnames=("normalization", "speed_coeff", "n_devices"))


def evaluate_bounds_at_states(params: ModelParams, bounds, states, alpha_des, terrain,
                              weights=None, active=None, *, kp_base=RAMPED_KP_SI,
                              kd_base=RAMPED_KD_SI, normalization: str = "thesis_3g",
                              speed_coeff: float = SPEED_RANGE_COEFF) -> tuple[Curve, Metric]:
    """Curves and metrics of B bound sets at each of N states, one pooled call of N x B x W
    steps over every local device (:func:`compassgait.batch.pooled_steps`).

    bounds [N, B, 6], states [N, 4] (SI), active [N] bool (default all; states with False
    are not stepped and their rows are unspecified: mask them). Returns (Curve [N, B, W],
    Metric [N, B]); ``evaluate_bounds(..., pooled=True)`` is the N = 1 case.
    """
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    bounds = jnp.asarray(bounds, jnp.float64)
    states = jnp.asarray(states, jnp.float64)
    if bounds.ndim != 3 or bounds.shape[2] != NUM_BOUNDS:
        raise ValueError(f"bounds: expected [N, B, 6], got shape {bounds.shape}")
    if states.shape != (bounds.shape[0], 4):
        raise ValueError(f"states: expected [N, 4] = [{bounds.shape[0]}, 4] (one per bounds "
                         f"row), got shape {states.shape}")
    n = bounds.shape[0]
    active = jnp.ones((n,), bool) if active is None else jnp.asarray(active, bool)
    if active.shape != (n,):
        raise ValueError(f"active: expected bool [N] = [{n}], got shape {active.shape}")
    sct_mass_kg(params, normalization)
    return _probes_pooled_jit(params, bounds, states, active, jnp.asarray(alpha_des),
                              jnp.asarray(terrain, jnp.float64), jnp.asarray(weights),
                              jnp.asarray(kp_base), jnp.asarray(kd_base), normalization,
                              float(speed_coeff), len(jax.devices()))


def evaluate_bounds(params: ModelParams, bounds, x, alpha_des, terrain, weights=None, *,
                    kp_base=RAMPED_KP_SI, kd_base=RAMPED_KD_SI,
                    normalization: str = "thesis_3g",
                    speed_coeff: float = SPEED_RANGE_COEFF,
                    pooled: bool = False) -> tuple[Curve, Metric]:
    """Curves and metrics of B bound sets [B, 6] in one call of B x W steps.

    ``pooled=False`` (default): one ``vmap`` of the step, which waits for its slowest step.
    ``pooled=True``: the steps go through the lane pool over every local device
    (:func:`compassgait.batch.pooled_steps`), several times faster when swing times differ;
    the same per-step arithmetic, fused differently by XLA (metrics agree to ~1e-15, tested).
    """
    weights = curve_weights() if weights is None else np.asarray(weights, np.float64)
    bounds = jnp.asarray(bounds, jnp.float64)
    if bounds.ndim != 2 or bounds.shape[1] != NUM_BOUNDS:
        raise ValueError(f"bounds: expected [B, 6], got shape {bounds.shape}")
    if pooled:
        out = evaluate_bounds_at_states(params, bounds[None], jnp.asarray(x)[None], alpha_des,
                                        terrain, weights, None, kp_base=kp_base,
                                        kd_base=kd_base, normalization=normalization,
                                        speed_coeff=speed_coeff)
        return jax.tree_util.tree_map(lambda a: a[0], out)
    sct_mass_kg(params, normalization)
    args = (params, bounds, jnp.asarray(x, jnp.float64), jnp.asarray(alpha_des),
            jnp.asarray(terrain, jnp.float64), jnp.asarray(weights),
            jnp.asarray(kp_base), jnp.asarray(kd_base))
    return _probe_jit(*args, normalization, float(speed_coeff))


__all__ = ["Curve", "curve_points", "evaluate_bounds", "evaluate_bounds_at_states",
           "heuristic_curves", "smooth_crossing", "tradeoff_curve_unchecked"]
