import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, dynamics, mechanical_energy
from compassgait.model.fastmath import sincos
from compassgait.step import swing_init, swing_update
from tests.refdata import drake, drake_to_thesis

# float64 re-implementation of the same closed-form equations: agreement is at rounding level;
# 1e-9 (the bound) leaves ample margin.
DRAKE_TOL = 1e-9


def test_dynamics_match_drake_every_record():
    params = ModelParams()
    samples = drake()["continuous_dynamics"]["samples"]
    assert len(samples) >= 10
    for s in samples:
        q = drake_to_thesis(s["x"])
        acc = np.asarray(dynamics(params, q, -s["u"]))  # thesis tau = -u (Drake input)
        xd = s["xdot"]
        ref = np.array([-xd[2], xd[2] - xd[3]])  # theta1_ddot = -stance_ddot, ...
        np.testing.assert_allclose(acc, ref, atol=DRAKE_TOL, rtol=0)


def test_energies_match_drake():
    params = ModelParams()
    for s in drake()["continuous_dynamics"]["samples"]:
        if "kinetic_energy" not in s:
            continue
        ke, pe = mechanical_energy(params, drake_to_thesis(s["x"]))
        assert abs(float(ke) - s["kinetic_energy"]) < DRAKE_TOL
        assert abs(float(pe) - s["potential_energy"]) < DRAKE_TOL


class DynamicsVariantsTest(chex.TestCase):
    """The vmapped dynamics, jitted and not (chex variants), against a Python loop."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_dynamics_jit_equals_nojit_and_vmap_equals_loop(self):
        params = ModelParams(slope=0.03)
        rng = np.random.default_rng(0)
        qs = rng.uniform([1.0, 2.5, -2, -2], [2.0, 3.8, 2, 2], size=(16, 4))
        taus = rng.uniform(-5, 5, 16)
        batched = self.variant(jax.vmap(lambda q, t: dynamics(params, q, t)))(qs, taus)
        chex.assert_shape(batched, (16, 2))
        loop = np.stack([np.asarray(dynamics(params, q, t)) for q, t in zip(qs, taus)])
        # jit vs eager differ only by XLA operation fusion: rounding level.
        np.testing.assert_allclose(batched, loop, rtol=1e-12, atol=1e-12)


def test_fast_sincos_matches_numpy():
    x = np.concatenate([np.linspace(-40.0, 40.0, 200_001), [0.0, np.pi / 4, -np.pi / 2, 1e4]])
    s, c = jax.jit(sincos)(x)
    # Cody-Waite reduction + Cephes polynomials: within 2 ulp of libm for |x| <= 1e4.
    np.testing.assert_allclose(s, np.sin(x), atol=4.5e-16, rtol=0)
    np.testing.assert_allclose(c, np.cos(x), atol=4.5e-16, rtol=0)


def _passive_energy_drift(integrator, dt, seconds):
    params = ModelParams(integrator=integrator, dt=dt, max_step_time=seconds)
    zero = Action(alpha_des=0.3, impulse=0.0, kp=[0.0], kd=[0.0], sector_bounds=[])
    q0 = jnp.array([1.9, np.pi - 0.5, -1.2, 1.5])
    heights = jnp.array([-10.0])  # never reached: the swing runs free
    n = params.max_updates

    def run(q0):
        c = swing_init(params, q0, zero, heights)

        def body(c, _):
            c = swing_update(params, zero, heights, c)
            ke, pe = mechanical_energy(params, c.q)
            return c, ke + pe

        _, e = jax.lax.scan(body, c, None, length=n)
        return e

    e = np.asarray(jax.jit(run)(q0))
    ke0, pe0 = mechanical_energy(params, q0)
    e0 = float(ke0 + pe0)
    return np.max(np.abs(e - e0)) / abs(e0)


def test_passive_swing_conserves_energy_to_integrator_order():
    # Semi-implicit Euler is symplectic: the energy error stays bounded, O(dt); measured
    # 3.1e-4 relative over 1 s at dt = 1e-3, so 2e-3 bounds it. Halving dt halves it (order 1).
    sie = _passive_energy_drift("semi_implicit_euler", 1e-3, 1.0)
    sie_half = _passive_energy_drift("semi_implicit_euler", 5e-4, 1.0)
    assert sie < 2e-3
    assert 1.6 < sie / sie_half < 2.5
    # RK4 is 4th order: measured 5.6e-14 at dt = 1e-3 (rounding level).
    rk4 = _passive_energy_drift("rk4", 1e-3, 1.0)
    assert rk4 < 1e-8
    assert rk4 < 1e-4 * sie


@pytest.mark.parametrize("field,value", [("leg_mass", 0.0), ("hip_mass", -1.0),
                                         ("leg_length", 0.0), ("gravity", np.nan),
                                         ("leg_com", 1.5), ("scuff_clearance", 2.5),
                                         ("slope", 1.0)])
def test_bad_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ModelParams(**{field: value})


@pytest.mark.parametrize("kwargs,field", [(dict(dt=0.0), "dt"), (dict(dt=3e-4), "dt"),
                                          (dict(max_step_time=-1.0), "max_step_time"),
                                          (dict(integrator="euler"), "integrator")])
def test_bad_numerics_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ModelParams(**kwargs)
