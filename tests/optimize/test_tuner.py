"""Tuner: crop-and-bound rule on synthetic curves, probe signs, and a tiny real descent."""

import chex
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait.model.params import ModelParams
from compassgait.optimize import tuner

W = tuner.curve_weights()
B = np.array([1.0, 4.0, 0.5, 2.0, 1.2, 0.8])


def test_longest_run_first_on_ties_and_empty():
    ok = np.array([1, 1, 0, 1, 1, 1, 0, 1, 1, 1], bool)
    s, e, n = tuner.longest_run(ok)
    assert (int(s), int(e), int(n)) == (3, 5, 3)
    s, e, n = tuner.longest_run(np.zeros(10, bool))
    assert int(n) == 0
    s, e, n = tuner.longest_run(np.ones(10, bool))
    assert (int(s), int(e), int(n)) == (0, 9, 10)


def test_metric_and_crop_on_synthetic_curve():
    speed = np.linspace(0.3, 1.2, 10)
    sct = 0.2 + 0.5 * speed**2
    fallen = np.zeros(10, bool)
    fallen[[0, 7]] = True  # runs: 1..6 (length 6), 8..9 (length 2)
    m = tuner.tradeoff_metric(B, speed, sct, fallen, W)
    run = slice(1, 7)
    expect = sct[run].mean() - 2.0 * (speed[6] - speed[1])
    np.testing.assert_allclose(m.value, expect, rtol=1e-12)
    assert (int(m.start), int(m.stop)) == (1, 6)
    lo, hi = B[0::2], B[1::2]
    exp_b = np.stack([lo + W[1] * (hi - lo), lo + W[6] * (hi - lo)], 1).reshape(-1)
    np.testing.assert_allclose(m.cropped, exp_b, rtol=1e-12)
    # a decreasing pair stays decreasing after the crop
    assert m.cropped[4] > m.cropped[5]


def test_metric_without_survivors_keeps_bounds():
    m = tuner.tradeoff_metric(B, np.zeros(10), np.zeros(10), np.ones(10, bool), W)
    assert float(m.value) == tuner.NO_CURVE_SCT
    np.testing.assert_allclose(m.cropped, B)


def test_probe_signs_cover_all_diagonals():
    s = tuner.probe_signs()
    chex.assert_shape(s, (64, 6))
    assert len({tuple(r) for r in s}) == 64
    np.testing.assert_array_equal(s[0], -np.ones(6))
    np.testing.assert_array_equal(s[1], [1, -1, -1, -1, -1, -1])


def test_descent_tiny_stops_and_improves():
    params = ModelParams(max_step_time=1.0)
    x = thesis.state_si(thesis.TABLE_4_1["state"])
    alpha = thesis.TABLE_4_1["alpha_des_deg"] * thesis.DEG
    res = tuner.descend(params, x, alpha, 0.0, weights=np.linspace(0, 1, 3), max_iterations=2)
    assert res.history_bounds.shape[1] == 6
    assert 1 <= res.iterations <= 2
    assert res.steps == 3 + res.iterations * 64 * 3
    chex.assert_tree_all_finite(res.history_metric)
    # the first move = the cropped bounds of the best of the 64 probes, evaluated separately
    start = np.asarray(thesis.TABLE_4_2_START_BOUNDS)
    probes = start + tuner.probe_signs() * np.asarray(thesis.TABLE_4_2_DELTAS)
    _, m = tuner.evaluate_bounds(params, probes, x, alpha, 0.0, np.linspace(0, 1, 3))
    best = int(np.argmin(m.value))
    np.testing.assert_allclose(res.history_metric[1], m.value[best], rtol=1e-12)
    np.testing.assert_allclose(res.history_bounds[1], m.cropped[best], rtol=1e-12)


def test_smoothed_metric_has_finite_gradient():
    params = ModelParams(max_step_time=1.0)
    x = jnp.asarray(thesis.state_si(thesis.TABLE_4_1["state"]))
    alpha = thesis.TABLE_4_1["alpha_des_deg"] * thesis.DEG
    res = tuner.gradient_tune(params, x, alpha, 0.0, weights=np.linspace(0, 1, 3),
                              iterations=1, learning_rate=0.05)
    chex.assert_shape(res.history_bounds, (2, 6))
    chex.assert_tree_all_finite(res.history_metric)
    # the update moved the bounds (non-zero forward-mode gradient)
    assert not np.allclose(res.history_bounds[0], res.history_bounds[1])


def test_pooled_evaluation_and_descent_equal_the_vmapped_ones():
    """evaluate_bounds / descend with pooled=True (lane pool) == the vmapped step. Same float64
    arithmetic per step, fused differently by XLA: run lengths, fall flags and the crops (set
    by the run indices) must agree exactly, speeds/SCTs/P to 1e-12 relative (>> ulp)."""
    params = ModelParams(max_step_time=1.0)
    x = thesis.state_si(thesis.TABLE_4_1["state"])
    alpha = thesis.TABLE_4_1["alpha_des_deg"] * thesis.DEG
    w = np.linspace(0, 1, 4)
    start = np.asarray(thesis.TABLE_4_2_START_BOUNDS)
    # the start, two of its probes, and sets whose weak end cannot walk (impulse ~0, low KP)
    probes = np.stack([start, start + 2 * np.asarray(thesis.TABLE_4_2_DELTAS),
                       np.maximum(start - 2 * np.asarray(thesis.TABLE_4_2_DELTAS), 0.0),
                       [0.0, 3.0, 0.1, 1.4, 0.8, 1.2], [0.0, 0.5, 0.2, 0.4, 0.3, 0.5]])
    cv, mv = tuner.evaluate_bounds(params, probes, x, alpha, 0.01, w)
    cp, mp = tuner.evaluate_bounds(params, probes, x, alpha, 0.01, w, pooled=True)
    assert 0 < np.asarray(cv.fallen).sum() < cv.fallen.size  # both kinds of point occur
    np.testing.assert_array_equal(np.asarray(cp.fallen), np.asarray(cv.fallen))
    np.testing.assert_array_equal(np.asarray(mp.length), np.asarray(mv.length))
    np.testing.assert_array_equal(np.asarray(mp.cropped), np.asarray(mv.cropped))
    for a, b in ((cp.speed, cv.speed), (cp.sct, cv.sct), (mp.value, mv.value)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-15)
    rv = tuner.descend(params, x, alpha, 0.01, weights=w, max_iterations=3)
    rp = tuner.descend(params, x, alpha, 0.01, weights=w, max_iterations=3, pooled=True)
    assert (rp.iterations, rp.converged) == (rv.iterations, rv.converged)
    np.testing.assert_array_equal(rp.history_bounds, rv.history_bounds)
    np.testing.assert_allclose(rp.history_metric, rv.history_metric, rtol=1e-12)


def test_evaluate_bounds_at_states_equals_evaluate_bounds_per_state():
    """N states x B bound sets in one pooled call == the vmapped evaluate_bounds at each state
    (tolerances as in the pooled test above: same float64 arithmetic, fused differently), an
    inactive state is not stepped (the active rows do not change), and a mismatched shape is
    a one-line error naming the argument."""
    import pytest

    params = ModelParams(max_step_time=1.0)
    x = thesis.state_si(thesis.TABLE_4_1["state"])
    alpha = thesis.TABLE_4_1["alpha_des_deg"] * thesis.DEG
    w = np.linspace(0, 1, 3)
    start = np.asarray(thesis.TABLE_4_2_START_BOUNDS)
    bounds = np.stack([start, start * 0.8, [0.0, 0.5, 0.2, 0.4, 0.3, 0.5]])
    states = np.stack([x, x + np.array([0.0, -0.03, -0.1, 0.05])])
    nb = np.broadcast_to(bounds, (2, 3, 6))
    c, m = tuner.evaluate_bounds_at_states(params, nb, states, alpha, 0.01, w)
    assert np.shape(m.value) == (2, 3) and np.shape(c.speed) == (2, 3, 3)
    for i in range(2):
        cv, mv = tuner.evaluate_bounds(params, bounds, states[i], alpha, 0.01, w)
        np.testing.assert_array_equal(np.asarray(c.fallen)[i], np.asarray(cv.fallen))
        np.testing.assert_array_equal(np.asarray(m.length)[i], np.asarray(mv.length))
        np.testing.assert_array_equal(np.asarray(m.cropped)[i], np.asarray(mv.cropped))
        np.testing.assert_allclose(np.asarray(m.value)[i], np.asarray(mv.value), rtol=1e-12,
                                   atol=1e-15)
    _, m1 = tuner.evaluate_bounds_at_states(params, nb, states, alpha, 0.01, w,
                                            active=np.array([True, False]))
    np.testing.assert_array_equal(np.asarray(m1.value)[0], np.asarray(m.value)[0])
    with pytest.raises(ValueError, match="states: expected"):
        tuner.evaluate_bounds_at_states(params, nb, states[:1], alpha, 0.01, w)
    with pytest.raises(ValueError, match="bounds: expected"):
        tuner.evaluate_bounds_at_states(params, bounds, states, alpha, 0.01, w)
