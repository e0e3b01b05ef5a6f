"""Balanced multi-scale mini-batches (Alg. 2, eqs. 14-15).

The paper shuffles each region, cuts it into 2^L groups and interleaves them, so that the data
are laid out block by block, every block holding one group of every region; the mini-batch of
phase l is a run of whole blocks. A run of blocks holds, from every region, one contiguous run
of that region's shuffled groups, so we never build the interleaved array: we sort the points
once by (region, random ticket), which shuffles every region in place, and gather each phase's
slice of every region directly. Batch learning sums over the mini-batch, so the order of points
inside it does not matter.

Phase sizes (the reading chosen, see docs/algorithm.md): eq. 14 as printed, lambda_l =
D / 2^(L-l) with the second mini-batch taken from tau = lambda_l (l >= 2), would read
[D, 2D) at l = L, past the end of the data, and phase L would be the full batch the paper says
it avoids. We shift the exponent by one, lambda_l = D / 2^(L+1-l): phase 1 reads the first block,
phase l >= 2 the blocks [2^(l-1), 2^l) (its "second mini-batch"), phase L the second half of the
data. The phases never overlap, never read past the data, and no phase is the full batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxgng.config import GNGConfig


def phase_groups(phase: int, cfg: GNGConfig) -> tuple[int, int]:
    """Groups ``[first, first + count)`` of every region that phase ``phase`` (1-based) reads."""
    if not 1 <= phase <= cfg.n_phases:
        raise ValueError(f"phase must be in 1..{cfg.n_phases}; got {phase}")
    if phase == 1:
        return 0, 1
    return 2 ** (phase - 1), 2 ** (phase - 1)


def shuffle_regions(labels: jax.Array, key: jax.Array) -> jax.Array:
    """i32[D]: point indices sorted by region, in random order inside each region.

    The tickets are ``jax.random.bits`` of shape [D], whose first values do not depend on D,
    so a cloud padded with invalid rows (label ``n_starts``, sorted last) is shuffled exactly as
    the same cloud alone.
    """
    if not jax.config.jax_threefry_partitionable:
        raise ValueError(
            "jaxgng needs jax_threefry_partitionable=True (JAX's default since 0.5) for padding "
            "not to change a map: jax.config.update('jax_threefry_partitionable', True)"
        )
    ticket = jax.random.bits(key, labels.shape, jnp.uint32)
    index = jnp.arange(labels.shape[0], dtype=jnp.int32)
    _, _, order = lax.sort((labels, ticket, index), num_keys=3)
    return order


def phase_batch(points, order, per_region, phase: int, cfg: GNGConfig):
    """The mini-batch of one learning phase, region by region.

    Args:
      points: f32[D, F].
      order: i32[D] from ``shuffle_regions``.
      per_region: i32[] points per region (``B``), at most ``D // n_starts``.
      phase: 1-based phase index (static).
      cfg: static config.

    Returns:
      batch: f32[eta * n, F] with ``n = count * (D // eta // 2^L)`` the static slice length.
      valid: bool[eta * n]; the cloud's own points come first, padding (False) last.
    """
    n_points = points.shape[0]
    eta, groups = cfg.n_starts, cfg.group_count
    first, count = phase_groups(phase, cfg)
    static_group = (n_points // eta) // groups
    group = per_region // groups  # this cloud's own group size
    length = count * static_group
    own = count * group  # this cloud's points per region in this phase
    row = jnp.arange(eta * length, dtype=jnp.int32)
    # Region after region, this cloud's own points first and all padding at the end, so that
    # learning can skip chunks that hold no point.
    region, offset = row // jnp.maximum(own, 1), row % jnp.maximum(own, 1)
    valid = row < eta * own
    position = region * per_region + first * group + offset
    index = order[jnp.where(valid, position, 0)]
    # Learning sums over the batch, so its order is free: Z-order puts each chunk of the
    # winner search in a small ball, where a few candidate nodes prove its winners.
    index = index[spatial_order(points[index, :3], valid)]
    return points[index], valid


def spatial_order(xyz: jax.Array, valid: jax.Array) -> jax.Array:
    """i32[N]: the rows sorted by their Morton (Z-order) code, the invalid rows last.

    The code interleaves 10 bits per axis on a grid spanning the valid rows' bounding box;
    equal codes keep their row order (a stable sort), so the order is a function of the data.
    """
    huge = jnp.float32(3e38)
    low = jnp.min(jnp.where(valid[:, None], xyz, huge), axis=0)
    high = jnp.max(jnp.where(valid[:, None], xyz, -huge), axis=0)
    cells = (xyz - low[None]) * (1023.0 / jnp.maximum(high - low, 1e-12))[None]
    cell = jnp.clip(cells, 0.0, 1023.0).astype(jnp.uint32)
    code = _spread_bits(cell[:, 0]) | (_spread_bits(cell[:, 1]) << 1)
    code = code | (_spread_bits(cell[:, 2]) << 2)
    code = jnp.where(valid, code, np.uint32(0xFFFFFFFF))
    index = jnp.arange(xyz.shape[0], dtype=jnp.int32)
    _, order = lax.sort((code, index), num_keys=1, is_stable=True)
    return order


def _spread_bits(x: jax.Array) -> jax.Array:
    """u32: the 10 low bits of ``x`` spread to every third bit (bit i -> bit 3i)."""
    x = x & np.uint32(0x3FF)
    x = (x | (x << 16)) & np.uint32(0x030000FF)
    x = (x | (x << 8)) & np.uint32(0x0300F00F)
    x = (x | (x << 4)) & np.uint32(0x030C30C3)
    return (x | (x << 2)) & np.uint32(0x09249249)
