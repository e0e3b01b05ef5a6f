"""Sorting index arrays by a small key: inside a program, and between programs on the host.

A fit sorts arrays the size of the cloud three times before it learns anything, and once per
epoch: the cloud along the Hilbert curve, the points by region, the rows of every phase. On a
CPU backend XLA's sort is the slowest part of that work: one array of 1,310,720 packed u32 keys
takes 64 ms in ``jnp.sort`` and 6 ms in ``np.sort`` (numpy's vectorised sort), u64 keys 13 ms
(2026-12-24, the 2-core CPU VM). So ``sort_pairs`` sorts concrete arrays that live on CPU
devices with numpy on the host, where the fit's programs hand them over anyway (a CPU array is
read without a copy), and everything else (accelerators, arrays spread over processes) with
``sort_by_key`` in a small jitted program. Both sort unique packed keys, so both give the same
result, bit for bit, whatever the algorithm.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax


def sort_by_key(keys: jax.Array, values: jax.Array | None, largest_key: int) -> jax.Array:
    """i32[..., N]: ``values`` sorted by ``keys`` along the last axis, equal keys by value.

    Traceable. ``keys`` lie in ``[0, largest_key]`` and ``values`` in ``[0, N)``; None stands
    for ``arange(N)``, which makes this a stable argsort of ``keys``. XLA:CPU sorts one array of
    32-bit keys 15x faster than keys with a payload (2026-12-15, commit 73b123c, the 2-core CPU
    VM), so when a key and a value fit in 32 bits together this is one sort of packed
    ``key, value`` words, and otherwise a radix sort made of such sorts: each pass sorts
    ``digit << b | position`` (``b`` bits for a position, the rest for a digit of the value,
    then of the key, least significant first), stable through the position it carries.
    """
    n = keys.shape[-1]
    value_bits = _value_bits(n)
    position_mask = np.uint32((1 << value_bits) - 1)
    if values is None:
        values = lax.broadcasted_iota(jnp.int32, keys.shape, keys.ndim - 1)
        digits = [(keys, largest_key)]  # positions are already in value order
    else:
        digits = [(values, n - 1), (keys, largest_key)]
    if value_bits + largest_key.bit_length() <= 32:
        packed = (keys.astype(jnp.uint32) << value_bits) | values.astype(jnp.uint32)
        return (jnp.sort(packed, axis=-1) & position_mask).astype(jnp.int32)
    digit_bits = 32 - value_bits
    if digit_bits < 1:
        raise ValueError(f"sort_by_key sorts at most 2**31 entries; got {n}")
    position = lax.broadcasted_iota(jnp.uint32, keys.shape, keys.ndim - 1)
    order = position.astype(jnp.int32)
    for source, largest in digits:
        source = source.astype(jnp.uint32)
        for shift in range(0, max(1, largest.bit_length()), digit_bits):
            width = min(digit_bits, largest.bit_length() - shift)
            digit = (jnp.take_along_axis(source, order, -1) >> shift) & np.uint32((1 << width) - 1)
            moved = jnp.sort((digit << value_bits) | position, axis=-1) & position_mask
            order = jnp.take_along_axis(order, moved.astype(jnp.int32), -1)
    return jnp.take_along_axis(values, order, -1)


def sort_pairs(keys: jax.Array, values: jax.Array, largest_key: int) -> jax.Array:
    """``sort_by_key`` of concrete arrays, on the host where they live on CPU devices.

    Args:
      keys: u32[..., N] or i32[..., N] in ``[0, largest_key]``.
      values: i32[..., N] in ``[0, N)``, or None for ``arange(N)`` (a stable argsort of ``keys``).
      largest_key: a Python int, the largest key there may be.

    Returns:
      i32[..., N] with the sharding of ``keys``.
    """
    if not _on_host(keys):
        return _sort_on_device(keys, values, largest_key=largest_key)
    n = keys.shape[-1]
    value_bits = _value_bits(n)
    wide = np.uint32 if value_bits + largest_key.bit_length() <= 32 else np.uint64
    packed = np.asarray(keys).astype(wide) << wide(value_bits)
    packed |= _iota(n).astype(wide) if values is None else np.asarray(values).astype(wide)
    packed.sort(axis=-1)
    packed &= wide((1 << value_bits) - 1)
    return jax.device_put(packed.astype(np.int32), keys.sharding)


def _value_bits(n: int) -> int:
    return max(1, (n - 1).bit_length())


def _on_host(x) -> bool:
    """Whether ``x`` is a concrete array whose every shard is on a CPU device of this process."""
    return (
        isinstance(x, jax.Array)
        and not isinstance(x, jax.core.Tracer)
        and x.is_fully_addressable
        and all(device.platform == "cpu" for device in x.sharding.device_set)
    )


@functools.lru_cache(maxsize=8)
def _iota(n: int) -> np.ndarray:
    values = np.arange(n, dtype=np.int32)
    values.flags.writeable = False
    return values


@functools.partial(jax.jit, static_argnames=("largest_key",))
def _sort_on_device(keys, values, largest_key: int):
    return sort_by_key(keys, values, largest_key)
