"""The heuristic tuner against independent references: central differences for the
forward-mode gradient, a fine-dt run for the sub-sample crossing, and a replay of the 64-probe
descent to its revisit stop with the metric re-implemented in NumPy (not ``evaluate_bounds``).
"""

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import heuristic_action, step_unchecked, thesis
from compassgait.control.heuristic import RAMPED_KD_SI, RAMPED_KP_SI
from compassgait.model.params import ModelParams
from compassgait.optimize import tuner

X = thesis.state_si(thesis.TABLE_4_1["state"])
ALPHA = thesis.TABLE_4_1["alpha_des_deg"] * thesis.DEG
W3 = np.linspace(0.0, 1.0, 3)


def test_forward_mode_gradient_matches_central_differences():
    params = ModelParams(max_step_time=1.0)
    w = jnp.asarray(W3)
    f = lambda b: tuner.smoothed_metric(params, b, jnp.asarray(X), ALPHA, 0.0, w)
    # The controller picks its gain sector once per sample, so the metric is only piecewise
    # smooth in the gains; at the Table 4.2 start itself a sector switch lies 2e-7 away along
    # bP1 (measured), so the check is made at a nearby point with no switch within +-h.
    b = jnp.asarray(np.asarray(thesis.TABLE_4_2_START_BOUNDS)
                    + np.array([0.05, -0.05, 0.03, -0.02, 0.04, 0.01]))
    h = 1e-6
    eye = np.eye(6) * h
    points = jnp.concatenate([b[None], b + eye, b - eye])  # [13, 6]
    # one compiled program: forward-mode gradient and value (aux) at all 13 points
    grads, (values, _, _) = jax.jit(jax.vmap(jax.jacfwd(f, has_aux=True)))(points)
    grad, values = np.asarray(grads[0]), np.asarray(values)
    fd = (values[1:7] - values[7:13]) / (2 * h)
    # Central differences: truncation O(h^2 f''') ~ 1e-12 and rounding ~ eps |f| / h ~ 1e-10
    # against gradients of 3e-3 to 0.3: measured relative error <= 2e-6; rtol 1e-4 per issue.
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=0)
    assert np.all(np.abs(grad) > 1e-3)  # every bound matters: no trivially-zero component


def test_smoothed_crossing_matches_a_fine_run():
    # Zero gains (passive swing after the push-off) and RK4: the swing itself is then accurate
    # to ~1e-9 at dt = 1e-3, so the only dt-dependent error left is the crossing sample's
    # quantisation, O(dt) for the exact crossing and O(dt^2) after the sub-sample interpolation.
    # (With the PD torque held over each sample, the trajectory itself changes at O(dt).)
    bounds = jnp.asarray([1.0, 3.0, 0.0, 0.0, 0.0, 0.0])
    w = jnp.asarray([0.5, 1.0])
    coarse, fine = (ModelParams(max_step_time=1.0, dt=dt, integrator="rk4") for dt in (1e-3, 1e-5))
    # exact and smoothed curves of the same coarse run (one compiled program)
    exact, smooth = jax.jit(lambda b: tuner.heuristic_curves(
        coarse, b, jnp.asarray(X), ALPHA, 0.0, w, RAMPED_KP_SI, RAMPED_KD_SI,
        "thesis_3g", smooth=True))(bounds)
    ref = tuner.tradeoff_curve_unchecked(fine, bounds, jnp.asarray(X), ALPHA, 0.0, w)
    assert not np.any(np.asarray(exact.fallen)) and not np.any(np.asarray(ref.fallen))
    err_exact = np.abs(np.asarray(exact.speed) - np.asarray(ref.speed))
    err_smooth = np.abs(np.asarray(smooth.speed) - np.asarray(ref.speed))
    # Measured: exact 4.3e-4 / 5.7e-5 m/s, smoothed 1.9e-5 / 1.4e-6 m/s, which is the fine
    # run's own one-sample quantisation (~speed x 1e-5 s / 0.5 s ~ 2e-5). Bound: 5e-5.
    assert np.all(err_smooth < 5e-5)
    assert err_smooth[0] < 0.1 * err_exact[0]
    np.testing.assert_allclose(np.asarray(smooth.sct), np.asarray(ref.sct), rtol=2e-4)


# --- the descent, replayed ---------------------------------------------------------------------

def _longest_run(ok):
    best, start, cur = 0, 0, 0
    for i, o in enumerate(ok):
        cur = cur + 1 if o else 0
        if cur > best:
            best, start = cur, i - cur + 1
    return start, start + best - 1, best


def _metric(bounds, speed, sct, fallen, w):
    """Eq. 4.4 + crop rule, plain Python (first longest run of non-failing points)."""
    start, stop, n = _longest_run(~fallen)
    if n == 0:
        return tuner.NO_CURVE_SCT, bounds
    run = slice(start, stop + 1)
    p = sct[run].mean() - 2.0 * (speed[run].max() - speed[run].min())
    lo, hi = bounds[0::2], bounds[1::2]
    cropped = np.stack([lo + w[start] * (hi - lo), lo + w[stop] * (hi - lo)], 1).reshape(-1)
    return p, cropped


def test_descent_reaches_revisit_stop_and_replays_with_direct_steps():
    params = ModelParams(max_step_time=1.0)
    res = tuner.descend(params, X, ALPHA, 0.0, weights=W3, max_iterations=12)
    # Table 4.2 start and deltas on three weights: measured to stop on a revisit after 9 moves.
    assert res.converged and res.iterations < 12
    hb = np.asarray(res.history_bounds)
    assert any(np.allclose(hb[-1], v, atol=tuner.REVISIT_ATOL, rtol=0) for v in hb[:-1])
    assert not any(np.allclose(hb[i], v, atol=tuner.REVISIT_ATOL, rtol=0)
                   for i in range(1, len(hb) - 1) for v in hb[:i])  # no earlier revisit
    assert res.steps == W3.size * (1 + 64 * res.iterations)

    heights = jnp.zeros(1)

    @jax.jit
    def curves(probes):
        def one(b):
            acts = heuristic_action(b, jnp.asarray(W3), ALPHA)
            out = jax.vmap(lambda a: step_unchecked(params, jnp.asarray(X), a, heights,
                                                    track_convergence=False))(acts)
            return out.distance[:, 0], out.duration[:, 0], out.energy[:, 0], out.fallen[:, 0]
        return jax.vmap(one)(probes)

    signs = tuner.probe_signs()
    deltas = np.asarray(thesis.TABLE_4_2_DELTAS)
    for i in range(res.iterations):
        probes = np.maximum(hb[i] + signs * deltas, 0.0)
        d, t, e, fallen = (np.asarray(v) for v in curves(jnp.asarray(probes)))
        bad = fallen | (d <= 0) | (t <= 0)
        speed = np.where(bad, 0.0, d / np.where(bad, 1.0, t))
        sct = np.where(bad, 0.0, e / (3.0 * 9.81 * np.where(bad, 1.0, d)))  # appendix 3 g D
        scored = [_metric(probes[k], speed[k], sct[k], bad[k], W3) for k in range(64)]
        values = np.array([s[0] for s in scored])
        best = int(np.argmin(values))  # first minimum
        # Same step arithmetic in another XLA program (FMA contraction may differ: states to
        # ~1e-12, cf. tests/test_step.py), metric re-done in NumPy; P ~ 0.1-1, so 1e-10.
        assert abs(res.history_metric[i + 1] - values[best]) < 1e-10
        np.testing.assert_allclose(hb[i + 1], scored[best][1], atol=1e-12, rtol=0)
    assert res.metric == res.history_metric[-1]
    assert res.history_metric.min() < res.history_metric[0] - 0.5  # it really descended
