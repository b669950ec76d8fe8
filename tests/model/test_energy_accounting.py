"""Energy bookkeeping against mechanics (hip work feeds SCT, the GA cost and Eq. 6.1).

Oracles: the mechanical energy of hand-written point-mass positions differentiated with
``jax.jvp`` (tests/oracles.py, no library energy/Jacobian code), the PD torque re-implemented
in NumPy, and the work-energy theorem for an impulse (work = impulse x mean velocity of its
point of application).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, impact, joint_state, step, step_trajectory, thesis
from tests import oracles

M, MH, B = 3.0, 1.0, 0.2  # non-degenerate masses / CoM (a swapped field changes every energy)
X0 = thesis.state_si(thesis.TABLE_6_1["state"])


def _action():
    return Action.ramped(27.5 * thesis.DEG, 3.558, 1.366, 1.08)


def _trajectory(params, action, height, n):
    tr = step_trajectory(params, X0, action, height, n_updates=n)
    active = np.asarray(tr.active)
    q = np.concatenate([np.asarray(tr.q_post)[None], np.asarray(tr.q)[active]])
    return tr, q


def _torques(action, q):
    """Torque held over each update, from the state at its start (zero-order hold)."""
    a = np.asarray(action.alpha_des)
    kp, kd, bnd = (np.asarray(v) for v in (action.kp, action.kd, action.sector_bounds))
    return np.array([oracles.pd_torque(a, kp, kd, bnd, s[1] - np.pi, s[3]) for s in q[:-1]])


_ENERGY = jax.jit(oracles.energy)


def _energy(params, q):
    return float(_ENERGY(M, MH, 1.0, B, 9.81, params.slope, jnp.asarray(q)))


@pytest.mark.parametrize("dt,n,tol", [
    # RK4 with the torque held over each update: power tau * theta2_dot integrates exactly to
    # tau * dtheta2, so the only error is RK4's local O(dt^5) truncation summed over the swing
    # (global O(dt^4)). Measured here 4.3e-8 J at dt = 1e-3 and 2.1e-12 J at dt = 1e-4 (ratio
    # 2e4 ~ 10^4: fourth order, so it is truncation, not a modelling error); bounds are 10x
    # those. A dropped or sign-flipped work term would miss by >= 0.07 J.
    (1e-3, 1500, 4e-7),
    (1e-4, 15000, 2e-11),
])
def test_rk4_energy_change_equals_signed_hip_work(dt, n, tol):
    params = ModelParams(leg_mass=M, hip_mass=MH, leg_com=B, slope=0.02, integrator="rk4",
                         dt=dt, max_step_time=1.5)
    action = _action()
    tr, q = _trajectory(params, action, 0.0, n)
    assert bool(tr.crossed) and len(q) > 100
    tau = _torques(action, q)
    signed_work = float(np.sum(tau * np.diff(q[:, 1])))
    d_energy = _energy(params, q[-1]) - _energy(params, q[0])
    # The controller does real work (|work| sum ~ J), and the signed sum is far from 0, so a
    # dropped or sign-flipped work term would miss by >> tol.
    assert float(np.sum(np.abs(tau * np.diff(q[:, 1])))) > 1.0 and abs(signed_work) > 0.03
    print(f"dt={dt}: |dE - W| = {abs(d_energy - signed_work):.3g} J, W = {signed_work:.4g} J")
    assert abs(d_energy - signed_work) < tol


def test_reported_energy_is_impulse_energy_plus_abs_hip_work():
    # Default integrator (semi-implicit Euler), thesis masses and a non-degenerate variant.
    for params in (ModelParams(max_step_time=1.5),
                   ModelParams(leg_mass=M, hip_mass=MH, leg_com=B, max_step_time=1.5)):
        action = _action()
        heights = np.array([0.01, 0.0, -0.01])
        out = step(params, X0, action, heights)
        for k, h in enumerate(heights):
            assert not bool(out.fallen[k])
            n = int(out.crossing_updates[k])
            tr, q = _trajectory(params, action, h, params.max_updates)
            assert len(q) == n + 1  # the trajectory stops at the same crossing sample
            tau = _torques(action, q)
            abs_work = float(np.sum(np.abs(tau * np.diff(q[:, 1]))))
            # Same sum of n products in a different order: rounding ~1e-13 on ~10 J.
            assert float(out.energy[k]) - float(out.impulse_energy) == pytest.approx(
                abs_work, abs=1e-9)
            assert abs_work > 1.0


@pytest.mark.parametrize("m,mh,b", [(2.0, 2.0, 0.5), (5.0, 10.0, 0.3), (1.0, 7.0, 0.8)])
@pytest.mark.parametrize("impulse", [0.7, 3.5])
def test_pushoff_energy_is_impulse_times_mean_foot_velocity(m, mh, b, impulse):
    params = ModelParams(leg_mass=m, hip_mass=mh, leg_com=b)
    q = np.asarray(joint_state(params, np.array([0.01, 0.45, -65 * thesis.DEG, 8 * thesis.DEG])))
    res = _impact(params, jnp.asarray(q), impulse)
    # Independent velocity after the push-off: v1 = v0 + M^-1 J_foot^T P u, with M built from
    # jacfwd of hand-written positions. The foot starts at rest, so its mean velocity during
    # the (constant-force) impulse is half its final velocity.
    g = jnp.array([0.0, 0.0, q[0], q[1]])
    mass, _ = jax.jit(oracles.mass_matrix)(m, mh, 1.0, b, g)
    u = np.array([np.cos(q[0]), np.sin(q[0])])
    v0 = np.array([0.0, 0.0, q[2], q[3]])
    v1 = v0 + np.linalg.solve(np.asarray(mass), np.concatenate([impulse * u, [0.0, 0.0]]))
    # 4x4 SPD solves of O(1-10) numbers: rounding ~1e-14; 1e-11 margin.
    np.testing.assert_allclose(np.asarray(res.q_pre_strike_rates), v1, atol=1e-11, rtol=0)
    mean_foot_velocity = 0.5 * (v0[:2] + v1[:2])
    work = impulse * float(u @ mean_foot_velocity)
    assert work > 0
    assert float(res.impulse_energy) == pytest.approx(work, abs=1e-11)
    ke = jax.jit(oracles.kinetic_energy)
    ke0, ke1 = ke(m, mh, 1.0, b, g, jnp.asarray(v0)), ke(m, mh, 1.0, b, g, jnp.asarray(v1))
    assert float(res.impulse_energy) == pytest.approx(float(ke1 - ke0), abs=1e-11)


@jax.jit
def _impact(params, q, impulse):
    return impact(params, q, impulse)
