"""Vectorisable sin/cos for the swing loop's hot path.

XLA's CPU backend lowers ``jnp.sin``/``jnp.cos`` in float64 to calls that stop the enclosing
fused loop from vectorising; in the swing update that made the transcendental calls cost
~90 % of each integration update. :func:`sincos` computes both from one Cody-Waite range
reduction by pi/2 and the Cephes minimax polynomials on [-pi/4, pi/4] using only elementwise
arithmetic, so the whole update fuses and vectorises. Accuracy: within a few ulp of
``jnp.sin``/``jnp.cos`` for |x| < 1e5 (tested in tests/model/test_fastmath.py); the swing
angles stay within a few turns.
"""

from __future__ import annotations

import jax.numpy as jnp

_TWO_OVER_PI = 0.63661977236758134308
# pi/2 split into three parts whose products with small integers are exact (Cephes DP1-3 x 2).
_PIO2_1 = 1.57079625129699707031e+00
_PIO2_2 = 7.54978941586159635335e-08
_PIO2_3 = 5.39030285815811905290e-15
_SIN_COEF = (1.58962301576546568060e-10, -2.50507477628578072866e-8,
             2.75573136213857245213e-6, -1.98412698295895385996e-4,
             8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_COEF = (-1.13585365213876817300e-11, 2.08757008419747316778e-9,
             -2.75573141792967388112e-7, 2.48015872888517045348e-5,
             -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def _poly(z, coefs):
    acc = jnp.full_like(z, coefs[0])
    for c in coefs[1:]:
        acc = acc * z + c
    return acc


def sincos(x):
    """(sin x, cos x), elementwise, with vectorisable arithmetic only.

    float32 inputs use the same reduction (accurate to float32 rounding).
    """
    x = jnp.asarray(x)
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    sin_r = r + r * z * _poly(z, _SIN_COEF)
    cos_r = 1.0 - 0.5 * z + z * z * _poly(z, _COS_COEF)
    quadrant = jnp.mod(k, 4.0)
    swap = (quadrant == 1.0) | (quadrant == 3.0)
    s = jnp.where(swap, cos_r, sin_r)
    c = jnp.where(swap, sin_r, cos_r)
    s = jnp.where(quadrant >= 2.0, -s, s)
    c = jnp.where((quadrant == 1.0) | (quadrant == 2.0), -c, c)
    return s, c


__all__ = ["sincos"]
