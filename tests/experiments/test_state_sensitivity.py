"""experiments/state_sensitivity: greedy bound-set choice against brute force, TINY run."""

import itertools

import numpy as np

from compassgait.experiments import state_sensitivity as ss


def test_greedy_sets_k1_is_best_single_and_never_worse_than_brute_force_bound():
    rng = np.random.default_rng(0)
    m = rng.uniform(0, 1, (7, 5))
    sets = ss.greedy_sets(m, 3)
    # k = 1: greedy is exact (the best single column)
    assert np.isclose(sets[0]["mean_metric"], m.mean(0).min())
    for s in sets:
        k = s["k"]
        brute = min(m[:, list(c)].min(1).mean() for c in itertools.combinations(range(5), k))
        # greedy is at least as costly as the optimum and its value is what it claims
        assert s["mean_metric"] >= brute - 1e-12
        assert np.isclose(s["mean_metric"], m[:, s["candidates"]].min(1).mean())
    assert [s["mean_metric"] for s in sets] == sorted([s["mean_metric"] for s in sets],
                                                      reverse=True)


def test_tiny_run(tmp_path):
    s = ss.main(["--tiny", "--out", str(tmp_path)])
    # state 0 is the Table 6.1 state: its own bounds lose nothing there
    assert s["states"][0]["loss_table61"] == 0.0
    assert s["states"][0]["state_thesis_units"] == [0.0, 0.46, -70.0, 0.0]
    # every candidate set includes the local optimum when k = n_states: loss <= 0
    if s["bound_sets"][-1]["k"] == s["n_states"]:
        assert s["bound_sets"][-1]["mean_loss_vs_local"] <= 1e-12
    assert (tmp_path / "state_sensitivity.png").exists()


def test_pooled_metric_equals_the_tuners_vmapped_evaluation():
    """The experiment's pooled metric == tuner.evaluate_bounds (a vmap of step_unchecked) per
    state, and an inactive state is not stepped. Same float64 arithmetic, fused differently
    by XLA: run lengths and crops must agree exactly, P to 1e-12 relative (>> ulp)."""
    from compassgait import thesis
    from compassgait.model.params import ModelParams
    from compassgait.optimize import tuner

    params = ModelParams(max_step_time=1.5)
    t61 = thesis.TABLE_6_1
    alpha = t61["alpha_des_deg"] * thesis.DEG
    w = tuner.curve_weights()
    metric = ss._metric_fn(params, alpha, t61["terrain_m"], w)
    x61 = thesis.state_si(t61["state"])
    states = np.stack([x61, x61 + np.array([0.0, -0.04, -0.1, 0.05])])
    start = np.asarray(thesis.TABLE_4_2_START_BOUNDS)
    bounds = np.stack([start, start * 0.9, start * 1.1])
    v, cropped, length = (np.asarray(a) for a in metric(np.broadcast_to(bounds, (2, 3, 6)),
                                                        states))
    for i in range(2):
        _, ref = tuner.evaluate_bounds(params, bounds, states[i], alpha, t61["terrain_m"], w)
        np.testing.assert_array_equal(length[i], np.asarray(ref.length))
        np.testing.assert_allclose(v[i], np.asarray(ref.value), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(cropped[i], np.asarray(ref.cropped), rtol=1e-12)
    v2, _, _ = metric(np.broadcast_to(bounds, (2, 3, 6)), states, np.array([True, False]))
    np.testing.assert_array_equal(np.asarray(v2)[0], v[0])
