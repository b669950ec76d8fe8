"""Per-height bit masks of a swing: K heights packed into uint32 words (bit k % 32 of word
k // 32 is height k), so every per-height test of an update is a few word operations."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

WORD_BITS = 32
"""Heights per uint32 mask word."""


def n_words(k: int) -> int:
    """Mask words W for K heights."""
    return -(-int(k) // WORD_BITS)


def unpack_bits(bits, k: int):
    """uint32 masks [..., W] -> bool [..., K] (bit k % 32 of word k // 32 is height k)."""
    idx = np.arange(k)
    words = bits[..., idx // WORD_BITS]
    return ((words >> jnp.asarray(idx % WORD_BITS, jnp.uint32)) & jnp.uint32(1)).astype(bool)


def pack_tests(test, heights):
    """uint32 masks [W]: bit k set where ``test(heights[k])`` (a scalar bool) holds.

    Unrolled over the K heights, so under ``vmap`` every test is one vector operation over
    the lanes (no [lanes, K] arrays)."""
    k = heights.shape[-1]
    words = []
    for w in range(n_words(k)):
        m = jnp.zeros(jnp.shape(heights)[:-1], jnp.uint32)
        for j in range(w * WORD_BITS, min(k, (w + 1) * WORD_BITS)):
            m = m | jnp.where(test(heights[..., j]), jnp.uint32(1 << (j % WORD_BITS)),
                              jnp.uint32(0))
        words.append(m)
    return jnp.stack(words, axis=-1)


def all_bits(k: int):
    """uint32 [W]: the masks with every one of the K heights set."""
    full = [(1 << min(WORD_BITS, k - w * WORD_BITS)) - 1 for w in range(n_words(k))]
    return jnp.asarray(np.asarray(full, np.uint64).astype(np.uint32))


def count_crossings(bits, new):
    """[2, W] masks (crossed at least once, at least twice) after the crossings ``new`` [W]."""
    return jnp.stack([bits[0] | new, bits[1] | (bits[0] & new)])


def mask_if(flag, k: int):
    """uint32 [W]: every height's bit where the scalar ``flag`` holds, else none."""
    return jnp.where(flag, all_bits(k), jnp.uint32(0))


__all__ = ["WORD_BITS", "all_bits", "count_crossings", "mask_if", "n_words", "pack_tests",
           "unpack_bits"]
