"""Fits recover known polynomials; R² drops with noise; the Pareto front."""

import numpy as np
import pytest

from compassgait.analysis.fits import linear_fit, pareto_front, quadratic_fit


def test_quadratic_fit_recovers_coefficients():
    x = np.linspace(0.3, 1.3, 20)
    y = 0.92 * x**2 - 0.16 * x + 0.23
    f = quadratic_fit(x, y)
    np.testing.assert_allclose(f["coefficients"], [0.92, -0.16, 0.23], atol=1e-10)
    assert f["r2"] == pytest.approx(1.0)
    noisy = y + np.random.default_rng(0).normal(0, 0.1, x.size)
    assert quadratic_fit(x, noisy)["r2"] < 0.999
    assert linear_fit(x, 2 * x + 1)["coefficients"] == pytest.approx([2.0, 1.0])
    with pytest.raises(ValueError, match="same length"):
        linear_fit(x, y[:-1])


def test_pareto_front():
    s = np.array([0.3, 0.5, 0.5, 0.8, 0.7])
    c = np.array([0.2, 0.3, 0.4, 0.9, 1.0])
    # (0.5, 0.4) is dominated by (0.5, 0.3); (0.7, 1.0) by (0.8, 0.9)
    np.testing.assert_array_equal(pareto_front(s, c), [0, 1, 3])
