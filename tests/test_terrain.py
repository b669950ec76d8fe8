"""Terrain distributions: exact Gaussian binning, validation, stairs/hurdles, sampling."""

import chex
import jax
import numpy as np
import pytest
from scipy.stats import norm

from compassgait import terrain


def _reference_gaussian(sigma, heights, cutoff=terrain.PROB_CUTOFF):
    """Independent reference: bins between midpoints of the sorted heights, scipy's CDF."""
    order = np.argsort(heights)
    hs = np.asarray(heights)[order]
    edges = np.concatenate([[-np.inf], 0.5 * (hs[1:] + hs[:-1]), [np.inf]])
    mass = norm.cdf(edges[1:] / sigma) - norm.cdf(edges[:-1] / sigma)
    mass[mass < cutoff] = 0.0
    mass /= mass.sum()
    out = np.empty_like(mass)
    out[order] = mass
    return out


def test_thesis_heights():
    h = terrain.thesis_heights()
    chex.assert_shape(h, (17,))
    assert h[0] == 0.05 and h[-1] == -0.05 and np.all(np.diff(h) < 0)


@pytest.mark.parametrize("sigma", [0.00375, 0.005, 0.01, 0.0125, 0.03])
def test_gaussian_matches_normal_cdf(sigma):
    h = terrain.thesis_heights()
    p = np.asarray(terrain.gaussian(sigma))
    # both are float64 evaluations of the same CDF differences: agreement to rounding
    np.testing.assert_allclose(p, _reference_gaussian(sigma, h), rtol=1e-10, atol=1e-14)
    assert abs(p.sum() - 1.0) < 1e-12
    assert np.all((p == 0) | (p >= terrain.PROB_CUTOFF))
    # symmetric heights and a zero-mean Gaussian give a symmetric distribution
    np.testing.assert_allclose(p, p[::-1], atol=1e-14)


def test_gaussian_cutoff_drops_tails():
    p = np.asarray(terrain.gaussian(0.005))
    h = terrain.thesis_heights()
    # P(|delta| > 0.0275) at sigma 0.005 is ~4e-8 < 1e-4: the +-0.03 bins and beyond are empty
    assert np.all(p[np.abs(h) >= 0.03] == 0.0)
    assert p[h == 0.0][0] > 0.3


class GaussianVmapVariantsTest(chex.TestCase):
    """Vector sigma, and gaussian_probs vmapped (jitted and not: chex variants), against a
    loop of scalar calls."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_gaussian_vector_sigma_and_vmap(self):
        sig = np.array([0.004, 0.008, 0.012])
        batch = np.asarray(terrain.gaussian(sig))
        chex.assert_shape(batch, (3, 17))
        for i, s in enumerate(sig):
            np.testing.assert_allclose(batch[i], np.asarray(terrain.gaussian(s)), rtol=1e-13)
        vm = self.variant(jax.vmap(lambda s: terrain.gaussian_probs(s,
                                                                    terrain.thesis_heights())))(sig)
        np.testing.assert_allclose(np.asarray(vm), batch, rtol=1e-13)


def test_gaussian_unsorted_heights():
    h = np.array([0.0, 0.02, -0.01, 0.01])
    p = np.asarray(terrain.gaussian(0.01, h))
    np.testing.assert_allclose(p, _reference_gaussian(0.01, h), rtol=1e-10)


@pytest.mark.parametrize("bad", [0.0, -0.01, float("nan"), float("inf")])
def test_gaussian_rejects_bad_sigma(bad):
    with pytest.raises(ValueError, match="sigma"):
        terrain.gaussian(bad)


def test_discrete_validation():
    h = terrain.thesis_heights()
    p = np.zeros(17)
    p[8] = 1.0
    np.testing.assert_array_equal(terrain.discrete(p), p)
    with pytest.raises(ValueError, match="shape"):
        terrain.discrete(np.ones(16) / 16)
    with pytest.raises(ValueError, match=">= 0"):
        q = p.copy()
        q[0], q[8] = -0.5, 1.5
        terrain.discrete(q)
    with pytest.raises(ValueError, match="sum to 1"):
        terrain.discrete(p * 0.5)
    with pytest.raises(ValueError, match="NaN"):
        q = p.copy()
        q[0] = np.nan
        terrain.discrete(q)
    with pytest.raises(ValueError, match="distinct"):
        terrain.discrete([0.5, 0.5], heights=[0.0, 0.0])
    chex.assert_shape(h, (17,))


def test_stairs_and_hurdles():
    h = terrain.thesis_heights()
    up = terrain.stairs(0.02)
    assert up[h == 0.02][0] == 1.0 and up.sum() == 1.0
    mixed = terrain.stairs(0.02, down_fraction=0.25)
    assert mixed[h == -0.02][0] == 0.25 and mixed[h == 0.02][0] == 0.75
    hu = terrain.hurdles(0.03, rate=0.1)
    assert hu[h == 0.0][0] == pytest.approx(0.9) and hu[h == 0.03][0] == pytest.approx(0.1)
    terrain.discrete(hu)
    with pytest.raises(ValueError, match="rise_m"):
        terrain.stairs(0.021)
    with pytest.raises(ValueError, match="rate"):
        terrain.hurdles(0.03, rate=1.5)


def test_sampling_frequencies():
    p = np.asarray(terrain.gaussian(0.01))
    n = 200_000
    idx = np.asarray(terrain.sample_indices(jax.random.PRNGKey(0), p, (n,)))
    freq = np.bincount(idx, minlength=17) / n
    # 5 binomial standard errors per bin (max std err ~ sqrt(0.25/n) ~ 1.1e-3)
    assert np.all(np.abs(freq - p) <= 5 * np.sqrt(p * (1 - p) / n) + 1e-12)
    assert np.all(freq[p == 0] == 0)
    hs = np.asarray(terrain.sample_heights(jax.random.PRNGKey(1), p, shape=(10,)))
    assert set(np.round(hs, 6)).issubset(set(np.round(terrain.thesis_heights(), 6)))
