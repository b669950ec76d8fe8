"""Terrain you bring: from_samples (nearest-height binning of measured samples), the uniform
and Laplace families, and the samples file reader."""

import numpy as np
import pytest
from scipy.stats import laplace as sp_laplace

from compassgait import terrain

H = terrain.thesis_heights()
N = 200_000
# Every check of an empirical frequency against its exact probability allows 5 binomial
# standard errors, 5 sqrt(p (1 - p) / N), plus 1/N for the count's granularity. With 17
# heights the chance that any of them exceeds it by chance is below 17 * 6e-7 (the seed is
# fixed anyway); a distribution off by the differences tested below fails it many times over.
N_SE = 5.0


def _within_sampling_error(p_hat, p, n=N):
    bound = N_SE * np.sqrt(p * (1 - p) / n) + 1.0 / n
    return np.abs(p_hat - p) <= bound


def test_from_samples_recovers_gaussian_probabilities():
    sigma = 0.01
    x = np.random.default_rng(0).normal(0.0, sigma, N)
    # gaussian's outer bins are open, so its distribution is from_samples with clip=True;
    # cutoff=0 keeps every bin's exact normal-CDF mass (no dropped tails)
    p = np.asarray(terrain.gaussian(sigma, cutoff=0.0))
    p_hat = terrain.from_samples(x, clip=True)
    assert abs(p_hat.sum() - 1.0) < 1e-12
    assert _within_sampling_error(p_hat, p).all(), np.abs(p_hat - p)
    # power: the same check rejects a 20 % wider Gaussian at most heights
    p_wide = np.asarray(terrain.gaussian(1.2 * sigma, cutoff=0.0))
    assert (~_within_sampling_error(p_hat, p_wide)).sum() >= 6


def test_from_samples_bins_at_midpoints_and_refuses_outliers():
    h = np.array([0.0, 0.01, -0.01, 0.03])  # unsorted, uneven spacing
    # midpoints -0.005, 0.005, 0.02; outer edges -0.015 and 0.04
    x = [-0.015, -0.0051, -0.005, 0.0049, 0.005, 0.0199, 0.02, 0.0399]
    p = terrain.from_samples(x, h)
    # order of h: 0.0 gets [-0.005, 0.005), 0.01 [0.005, 0.02), -0.01 [-0.015, -0.005),
    # 0.03 [0.02, 0.04]
    np.testing.assert_array_equal(p * len(x), [2, 2, 2, 2])
    with pytest.raises(ValueError, match=r"3 of 5 samples lie outside .*-0.015, 0.04.*: 1 "
                                         r"below -0.015 m \(min -0.02\); 2 above 0.04 m"):
        terrain.from_samples([0.0, -0.02, 0.05, 0.06, 0.01], h)
    np.testing.assert_array_equal(terrain.from_samples([0.0, -0.02, 0.05, 0.06, 0.01], h,
                                                       clip=True) * 5, [1, 1, 1, 2])
    with pytest.raises(ValueError, match="NaN or inf"):
        terrain.from_samples([0.0, np.nan], h)
    with pytest.raises(ValueError, match="non-empty"):
        terrain.from_samples([], h)
    with pytest.raises(ValueError, match="at least 2"):
        terrain.from_samples([0.0], [0.0])


def test_uniform_closed_form_and_monte_carlo():
    # [-0.0125, 0.0125] covers the five bins around 0 of the 0.5 cm-spaced heights exactly
    p = terrain.uniform(0.0125)
    expect = np.where(np.abs(H) <= 0.0101, 0.2, 0.0)
    np.testing.assert_allclose(p, expect, atol=1e-15)
    # a width that splits bins: against samples of the same uniform
    w = 0.0173
    x = np.random.default_rng(1).uniform(-w, w, N)
    assert _within_sampling_error(terrain.from_samples(x), terrain.uniform(w, cutoff=0.0)).all()
    with pytest.raises(ValueError, match="half_width_m=0.0"):
        terrain.uniform(0.0)


def test_laplace_against_scipy_and_samples():
    b = 0.006
    p = terrain.laplace(b, cutoff=0.0)
    hs = np.sort(H)
    edges = np.concatenate([[-np.inf], 0.5 * (hs[1:] + hs[:-1]), [np.inf]])
    ref = np.diff(sp_laplace.cdf(edges, scale=b))
    np.testing.assert_allclose(p[np.argsort(H)], ref, rtol=1e-12, atol=1e-15)
    # the centre bin [-2.5 mm, 2.5 mm): 1 - exp(-d / b) in closed form
    assert abs(p[H == 0.0][0] - (1 - np.exp(-0.0025 / b))) < 1e-14
    x = np.random.default_rng(2).laplace(0.0, b, N)
    assert _within_sampling_error(terrain.from_samples(x, clip=True), p).all()
    # heavier tails than the Gaussian of the same standard deviation
    g = np.asarray(terrain.gaussian(np.sqrt(2) * b, cutoff=0.0))
    assert p[H == 0.05][0] > 3 * g[H == 0.05][0]
    with pytest.raises(ValueError, match="scale_m=-1"):
        terrain.laplace(-1)


def test_read_samples(tmp_path):
    f = tmp_path / "h.txt"
    f.write_text("# measured\n0.01\n\n-0.02\n 0.0 \n")
    np.testing.assert_array_equal(terrain.read_samples(f), [0.01, -0.02, 0.0])
    f.write_text("0.01\nabc\n")
    with pytest.raises(ValueError, match="line 2: 'abc' is not a number"):
        terrain.read_samples(f)
    f.write_text("# nothing\n")
    with pytest.raises(ValueError, match="no heights"):
        terrain.read_samples(f)
    with pytest.raises(ValueError, match="not found"):
        terrain.read_samples(tmp_path / "missing.txt")
