"""``jax.random``'s threefry draws computed with numpy, bit for bit, for a handful of numbers.

A fit draws a few hundred random numbers (``fitting._randoms``). As a compiled program they
cost a new process about a second of compiling on the 2-core CPU VM (each threefry call site is
a kernel of twenty unrolled rounds; 2026-12-24), to compute microseconds of arithmetic. These
functions give the same numbers as ``jax.random`` with its default ``threefry2x32`` keys and
``jax_threefry_partitionable`` on (JAX's default since 0.5): ``fold_in``, ``split``,
``bits`` (uint32) and ``uniform`` (float32 in [0, 1)). ``tests/util/test_threefry.py``
compares them with ``jax.random`` on many keys; ``usable`` says when a key or setting is one
they do not reproduce, so that the caller draws with ``jax.random`` instead.

Keys are ``(k0, k1)`` pairs of u32 arrays of any (equal) shape: one key, or a batch of them.
"""

from __future__ import annotations

import jax
import numpy as np

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = np.uint32(0x1BD11BDA)


def usable(key: jax.Array) -> bool:
    """Whether these functions reproduce ``jax.random`` for ``key`` (a typed key array) here:
    threefry2x32 keys, partitionable threefry, and a key this process can read whole."""
    return (
        isinstance(key, jax.Array)
        and not isinstance(key, jax.core.Tracer)
        and key.is_fully_addressable
        and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        and str(jax.random.key_impl(key)) == "threefry2x32"
        and bool(jax.config.jax_threefry_partitionable)
    )


def key_words(key: jax.Array) -> tuple[np.ndarray, np.ndarray]:
    """The two u32 words of each key of a typed key array (``jax.random.key_data``)."""
    data = np.asarray(jax.random.key_data(key), np.uint32)
    return data[..., 0], data[..., 1]


def threefry2x32(key, x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Threefry-2x32 with 20 rounds (Salmon et al., SC 2011) of the counter words ``x0, x1``
    under ``key``, broadcasting key words against counters; what JAX's ``threefry2x32_p``
    computes."""
    k0, k1 = (np.asarray(k, np.uint32) for k in key)
    schedule = (k0, k1, k0 ^ k1 ^ _PARITY)
    with np.errstate(over="ignore"):
        x0 = np.asarray(x0, np.uint32) + schedule[0]
        x1 = np.asarray(x1, np.uint32) + schedule[1]
        for group in range(5):
            for rotation in _ROTATIONS[group % 2]:
                x0 = x0 + x1
                x1 = (x1 << np.uint32(rotation)) | (x1 >> np.uint32(32 - rotation))
                x1 = x0 ^ x1
            x0 = x0 + schedule[(group + 1) % 3]
            x1 = x1 + schedule[(group + 2) % 3] + np.uint32(group + 1)
    return x0, x1


def _counters(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The high and low words of each flat index of ``shape``, in its shape (JAX's
    ``iota_2x32_shape``); ``shape`` holds fewer than 2^32 entries."""
    low = np.arange(int(np.prod(shape, dtype=np.int64)), dtype=np.uint32).reshape(shape)
    return np.zeros_like(low), low


def fold_in(key, data) -> tuple[np.ndarray, np.ndarray]:
    """``jax.random.fold_in(key, data)`` for u32 ``data`` (broadcast against the keys)."""
    data = np.asarray(data, np.uint32)
    return threefry2x32(key, np.zeros_like(data), data)


def split(key, num: int = 2) -> list[tuple[np.ndarray, np.ndarray]]:
    """``jax.random.split(key, num)``: the ``num`` keys, each a pair of words."""
    return [threefry2x32(key, np.uint32(0), np.uint32(i)) for i in range(num)]


def bits(key, shape: tuple[int, ...]) -> np.ndarray:
    """u32[*key, *shape]: ``jax.random.bits(key, shape, jnp.uint32)`` of each key."""
    high, low = _counters(shape)
    k0, k1 = (np.asarray(k, np.uint32).reshape(np.shape(k) + (1,) * len(shape)) for k in key)
    x0, x1 = threefry2x32((k0, k1), high, low)
    return x0 ^ x1


def uniform(key) -> np.ndarray:
    """f32[*key]: ``jax.random.uniform(key)`` (one float32 in [0, 1) per key): 23 random bits
    as the mantissa of a float in [1, 2), less 1."""
    mantissa = (bits(key, ()) >> np.uint32(9)) | np.uint32(0x3F800000)
    return mantissa.view(np.float32) - np.float32(1.0)
