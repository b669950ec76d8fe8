"""Continuous swing dynamics (thesis Eq. 2.1-2.13, with the phi1 correction of Eq. 2.13)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from compassgait.model.fastmath import sincos
from compassgait.model.params import ModelParams, lumped


class Trig(eqx.Module):
    """cos/sin of theta1, theta2 and theta1 + theta2 (computed from 4 transcendental calls)."""

    c1: jnp.ndarray
    s1: jnp.ndarray
    c2: jnp.ndarray
    s2: jnp.ndarray
    c12: jnp.ndarray
    s12: jnp.ndarray


def trig(q) -> Trig:
    """Trigonometric terms of joint state q [4] (angle-addition for theta1 + theta2).

    Uses :func:`compassgait.model.fastmath.sincos` so the swing update vectorises.
    """
    s1, c1 = sincos(q[0])
    s2, c2 = sincos(q[1])
    return Trig(c1=c1, s1=s1, c2=c2, s2=s2, c12=c1 * c2 - s1 * s2, s12=s1 * c2 + c1 * s2)


def dynamics_from_trig(params: ModelParams, t: Trig, rates, tau):
    """:func:`dynamics` with precomputed trigonometric terms (the swing loop's hot path)."""
    lp = lumped(params)
    m1 = m2 = lp.m1
    l1, lc1, lc2, i1 = lp.l1, lp.lc1, lp.lc2, lp.inertia
    i2 = i1
    g = params.gravity
    w1, w2 = rates[0], rates[1]
    cg, sg = jnp.cos(params.slope), jnp.sin(params.slope)
    # Gravity acts along the world vertical; coordinates are in the ramp frame:
    # cos(theta1 - slope) and cos(theta1 + theta2 - slope).
    cos1w = t.c1 * cg + t.s1 * sg
    cos12w = t.c12 * cg + t.s12 * sg
    d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * t.c2) + i1 + i2
    d12 = m2 * (lc2**2 + l1 * lc2 * t.c2) + i2
    d22 = m2 * lc2**2 + i2
    h1 = -m2 * l1 * lc2 * t.s2 * w2**2 - 2 * m2 * l1 * lc2 * t.s2 * w2 * w1
    h2 = m2 * l1 * lc2 * t.s2 * w1**2
    phi1 = (m1 * lc1 + m2 * l1) * g * cos1w + m2 * lc2 * g * cos12w
    phi2 = m2 * lc2 * g * cos12w
    acc2 = (d11 * (tau - h2 - phi2) + d12 * (h1 + phi1)) / (d11 * d22 - d12**2)
    acc1 = -(d12 * acc2 + h1 + phi1) / d11
    return jnp.stack([acc1, acc2])


def dynamics(params: ModelParams, q, tau):
    """Angular accelerations [theta1_ddot, theta2_ddot] [2] for joint state q [4] and hip torque
    tau [N·m] (acting on theta2, positive opens the interleg angle).

    Gravity terms use theta1 - slope: coordinates are in the ramp frame.
    """
    q = jnp.asarray(q)
    return dynamics_from_trig(params, trig(q), q[2:], tau)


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


__all__ = ["Trig", "dynamics", "dynamics_from_trig", "mechanical_energy", "trig"]
