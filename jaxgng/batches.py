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
    return points[index], valid
