"""Independent mechanics oracles for the model tests (no compassgait model code used).

Everything here is rebuilt from first principles: point positions written out by hand, their
velocities obtained by differentiating the positions with ``jax.jvp`` / ``jax.jacfwd`` (never
the library's own Jacobians, mass matrices or energy functions), and Drake's closed-form model
rebuilt from the formulas quoted in ``tests/data/drake_compass_gait.json`` (``convention``).

Thesis coordinates (see ``compassgait/model/kinematics.py``): ramp frame, stance foot at the
origin, theta1 the stance-leg angle from +x, theta2 the swing leg relative to the stance leg.
Leg mass ``m`` at ``b`` from the hip, hip mass ``mh``, legs of length ``L``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _u(a):
    return jnp.stack([jnp.cos(a), jnp.sin(a)])


def floating_points(L, b, g):
    """Positions [4, 2] of (stance mass, hip, swing mass, swing foot) for floating-base
    coordinates g = (x_foot, y_foot, theta1, theta2) (ramp frame)."""
    foot = g[:2]
    e1, e2 = _u(g[2]), _u(g[2] + g[3])
    hip = foot + L * e1
    return jnp.stack([foot + (L - b) * e1, hip, hip + b * e2, hip + L * e2])


def point_velocities(L, b, g, gdot):
    """(positions [4, 2], velocities [4, 2]) by forward-mode differentiation of the positions."""
    return jax.jvp(lambda gg: floating_points(L, b, gg), (jnp.asarray(g),), (jnp.asarray(gdot),))


def masses(m, mh):
    return jnp.array([m, mh, m])


def cross2(r, v):
    return r[..., 0] * v[..., 1] - r[..., 1] * v[..., 0]


def angular_momentum(m, mh, L, b, g, gdot, about, which=(0, 1, 2)):
    """Angular momentum [kg m^2/s] of the point masses ``which`` about the point ``about``."""
    pos, vel = point_velocities(L, b, g, gdot)
    mm = masses(m, mh)
    idx = np.asarray(which)
    return jnp.sum(mm[idx] * cross2(pos[idx] - about, vel[idx]))


def kinetic_energy(m, mh, L, b, g, gdot):
    _, vel = point_velocities(L, b, g, gdot)
    return 0.5 * jnp.sum(masses(m, mh) * jnp.sum(vel[:3] ** 2, axis=-1))


def mass_matrix(m, mh, L, b, g):
    """Floating-base mass matrix [4, 4] = sum_i m_i J_i^T J_i with J_i = jacfwd(position_i)."""
    jac = jax.jacfwd(lambda gg: floating_points(L, b, gg))(jnp.asarray(g))  # [4, 2, 4]
    mm = masses(m, mh)
    return sum(mm[i] * jac[i].T @ jac[i] for i in range(3)), jac


def energy(m, mh, L, b, grav, slope, q):
    """Total mechanical energy [J] of thesis joint state q [4] (stance foot fixed at 0);
    gravity along the world vertical, the ramp frame rotated by ``slope`` (downhill +x)."""
    g = jnp.array([0.0, 0.0, q[0], q[1]])
    gdot = jnp.array([0.0, 0.0, q[2], q[3]])
    pos, _ = point_velocities(L, b, g, gdot)
    world_y = -jnp.sin(slope) * pos[:3, 0] + jnp.cos(slope) * pos[:3, 1]
    return kinetic_energy(m, mh, L, b, g, gdot) + grav * jnp.sum(masses(m, mh) * world_y)


def pd_torque(alpha_des, kp, kd, bounds, alpha, alpha_dot):
    """The gain-scheduled PD torque re-implemented in NumPy: sector k = #(bounds < r)."""
    k = int(np.sum(np.asarray(bounds) < alpha / alpha_des))
    return kp[k] * (alpha_des - alpha) - kd[k] * alpha_dot


# --- Drake's CompassGait, rebuilt from the data file's formulas -------------------------------

def drake_accel(m, mh, L, b, grav, x, u):
    """Drake [stance_ddot, swing_ddot] from M qdd + bias = B u (formulas in the data file's
    ``convention.dynamics``; x = [st, sw, std, swd] absolute angles from the world vertical)."""
    st, sw, std, swd = x
    a = L - b
    c = np.cos(sw - st)
    M = np.array([[mh * L**2 + m * (L**2 + a**2), -m * L * b * c], [-m * L * b * c, m * b**2]])
    bias = np.array([-m * L * b * swd**2 * np.sin(st - sw) - (mh * L + m * (a + L)) * grav
                     * np.sin(st),
                     m * L * b * std**2 * np.sin(st - sw) + m * b * grav * np.sin(sw)])
    return np.linalg.solve(M, np.array([-1.0, 1.0]) * u - bias)


def _drake_points(L, b, g):
    """Drake's positions (x forward, z up) of (stance mass, hip, swing mass, swing toe) for
    floating coordinates g = (x_toe, z_toe, st, sw), per ``convention.angle_sign``."""
    toe = g[:2]
    d_st = jnp.stack([jnp.sin(g[2]), jnp.cos(g[2])])
    d_sw = jnp.stack([jnp.sin(g[3]), jnp.cos(g[3])])
    hip = toe + L * d_st
    return jnp.stack([toe + (L - b) * d_st, hip, hip - b * d_sw, hip - L * d_sw])


def drake_reset(m, mh, L, b, x):
    """Drake's CollisionDynamics as described in ``convention.reset``: plastic impact at the
    swing toe on the floating-base model (only the new contact constrained), then the leg swap.
    Built with our own jacfwd of Drake's positions (no thesis-coordinate code involved)."""
    st, sw, std, swd = (float(v) for v in x)
    g = jnp.array([0.0, 0.0, st, sw])
    jac = jax.jacfwd(lambda gg: _drake_points(L, b, gg))(g)
    mm = np.array([m, mh, m])
    M = sum(mm[i] * np.asarray(jac[i]).T @ np.asarray(jac[i]) for i in range(3))
    J = np.asarray(jac[3])
    v = np.array([0.0, 0.0, std, swd])
    minv_jt = np.linalg.solve(M, J.T)
    v_post = v - minv_jt @ np.linalg.solve(J @ minv_jt, J @ v)
    return np.array([sw, st, v_post[3], v_post[2]])
