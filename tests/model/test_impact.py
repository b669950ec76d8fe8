import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import ModelParams, impact, joint_state
from compassgait.model.impact import floating_mass_matrix, point_jacobians
from compassgait.model.kinematics import unit
from compassgait.model.params import stack_params
from tests.refdata import angle_diff, drake, drake_to_thesis

# Same closed-form impact map in float64: agreement at rounding level; 1e-9 per the issue.
DRAKE_TOL = 1e-9
# Momentum identities hold to float64 rounding of a 4x4 solve on O(1) numbers.
MOMENTUM_TOL = 1e-12


def _point_velocities(params, q, rates):
    jacs = point_jacobians(params, q)
    return jnp.einsum("pij,j->pi", jacs, rates)


def test_heel_strike_matches_drake_every_record():
    params = ModelParams()
    samples = drake()["heel_strike_reset"]["samples"]
    assert len(samples) >= 5
    for s in samples:
        res = impact(params, drake_to_thesis(s["pre_impact"]), 0.0)
        ref = drake_to_thesis(s["post_impact"])
        got = np.asarray(res.q_post)
        assert np.all(angle_diff(got[:2], ref[:2]) < DRAKE_TOL)
        np.testing.assert_allclose(got[2:], ref[2:], atol=DRAKE_TOL, rtol=0)


def _angular_momentum(params, q, rates, about):
    """Angular momentum of the three point masses about point ``about`` (stance-foot frame)."""
    L, b = params.leg_length, params.leg_com
    e1, e2 = unit(q[0]), unit(q[0] + q[1])
    pos = jnp.stack([(L - b) * e1, L * e1, L * e1 + b * e2])
    vel = _point_velocities(params, q, rates)[:3]
    masses = jnp.array([params.leg_mass, params.hip_mass, params.leg_mass])
    r = pos - about
    return jnp.sum(masses * (r[:, 0] * vel[:, 1] - r[:, 1] * vel[:, 0]))


@pytest.mark.parametrize("x", [(0.0, 0.46, -1.2, 0.1), (0.03, 0.3, -0.8, -0.3),
                               (-0.05, 0.6, -2.0, 0.4)])
def test_strike_conserves_angular_momentum_about_new_contact(x):
    params = ModelParams()
    q = joint_state(params, np.array(x))
    res = impact(params, q, 0.0)
    lead = unit(q[0]) + unit(q[0] + q[1])
    before = _angular_momentum(params, q, jnp.array([0.0, 0.0, q[2], q[3]]), lead)
    after = _angular_momentum(params, q, res.q_post_strike_rates, lead)
    assert abs(float(before - after)) < MOMENTUM_TOL
    # the leading foot is at rest after the strike; the trailing foot lifts off (moves up)
    vel = _point_velocities(params, q, res.q_post_strike_rates)
    np.testing.assert_allclose(vel[3], 0.0, atol=MOMENTUM_TOL)
    assert float(res.q_post_strike_rates[1]) > 0
    assert float(res.collision_loss) > 0
    assert abs(float(res.impulse_energy)) < MOMENTUM_TOL


@pytest.mark.parametrize("impulse", [0.5, 2.0, 6.27])
def test_pushoff_changes_linear_momentum_by_p_along_trailing_leg(impulse):
    params = ModelParams()
    q = joint_state(params, np.array([0.0, 0.46, -70 * np.pi / 180, 0.0]))
    res = impact(params, q, impulse)
    masses = jnp.array([params.leg_mass, params.hip_mass, params.leg_mass])
    v0 = _point_velocities(params, q, jnp.array([0.0, 0.0, q[2], q[3]]))[:3]
    v1 = _point_velocities(params, q, res.q_pre_strike_rates)[:3]
    dp = jnp.sum(masses[:, None] * (v1 - v0), axis=0)
    np.testing.assert_allclose(dp, impulse * unit(q[0]), atol=MOMENTUM_TOL)
    assert float(res.impulse_energy) > 0


class ImpactVariantsTest(chex.TestCase):
    """impact vmapped over stacked params, jitted and not (chex variants), against a loop."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_impact_vmaps_over_params_and_impulses(self):
        base = ModelParams()
        variants = [ModelParams(leg_mass=m, hip_mass=h) for m, h in ((2.0, 2.0), (3.0, 1.0))]
        stacked = stack_params(variants)
        q = joint_state(base, np.array([0.0, 0.46, -1.2, 0.0]))
        batched = self.variant(jax.vmap(lambda p: impact(p, q, 1.0).q_post))(stacked)
        chex.assert_shape(batched, (2, 4))
        loop = [impact(p, q, 1.0).q_post for p in variants]
        np.testing.assert_allclose(batched, np.stack(loop), rtol=1e-12, atol=1e-12)
        mass_matrix, _ = floating_mass_matrix(base, q)
        assert np.all(np.linalg.eigvalsh(np.asarray(mass_matrix)) > 0)
