"""Push-off and heel strike by conservation laws, at non-degenerate masses and impulse > 0.

Oracle: point positions written out by hand in tests/oracles.py and differentiated with
``jax.jvp`` (not the library's ``point_jacobians``). The push-off is an impulse at the trailing
foot, the strike one at the leading foot, and the hip is a frictionless pin, so:
- push-off: angular momentum about the trailing foot, the swing leg's about the hip (and,
  the impulse being along the trailing leg, the trailing leg's about the hip) are conserved;
  linear momentum changes by P along the trailing leg;
- strike: angular momentum about the leading foot, and the trailing leg's about the hip, are
  conserved; the leading foot ends at rest;
- the leg swap relabels the same configuration and point velocities.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import ModelParams, impact, joint_state, thesis
from tests import oracles

# Identities of O(1-10) kg m^2/s quantities through two 4x4 SPD solves: float64 rounding.
# Measured <= 4e-15 (issue 15); 1e-12 leaves margin while any wrong mass, lever arm or
# impulse direction changes them at O(0.1-1).
MOMENTUM_TOL = 1e-12
PARAMS = [(5.0, 10.0, 0.3), (1.0, 7.0, 0.8), (3.0, 1.0, 0.2)]
STATES = [(0.0, 0.46, -70.0, 0.0), (0.03, 0.35, -50.0, 12.0), (-0.04, 0.6, -95.0, -8.0)]


@jax.jit
def _impact(params, q, impulse):
    return impact(params, q, impulse)


def _momenta(m, mh, b, g, v):
    """(about trailing foot, swing leg about hip, about leading foot, trailing leg about hip)."""
    pos = oracles.floating_points(1.0, b, g)
    h = jax.jit(oracles.angular_momentum, static_argnames="which")
    return (h(m, mh, 1.0, b, g, v, g[:2]),
            h(m, mh, 1.0, b, g, v, pos[1], which=(2,)),
            h(m, mh, 1.0, b, g, v, pos[3]),
            h(m, mh, 1.0, b, g, v, pos[1], which=(0,)))


@pytest.mark.parametrize("m,mh,b", PARAMS)
@pytest.mark.parametrize("state", STATES)
def test_pushoff_and_strike_conservation_laws(m, mh, b, state):
    params = ModelParams(leg_mass=m, hip_mass=mh, leg_com=b)
    q = jnp.asarray(joint_state(params, thesis.state_si(state)))
    impulse = 2.5
    res = _impact(params, q, impulse)
    g = jnp.array([0.0, 0.0, q[0], q[1]])
    v0 = jnp.array([0.0, 0.0, q[2], q[3]])
    v1, v2 = res.q_pre_strike_rates, res.q_post_strike_rates
    h0, h1, h2 = (np.asarray(_momenta(m, mh, b, g, v)) for v in (v0, v1, v2))
    assert abs(h1[0] - h0[0]) < MOMENTUM_TOL  # whole body about the trailing foot (push-off)
    assert abs(h1[1] - h0[1]) < MOMENTUM_TOL  # swing leg about the hip (push-off)
    assert abs(h2[2] - h1[2]) < MOMENTUM_TOL  # whole body about the leading foot (strike)
    assert abs(h2[3] - h1[3]) < MOMENTUM_TOL  # trailing leg about the hip (strike)
    # The push-off impulse runs along the trailing leg, through the hip, so it does not change
    # the trailing leg's angular momentum about the hip either (catches a wrong direction) ...
    assert abs(h1[3] - h0[3]) < MOMENTUM_TOL
    # ... but it really acts: the momentum about the leading foot changes at O(1).
    assert abs(h1[2] - h0[2]) > 0.1

    _, vel0 = oracles.point_velocities(1.0, b, g, v0)
    _, vel1 = oracles.point_velocities(1.0, b, g, v1)
    _, vel2 = oracles.point_velocities(1.0, b, g, v2)
    mm = oracles.masses(m, mh)[:, None]
    dp = np.asarray(jnp.sum(mm * (vel1[:3] - vel0[:3]), axis=0))
    np.testing.assert_allclose(dp, impulse * np.array([np.cos(q[0]), np.sin(q[0])]),
                               atol=MOMENTUM_TOL)
    np.testing.assert_allclose(np.asarray(vel2[3]), 0.0, atol=MOMENTUM_TOL)  # lead foot at rest
    assert float(res.impulse_energy) > 0 and float(res.collision_loss) > 0

    # Leg swap: q_post, placed with its stance foot at the old leading foot, must describe the
    # same points (stance and swing masses exchanged) with the same post-strike velocities.
    pos2 = oracles.floating_points(1.0, b, g)
    qp = res.q_post
    g_new = jnp.concatenate([pos2[3], qp[:2]])
    pos_new, vel_new = oracles.point_velocities(1.0, b, g_new,
                                                jnp.array([0.0, 0.0, qp[2], qp[3]]))
    # new stance mass = old swing mass, hip, new swing mass = old stance mass
    order = np.array([2, 1, 0])
    np.testing.assert_allclose(np.asarray(pos_new[:3]), np.asarray(pos2[order]), atol=1e-12)
    np.testing.assert_allclose(np.asarray(pos_new[3]), np.asarray(g[:2]),
                               atol=1e-12)  # new swing foot = old trailing foot
    np.testing.assert_allclose(np.asarray(vel_new[:3]), np.asarray(vel2[order]),
                               atol=MOMENTUM_TOL)
