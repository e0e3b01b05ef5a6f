"""Integer division of cloud-sized index arrays without XLA:CPU's integer divide.

XLA:CPU divides int32 arrays one element at a time (its vector units have no integer divide);
through float32 the quotient is one vector division and a correction. The epoch's shuffle
program (``batches.permute_regions`` and ``phase_keys``: the rows' regions and groups) took
57.9 -> 43.9 ms for the fused cloud's 1,310,720 rows and 10.1 -> 7.9 ms for a depth frame's
327,680, the same keys and order (2026-12-25, both programs alternating in one process,
median of 9, load 0.6-0.7, the 2-core CPU VM).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# float32 holds every integer below 2^24 exactly
EXACT_BELOW = 1 << 24


def divmod_small(x: jax.Array, d: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(x // d, x % d)`` of i32 ``x`` in ``[0, 2^24)`` by i32 ``d >= 1``, exactly.

    Both are exact in float32, and the correctly rounded quotient ``x / d`` lies within
    ``(x / d) 2^-24 < 1`` of the true one, so its truncation is the floor or one off it: one
    correction step gives the floor. Callers with larger ``x`` (a static size) use ``//``.

    Args:
      x: i32[...] in ``[0, 2^24)``.
      d: i32[] (or broadcastable to ``x``), at least 1 and below 2^24.

    Returns:
      i32 quotient and remainder, as ``jnp.divmod``.
    """
    x = jnp.asarray(x, jnp.int32)
    d = jnp.asarray(d, jnp.int32)
    q = (x.astype(jnp.float32) / d.astype(jnp.float32)).astype(jnp.int32)
    r = x - q * d
    q = q - (r < 0).astype(jnp.int32) + (r >= d).astype(jnp.int32)
    return q, x - q * d


def divmod_rows(rows: jax.Array, d: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(rows // d, rows % d)`` of row indices i32[D] (each in ``[0, D)``) by i32 ``d >= 1``:
    ``divmod_small`` for fewer than 2^24 rows (a static size), ``//`` and ``%`` above."""
    if rows.shape[0] < EXACT_BELOW:
        return divmod_small(rows, d)
    return rows // d, rows % d
