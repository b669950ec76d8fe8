"""model.fastmath.sincos against NumPy's libm sin/cos (an independent implementation) over a wide
range, in float64 and float32, and the Pythagorean identity."""

import chex
import jax
import numpy as np

from compassgait.model.fastmath import sincos

ULP64 = np.finfo(np.float64).eps
ULP32 = np.finfo(np.float32).eps


def _grid(dtype):
    rng = np.random.default_rng(0)
    x = np.concatenate([np.linspace(-8 * np.pi, 8 * np.pi, 20001),  # the swing's few turns
                        rng.uniform(-1e5, 1e5, 20000),                # the documented range
                        np.array([0.0, np.pi / 4, np.pi / 2, np.pi, -np.pi / 2, 1e-300])])
    return x.astype(dtype)


def test_sincos_float64_within_a_few_ulp_of_libm():
    x = _grid(np.float64)
    s, c = (np.asarray(v) for v in jax.jit(sincos)(x))
    # Cody-Waite reduction with a 3-part pi/2 leaves an absolute error ~ |k| * 2^-100 plus
    # the polynomials' ~1 ulp of the O(1) result: bound 4 ulp of 1 (absolute) for |x| < 1e5.
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=4 * ULP64)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=4 * ULP64)
    np.testing.assert_allclose(s * s + c * c, 1.0, rtol=0, atol=8 * ULP64)


class SincosFloat32Test(chex.TestCase):
    """float32 sincos, jitted and not (chex variants), against float64 libm."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_sincos_float32_to_float32_rounding(self):
        # float32 inputs stay float32 (the constants are weakly typed), so no x64 toggle is
        # needed
        x = _grid(np.float32)
        x = x[np.abs(x) < 1e4]  # float32 reduction keeps ~ulp(x) of the argument itself
        x32 = jax.numpy.asarray(x, jax.numpy.float32)
        s, c = (np.asarray(v) for v in self.variant(sincos)(x32))
        assert s.dtype == np.float32 and c.dtype == np.float32
        ref_s, ref_c = np.sin(x.astype(np.float64)), np.cos(x.astype(np.float64))
        # float32 argument rounding already limits |x| ulp(x); allow that plus a few ulp of 1
        tol = 4 * ULP32 + np.abs(x.astype(np.float64)) * ULP32
        assert np.all(np.abs(s - ref_s) <= tol) and np.all(np.abs(c - ref_c) <= tol)
