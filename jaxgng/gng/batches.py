"""Balanced multi-scale mini-batches (Alg. 2, eqs. 14-15).

The paper shuffles each region, cuts it into 2^L groups and interleaves them, so that the data
are laid out block by block, every block holding one group of every region; the mini-batch of
phase l is a run of whole blocks. A run of blocks holds, from every region, one contiguous run
of that region's shuffled groups, so we never build the interleaved array: we put the points
in region order, permute every region's slots by a keyed random permutation (a new key each
epoch), and gather each phase's slice of every region directly. Batch learning sums over the
mini-batch, so the order of points inside it does not matter.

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

from jaxgng._util.division import divmod_rows
from jaxgng._util.sorting import sort_by_key
from jaxgng.gng.config import GNGConfig
from jaxgng.gng.initialise import mix32


def phase_groups(phase: int, cfg: GNGConfig) -> tuple[int, int]:
    """Groups ``[first, first + count)`` of every region that phase ``phase`` (1-based) reads."""
    if not 1 <= phase <= cfg.n_phases:
        raise ValueError(f"phase must be in 1..{cfg.n_phases}; got {phase}")
    if phase == 1:
        return 0, 1
    return 2 ** (phase - 1), 2 ** (phase - 1)


def region_order(labels: jax.Array, n_regions: int) -> jax.Array:
    """i32[D]: point indices sorted by region, in index order inside each region.

    The order ``permute_regions`` shuffles: it depends on the regions only, so a fit sorts it
    once, not once per epoch (``fitting._start``, with ``sorting.sort_pairs`` on the labels:
    the same order). Rows past the regions (label ``n_regions``: the
    ``D mod n_regions`` leftovers and padding) come last, in index order.

    Args:
      labels: i32[D] each point's region (``initialise``), ``n_regions`` for none.
      n_regions: static, ``GNGConfig.n_starts``.
    """
    return sort_by_key(labels, None, n_regions)


def shuffle_regions(labels: jax.Array, per_region: jax.Array, key: jax.Array, n_regions: int):
    """i32[D]: point indices sorted by region, in random order inside each region:
    ``permute_regions(region_order(labels, n_regions), per_region, region_words(key, ...))``."""
    words = region_words(key, n_regions)
    return permute_regions(region_order(labels, n_regions), per_region, words)


def region_words(key: jax.Array, n_regions: int) -> jax.Array:
    """u32[n_regions, 4]: the key words of every region's permutation in one epoch."""
    return jax.random.bits(key, (n_regions, 4), jnp.uint32)


def permute_regions(by_region: jax.Array, per_region: jax.Array, words: jax.Array):
    """i32[D]: the points of ``region_order``, in random order inside each region.

    Every region's ``B = per_region`` slots are permuted by a keyed pseudo-random permutation
    of ``[0, B)`` (``region_permutation``), a different key per region and epoch (``words``,
    drawn by ``region_words``, or for a fit beforehand, with its other random numbers): no sort of
    random tickets, which cost 0.3-1.4 s per epoch on XLA:CPU (a multi-operand sort of every
    point; 2026-12-15, commit 73b123c, the 2-core CPU VM). Rows past the regions keep their
    index order at the end. Nothing random has the shape of the cloud, so a cloud padded with
    invalid rows is shuffled exactly as the same cloud alone.

    Args:
      by_region: i32[D] from ``region_order``.
      per_region: i32[] B, the points of every region.
      words: u32[n_regions, 4] from ``region_words``; n_regions is ``GNGConfig.n_starts``.
    """
    n_regions = words.shape[0]
    n_points = by_region.shape[0]
    index = jnp.arange(n_points, dtype=jnp.int32)
    size = jnp.maximum(per_region, 1)
    region, inside = divmod_rows(index, size)
    own_words = words[jnp.minimum(region, n_regions - 1)]
    moved = region_permutation(inside.astype(jnp.uint32), size, own_words)
    source = jnp.where(region < n_regions, region * size + moved.astype(jnp.int32), index)
    return by_region[source]


def region_permutation(i: jax.Array, n: jax.Array, words: jax.Array) -> jax.Array:
    """u32[...]: ``i`` (each ``< n``) mapped by a keyed pseudo-random permutation of ``[0, n)``.

    A four-round Feistel network on the ``b`` bits of ``n - 1`` permutes ``[0, 2^b)``: each
    round splits ``x`` into its low ``s = b // 2`` bits and the rest, and maps it to
    ``low << (b - s) | (rest ^ mix32(low ^ key word))`` (a bijection, whatever the split).
    Values that land at or above ``n`` are mapped again until they fall inside ("cycle
    walking"), which keeps it a permutation of ``[0, n)``; since ``n > 2^(b-1)``, each value
    needs under two rounds on average.

    Args:
      i: u32[...] values in ``[0, n)``; n: i32[] or u32[], ``n >= 1``.
      words: u32[..., 4] the key words of each value's permutation.
    """
    n = jnp.asarray(n).astype(jnp.uint32)
    one = np.uint32(1)
    bits = 32 - lax.clz(n - one).astype(jnp.uint32)  # bits of n - 1 (0 for n = 1)
    low_bits = bits // np.uint32(2)
    high_bits = bits - low_bits
    low_mask = (one << low_bits) - one
    high_mask = (one << high_bits) - one

    def rounds(x):
        for r in range(4):
            low, rest = x & low_mask, x >> low_bits
            x = (low << high_bits) | ((rest ^ mix32(low ^ words[..., r])) & high_mask)
        return x

    def outside(x):
        return jnp.any(x >= n)

    return lax.while_loop(outside, lambda x: jnp.where(x >= n, rounds(x), x), rounds(i))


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
    # Learning sums over the batch, so its order is free: index order, which is Hilbert order
    # since fit sorts the cloud by ``curves.spatial_order`` first, puts each chunk of the winner
    # search in a small box, where a few candidate nodes prove its winners. Padding sorts last.
    index = jnp.sort(jnp.where(valid, order[jnp.where(valid, position, 0)], n_points))
    return points[jnp.minimum(index, n_points - 1)], valid


def phase_rows(order: jax.Array, per_region: jax.Array, cfg: GNGConfig) -> jax.Array:
    """i32[D]: the rows of every phase's mini-batch, phase after phase, each in index order.

    Phase ``l``'s batch is the run ``[phase_span(l)]`` of the result: the points
    ``phase_batch`` gathers for it (the same rows in the same order, without its padding).
    One sort per epoch of ``phase_keys`` (packed ``phase, row`` words) replaces a sort per
    phase, and lets every phase be one program (``fitting._phase``) whose phase is an
    argument, not a constant: a batch's length is then a number, not a shape. Rows no phase
    reads (group 1 of every region, the leftovers and padding) come last. A fit sorts the keys
    between its programs (``sorting.sort_pairs``): this is the same sort inside a program.

    Args:
      order: i32[D] from ``permute_regions``.
      per_region: i32[] points per region (``B``).
      cfg: static config.
    """
    return sort_by_key(phase_keys(order, per_region, cfg), order, cfg.n_phases + 1)


def phase_keys(order: jax.Array, per_region: jax.Array, cfg: GNGConfig) -> jax.Array:
    """u32[D]: the phase (1-based) that reads each slot of ``order``, ``n_phases + 1`` for none.

    ``phase_rows`` sorts ``order`` by these keys.
    """
    n_points = order.shape[0]
    eta, groups = cfg.n_starts, cfg.group_count
    group_phase = np.full(groups, cfg.n_phases + 1, np.uint32)  # unread unless a phase reads it
    for phase in range(1, cfg.n_phases + 1):
        first, count = phase_groups(phase, cfg)
        group_phase[first : first + count] = phase
    slot = jnp.arange(n_points, dtype=jnp.int32)
    size = jnp.maximum(per_region, 1)
    group_size = jnp.maximum(per_region // groups, 1)
    region, inside = divmod_rows(slot, size)
    group = divmod_rows(inside, group_size)[0]
    read = (region < eta) & (group < groups) & (per_region >= groups)
    in_group = jnp.asarray(group_phase)[jnp.minimum(group, groups - 1)]
    return jnp.where(read, in_group, np.uint32(cfg.n_phases + 1))


def phase_span(phase: jax.Array, per_region: jax.Array, cfg: GNGConfig):
    """(start, length), i32[] each: where phase ``phase`` (1-based, traced) lies in ``phase_rows``.

    Phase ``l`` reads ``count_l`` groups of ``B // 2^L`` points from every region (1 group for
    l = 1, ``2^(l-1)`` after); the phases before it hold ``2^(l-1) - 1`` groups per region.
    """
    phase = jnp.asarray(phase, jnp.int32)
    group = per_region // cfg.group_count
    before = jnp.left_shift(1, phase - 1) - 1
    count = jnp.where(phase == 1, 1, jnp.left_shift(1, phase - 1))
    return cfg.n_starts * group * before, cfg.n_starts * group * count
