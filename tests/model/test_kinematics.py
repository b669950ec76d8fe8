import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from compassgait import ModelParams, joint_state, section_state
from compassgait.model.kinematics import joint_state_unchecked

# Round trip through atan2/sqrt on O(1) numbers: float64 rounding, 1e-12 is generous.
ROUNDTRIP_TOL = 1e-12


@settings(max_examples=60, deadline=None)
@given(x1=st.floats(-0.3, 0.3), x2=st.floats(0.05, 1.5), x3=st.floats(-3, 3),
       x4=st.floats(-3, 3))
def test_section_joint_roundtrip(x1, x2, x3, x4):
    params = ModelParams()
    x = np.array([x1, x2, x3, x4])
    q = joint_state(params, x)
    np.testing.assert_allclose(np.asarray(section_state(params, q)), x, atol=ROUNDTRIP_TOL)
    # hip is above both feet at distance L from each; the swing foot is ahead (alpha > 0)
    assert np.sin(float(q[0])) > 0
    assert float(q[1]) > np.pi


def test_legs_together_is_theta2_pi():
    params = ModelParams()
    q = joint_state(params, np.array([0.0, 1e-9, 0.0, 0.0]))
    assert abs(float(q[0]) - np.pi / 2) < 1e-8
    assert abs(float(q[1]) - np.pi) < 1e-8


@pytest.mark.parametrize("x,match", [((0.0, -0.1, 0, 0), "X2"), ((0.0, 0.0, 0, 0), "X2"),
                                     ((0.5, 1.95, 0, 0), "2\\*leg_length"),
                                     ((np.nan, 0.4, 0, 0), "NaN")])
def test_non_physical_states_are_rejected(x, match):
    with pytest.raises(ValueError, match=match):
        joint_state(ModelParams(), np.array(x))


def test_wrong_shape_rejected():
    with pytest.raises(ValueError, match="shape"):
        joint_state(ModelParams(), np.zeros(3))


def test_traced_core_flags_non_physical_without_nan():
    params = ModelParams()
    xs = jnp.array([[0.0, 0.46, -1.0, 0.0], [0.0, -0.2, 0.0, 0.0], [0.5, 2.5, 0, 0]])
    q, ok = jax.jit(jax.vmap(lambda x: joint_state_unchecked(params, x)))(xs)
    assert ok.tolist() == [True, False, False]
    chex.assert_shape(q, (3, 4))
    chex.assert_tree_all_finite(q)
