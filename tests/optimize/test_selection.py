"""Random-walk bands against the analytic sqrt(n)·sigma law; window fraction; band report."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait.optimize import selection


def test_percentiles_follow_sqrt_n_law():
    from scipy.stats import norm

    sigma = 0.125
    walks = selection.random_walks(jax.random.PRNGKey(0), sigma, 5000, 25)
    bands = np.asarray(selection.percentile_bands(walks))
    n = np.arange(26)
    expect = np.stack([selection.analytic_percentile(p, n, sigma)
                       for p in selection.PERCENTILES])
    # standard error of the p-quantile of 5000 samples: sqrt(p (1 - p) / N) / phi(z_p) in
    # units of sigma sqrt(n); allow 4.5 standard errors (26 correlated steps x 9 bands)
    p = np.asarray(selection.PERCENTILES)[:, None] / 100
    se = np.sqrt(p * (1 - p) / 5000) / norm.pdf(norm.ppf(p))
    tol = 4.5 * se * sigma * np.sqrt(n)[None, :] + 1e-12
    assert np.all(np.abs(bands - expect) <= tol)
    np.testing.assert_allclose(bands[:, 0], 0.0)


def test_window_fraction_is_monotone_and_matches_one_step_probability():
    from scipy.stats import norm

    sigma, window = 0.125, 0.08
    walks = selection.random_walks(jax.random.PRNGKey(1), sigma, 20000, 15)
    frac = np.asarray(selection.window_fraction(walks, window))
    assert frac[0] == 1.0
    assert np.all(np.diff(frac) <= 0)
    p1 = norm.cdf(window / sigma) - norm.cdf(-window / sigma)
    # binomial standard error with 20000 walks ~ 0.0035; allow 4 sigma
    assert abs(frac[1] - p1) < 0.015
    assert frac[-1] < 0.01  # after 15 generations nearly every walk has left the window


def test_band_report_flags_fast_drift_and_stagnation():
    t = 20
    sigma = jnp.array([0.125, 0.125, 0.125])
    fast = -0.3 * np.arange(t)          # 0.3/gen drift: leaves the 1 % band quickly
    flat = np.zeros(t)                  # perfectly conserved
    walk = np.asarray(selection.random_walks(jax.random.PRNGKey(5), 0.125, 1, t - 1))[0]
    drift = jnp.asarray(np.stack([fast, flat, walk], axis=1))
    rep = selection.band_report(jax.random.PRNGKey(2), drift, sigma)
    assert bool(rep.below[0]) and not bool(rep.above[0])
    assert int(rep.first_outside[0]) > 0
    assert not bool(rep.outside[1])
    assert bool(rep.stagnant[1]) and not bool(rep.stagnant[0])
    assert float(rep.p_stagnant[1]) < 0.01


def test_drift_and_bad_inputs():
    h = jnp.arange(12.0).reshape(4, 3)
    d = selection.drift(h, 1)
    np.testing.assert_allclose(d[0], 0.0)
    np.testing.assert_allclose(d[-1], h[-1] - h[1])
    with pytest.raises(ValueError, match="start"):
        selection.drift(h, 4)
    with pytest.raises(ValueError, match="window"):
        selection.window_fraction(h, -1.0)
