"""Eq. 4.1-4.3: interpolation at w = 0, 1 and between; the Table 6.2 action set."""

import chex
import numpy as np
import pytest

from compassgait import thesis
from compassgait.control.heuristic import (
    FLAT_KP_SI,
    RAMPED_KD_SI,
    RAMPED_KP_SI,
    action_index,
    base_profile,
    heuristic_action,
    heuristic_actions,
)

BOUNDS = np.array([1.0, 3.0, 0.5, 2.0, 1.5, 0.5])  # decreasing KD pair on purpose
ALPHA = 25 * thesis.DEG


def test_endpoints_are_the_bounds():
    a = heuristic_action(BOUNDS, np.array([0.0, 1.0]), ALPHA)
    np.testing.assert_allclose(a.impulse, [1.0, 3.0])
    np.testing.assert_allclose(a.kp, [0.5 * RAMPED_KP_SI, 2.0 * RAMPED_KP_SI])
    np.testing.assert_allclose(a.kd, [1.5 * RAMPED_KD_SI, 0.5 * RAMPED_KD_SI])
    np.testing.assert_allclose(a.alpha_des, [ALPHA, ALPHA])


def test_interpolation_is_linear_in_w():
    w = np.array([0.0, 0.25, 0.7, 1.0])
    a = heuristic_action(BOUNDS, w, ALPHA)
    np.testing.assert_allclose(a.impulse, 1.0 + 2.0 * w)
    np.testing.assert_allclose(a.kp / RAMPED_KP_SI, np.repeat((0.5 + 1.5 * w)[:, None], 10, 1))
    np.testing.assert_allclose(a.kd / RAMPED_KD_SI, np.repeat((1.5 - w)[:, None], 10, 1))
    chex.assert_shape(a.sector_bounds, (4, 9))


def test_flat_profile_and_names():
    kp, kd = base_profile("flat")
    np.testing.assert_allclose(kp, FLAT_KP_SI)
    # flat profile = mean of the ramped one in every sector
    np.testing.assert_allclose(kp, np.full(10, RAMPED_KP_SI.mean()))
    with pytest.raises(ValueError, match="profile"):
        base_profile("wavy")


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="w="):
        heuristic_action(BOUNDS, 1.5, ALPHA)
    with pytest.raises(ValueError, match="bounds"):
        heuristic_action(BOUNDS[:5], 0.5, ALPHA)
    with pytest.raises(ValueError, match=">= 0"):
        heuristic_action(-BOUNDS, 0.5, ALPHA)


def test_table_6_2_action_set_order():
    acts = heuristic_actions()
    n_w = len(thesis.HEURISTIC_WEIGHTS)
    chex.assert_shape(acts.impulse, (len(thesis.STEP_SIZES_DEG) * n_w,))
    b = thesis.TABLE_6_2_BOUNDS
    i = action_index(3, 2, n_w)
    w = thesis.HEURISTIC_WEIGHTS[2]
    np.testing.assert_allclose(acts.alpha_des[i], thesis.step_sizes_rad()[3])
    np.testing.assert_allclose(acts.impulse[i], b[0] + w * (b[1] - b[0]))
    np.testing.assert_allclose(acts.kp[i], (b[2] + w * (b[3] - b[2])) * RAMPED_KP_SI)
