"""Push-off impulse and plastic heel strike, then the leg swap (thesis Eq. 2.15-2.21).

Both are computed on the floating-base model: generalized coordinates
(x_f, y_f, theta1, theta2) with (x_f, y_f) the trailing (old stance) foot and three point
masses (stance-leg mass, hip, swing-leg mass). The push-off is an impulse of magnitude P at the
trailing foot along the trailing leg (foot -> hip) with both feet free; the heel strike is a
perfectly plastic impulse at the leading foot that brings it to rest, the trailing foot being
free (it leaves the ground). Point masses carry no rotational inertia.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from compassgait.model.appendix import (
    IMPACT_INERTIA,
    octave_swap_angles,
    rad_deg_rad,
    swing_com_unparenthesised,
    swing_com_velocity_slip,
)
from compassgait.model.kinematics import TWO_PI, swing_foot_position, unit
from compassgait.model.params import ModelParams


class ImpactResult(eqx.Module):
    """Outcome of push-off + heel strike + leg swap.

    q_post [4]: joint state after the swap (leading leg now stance).
    impulse_energy: kinetic energy added by the push-off [J] (>= 0 for P >= 0).
    collision_loss: kinetic energy removed by the heel strike [J] (>= 0).
    q_pre_strike_rates [4]: floating-base velocities after push-off, before the strike
        (x_f_dot, y_f_dot, theta1_dot, theta2_dot), in the pre-impact coordinates.
    q_post_strike_rates [4]: floating-base velocities right after the strike, pre-swap.
    """

    q_post: jnp.ndarray
    impulse_energy: jnp.ndarray
    collision_loss: jnp.ndarray
    q_pre_strike_rates: jnp.ndarray
    q_post_strike_rates: jnp.ndarray


def solve_spd(a, b):
    """Solve a x = b for a small symmetric positive-definite a [n, n] (b [n] or [n, m]).

    Unrolled Cholesky with elementwise operations only. The impact's systems are 4x4 and
    2x2; ``jnp.linalg.solve`` would call batched LAPACK, whose parallel batch map in jaxlib
    0.10 was seen to deadlock intermittently on large vmapped batches (docs/performance.md).
    """
    n = a.shape[-1]
    low = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            acc = a[i, j] - sum(low[i][k] * low[j][k] for k in range(j))
            low[i][j] = jnp.sqrt(acc) if i == j else acc / low[j][j]
    vec = b.ndim == 1
    cols = b[:, None] if vec else b
    y = []
    for i in range(n):
        y.append((cols[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    out = jnp.stack(x)
    return out[:, 0] if vec else out


def _mm(a, b):
    """Small matrix product as an explicit elementwise sum (a [n, m], b [m] or [m, p]).

    Written without dot_general so that batched (vmapped) impacts do not go through a BLAS
    kernel whose blocking, and hence rounding, depends on batch shape and thread count:
    results are bit-identical however a batch is split across devices.
    """
    if b.ndim == 1:
        return jnp.sum(a * b[None, :], axis=-1)
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def _quad(v, m):
    return jnp.sum(v * _mm(m, v))


def _perp(v):
    return jnp.stack([-v[..., 1], v[..., 0]], axis=-1)


def point_jacobians(params: ModelParams, q):
    """Jacobians [4 points, 2, 4] of (stance mass, hip, swing mass, leading foot) with respect
    to the floating-base rates (x_f_dot, y_f_dot, theta1_dot, theta2_dot)."""
    L, b = params.leg_length, params.leg_com
    e1p = _perp(unit(q[0]))
    e2p = _perp(unit(q[0] + q[1]))
    eye = jnp.eye(2)
    zero = jnp.zeros(2)

    def jac(col_th1, col_th2):
        return jnp.concatenate([eye, col_th1[:, None], col_th2[:, None]], axis=1)

    j_stance = jac((L - b) * e1p, zero)
    j_hip = jac(L * e1p, zero)
    j_swing = jac(L * e1p + b * e2p, b * e2p)
    j_lead = jac(L * e1p + L * e2p, L * e2p)
    return jnp.stack([j_stance, j_hip, j_swing, j_lead])


def floating_mass_matrix(params: ModelParams, q):
    """Floating-base mass matrix [4, 4] and the leading-foot Jacobian [2, 4]."""
    jacs = point_jacobians(params, q)
    masses = jnp.stack([params.leg_mass, params.hip_mass, params.leg_mass])
    mass_matrix = sum(masses[p] * _mm(jacs[p].T, jacs[p]) for p in range(3))
    return mass_matrix, jacs[3]


def impact(params: ModelParams, q, impulse):
    """Push-off impulse [N·s] then plastic heel strike then leg swap.

    Args:
        q: pre-impact joint state [4] (trailing leg stance, its foot at rest).
        impulse: push-off magnitude P [N·s], along the trailing leg, foot -> hip.
    Returns:
        :class:`ImpactResult`; ``q_post`` = (theta1 + theta2 + pi, -theta2 (mod 2 pi),
        absolute rate of the old swing leg, omega_old_stance - omega_old_swing).

    ``params.mechanics`` switches (see :mod:`compassgait.model.appendix`): ``push_off_frame``
    (impulse at (-X2, X1) towards the hip), ``impact_inertia`` (1e-4 kg m^2 per leg body),
    ``impact_units`` (rates already in rad/s converted from degrees again), ``swap_rate`` (new
    interleg rate = old stance rate) and ``octave_kinematics`` (the appendix's degree round
    trips in the swap). Variant ``"goa_ga"``: the swing leg's pre-push-off velocity is the GA
    section's unparenthesised ``SwLCG_velocity`` (``appendix.swing_com_velocity_slip``, in
    proportion to the pre-impact theta2_dot), in the push-off's momentum balance and in its
    initial kinetic energy.
    """
    mech = params.mechanics
    mass_matrix, j_lead = floating_mass_matrix(params, q)
    v0 = jnp.stack([0.0 * q[2], 0.0 * q[2], q[2], q[3]])
    if mech.impact_inertia:
        # Rotational inertia J of the stance leg (rate theta1_dot) and the swing leg (rate
        # theta1_dot + theta2_dot); the hip body's rotation is decoupled (its impulses act at
        # its centre) and stays 0.
        inertia = IMPACT_INERTIA
        e1 = jnp.array([0.0, 0.0, 1.0, 0.0])
        e12 = jnp.array([0.0, 0.0, 1.0, 1.0])
        m_imp = (mass_matrix + inertia * e1[:, None] * e1[None, :]
                 + inertia * e12[:, None] * e12[None, :])
        scale = jnp.pi / 180 if mech.impact_units else 1.0

        def momentum(v, stance_scale, swing_scale):
            w_st = v[2] * stance_scale
            w_sw = (v[2] + v[3]) * swing_scale
            p = _mm(mass_matrix, v) + inertia * (e1 * w_st + e12 * w_sw)
            ke = 0.5 * _quad(v, mass_matrix) + 0.5 * inertia * (w_st**2 + w_sw**2)
            return p, ke

        p0, ke0 = momentum(v0, 1.0, scale)
    else:
        m_imp = mass_matrix
        ke0 = 0.5 * _quad(v0, mass_matrix)
    slip = None
    if swing_com_unparenthesised(mech):
        # ImpulseComputationEOM takes the swing leg's pre-push-off velocity from the GA
        # section's SwLCG_velocity, off the true one by `delta`: its momentum m J_swing^T delta
        # enters the push-off's balance and its kinetic energy KE1
        delta = swing_com_velocity_slip(params, q)
        j_swing = point_jacobians(params, q)[2]
        v_swing = _mm(j_swing, v0)
        slip = params.leg_mass * _mm(j_swing.T, delta)
        ke0 = ke0 + 0.5 * params.leg_mass * (jnp.sum((v_swing + delta)**2)
                                             - jnp.sum(v_swing**2))
    if mech.push_off_frame:
        # The appendix applies the impulse at IC_StLeg_position = (-X2, X1), a point of the
        # stance-leg body in this (trailing-foot) frame, along the line to the hip.
        foot = swing_foot_position(params, q)
        point = -foot
        hip = params.leg_length * unit(q[0])
        arm = hip - point
        direction = arm / jnp.sqrt(jnp.sum(arm**2))
        force = impulse * direction
        gen_impulse = jnp.concatenate([force, jnp.stack([jnp.sum(_perp(point) * force),
                                                         0.0 * force[0]])])
    else:
        # Push-off at the trailing foot (generalized force = J_trail^T F, J_trail = [I 0]).
        force = impulse * unit(q[0])
        gen_impulse = jnp.concatenate([force, jnp.zeros(2)])
    if slip is not None:
        gen_impulse = gen_impulse + slip
    if mech.impact_inertia:
        v1 = solve_spd(m_imp, p0 + gen_impulse)
    else:
        v1 = v0 + solve_spd(mass_matrix, gen_impulse)
    ke1 = 0.5 * _quad(v1, m_imp)
    # Plastic strike: v2 = v1 - M^-1 J^T (J M^-1 J^T)^-1 J v1, so that J v2 = 0.
    if mech.impact_inertia and mech.impact_units:
        p1, _ = momentum(v1, scale, scale)
        v1 = solve_spd(m_imp, p1)
    minv_jt = solve_spd(m_imp, j_lead.T)
    lam = solve_spd(_mm(j_lead, minv_jt), _mm(j_lead, v1))
    v2 = v1 - _mm(minv_jt, lam)
    ke2 = 0.5 * _quad(v2, m_imp)
    if mech.octave_kinematics:
        theta1_new, theta2_new = octave_swap_angles(q)
        w_stance_new = rad_deg_rad(v2[2] + v2[3])
        w_old_stance = rad_deg_rad(v2[2])
    else:
        theta1_new = jnp.mod(q[0] + q[1] + jnp.pi, TWO_PI)
        theta2_new = jnp.mod(-q[1], TWO_PI)
        w_stance_new = v2[2] + v2[3]
        w_old_stance = v2[2]
    w_inter_new = w_old_stance if mech.swap_rate else -v2[3]
    q_post = jnp.stack([theta1_new, theta2_new, w_stance_new, w_inter_new])
    return ImpactResult(q_post=q_post, impulse_energy=ke1 - ke0, collision_loss=ke1 - ke2,
                        q_pre_strike_rates=v1, q_post_strike_rates=v2)


__all__ = ["ImpactResult", "floating_mass_matrix", "impact", "point_jacobians", "solve_spd"]
