"""Continuous swing dynamics (thesis Eq. 2.1-2.13, with the phi1 correction of Eq. 2.13)."""

from __future__ import annotations

import jax.numpy as jnp

from compassgait.model.params import ModelParams, lumped


def dynamics(params: ModelParams, q, tau):
    """Angular accelerations [theta1_ddot, theta2_ddot] [2] for joint state q [4] and hip torque
    tau [N·m] (acting on theta2, positive opens the interleg angle).

    Gravity terms use theta1 - slope: coordinates are in the ramp frame.
    """
    lp = lumped(params)
    m1 = m2 = lp.m1
    l1, lc1, lc2, i1 = lp.l1, lp.lc1, lp.lc2, lp.inertia
    i2 = i1
    g = params.gravity
    th1, th2, w1, w2 = q[0], q[1], q[2], q[3]
    th1_world = th1 - params.slope
    c2, s2 = jnp.cos(th2), jnp.sin(th2)
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + i1 + i2
    d12 = m2 * (lc2**2 + l1 * lc2 * c2) + i2
    d22 = m2 * lc2**2 + i2
    h1 = -m2 * l1 * lc2 * s2 * w2**2 - 2 * m2 * l1 * lc2 * s2 * w2 * w1
    h2 = m2 * l1 * lc2 * s2 * w1**2
    cos12 = jnp.cos(th1_world + th2)
    phi1 = (m1 * lc1 + m2 * l1) * g * jnp.cos(th1_world) + m2 * lc2 * g * cos12
    phi2 = m2 * lc2 * g * cos12
    acc2 = (d11 * (tau - h2 - phi2) + d12 * (h1 + phi1)) / (d11 * d22 - d12**2)
    acc1 = -(d12 * acc2 + h1 + phi1) / d11
    return jnp.stack([acc1, acc2])


def mechanical_energy(params: ModelParams, q):
    """(kinetic, potential) energy [J] of joint state q [4]; potential with the stance foot at 0
    height (gravity along the world vertical)."""
    lp = lumped(params)
    m1 = m2 = lp.m1
    l1, lc1, lc2, inertia = lp.l1, lp.lc1, lp.lc2, lp.inertia
    th1, th2, w1, w2 = q[0], q[1], q[2], q[3]
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * jnp.cos(th2)) + 2 * inertia
    d12 = m2 * (lc2**2 + l1 * lc2 * jnp.cos(th2)) + inertia
    d22 = m2 * lc2**2 + inertia
    ke = 0.5 * (d11 * w1**2 + 2 * d12 * w1 * w2 + d22 * w2**2)
    th1w = th1 - params.slope
    pe = params.gravity * ((m1 * lc1 + m2 * l1) * jnp.sin(th1w) + m2 * lc2 * jnp.sin(th1w + th2))
    return ke, pe
